//! Fit the rotor-drag relation f_xy ≈ −k·v_xy + c ([`mqnav::nav::aiding::drag`]) on the
//! quadrotor sessions a model was trained on (never its validation or test sessions): the mean
//! body-frame specific force over each 0.1-s reference interval against the reference velocity
//! (central differences of the flight log's positions) resolved in the body frame by the
//! reference attitude, with one intercept c per path × IMU × axis (the accelerometer's bias and
//! its mounting tilt). Prints k, the residual 1-σ of the 0.1-s means (what one constraint update
//! sees), and the same per axis and per IMU. With `FIT_DRAG_MEANS=10`, on 1-s means instead: a
//! residual that shrinks by less than √10 is correlated in time.
//!
//! `cargo run --example fit_drag -- ../shared/data/ansfl-quadrotor models/quadrotor-compact.json`

use mqnav::dataset::{self, FlightPath, Selection};
use mqnav::frames::Vec3;
use std::collections::BTreeMap;

/// One 0.1-s interval: (body velocity xy, mean specific force xy).
type Point = ([f64; 2], [f64; 2]);
/// One path × IMU × axis: its IMU, its axis, its demeaned (v, f) pairs.
type Group = (u32, usize, Vec<(f64, f64)>);

/// Means of `m` consecutive points (m = 10: 1-s means, to see how the residual is correlated).
fn means(pts: &[Point], m: usize) -> Vec<Point> {
    pts.chunks_exact(m)
        .map(|c| {
            let mut s = ([0.0; 2], [0.0; 2]);
            for q in c {
                for a in 0..2 {
                    s.0[a] += q.0[a] / m as f64;
                    s.1[a] += q.1[a] / m as f64;
                }
            }
            s
        })
        .collect()
}

fn points(path: &FlightPath, imu: &dataset::ImuStream) -> Vec<Point> {
    let r = &path.reference;
    let mut out = Vec::new();
    let mut k = 0;
    for i in 1..r.len().saturating_sub(2) {
        let (a, b) = (&r[i], &r[i + 1]);
        let Some(att) = r[i].att.zip(r[i + 1].att) else {
            continue;
        };
        // Velocity at the interval's middle, from the positions 0.3 s apart around it.
        let v_n = (r[i + 2].p_n - r[i - 1].p_n) / (r[i + 2].t - r[i - 1].t);
        let mut e = att.0;
        e.roll = 0.5 * (att.0.roll + att.1.roll);
        e.pitch = 0.5 * (att.0.pitch + att.1.pitch);
        e.yaw += 0.5 * mqnav::frames::wrap_pi(att.1.yaw - att.0.yaw);
        let v_b = e.to_quat().inverse() * v_n;
        while k < imu.samples.len() && imu.samples[k].t < a.t {
            k += 1;
        }
        let (mut sum, mut n) = (Vec3::zeros(), 0);
        while k < imu.samples.len() && imu.samples[k].t < b.t {
            sum += imu.samples[k].f_b;
            n += 1;
            k += 1;
        }
        if n >= 10 {
            let f = sum / n as f64;
            out.push(([v_b.x, v_b.y], [f.x, f.y]));
        }
    }
    out
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [data, meta] = args.as_slice() else {
        return Err("usage: fit_drag DATA_DIR MODEL.json".into());
    };
    let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(meta)?)?;
    let train: Vec<String> = meta["training"]["train_sessions"]
        .as_array()
        .ok_or("the metadata names no training.train_sessions")?
        .iter()
        .filter_map(|s| s.as_str().map(String::from))
        .collect();
    let paths = dataset::load_dir(std::path::Path::new(data), &Selection::default())?;
    let m: usize = std::env::var("FIT_DRAG_MEANS").map_or(Ok(1), |v| v.parse())?;
    let paths: Vec<&FlightPath> = paths
        .iter()
        .filter(|p| p.session.as_ref().is_some_and(|s| train.contains(s)))
        .collect();
    println!("training sessions {train:?}: {} paths", paths.len());
    // Per group (path × IMU × axis): demeaned (v, f) pairs, so that each group has its intercept.
    let mut groups: Vec<Group> = Vec::new();
    let mut raw: Vec<(u32, Vec<Point>)> = Vec::new();
    for p in &paths {
        for imu in &p.imus {
            let pts = means(&points(p, imu), m.max(1));
            raw.push((imu.id, pts.clone()));
            for axis in 0..2 {
                let n = pts.len() as f64;
                if n < 10.0 {
                    continue;
                }
                let mv = pts.iter().map(|q| q.0[axis]).sum::<f64>() / n;
                let mf = pts.iter().map(|q| q.1[axis]).sum::<f64>() / n;
                let d = pts
                    .iter()
                    .map(|q| (q.0[axis] - mv, q.1[axis] - mf))
                    .collect();
                groups.push((imu.id, axis, d));
            }
        }
    }
    let fit = |sel: &dyn Fn(u32, usize) -> bool| {
        let (mut svf, mut svv, mut sff, mut n) = (0.0, 0.0, 0.0, 0usize);
        for (id, axis, d) in &groups {
            if sel(*id, *axis) {
                for (v, f) in d {
                    svf += v * f;
                    svv += v * v;
                    sff += f * f;
                    n += 1;
                }
            }
        }
        let k = -svf / svv;
        // Residual of f + k v about its group mean; dof: n − groups − 1 (ignored: n ≫ groups).
        let res = (sff - svf * svf / svv) / n as f64;
        let r2 = 1.0 - res * n as f64 / sff;
        (k, res.sqrt(), r2, n, (svv / n as f64).sqrt())
    };
    let show = |label: &str, (k, s, r2, n, sv): (f64, f64, f64, usize, f64)| {
        println!(
            "{label:<14} k = {k:.3} 1/s   residual σ = {s:.3} m/s²   R² = {r2:.3}   σ_v = {sv:.2} m/s   ({n} intervals)"
        );
    };
    show("pooled", fit(&|_, _| true));
    show("x (forward)", fit(&|_, a| a == 0));
    show("y (right)", fit(&|_, a| a == 1));
    let ids: BTreeMap<u32, ()> = groups.iter().map(|g| (g.0, ())).collect();
    for id in ids.keys() {
        show(&format!("IMU_{id}"), fit(&|i, _| i == *id));
    }
    let (k, ..) = fit(&|_, _| true);
    quadratic(&raw);
    intercepts(&raw, k, 0.1 * m.max(1) as f64);
    correlation(&raw, k, m.max(1));
    Ok(())
}

/// The intercept c = mean(f + k·v) of each path × IMU and axis (what the filter's drag relation
/// must explain by the accelerometer bias: the bias itself, the IMU's tilt against the thrust
/// axis times g, a steady wind times k), per IMU: mean and spread across paths.
fn intercepts(raw: &[(u32, Vec<Point>)], k: f64, dt: f64) {
    let mut per: BTreeMap<u32, Vec<[f64; 2]>> = BTreeMap::new();
    for (id, pts) in raw {
        if pts.len() < 10 {
            continue;
        }
        let offset = |q: &[Point]| mean(q, |p| [p.1[0] + k * p.0[0], p.1[1] + k * p.0[1]]);
        let c = offset(pts);
        per.entry(*id).or_default().push(c);
        if std::env::var("FIT_DRAG_PER_PATH").is_ok() {
            let mv = mean(pts, |p| p.0);
            let mf = mean(pts, |p| p.1);
            let sp = mean(pts, |p| [p.0[0].hypot(p.0[1]), 0.0])[0];
            // The first 10 s (S7's GNSS phase) against the rest (its outage).
            let cut = ((10.0 / dt).round() as usize).min(pts.len());
            let (c0, c1) = (offset(&pts[..cut]), offset(&pts[cut..]));
            println!(
                "  IMU_{id}: mean v_b ({:+.2}, {:+.2}) m/s, speed {sp:.2}, mean f ({:+.3}, {:+.3}), c ({:+.3}, {:+.3}); first 10 s ({:+.3}, {:+.3}), after ({:+.3}, {:+.3})",
                mv[0], mv[1], mf[0], mf[1], c[0], c[1], c0[0], c0[1], c1[0], c1[1]
            );
        }
    }
    for (id, cs) in &per {
        let n = cs.len() as f64;
        let stat = |a: usize| {
            let m = cs.iter().map(|c| c[a]).sum::<f64>() / n;
            let sd = (cs.iter().map(|c| (c[a] - m).powi(2)).sum::<f64>() / n).sqrt();
            let max = cs.iter().map(|c| c[a].abs()).fold(0.0, f64::max);
            (m, sd, max)
        };
        let (mx, sx, ax) = stat(0);
        let (my, sy, ay) = stat(1);
        println!(
            "IMU_{id} intercept over {} paths: x {mx:+.3} ± {sx:.3} (|max| {ax:.3}), y {my:+.3} ± {sy:.3} (|max| {ay:.3}) m/s²",
            cs.len()
        );
    }
}

/// The autocorrelation of the drag residual f + k·v − c (each path × IMU's own intercept c) at a
/// few lags: a residual that stays correlated for many updates is not the white noise the
/// filter's per-update 1-σ assumes.
fn correlation(raw: &[(u32, Vec<Point>)], k: f64, m: usize) {
    let dt = 0.1 * m as f64;
    for lag_s in [0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0] {
        let lag = (lag_s / dt).round() as usize;
        if lag == 0 {
            continue;
        }
        let (mut sxy, mut sxx, mut n) = (0.0, 0.0, 0usize);
        for (_, pts) in raw {
            if pts.len() <= lag + 10 {
                continue;
            }
            for a in 0..2 {
                let r: Vec<f64> = pts.iter().map(|q| q.1[a] + k * q.0[a]).collect();
                let c = r.iter().sum::<f64>() / r.len() as f64;
                for i in 0..r.len() - lag {
                    sxy += (r[i] - c) * (r[i + lag] - c);
                    sxx += (r[i] - c).powi(2);
                    n += 1;
                }
            }
        }
        if n > 0 {
            println!("residual autocorrelation at {lag_s:>4} s: {:.2}", sxy / sxx);
        }
    }
}

/// f = −(k + k₂|v|)·v + c (c per path × IMU × axis) by least squares on the demeaned regressors
/// v and v|v| (|v| the horizontal speed): whether the drag is measurably not linear.
fn quadratic(raw: &[(u32, Vec<Point>)]) {
    let (mut a, mut b) = (
        nalgebra::Matrix2::<f64>::zeros(),
        nalgebra::Vector2::<f64>::zeros(),
    );
    let mut sff = 0.0;
    let mut n = 0usize;
    for (_, pts) in raw {
        if pts.len() < 10 {
            continue;
        }
        for ax in 0..2 {
            let x: Vec<[f64; 2]> = pts
                .iter()
                .map(|q| {
                    let s = q.0[0].hypot(q.0[1]);
                    [q.0[ax], q.0[ax] * s]
                })
                .collect();
            let m = x.len() as f64;
            let mx = [
                x.iter().map(|r| r[0]).sum::<f64>() / m,
                x.iter().map(|r| r[1]).sum::<f64>() / m,
            ];
            let mf = pts.iter().map(|q| q.1[ax]).sum::<f64>() / m;
            for (r, q) in x.iter().zip(pts) {
                let u = nalgebra::Vector2::new(r[0] - mx[0], r[1] - mx[1]);
                let f = q.1[ax] - mf;
                a += u * u.transpose();
                b += u * f;
                sff += f * f;
                n += 1;
            }
        }
    }
    if let Some(sol) = a.try_inverse().map(|ai| ai * b) {
        let res = (sff - sol.dot(&b)) / n as f64;
        println!(
            "quadratic      k = {:.3} 1/s, k2 = {:.4} 1/m   residual σ = {:.3} m/s²",
            -sol.x,
            -sol.y,
            res.sqrt()
        );
    }
}

/// The mean of `f` over `pts` (zeros for none).
fn mean(pts: &[Point], f: impl Fn(&Point) -> [f64; 2]) -> [f64; 2] {
    let n = pts.len().max(1) as f64;
    pts.iter().fold([0.0; 2], |acc, p| {
        let v = f(p);
        [acc[0] + v[0] / n, acc[1] + v[1] / n]
    })
}
