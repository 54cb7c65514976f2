//! Is the network's systematic error a wind (issue 12 item 3, the `wind` part)? A wind is fixed
//! in the navigation frame; the filter's error states model a heading-frame velocity offset u
//! and a distance scale k. Per path and IMU, over the non-overlapping 1-s windows, the
//! residual r = m − d_h (the network's heading-frame displacement less the reference's) is
//! fitted by least squares with
//!
//! * `heading`: r = u τ (u constant in the heading frame of each window's start),
//! * `nav`: r = R_z(ψ_a)ᵀ w τ (w constant in the navigation frame, N/E),
//! * `scale`: r = k d_h,
//! * `scale+heading`, `scale+nav`, `scale+heading+nav`: their sums,
//!
//! and the share of the residual's energy Σ‖r‖² each explains is printed per session (pooled
//! over its paths and IMUs: 1 − Σ SS_res / Σ SS_tot), on the whole path (`in-sample`) and,
//! as the filter uses it, fitted on the first `LEARN_S` (10 s, S7's aided phase) and scored on
//! the next 30 s (`predict`: the share of that energy removed, negative where the fit hurts).
//! Also the spread within each path of the heading ψ_a and of the course (the direction of the
//! window's displacement; circular standard deviations): where the heading does not turn,
//! `heading` and `nav` cannot differ, however much the course does.
//!
//! `cargo run --example network_error_frames -- DATA MODEL.onnx [PATHS]` (IMUs with
//! `OUTAGE_IMUS=1,2`); training and validation sessions only, never a test session.
//!
//! Measured (shipped `quadrotor-compact`, all IMUs; Horizontal 1, 3, 5–10, 12–15, 22–26,
//! Vertical, StraightLine; never 16–20): the quadrotor does not yaw. Its heading's circular SD
//! within a path is 1.0 / 2.4 / 2.4° (median; Horizontal 12.25 / 12.49 / 13.52), at most 10° on
//! Vertical, while the course turns (19 / 51 / 28°). So the navigation-frame offset explains what
//! the heading-frame one does, within 0.4 point: in-sample 35.9 / 21.8 / 33.7 % against
//! 35.8 / 21.5 / 33.5 %; with the scale 55.3 / 38.0 / 46.3 % against 55.7 / 38.1 / 46.5 %;
//! learnt on 10 s and scored on the next 30 s (what S7 does) 45.6 / 5.1 / 30.9 % against
//! 46.4 / 5.3 / 31.0 %. A wind rotated by the 2–3° the heading turns moves by 4 % of itself
//! (1 cm/s at 0.3 m/s), far below the network's noise: these recordings cannot tell a wind
//! from a heading-frame offset, and a navigation-frame state would change nothing on them.

// Only the selection of paths and IMUs is shared here.
#[allow(dead_code)]
mod common;

use mqnav::dataset::{self, windows::reference_label};
use mqnav::mqn::model::Model;
use mqnav::mqn::window::{ned_to_heading, pack, RATE_HZ, WINDOW};
use mqnav::nav::navigator::Regressor;
use nalgebra::{DMatrix, DVector};
use std::collections::BTreeMap;

/// The aided phase the error is learnt over (S7: 10 s of GNSS), and the outage scored after it.
const LEARN_S: f64 = 10.0;
const PREDICT_S: f64 = 30.0;

/// The models' column sets: scale (1), heading offset (2), navigation-frame offset (2).
const MODELS: [(&str, [bool; 3]); 6] = [
    ("heading", [false, true, false]),
    ("nav", [false, false, true]),
    ("scale", [true, false, false]),
    ("scale+heading", [true, true, false]),
    ("scale+nav", [true, false, true]),
    ("scale+heading+nav", [true, true, true]),
];

/// One window: the reference displacement d_h and the residual r (heading frame, x/y), ψ_a.
struct Win {
    t: f64,
    d: [f64; 2],
    r: [f64; 2],
    psi: f64,
}

/// The design rows of window `w` for the columns `cols`: two rows (x, y).
fn rows(w: &Win, cols: [bool; 3], tau: f64) -> [Vec<f64>; 2] {
    let mut out = [Vec::new(), Vec::new()];
    for (i, row) in out.iter_mut().enumerate() {
        if cols[0] {
            row.push(w.d[i]);
        }
        if cols[1] {
            row.extend(if i == 0 { [tau, 0.0] } else { [0.0, tau] });
        }
        if cols[2] {
            // ∂r_h/∂w_n: the heading-frame image of a navigation-frame unit velocity × τ.
            let e_n = ned_to_heading(&mqnav::frames::Vec3::new(tau, 0.0, 0.0), w.psi);
            let e_e = ned_to_heading(&mqnav::frames::Vec3::new(0.0, tau, 0.0), w.psi);
            row.extend([e_n[i], e_e[i]]);
        }
    }
    out
}

/// Least squares on `fit`, scored on `score`: (Σ‖r − A θ‖², Σ‖r‖²) over `score`. None where
/// the fit is singular or has fewer rows than twice its columns.
fn fit_score(fit: &[&Win], score: &[&Win], cols: [bool; 3], tau: f64) -> Option<(f64, f64)> {
    let design = |ws: &[&Win]| {
        let mut a = Vec::new();
        let mut b = Vec::new();
        for w in ws {
            for (i, row) in rows(w, cols, tau).into_iter().enumerate() {
                a.push(row);
                b.push(w.r[i]);
            }
        }
        (a, b)
    };
    let (a, b) = design(fit);
    let n = a.first()?.len();
    if a.len() < 2 * n {
        return None;
    }
    let a = DMatrix::from_row_iterator(a.len(), n, a.into_iter().flatten());
    let theta = (a.transpose() * &a).try_inverse()? * (a.transpose() * DVector::from_vec(b));
    let (s, sb) = design(score);
    if s.is_empty() {
        return None;
    }
    let s = DMatrix::from_row_iterator(s.len(), n, s.into_iter().flatten());
    let sb = DVector::from_vec(sb);
    Some(((&sb - s * theta).norm_squared(), sb.norm_squared()))
}

/// The circular standard deviation √(−2 ln R̄) of angles (rad), in degrees.
fn circular_sd(a: impl Iterator<Item = f64>) -> f64 {
    let (s, c, n) = a.fold((0.0, 0.0, 0usize), |(s, c, n), x| {
        (s + x.sin(), c + x.cos(), n + 1)
    });
    let r = s.hypot(c) / n.max(1) as f64;
    (-2.0 * r.ln()).sqrt().to_degrees()
}

fn main() -> Result<(), common::Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        return Err("usage: network_error_frames DATA MODEL.onnx [paths,…]".into());
    }
    let sel = common::selection(args.get(2))?;
    let paths = dataset::load_dir(std::path::Path::new(&args[0]), &sel)?;
    let model = Model::load(std::path::Path::new(&args[1]))?;
    let tau = (WINDOW - 1) as f64 / RATE_HZ;
    // Per session × model × (in-sample, predict): (Σ SS_res, Σ SS_tot); per session the
    // heading spreads and the window count.
    type Sums = BTreeMap<(String, &'static str, bool), (f64, f64)>;
    let mut sums: Sums = BTreeMap::new();
    let mut spread: BTreeMap<String, (Vec<f64>, usize, Vec<f64>)> = BTreeMap::new();
    println!("session,path,imu,windows,psi_sd_deg,course_sd_deg,model,in_sample,predict");
    for path in &paths {
        let t0 = path.reference[0].t;
        let session = format!(
            "{:?} {}",
            path.trajectory,
            path.session.clone().unwrap_or_default()
        );
        for imu in &path.imus {
            let s = &imu.samples;
            let Some(mut k) = s.iter().position(|x| x.t >= t0) else {
                continue;
            };
            let mut ws = Vec::new();
            while k + WINDOW <= s.len() {
                let w = &s[k..k + WINDOW];
                k += WINDOW;
                let (t_a, t_b) = (w[0].t, w[WINDOW - 1].t);
                let Some((dp, psi)) = reference_label(path, t_a, t_b) else {
                    continue;
                };
                let Some(net) = model.predict(&pack(w), Some(imu.id))?.disp_h else {
                    return Err("the model gives no displacement".into());
                };
                let d = ned_to_heading(&dp, psi);
                ws.push(Win {
                    t: t_a,
                    d: [d.x, d.y],
                    r: [net.x - d.x, net.y - d.y],
                    psi,
                });
            }
            let Some(first) = ws.first().map(|w| w.t) else {
                continue;
            };
            // The spreads of the heading and of the course (the direction flown) over the path.
            let psi_rms = circular_sd(ws.iter().map(|w| w.psi));
            let course_rms = circular_sd(
                ws.iter()
                    .filter(|w| w.d[0].hypot(w.d[1]) > 0.3)
                    .map(|w| w.psi + w.d[1].atan2(w.d[0])),
            );
            let e = spread.entry(session.clone()).or_default();
            e.0.push(psi_rms);
            e.2.push(course_rms);
            e.1 += ws.len();
            let all: Vec<&Win> = ws.iter().collect();
            let learn: Vec<&Win> = ws.iter().filter(|w| w.t < first + LEARN_S).collect();
            let later: Vec<&Win> = ws
                .iter()
                .filter(|w| w.t >= first + LEARN_S && w.t < first + LEARN_S + PREDICT_S)
                .collect();
            for (name, cols) in MODELS {
                let ins = fit_score(&all, &all, cols, tau);
                let pred = fit_score(&learn, &later, cols, tau);
                for (p, f) in [(false, ins), (true, pred)] {
                    if let Some((res, tot)) = f {
                        let e = sums.entry((session.clone(), name, p)).or_default();
                        e.0 += res;
                        e.1 += tot;
                    }
                }
                let share = |f: Option<(f64, f64)>| f.map_or(f64::NAN, |(r, t)| 1.0 - r / t);
                println!(
                    "{session},{},{},{},{psi_rms:.2},{course_rms:.1},{name},{:.3},{:.3}",
                    path.name,
                    imu.id,
                    ws.len(),
                    share(ins),
                    share(pred)
                );
            }
        }
    }
    eprintln!(
        "share of the residual energy explained (in-sample, whole path / fitted on the first \
         {LEARN_S} s, scored on the next {PREDICT_S} s)"
    );
    for (session, (psi, n, course)) in &spread {
        let median = |v: &[f64]| {
            let mut v = v.to_vec();
            v.sort_by(f64::total_cmp);
            (v[v.len() / 2], v[v.len() - 1])
        };
        let ((p50, pmax), (c50, cmax)) = (median(psi), median(course));
        eprintln!(
            "{session}: {n} windows, {} path×IMU; circular SD within a path of the heading: median \
             {p50:.1}°, max {pmax:.1}°; of the course: median {c50:.0}°, max {cmax:.0}°",
            psi.len(),
        );
        for (name, _) in MODELS {
            let share = |p: bool| {
                sums.get(&(session.clone(), name, p))
                    .map_or(f64::NAN, |(r, t)| 100.0 * (1.0 - r / t))
            };
            eprintln!(
                "  {name:<18} {:6.1} % / {:6.1} %",
                share(false),
                share(true)
            );
        }
    }
    Ok(())
}
