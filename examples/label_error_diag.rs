//! Where the smoothed labels' error comes from (issue 12 item 1): per window of `mqnav windows
//! --labels smoothed`, the horizontal displacement error against the reference split along and
//! across the reference displacement, the label frame's heading error (the smoothed yaw at the
//! window start against the reference's), the smoothed velocity error at both ends against the
//! reference's central differences, the smoother's claimed σ, the window's place in the path,
//! speed and turn rate. One TSV row per window on stdout, a summary on stderr.
//!
//! `cargo run --example label_error_diag -- DATA_DIR PATHS [VIBRATION_FACTOR] [IMU_SHIFT]
//! [DRAW]
//! [STRIDE]`: VIBRATION_FACTOR replaces the labeller's (`LABEL_VIBRATION_FACTOR`); IMU_SHIFT
//! (samples, or `auto`: the labeller's own `estimate_imu_shift`, the default) shifts the IMU
//! against the receiver (`labels::smooth_path`), the labels and scoring stay on the reference's
//! clock: the IMU's residual lag is where the error is smallest.

use mqnav::dataset::windows::reference_heading;
use mqnav::dataset::{self, interpolate_reference, Selection};
use mqnav::eval::gnss_sim::reference_velocity;
use mqnav::eval::labels::{self, LabelErrors};
use mqnav::frames::wrap_pi;
use mqnav::nav::config::EstimatorConfig;
use mqnav::nav::navigator::NavigatorConfig;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage =
        "usage: label_error_diag DATA_DIR PATHS [VIBRATION_FACTOR] [IMU_SHIFT] [DRAW] [STRIDE]";
    let (dir, paths) = (args.first().ok_or(usage)?, args.get(1).ok_or(usage)?);
    let mut est = labels::label_estimator(&EstimatorConfig::default());
    if let Ok(v) = std::env::var("MQNAV_LABEL_VELOCITY_SIGMA_ADDED") {
        est.gnss.velocity_sigma_added_m_s = v.parse()?;
    }
    if let Some(v) = args.get(2).filter(|v| *v != "-") {
        est.imu.vibration_factor = v.parse()?;
    }
    let shift: Option<i64> = match args.get(3).map(String::as_str) {
        None | Some("auto") => None,
        Some(s) => Some(s.parse()?),
    };
    let draw: u32 = args.get(4).map_or(Ok(0), |s| s.parse())?;
    let stride: usize = args.get(5).map_or(Ok(120), |s| s.parse())?;
    let lever: Option<f64> = match args.get(6).map(String::as_str) {
        None | Some("auto") => None,
        Some(s) => Some(s.parse()?),
    };
    let sel = Selection {
        paths: paths.split(',').map(String::from).collect(),
        ..Default::default()
    };
    let nav = NavigatorConfig::default();
    println!(
        "path\timu\tt_a\tfrom_start\tto_end\tphase\tspeed\tturn_rate\te_along\te_cross\t\
         e_filtered\tclaimed_sigma\tdpsi\tev_a_n\tev_a_e\tev_b_n\tev_b_e"
    );
    let mut total = LabelErrors::default();
    // Per-axis squared displacement errors, N and E.
    let (mut axes, mut n_axes) = (nalgebra::Vector2::<f64>::zeros(), 0u64);
    for path in dataset::load_dir(std::path::Path::new(dir), &sel)? {
        for ii in 0..path.imus.len() {
            let m = match shift {
                Some(m) => m,
                None => labels::estimate_imu_shift(&path, ii, &est, &nav, draw)?,
            };
            let lever_arm = match lever {
                Some(z) => nalgebra::Vector3::new(0.0, 0.0, z),
                None => labels::estimate_lever_arm(&path, ii, &est, &nav, draw, m)?,
            };
            let align = labels::Alignment {
                imu_shift: m,
                lever_arm,
            };
            let sm = labels::smooth_path(&path, ii, stride, &est, &nav, draw, align)?;
            let scored = labels::label_and_score(&path, ii, stride, &sm);
            let (ns, fs) = (&sm.nav, &sm.filter);
            eprintln!(
                "{} IMU{} shift {m}, lever down {:.2} m: GNSS fused {} rejected {}, velocity fused {} rejected {}, updates {} \
                 rejected {} (mean NIS {:.2}), step refused {} deweighted {}, velocity NIS {:.2}",
                path.name,
                path.imus[ii].id,
                lever_arm.z,
                ns.gnss_fused,
                ns.gnss_rejected,
                ns.gnss_vel_fused,
                ns.gnss_vel_rejected,
                fs.updates,
                fs.rejected_updates,
                fs.nis_sum / fs.updates.max(1) as f64,
                fs.step_refused,
                fs.step_deweighted,
                ns.gnss_vel_nis_sum / (ns.gnss_vel_fused + ns.gnss_vel_rejected).max(1) as f64
            );
            total.add(&scored.errors);
            let (t0, t1) = sm
                .segments
                .first()
                .and_then(|s| s.nodes.first())
                .zip(sm.segments.last().and_then(|s| s.nodes.last()))
                .map_or((0.0, 0.0), |(a, b)| (a.t, b.t));
            let r = &path.reference;
            // The smoothed and filtered velocity at the fix epochs (whole seconds) against the
            // reference's: what the receiver measured, less its noise.
            let (mut vs, mut vf, mut nv) = (0.0, 0.0, 0u32);
            for n in sm.segments.iter().flat_map(|s| &s.nodes) {
                let Some(v) = reference_velocity(r, n.t.floor()) else {
                    continue;
                };
                if n.t - n.t.floor() < 1.0 / 120.0 {
                    vs += (n.state.v_n - v).xy().norm_squared();
                    vf += (n.filtered.v_n - v).xy().norm_squared();
                    nv += 1;
                }
            }
            eprintln!(
                "  velocity at {nv} fix epochs: smoothed {:.3} m/s, filtered {:.3} m/s (RMS, horizontal)",
                (vs / f64::from(nv.max(1))).sqrt(),
                (vf / f64::from(nv.max(1))).sqrt()
            );
            for w in &scored.windows {
                let (Some(pa), Some(pb), Some(psi_a), Some(psi_b)) = (
                    interpolate_reference(r, w.t_a),
                    interpolate_reference(r, w.t_b),
                    reference_heading(&path, w.t_a),
                    reference_heading(&path, w.t_b),
                ) else {
                    continue;
                };
                let (Ok((dp_s, yaw)), Ok((dp_f, _)), Ok(c)) = (
                    sm.displacement(w.t_a, w.t_b, false),
                    sm.displacement(w.t_a, w.t_b, true),
                    sm.displacement_cov(w.t_a, w.t_b),
                ) else {
                    continue;
                };
                let dp = (pb - pa).xy();
                let e = dp_s.xy() - dp;
                axes += e.component_mul(&e);
                n_axes += 1;
                let along = if dp.norm() > 1e-3 {
                    dp / dp.norm()
                } else {
                    nalgebra::Vector2::x()
                };
                let ev = |t: f64| {
                    let n = sm.at(t)?;
                    Some((n.state.v_n - reference_velocity(r, t)?).xy())
                };
                let (Some(ea), Some(eb)) = (ev(w.t_a), ev(w.t_b)) else {
                    continue;
                };
                println!(
                    "{}\t{}\t{:.3}\t{:.2}\t{:.2}\t{:.3}\t{:.3}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t\
                     {:.5}\t{:.4}\t{:.4}\t{:.4}\t{:.4}",
                    path.name,
                    path.imus[ii].id,
                    w.t_a,
                    w.t_a - t0,
                    t1 - w.t_b,
                    w.t_a.rem_euclid(1.0),
                    dp.norm() / (w.t_b - w.t_a),
                    wrap_pi(psi_b - psi_a) / (w.t_b - w.t_a),
                    e.dot(&along),
                    e.perp(&along),
                    (dp_f.xy() - dp).norm(),
                    (c[(0, 0)] + c[(1, 1)]).sqrt(),
                    wrap_pi(yaw - psi_a),
                    ea.x,
                    ea.y,
                    eb.x,
                    eb.y
                );
            }
        }
    }
    let na = n_axes.max(1) as f64;
    eprintln!(
        "per axis: N {:.4} m, E {:.4} m, D (height change) {:.4} m",
        (axes.x / na).sqrt(),
        (axes.y / na).sqrt(),
        total.dh_rms()
    );
    eprintln!(
        "{} windows: displacement RMS {:.4} m (filtered {:.4} m), heading frame {:.4} m, d {:.4} m, \
         dh {:.4} m, claimed {:.4} m, NEES per axis {:.2} (vibration {}, velocity σ added {}, IMU shift {shift:?}, lever {lever:?}, draw {draw})",
        total.windows,
        total.disp_rms(),
        total.disp_filtered_rms(),
        total.heading_frame_rms(),
        total.d_rms(),
        total.dh_rms(),
        total.disp_claimed_rms(),
        total.disp_nees_per_dof(),
        est.imu.vibration_factor,
        est.gnss.velocity_sigma_added_m_s
    );
    Ok(())
}
