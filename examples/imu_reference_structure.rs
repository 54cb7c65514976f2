//! The time structure of the IMU's disagreement with the reference (issue 12 item 1: which
//! model the labelling smoother wants). Per path and IMU, u(t) = v_ref(t) − ∫ (C_b^n f_b + g) dt
//! (the reference attitude; v_ref the reference's central differences, the S7 receiver's truth)
//! on a 0.1-s grid, a straight line in time removed per axis (a constant accelerometer bias or
//! tilt, which the filter estimates). Printed per path and IMU:
//! - the structure function D(τ) = ½ E‖u(t+τ) − u(t)‖²_NE per axis: a white accelerometer noise
//!   of density q gives D = q²τ (a line through 0), a bounded error of σ_n on the velocity gives a
//!   plateau at σ_n², a slowly varying acceleration error of σ_b a parabola σ_b²τ²/2;
//! - the lever arm r (body FRD, from the IMU to the reference's point) of the least-squares fit
//!   u ≈ (C [ω×] r)_NE + c (the reference point's velocity against the IMU's, the lever arm
//!   of Groves 2013 ch. 14), and u's variance per axis before and after it;
//! - the reference's own white position noise per horizontal axis, from its 4th differences
//!   (var Δ⁴p = 70 σ² for white noise on a trajectory smooth at 10 Hz): the floor it puts under a
//!   label error.
//!
//! `cargo run --example imu_reference_structure -- DATA_DIR PATHS`

use mqnav::dataset::{self, FlightPath, ImuStream, Selection};
use mqnav::eval::gnss_sim::reference_velocity;
use mqnav::frames::Vec3;
use nalgebra::{Matrix3, SMatrix, SVector, Vector2};

/// Lags of D(τ), in 0.1-s steps.
const LAGS: [usize; 12] = [1, 2, 3, 4, 5, 7, 10, 15, 20, 30, 50, 100];

/// u(t) and C [ω×] on the 0.1-s grid from 2 s after the reference's start to 2 s before its end.
fn series(path: &FlightPath, imu: &ImuStream) -> (Vec<f64>, Vec<Vector2<f64>>, Vec<Matrix3<f64>>) {
    let r = &path.reference;
    let g = Vec3::new(0.0, 0.0, mqnav::earth::gravity(0.0, 0.0));
    let att = |t: f64| {
        let i = r.partition_point(|x| x.t <= t).min(r.len() - 1);
        r[i].att.map(|a| a.to_quat())
    };
    let (t0, t1) = (r[0].t + 2.0, r[r.len() - 1].t - 2.0);
    let (mut ts, mut u, mut lv) = (Vec::new(), Vec::new(), Vec::new());
    let mut integ = Vec3::zeros();
    let mut it = imu.samples.iter().peekable();
    let mut prev: Option<f64> = None;
    for k in 0.. {
        let t = t0 + 0.1 * f64::from(k);
        if t > t1 {
            break;
        }
        while let Some(s) = it.next_if(|s| s.t <= t) {
            if let (Some(p), Some(q)) = (prev, att(s.t)) {
                if s.t > t0 {
                    integ += (q * s.f_b + g) * (s.t - p);
                }
            }
            prev = Some(s.t);
        }
        let (Some(v), Some(q)) = (reference_velocity(r, t), att(t)) else {
            break;
        };
        let near: Vec<Vec3> = imu
            .samples
            .iter()
            .filter(|s| (s.t - t).abs() < 0.05)
            .map(|s| s.w_b)
            .collect();
        let w_b = near.iter().sum::<Vec3>() / near.len().max(1) as f64;
        ts.push(t);
        u.push((v - integ).xy());
        lv.push(q.to_rotation_matrix().into_inner() * w_b.cross_matrix());
    }
    (ts, u, lv)
}

/// u less its least-squares line in time, per axis.
fn detrend(ts: &[f64], u: &[Vector2<f64>]) -> Vec<Vector2<f64>> {
    let n = u.len() as f64;
    let tm = ts.iter().sum::<f64>() / n;
    let um = u.iter().sum::<Vector2<f64>>() / n;
    let stt: f64 = ts.iter().map(|t| (t - tm).powi(2)).sum();
    let slope = ts
        .iter()
        .zip(u)
        .map(|(t, x)| (x - um) * (t - tm))
        .sum::<Vector2<f64>>()
        / stt;
    ts.iter()
        .zip(u)
        .map(|(t, x)| x - um - slope * (t - tm))
        .collect()
}

/// The fit w ≈ (C [ω×] r)_NE + c: r and the residuals.
fn lever_fit(w: &[Vector2<f64>], lv: &[Matrix3<f64>]) -> Option<(Vec3, Vec<Vector2<f64>>)> {
    let h = |m: &Matrix3<f64>| {
        let mut h = SMatrix::<f64, 2, 5>::zeros();
        h.fixed_view_mut::<2, 3>(0, 0)
            .copy_from(&m.fixed_rows::<2>(0));
        h[(0, 3)] = 1.0;
        h[(1, 4)] = 1.0;
        h
    };
    let (mut a, mut b) = (SMatrix::<f64, 5, 5>::zeros(), SVector::<f64, 5>::zeros());
    for (wi, m) in w.iter().zip(lv) {
        let hi = h(m);
        a += hi.transpose() * hi;
        b += hi.transpose() * wi;
    }
    let x = a.try_inverse()? * b;
    let res = w.iter().zip(lv).map(|(wi, m)| wi - h(m) * x).collect();
    Some((x.fixed_rows::<3>(0).into_owned(), res))
}

/// The reference's white position noise, per horizontal axis (RMS of N and E), from its 4th
/// differences.
fn reference_noise(path: &FlightPath) -> f64 {
    let p: Vec<Vector2<f64>> = path.reference.iter().map(|r| r.p_n.xy()).collect();
    let d4: Vec<Vector2<f64>> = p
        .windows(5)
        .map(|w| w[4] - 4.0 * w[3] + 6.0 * w[2] - 4.0 * w[1] + w[0])
        .collect();
    let ms = d4.iter().map(|d| d.norm_squared()).sum::<f64>() / (2.0 * d4.len().max(1) as f64);
    (ms / 70.0).sqrt()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: imu_reference_structure DATA_DIR PATHS";
    let dir = args.first().ok_or(usage)?;
    let sel = Selection {
        paths: args
            .get(1)
            .ok_or(usage)?
            .split(',')
            .map(String::from)
            .collect(),
        ..Default::default()
    };
    let mut total = [(0.0, 0u64); LAGS.len()];
    print!("path\timu");
    for l in LAGS {
        print!("\tD({:.1}s)", l as f64 / 10.0);
    }
    println!(
        "\tlever r_F\tr_R\tr_D (m)\tvar\tvar after the lever (m/s)² per axis\treference noise σ (m)"
    );
    for path in dataset::load_dir(std::path::Path::new(dir), &sel)? {
        if path.reference.iter().any(|x| x.att.is_none()) {
            continue;
        }
        for imu in &path.imus {
            let (ts, u, lv) = series(&path, imu);
            if u.len() < 200 {
                continue;
            }
            let w = detrend(&ts, &u);
            print!("{}\t{}", path.name, imu.id);
            for (j, l) in LAGS.iter().enumerate() {
                let (s, c) = w
                    .iter()
                    .zip(w.iter().skip(*l))
                    .fold((0.0, 0u64), |(s, c), (a, b)| {
                        (s + (b - a).norm_squared() / 4.0, c + 1)
                    });
                total[j].0 += s;
                total[j].1 += c;
                print!("\t{:.4}", s / c.max(1) as f64);
            }
            let var = |z: &[Vector2<f64>]| {
                z.iter().map(|x| x.norm_squared()).sum::<f64>() / (2.0 * z.len() as f64)
            };
            match lever_fit(&w, &lv) {
                Some((r, res)) => print!(
                    "\t{:.3}\t{:.3}\t{:.3}\t{:.4}\t{:.4}",
                    r.x,
                    r.y,
                    r.z,
                    var(&w),
                    var(&res)
                ),
                None => print!("\t-\t-\t-\t{:.4}\t-", var(&w)),
            }
            println!("\t{:.4}", reference_noise(&path));
        }
    }
    print!("all\t-");
    for (s, c) in total {
        print!("\t{:.4}", s / c.max(1) as f64);
    }
    println!();
    Ok(())
}
