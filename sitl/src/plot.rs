//! The replay plot (SVG): per path, the track in the north-east plane at equal scale (reference,
//! GNSS fixes as sent, spoofed fixes marked, the daemon's estimates coloured by phase, the outage
//! stretch of the reference highlighted) and, beside it, the error over time with the reported
//! 1-σ, the outage and spoofing shaded and the offline `mqnav eval` S6 error for comparison.

use crate::autopilot::SentFix;
use crate::score::{Phase, ScoredPoint};
use mqnav::eval::TrackPoint;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// One path's row.
pub struct PathPlot<'a> {
    /// The path and IMU (the square track panel's caption: short enough not to be clipped).
    pub title: String,
    /// The figures, in the wide error panel's caption.
    pub figures: String,
    /// Reference over the replay: (time after t0, N, E).
    pub reference: Vec<(f64, f64, f64)>,
    pub fixes: &'a [SentFix],
    pub points: &'a [ScoredPoint],
    pub t0: f64,
    /// Outage and spoofing windows, s after t0.
    pub outages: Vec<(f64, f64)>,
    pub spoofed: Vec<(f64, f64)>,
    /// The offline evaluation's S6 track on the same path, IMU and draw.
    pub offline: Option<&'a [TrackPoint]>,
}

const BLUE: RGBColor = RGBColor(30, 90, 200);
const ORANGE: RGBColor = RGBColor(230, 110, 20);
const MAGENTA: RGBColor = RGBColor(190, 40, 160);
const GRAY: RGBColor = RGBColor(150, 150, 150);
const GREEN: RGBColor = RGBColor(40, 150, 80);

fn phase_color(p: Phase) -> RGBColor {
    match p {
        Phase::Aided => BLUE,
        Phase::Outage => ORANGE,
        Phase::Spoofed => MAGENTA,
    }
}

type DynErr = Box<dyn std::error::Error>;

/// Write the rows to an SVG file.
pub fn write(file: &Path, title: &str, rows: &[PathPlot]) -> Result<(), String> {
    if rows.is_empty() {
        return Ok(());
    }
    let (w, h) = (1260u32, 430u32);
    let root = SVGBackend::new(file, (w, h * rows.len() as u32 + 50)).into_drawing_area();
    let go = || -> Result<(), DynErr> {
        root.fill(&WHITE)?;
        let (top, body) = root.split_vertically(50);
        top.titled(title, ("sans-serif", 22))?;
        for (area, row) in body.split_evenly((rows.len(), 1)).iter().zip(rows) {
            let (left, right) = area.split_horizontally(h);
            track(&left, row)?;
            errors(&right, row)?;
        }
        root.present()?;
        Ok(())
    };
    go().map_err(|e| format!("{}: {e}", file.display()))
}

/// Runs of consecutive points with the same phase (and no gap longer than 0.5 s), for lines.
fn runs(points: &[ScoredPoint]) -> Vec<&[ScoredPoint]> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=points.len() {
        let split = i == points.len()
            || points[i].phase != points[i - 1].phase
            || points[i].t - points[i - 1].t > 0.5;
        if split {
            out.push(&points[start..i]);
            start = i;
        }
    }
    out
}

fn track<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &PathPlot) -> Result<(), DynErr>
where
    DB::ErrorType: 'static,
{
    let pts = p
        .reference
        .iter()
        .map(|r| (r.2, r.1))
        .chain(p.points.iter().map(|s| (s.estimate.y, s.estimate.x)))
        .chain(p.fixes.iter().map(|f| (f.p_n[1], f.p_n[0])));
    let Some((xr, yr)) = mqnav::eval::plot::square_ranges(pts, 1.08) else {
        return Ok(());
    };
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(44)
        .build_cartesian_2d(xr, yr)?;
    chart
        .configure_mesh()
        .x_desc("east [m]")
        .y_desc("north [m]")
        .x_labels(6)
        .y_labels(6)
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    // The outage stretch of the truth, highlighted under everything.
    let in_outage = |t: f64| p.outages.iter().any(|&(a, b)| t >= a && t < b);
    let outage_ref: Vec<(f64, f64)> = p
        .reference
        .iter()
        .filter(|r| in_outage(r.0))
        .map(|r| (r.2, r.1))
        .collect();
    if !outage_ref.is_empty() {
        chart
            .draw_series(LineSeries::new(
                outage_ref,
                ORANGE.mix(0.25).stroke_width(10),
            ))?
            .label("reference in the GNSS outage")
            .legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], ORANGE.mix(0.25).stroke_width(8))
            });
    }
    chart
        .draw_series(
            p.fixes
                .iter()
                .filter(|f| !f.jumped)
                .map(|f| Circle::new((f.p_n[1], f.p_n[0]), 2, GRAY.filled())),
        )?
        .label("GNSS fixes sent")
        .legend(|(x, y)| Circle::new((x, y), 3, GRAY.filled()));
    if p.fixes.iter().any(|f| f.jumped) {
        chart
            .draw_series(
                p.fixes
                    .iter()
                    .filter(|f| f.jumped)
                    .map(|f| Cross::new((f.p_n[1], f.p_n[0]), 5, MAGENTA.stroke_width(2))),
            )?
            .label("spoofed fixes (jump)")
            .legend(|(x, y)| Cross::new((x, y), 4, MAGENTA.stroke_width(2)));
    }
    chart
        .draw_series(LineSeries::new(
            p.reference.iter().map(|r| (r.2, r.1)),
            BLACK.stroke_width(2),
        ))?
        .label("reference")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.stroke_width(2)));
    let mut labelled = [false; 3];
    for run in runs(p.points) {
        let ph = run[0].phase;
        let c = phase_color(ph);
        let s = chart.draw_series(LineSeries::new(
            run.iter().map(|s| (s.estimate.y, s.estimate.x)),
            c.stroke_width(2),
        ))?;
        let k = ph as usize;
        if !labelled[k] {
            labelled[k] = true;
            let name = match ph {
                Phase::Aided => "mqnavd, GNSS-aided",
                Phase::Outage => "mqnavd, GNSS outage",
                Phase::Spoofed => "mqnavd, during the jump",
            };
            s.label(name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2))
            });
        }
    }
    if let Some(r) = p.reference.first() {
        chart.draw_series([Circle::new((r.2, r.1), 5, GREEN.filled())])?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(GRAY)
        .label_font(("sans-serif", 11))
        .draw()?;
    Ok(())
}

fn errors<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &PathPlot) -> Result<(), DynErr>
where
    DB::ErrorType: 'static,
{
    let t_end = p.reference.last().map_or(1.0, |r| r.0).max(1.0);
    let err = |s: &ScoredPoint| (s.estimate - s.reference).norm();
    let offline: Vec<(f64, f64)> = p
        .offline
        .unwrap_or(&[])
        .iter()
        .map(|q| (q.t - p.t0, (q.estimate - q.reference).norm()))
        .collect();
    let top = p
        .points
        .iter()
        .map(|s| err(s).max(s.sigma_h))
        .chain(offline.iter().map(|q| q.1))
        .filter(|x| x.is_finite())
        .fold(1.0f64, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(format!("position error: {}", p.figures), ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(44)
        .build_cartesian_2d(0.0..t_end, 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc("time after the replay start [s]")
        .y_desc("error [m]")
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    for &(a, b) in &p.outages {
        chart.draw_series([Rectangle::new(
            [(a, 0.0), (b.min(t_end), top)],
            ORANGE.mix(0.12).filled(),
        )])?;
    }
    for &(a, b) in &p.spoofed {
        chart.draw_series([Rectangle::new(
            [(a, 0.0), (b.min(t_end), top)],
            MAGENTA.mix(0.15).filled(),
        )])?;
    }
    if !offline.is_empty() {
        chart
            .draw_series(LineSeries::new(offline, GREEN.stroke_width(1)))?
            .label("mqnav eval S6 (offline, same draw)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], GREEN.stroke_width(1)));
    }
    let mut labelled = false;
    for run in runs(p.points) {
        let s = chart.draw_series(DashedLineSeries::new(
            run.iter().map(|s| (s.t - p.t0, s.sigma_h)),
            4,
            3,
            GRAY.stroke_width(1),
        ))?;
        if !labelled {
            s.label("reported horizontal 1-σ")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], GRAY.stroke_width(1)));
        }
        labelled = true;
    }
    let mut labelled = false;
    for run in runs(p.points) {
        let s = chart.draw_series(LineSeries::new(
            run.iter().map(|s| (s.t - p.t0, err(s))),
            phase_color(run[0].phase).stroke_width(2),
        ))?;
        if !labelled {
            s.label("mqnavd 3-D error (colour: phase)")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLUE.stroke_width(2)));
        }
        labelled = true;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(GRAY)
        .label_font(("sans-serif", 11))
        .draw()?;
    Ok(())
}
