//! Why S4 (INS + network, no GNSS) drifts further than S3 (the network's dead reckoning on the
//! free INS yaw) on a car path. Per path and IMU: S3's RMSE (replicated here, the eval's vector
//! equations at the window ends) on the free INS's yaw as the eval takes it, and on the yaw of a
//! free INS kept level by removing the x/y gyroscope biases S4's own filter learnt in its first
//! `LEVEL_AFTER_S` (no GNSS: gravity alone observes them); S4's RMSE; the free INS's largest
//! roll; and the filter's z gyro bias at the end. Then, at times since the start, the yaw of
//! S4 and of both free INSs against the reference's course (yaw − course over ±2.5 s, counted
//! from its mean over the first 10 s: slip and mounting make it nonzero in truth).
//!
//! `cargo run --example s4_heading_diag -- DATA_DIR MODEL.onnx [PATHS]` (the estimator's
//! configuration from `OUTAGE_CONFIG=file.yaml`, the navigator's from `OUTAGE_NAV_CONFIG=file.yaml`;
//! IMUs with `OUTAGE_IMUS=1,2`). Use it on training missions; a held-out one only to explain a
//! figure already reported.

mod common;

use mqnav::dataset::{self, interpolate_reference, FlightPath, ImuStream};
use mqnav::eval::{self, RunContext, Scenario, TrackPoint, Variant};
use mqnav::frames::{wrap_pi, Euler, Vec3};
use mqnav::mqn::dr::{self, DrEquations};
use mqnav::mqn::model::Model;
use mqnav::mqn::window::{pack, WINDOW};
use mqnav::nav::ins::{NavState, Strapdown};
use std::sync::Arc;

/// Times since the start the yaws are printed at, s.
const MARKS: [f64; 5] = [30.0, 60.0, 120.0, 180.0, 240.0];
/// The filter's x/y gyro biases are taken this long after the start, s.
const LEVEL_AFTER_S: f64 = 10.0;

fn circular_mean(x: &[f64]) -> Option<f64> {
    let (s, c) = x
        .iter()
        .fold((0.0, 0.0), |(s, c), a| (s + a.sin(), c + a.cos()));
    (!x.is_empty()).then(|| s.atan2(c))
}

/// yaw(t) − the reference's course at each track point (circular mean over ±2.5 s), counted
/// from its mean over the first 10 s.
fn yaw_minus_course(track: &[TrackPoint], yaw: impl Fn(f64) -> Option<f64>) -> Vec<Option<f64>> {
    let raw: Vec<Option<f64>> = (0..track.len())
        .map(|i| {
            let (a, b) = (track.get(i.checked_sub(1)?)?, track.get(i + 1)?);
            let d = (b.reference - a.reference).xy();
            let y = yaw(track[i].t)?;
            (d.norm() > 1e-3).then(|| wrap_pi(y - d.y.atan2(d.x)))
        })
        .collect();
    let mean_within = |from: f64, to: f64| {
        let w: Vec<f64> = (0..track.len())
            .filter(|&j| track[j].t >= from && track[j].t <= to)
            .filter_map(|j| raw[j])
            .collect();
        circular_mean(&w)
    };
    let t0 = track.first().map_or(0.0, |x| x.t);
    let base = mean_within(t0, t0 + 10.0).unwrap_or(0.0);
    track
        .iter()
        .map(|x| mean_within(x.t - 2.5, x.t + 2.5).map(|v| wrap_pi(v - base)))
        .collect()
}

/// A free INS from `init` over the IMU's samples from `k0`: (t, yaw) per sample and its
/// largest |roll|, rad.
fn free_ins(imu: &ImuStream, k0: usize, init: NavState) -> (Vec<(f64, f64)>, f64) {
    let mut ins = Strapdown::new(init);
    let mut roll = 0f64;
    let yaw = imu.samples[k0..]
        .iter()
        .map(|s| {
            ins.step(s);
            let e = Euler::from_quat(&ins.state.q);
            roll = roll.max(e.roll.abs());
            (s.t, e.yaw)
        })
        .collect();
    (yaw, roll)
}

/// S3's dead reckoning (the eval's, vector equations) on the yaw series `yaw` (per sample from
/// `k0`): the horizontal RMSE at the window ends against the reference.
fn dead_reckon_rmse(
    p: &FlightPath,
    imu: &ImuStream,
    k0: usize,
    start: Vec3,
    model: &Model,
    yaw: &[(f64, f64)],
) -> f64 {
    let s = &imu.samples;
    let (mut pos, mut k, mut se, mut n) = (start, k0, 0.0, 0f64);
    while k + WINDOW <= s.len() {
        if let Ok(pred) = model.run(&pack(&s[k..k + WINDOW]), Some(imu.id)) {
            pos += dr::window_displacement(&pred, yaw[k - k0].1, DrEquations::Vector)
                * dr::span_to_stride(WINDOW);
        }
        k += WINDOW;
        let Some(x) = s.get(k) else { break };
        if let Some(r) = interpolate_reference(&p.reference, x.t) {
            se += (pos - r).xy().norm_squared();
            n += 1.0;
        }
    }
    (se / n.max(1.0)).sqrt()
}

fn at(series: &[(f64, f64)], t: f64) -> Option<f64> {
    series.get(series.partition_point(|x| x.0 < t)).map(|x| x.1)
}

fn main() -> Result<(), common::Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        return Err("usage: s4_heading_diag DATA MODEL.onnx [paths,…]".into());
    }
    let sel = common::selection(args.get(2))?;
    let model = Arc::new(Model::load(std::path::Path::new(&args[1]))?);
    let ctx = RunContext {
        estimator: common::estimator_config()?,
        navigator: common::navigator_config()?,
        model: Some(model.clone()),
    };
    let origin = mqnav::earth::Origin::protocol_default();
    let deg = |x: Option<f64>| x.map_or("-".into(), |v: f64| format!("{:.0}", v.to_degrees()));
    let mut marks = Vec::new();
    println!("path\timu\tS3_m\tS3_level_m\tS4_m\tfree_roll_max_deg\tS4_bgz_end_deg_s");
    let (mut n, mut sums) = (0f64, [0.0; 3]);
    for p in dataset::load_dir(std::path::Path::new(&args[0]), &sel)? {
        for imu in &p.imus {
            let s4 = eval::run(Scenario::MqnEkf, Variant::Ours, &p, imu, 0, &ctx, true)?;
            let track = &s4.track;
            let (k0, init, _) = eval::run_span(&p, imu, &origin)?;
            let t0 = track.first().map_or(init.t, |x| x.t);
            let bias_at = |t: f64| {
                track
                    .get(track.partition_point(|x| x.t < t))
                    .and_then(|x| x.gyro_bias)
            };
            let bg = bias_at(t0 + LEVEL_AFTER_S).unwrap_or_default();
            let (free, roll) = free_ins(imu, k0, init);
            let level_init = NavState {
                b_g: Vec3::new(bg.x, bg.y, 0.0),
                ..init
            };
            let (level, _) = free_ins(imu, k0, level_init);
            let start = origin.to_ned(&init.pos);
            let s3 = dead_reckon_rmse(&p, imu, k0, start, &model, &free);
            let s3_level = dead_reckon_rmse(&p, imu, k0, start, &model, &level);
            let s4_rmse = s4.errors.rmse();
            let bgz = track.last().and_then(|x| x.gyro_bias).map(|b| b.z);
            println!(
                "{}\t{}\t{s3:.1}\t{s3_level:.1}\t{s4_rmse:.1}\t{:.0}\t{}",
                p.name,
                imu.id,
                roll.to_degrees(),
                bgz.map_or("-".into(), |b| format!("{:.2}", b.to_degrees()))
            );
            n += 1.0;
            for (s, x) in sums.iter_mut().zip([s3, s3_level, s4_rmse]) {
                *s += x * x;
            }
            let s4_yaw = |t: f64| {
                track
                    .get(track.partition_point(|x| x.t < t))
                    .and_then(|x| x.yaw_sigma)
                    .map(|y| y.0)
            };
            let d4 = yaw_minus_course(track, s4_yaw);
            let d3 = yaw_minus_course(track, |t| at(&free, t));
            let dl = yaw_minus_course(track, |t| at(&level, t));
            for m in MARKS {
                let i = track.partition_point(|x| x.t - t0 < m);
                if i < track.len() {
                    marks.push(format!(
                        "{}\t{}\t{m:.0}\t{}\t{}\t{}",
                        p.name,
                        imu.id,
                        deg(d3[i]),
                        deg(dl[i]),
                        deg(d4[i])
                    ));
                }
            }
        }
    }
    let rms = |s: f64| (s / n.max(1.0)).sqrt();
    println!(
        "RMS over the runs\t\t{:.1}\t{:.1}\t{:.1}",
        rms(sums[0]),
        rms(sums[1]),
        rms(sums[2])
    );
    println!("\npath\timu\tt_s\tyaw-course_S3_free_deg\tS3_level_deg\tS4_deg");
    for m in marks {
        println!("{m}");
    }
    Ok(())
}
