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
    for p in &paths {
        for imu in &p.imus {
            let pts = means(&points(p, imu), m.max(1));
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
    Ok(())
}
