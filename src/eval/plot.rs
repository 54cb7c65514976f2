//! Trajectory plots (SVG): one panel per path, north-east plane at equal scale, with the
//! reference, the GNSS fixes and the estimate, so that a person can see at a glance where and how
//! an estimate leaves the truth; and the outage curve (PROTOCOL.md S7): horizontal error against
//! time since GNSS was lost, median line and 10–90 % band per configuration.

use super::outage::CurvePoint;
use super::TrackPoint;
use crate::nav::aiding::gnss::GnssFix;
use plotters::prelude::*;
use std::path::Path;

/// One panel: a path's tracks.
pub struct Panel<'a> {
    pub title: String,
    pub track: &'a [TrackPoint],
    pub fixes: &'a [GnssFix],
    /// A second estimate drawn dashed (e.g. pure INS), clipped to the panel.
    pub other: Option<(&'a str, &'a [TrackPoint])>,
    pub estimate_label: &'a str,
}

/// Axis ranges of an equal-scale box around the finite points (east, north), `margin` times
/// the larger extent (at least 1 m); None without a finite point.
pub fn square_ranges(
    pts: impl Iterator<Item = (f64, f64)>,
    margin: f64,
) -> Option<(std::ops::Range<f64>, std::ops::Range<f64>)> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in pts.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        return None;
    }
    let span = (x1 - x0).max(y1 - y0).max(1.0) * margin;
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    Some((
        cx - span / 2.0..cx + span / 2.0,
        cy - span / 2.0..cy + span / 2.0,
    ))
}

/// Write the panels as a grid to an SVG file.
pub fn write_tracks(file: &Path, title: &str, panels: &[Panel]) -> Result<(), String> {
    if panels.is_empty() {
        return Ok(());
    }
    let cols = (panels.len() as f64).sqrt().ceil().max(1.0) as usize;
    let rows = panels.len().div_ceil(cols);
    let (cw, ch) = (420u32, 400u32);
    let root = SVGBackend::new(file, (cw * cols as u32, ch * rows as u32 + 40)).into_drawing_area();
    let e = |x: Box<dyn std::fmt::Display>| format!("{}: {x}", file.display());
    root.fill(&WHITE).map_err(|x| e(Box::new(x)))?;
    let (top, body) = root.split_vertically(40);
    top.titled(title, ("sans-serif", 22))
        .map_err(|x| e(Box::new(x)))?;
    let areas = body.split_evenly((rows, cols));
    for (area, p) in areas.iter().zip(panels) {
        draw_panel(area, p).map_err(e)?;
    }
    root.present().map_err(|x| e(Box::new(x)))?;
    Ok(())
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    p: &Panel,
) -> Result<(), Box<dyn std::fmt::Display>>
where
    DB::ErrorType: 'static,
{
    let wrap = |x: DrawingAreaErrorKind<DB::ErrorType>| -> Box<dyn std::fmt::Display> {
        Box::new(x.to_string())
    };
    // Equal-scale east/north box around the reference, the fixes and the main estimate.
    let pts = p
        .track
        .iter()
        .flat_map(|t| [(t.reference.y, t.reference.x), (t.estimate.y, t.estimate.x)])
        .chain(p.fixes.iter().map(|f| (f.p_n.y, f.p_n.x)));
    let Some((xr, yr)) = square_ranges(pts, 1.1) else {
        return Ok(());
    };
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(40)
        .build_cartesian_2d(xr.clone(), yr.clone())
        .map_err(wrap)?;
    chart
        .configure_mesh()
        .x_desc("east [m]")
        .y_desc("north [m]")
        .x_labels(5)
        .y_labels(5)
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(wrap)?;
    let gray = RGBColor(150, 150, 150);
    chart
        .draw_series(
            p.fixes
                .iter()
                .map(|f| Circle::new((f.p_n.y, f.p_n.x), 2, gray.filled())),
        )
        .map_err(wrap)?
        .label("GNSS fixes")
        .legend(move |(x, y)| Circle::new((x, y), 3, gray.filled()));
    chart
        .draw_series(LineSeries::new(
            p.track.iter().map(|t| (t.reference.y, t.reference.x)),
            BLACK.stroke_width(2),
        ))
        .map_err(wrap)?
        .label("reference")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.stroke_width(2)));
    if let Some((label, other)) = p.other {
        let red = RGBColor(200, 60, 40);
        let (lo_x, hi_x, lo_y, hi_y) = (xr.start, xr.end, yr.start, yr.end);
        let inside = other.iter().take_while(|t| {
            t.estimate.y > lo_x && t.estimate.y < hi_x && t.estimate.x > lo_y && t.estimate.x < hi_y
        });
        chart
            .draw_series(LineSeries::new(
                inside.map(|t| (t.estimate.y, t.estimate.x)),
                red.stroke_width(1),
            ))
            .map_err(wrap)?
            .label(label.to_string())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], red.stroke_width(1)));
    }
    let blue = RGBColor(30, 90, 200);
    chart
        .draw_series(LineSeries::new(
            p.track.iter().map(|t| (t.estimate.y, t.estimate.x)),
            blue.stroke_width(2),
        ))
        .map_err(wrap)?
        .label(p.estimate_label.to_string())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], blue.stroke_width(2)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(gray)
        .label_font(("sans-serif", 11))
        .draw()
        .map_err(wrap)?;
    Ok(())
}

/// One configuration's outage curve.
pub struct Curve<'a> {
    pub label: String,
    pub points: &'a [CurvePoint],
}

/// Write the outage curves, one colour per configuration, to an SVG file. The error axis is
/// clipped at the largest 90th percentile below 10 times the largest median (a diverging INS
/// would otherwise flatten every other curve).
pub fn write_outage_curves(file: &Path, title: &str, curves: &[Curve]) -> Result<(), String> {
    let t_max = curves
        .iter()
        .flat_map(|c| c.points.last().map(|p| p.t_s))
        .fold(1.0, f64::max);
    let med_max = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.median_m))
        .fold(1.0, f64::max);
    let y_max = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.p90_m))
        .filter(|y| y.is_finite() && *y <= 10.0 * med_max)
        .fold(med_max, f64::max)
        * 1.05;
    let root = SVGBackend::new(file, (900, 560)).into_drawing_area();
    let e = |x: &dyn std::fmt::Display| format!("{}: {x}", file.display());
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(52)
        .build_cartesian_2d(0.0..t_max, 0.0..y_max)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("time since GNSS was lost [s]")
        .y_desc("horizontal error [m]")
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(|x| e(&x))?;
    let palette = [
        RGBColor(30, 90, 200),
        RGBColor(200, 60, 40),
        RGBColor(40, 150, 60),
        RGBColor(140, 60, 170),
        RGBColor(220, 140, 0),
        RGBColor(90, 90, 90),
    ];
    let clip = |y: f64| y.min(y_max);
    for (i, c) in curves.iter().enumerate() {
        let col = palette[i % palette.len()];
        // The band: the 90th percentile out, the 10th back.
        let band: Vec<(f64, f64)> = c
            .points
            .iter()
            .map(|p| (p.t_s, clip(p.p90_m)))
            .chain(c.points.iter().rev().map(|p| (p.t_s, clip(p.p10_m))))
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(band, col.mix(0.15).filled())))
            .map_err(|x| e(&x))?;
        chart
            .draw_series(LineSeries::new(
                c.points.iter().map(|p| (p.t_s, clip(p.median_m))),
                col.stroke_width(2),
            ))
            .map_err(|x| e(&x))?
            .label(c.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], col.stroke_width(2)));
    }
    chart
        .draw_series(LineSeries::new(
            [(0.0, 10.0), (t_max, 10.0)],
            BLACK.mix(0.4).stroke_width(1),
        ))
        .map_err(|x| e(&x))?
        .label("10 m")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.mix(0.4)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(|x| e(&x))?;
    root.present().map_err(|x| e(&x))?;
    Ok(())
}
