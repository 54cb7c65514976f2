//! Does the GNSS-aided INS know its own 1-s displacement (issue 12 items 3/5)? S7 through
//! `mqnav::eval::run_observed` (the navigator `mqnav eval` drives, INS + network, so that every
//! window clones the position as the learning windows do), and at the end of every window while
//! GNSS aids: the INS's displacement since the clone, p̂_b − p̂_a, against the reference's, with the
//! covariance the filter claims for it, H P Hᵀ with H = [I at δp_b, −I at the clone's δp_a] (the
//! clone's block and its cross-covariance included; the network plays no part: a learning window
//! corrects the error states only). Per axis (N, E, D and the reference heading frame x, y) the
//! mean z² = e²/σ² (1 when the filter is consistent), the RMS error and RMS σ; the 3-D NEES (3);
//! and, at the window's end, the same for the velocity and the attitude against the reference.
//! Binned by the window's start since the filter's start, and by the displacement's claimed σ.
//!
//! `cargo run --example window_displacement_diag -- DATA_DIR MODEL.onnx [DRAWS] [PATHS]`
//! (the estimator's configuration from `OUTAGE_CONFIG=file.yaml`, the navigator's from
//! `OUTAGE_NAV_CONFIG=file.yaml`, else the defaults; only some IMUs with `OUTAGE_IMUS=1,2`;
//! `WINDOW_CSV=file` writes every window). Use it on training and validation sessions only,
//! never on a test session.

mod common;

use mqnav::dataset::{self, interpolate_reference, windows::reference_label, FlightPath};
use mqnav::eval::{self, Scenario, Variant};
use mqnav::frames::{ImuSample, Vec3};
use mqnav::nav::ekf::{IE, IP, IV, N};
use mqnav::nav::navigator::{Mode, Navigator};
use nalgebra::{Matrix3, SMatrix};
use rayon::prelude::*;
use std::io::Write;

/// One window: its start since the filter's start, and per quantity (displacement, velocity,
/// attitude) the error against the reference in NED and the claimed covariance.
#[derive(Clone, Copy)]
struct Window {
    t_rel: f64,
    psi: f64,
    disp: (Vec3, Matrix3<f64>),
    vel: Option<(Vec3, Matrix3<f64>)>,
    att: Option<(Vec3, Matrix3<f64>)>,
}

/// One run: path, IMU, draw, its windows, and the receiver velocities fused / rejected and the
/// fixes fused / rejected.
type Run = (String, u32, u32, Vec<Window>, [u64; 4]);

/// Σ z² per axis N, E, D, x, y; Σ e², Σ σ² likewise; Σ NEES; count.
#[derive(Default, Clone, Copy)]
struct Acc {
    n: f64,
    z2: [f64; 5],
    e2: [f64; 5],
    s2: [f64; 5],
    nees: f64,
}

impl Acc {
    fn add(&mut self, e: &Vec3, c: &Matrix3<f64>, psi: f64) {
        let r = heading_rotation(psi);
        let (eh, ch) = (r * e, r * c * r.transpose());
        let axes = [
            (e.x, c[(0, 0)]),
            (e.y, c[(1, 1)]),
            (e.z, c[(2, 2)]),
            (eh.x, ch[(0, 0)]),
            (eh.y, ch[(1, 1)]),
        ];
        for (i, (x, v)) in axes.iter().enumerate() {
            self.z2[i] += x * x / v.max(1e-30);
            self.e2[i] += x * x;
            self.s2[i] += v;
        }
        if let Some(ci) = c.try_inverse() {
            self.nees += (e.transpose() * ci * e)[(0, 0)];
        }
        self.n += 1.0;
    }

    fn row(&self, label: &str, unit: f64) -> String {
        let n = self.n.max(1.0);
        let mut s = format!("{label}\t{:.0}\t{:.2}", self.n, self.nees / n);
        for i in 0..5 {
            s += &format!(
                "\t{:.2} ({:.3}/{:.3})",
                self.z2[i] / n,
                (self.e2[i] / n).sqrt() * unit,
                (self.s2[i] / n).sqrt() * unit
            );
        }
        s
    }
}

fn heading_rotation(psi: f64) -> Matrix3<f64> {
    let (s, c) = psi.sin_cos();
    Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0)
}

/// The reference velocity at t by central differences over ±0.1 s (PROTOCOL.md's receiver is
/// made so).
fn reference_velocity(path: &FlightPath, t: f64) -> Option<Vec3> {
    let a = interpolate_reference(&path.reference, t - 0.1)?;
    let b = interpolate_reference(&path.reference, t + 0.1)?;
    Some((b - a) / 0.2)
}

/// The reference attitude at t (nearest sample), where the dataset records one.
fn reference_attitude(path: &FlightPath, t: f64) -> Option<mqnav::frames::Quat> {
    let r = &path.reference;
    let i = r.partition_point(|x| x.t < t).min(r.len().checked_sub(1)?);
    let j = if i > 0 && (r[i - 1].t - t).abs() < (r[i].t - t).abs() {
        i - 1
    } else {
        i
    };
    r[j].att.map(|e| e.to_quat())
}

/// The window that ended at this sample, if one did while GNSS aided.
fn observe(nav: &Navigator, s: &ImuSample, path: &FlightPath, t0: f64) -> Option<Window> {
    let ekf = nav.ekf()?;
    if nav.mode() != Mode::GnssAided {
        return None;
    }
    let (t_a, pos_a, _) = ekf.clone_epoch()?;
    // The window's last sample: the clone is 119 intervals old.
    let span = s.t - t_a;
    if (span - mqnav::nav::aiding::network_error::SPAN_S).abs() > 0.25 / 120.0 {
        return None;
    }
    let (dp_ref, psi) = reference_label(path, t_a, s.t)?;
    let dp_est = mqnav::earth::local_delta_ned(&ekf.state().pos, &pos_a);
    let mut h = SMatrix::<f64, 3, N>::zeros();
    h.fixed_view_mut::<3, 3>(0, IP)
        .copy_from(&Matrix3::identity());
    let hc = -Matrix3::identity();
    let c_disp = ekf.predicted_covariance(&h, Some(&hc));
    let p = ekf.covariance();
    let vel = reference_velocity(path, s.t).map(|v| {
        (
            v - ekf.state().v_n,
            p.fixed_view::<3, 3>(IV, IV).into_owned(),
        )
    });
    let att = reference_attitude(path, s.t).map(|q| {
        (
            (q * ekf.state().q.inverse()).scaled_axis(),
            p.fixed_view::<3, 3>(IE, IE).into_owned(),
        )
    });
    Some(Window {
        t_rel: t_a - t0,
        psi,
        disp: (dp_ref - dp_est, c_disp),
        vel,
        att,
    })
}

/// Time bins of the window start since the filter's start, s (the last is open).
const T_BINS: [f64; 6] = [0.0, 2.0, 4.0, 6.0, 8.0, 10.0];
/// Bins of the displacement's claimed horizontal σ, √(σ_N² + σ_E²), m.
const S_BINS: [f64; 6] = [0.0, 0.05, 0.1, 0.2, 0.4, 0.8];

fn bin(edges: &[f64], x: f64) -> usize {
    edges.iter().rposition(|&e| x >= e).unwrap_or(0)
}

fn main() -> Result<(), common::Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        return Err("usage: window_displacement_diag DATA MODEL.onnx [draws] [paths,…]".into());
    }
    let draws: u32 = args.get(2).map_or(Ok(2), |s| s.parse())?;
    let sel = common::selection(args.get(3))?;
    let ctx = common::run_context(&args[1])?;
    let paths = dataset::load_dir(std::path::Path::new(&args[0]), &sel)?;
    let jobs = common::jobs(&paths, draws);
    let runs: Vec<Run> = jobs
        .par_iter()
        .filter_map(|&(p, imu, d)| {
            let mut out = Vec::new();
            let mut t0 = None;
            let r = eval::run_observed(
                Scenario::FieldOutage,
                Variant::InsNetwork,
                p,
                imu,
                d,
                &ctx,
                false,
                &mut |nav, s| {
                    let start = *t0.get_or_insert(s.t);
                    out.extend(observe(nav, s, p, start));
                },
            )
            .ok()?;
            let n = &r.nav;
            let counts = [
                n.gnss_vel_fused,
                n.gnss_vel_rejected,
                n.gnss_fused,
                n.gnss_rejected,
            ];
            Some((p.name.clone(), imu.id, d, out, counts))
        })
        .collect();
    let mut csv = match std::env::var("WINDOW_CSV") {
        Ok(f) => {
            let mut w = std::io::BufWriter::new(std::fs::File::create(f)?);
            writeln!(w, "path,imu,draw,t_rel,psi,eN,eE,eD,vNN,vEE,vDD,vNE")?;
            Some(w)
        }
        Err(_) => None,
    };
    let (mut by_t, mut by_s) = ([Acc::default(); 6], [Acc::default(); 6]);
    let (mut all, mut vel, mut att) = (Acc::default(), Acc::default(), Acc::default());
    let mut vel_t = [Acc::default(); 6];
    let mut att_t = [Acc::default(); 6];
    let mut counts = [0u64; 4];
    for (name, imu, d, ws, c) in &runs {
        for (a, b) in counts.iter_mut().zip(c) {
            *a += b;
        }
        for w in ws {
            let (e, c) = &w.disp;
            all.add(e, c, w.psi);
            by_t[bin(&T_BINS, w.t_rel)].add(e, c, w.psi);
            by_s[bin(&S_BINS, (c[(0, 0)] + c[(1, 1)]).sqrt())].add(e, c, w.psi);
            if let Some((e, c)) = &w.vel {
                vel.add(e, c, w.psi);
                vel_t[bin(&T_BINS, w.t_rel)].add(e, c, w.psi);
            }
            if let Some((e, c)) = &w.att {
                att.add(e, c, w.psi);
                att_t[bin(&T_BINS, w.t_rel)].add(e, c, w.psi);
            }
            if let Some(f) = csv.as_mut() {
                writeln!(
                    f,
                    "{name},{imu},{d},{:.3},{:.4},{:.4},{:.4},{:.4},{:.6},{:.6},{:.6},{:.6}",
                    w.t_rel,
                    w.psi,
                    e.x,
                    e.y,
                    e.z,
                    c[(0, 0)],
                    c[(1, 1)],
                    c[(2, 2)],
                    c[(0, 1)]
                )?;
            }
        }
    }
    println!(
        "receiver velocities fused {} rejected {}; fixes fused {} rejected {}\n",
        counts[0], counts[1], counts[2], counts[3]
    );
    let head = "bin\twindows\tNEES3\tz2 N (rms e/rms s)\tz2 E\tz2 D\tz2 x (heading)\tz2 y";
    println!("1-s displacement of the aided INS, by window start since the filter's start [s]:");
    println!("{head}");
    for (e, a) in T_BINS.iter().zip(&by_t) {
        println!("{}", a.row(&format!("{e:.0}"), 1.0));
    }
    println!("{}", all.row("all", 1.0));
    println!("\nby the displacement's claimed horizontal sigma [m]:\n{head}");
    for (e, a) in S_BINS.iter().zip(&by_s) {
        println!("{}", a.row(&format!("{e:.2}"), 1.0));
    }
    println!("\nvelocity at the window's end [m/s], by window start:\n{head}");
    for (e, a) in T_BINS.iter().zip(&vel_t) {
        println!("{}", a.row(&format!("{e:.0}"), 1.0));
    }
    println!("{}", vel.row("all", 1.0));
    println!(
        "\nattitude at the window's end [deg; N, E, D axes of the error], by window start:\n{head}"
    );
    for (e, a) in T_BINS.iter().zip(&att_t) {
        println!("{}", a.row(&format!("{e:.0}"), 1f64.to_degrees()));
    }
    println!("{}", att.row("all", 1f64.to_degrees()));
    Ok(())
}
