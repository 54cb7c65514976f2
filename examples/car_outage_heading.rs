//! How much of the RC car's S7 outage error its heading explains, and what the heading and
//! z-gyro bias would have to be for issue 11's 2 % target.
//!
//! Per path, IMU and draw, S7 (`ins+network+constraints`, or `CAR_VARIANT=ins+network` / `ins+constraints` / `ins`). The
//! car's reference has no attitude; its IMUs are in body axes to within ~1–3° (DATA.md), so the
//! true heading is the reference's course (yaw − course averaged over ±2.5 s against a snake's
//! slip and lever arm, unwrapped over the outage; an unknown mounting yaw of 1–3° stays
//! in it). S1's own heading is no truth here: its yaw − course over the second half of the run is
//! printed beside (tens of degrees: 1-Hz position fixes at 1 m/s barely observe the heading).
//! * at the loss (GNSS gone after `OUTAGE_AFTER_S`): the heading error δψ₀ and the filter's σ_ψ,
//!   σ_bz; over the outage the heading error's fitted drift (−δb for a constant bias error δb;
//!   z = drift/σ_bz at the loss), what the filter changed its z bias by, and its σ_bz at the end;
//! * the outage's distance d, S7's horizontal RMSE, and the error the heading error explains:
//!   e_ψ(t) = Σ (R(δψ(τ)) − I)·Δr(τ) over the reference's steps Δr, for S7's own δψ(τ)
//!   ("heading") and for its fitted line ("linear"), and what is left of S7's error (from its
//!   error at the loss) without the first ("rest");
//! * the small-angle unit responses Σ J·Δr and Σ τ·J·Δr (J the 90° turn) give the budget: the δψ₀
//!   and δb that alone reach 2 % of d.
//!
//! `cargo run --example car_outage_heading -- DATA MODEL.onnx PATHS [DRAWS]` (the estimator's
//! configuration from `OUTAGE_CONFIG=file.yaml`, the navigator's from `OUTAGE_NAV_CONFIG`; IMUs
//! from `OUTAGE_IMUS=1,2`). Training missions (h, j-n) only, unless explaining a figure already
//! reported.

mod common;

use mqnav::dataset::{self, FlightPath, ImuStream};
use mqnav::eval::{self, RunContext, Scenario, TrackPoint, Variant, OUTAGE_AFTER_S};
use mqnav::frames::{wrap_pi, Vec3};
use mqnav::mqn::model::Model;
use mqnav::nav::navigator::NavigatorConfig;
use std::sync::Arc;

/// The share of the outage's distance issue 11 asks the RMSE to stay under.
const TARGET: f64 = 0.02;

/// One run's figures (angles in rad, rates in rad/s).
struct Figures {
    duration: f64,
    distance: f64,
    /// S7's horizontal RMSE over the outage, m.
    rmse: f64,
    /// RMSE of the cross-track error from S7's heading error / from its fitted line, m.
    rmse_heading: f64,
    rmse_linear: f64,
    /// RMSE of S7's error less its error at the loss and the heading's share, m.
    rmse_rest: f64,
    /// RMSE of the response to δψ₀ = 1 rad and to δb = 1 rad/s, m.
    unit_psi: f64,
    unit_bias: f64,
    dpsi0: f64,
    sigma_psi0: f64,
    sigma_b0: f64,
    /// The heading error's least-squares slope over the outage.
    drift: f64,
    /// The filter's z bias at the end less at the loss, and its σ at the end.
    bias_change: f64,
    sigma_b_end: f64,
    /// S1's yaw − course over the second half of its run and its yaw σ at the end.
    s1_offset: f64,
    s1_sigma_psi_end: f64,
}

/// Half the reference's span the course is taken over, samples (10 Hz: ±0.5 s, ≈ 1 m).
const COURSE_HALF: usize = 5;
/// The yaw − course differences are averaged over ±this, s (a snake's slip and lever arm).
const SMOOTH_S: f64 = 2.5;

/// ψ − the reference's course at each track point, wrapped to ±90° (a reversing car's nose
/// points against its course), averaged over ±`SMOOTH_S`; None where the car is nearly still.
fn yaw_minus_course(track: &[TrackPoint]) -> Vec<Option<f64>> {
    let raw: Vec<Option<f64>> = (0..track.len())
        .map(|i| {
            let a = track.get(i.checked_sub(COURSE_HALF)?)?;
            let b = track.get(i + COURSE_HALF)?;
            let d = (b.reference - a.reference).xy();
            let (psi, _) = track[i].yaw_sigma?;
            (d.norm() > 0.3).then(|| wrap_pi(psi - d.y.atan2(d.x)))
        })
        .collect();
    (0..track.len())
        .map(|i| {
            let t = track[i].t;
            let (lo, hi) = (
                track.partition_point(|x| x.t < t - SMOOTH_S),
                track.partition_point(|x| x.t <= t + SMOOTH_S),
            );
            let w: Vec<f64> = raw[lo..hi].iter().flatten().copied().collect();
            (w.len() * 2 > hi - lo).then(|| w.iter().sum::<f64>() / w.len() as f64)
        })
        .collect()
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len().max(1) as f64
}

fn figures(s7: &[TrackPoint], s1: &[TrackPoint], t_loss: f64) -> Option<Figures> {
    let i0 = s7.partition_point(|x| x.t < t_loss - 1e-9);
    let out = &s7[i0..];
    let (first, last) = (out.first()?, out.last()?);
    let t_half = (s1.first()?.t + s1.last()?.t) / 2.0;
    let s1_offset = mean(
        &s1.iter()
            .zip(yaw_minus_course(s1))
            .filter(|(x, _)| x.t >= t_half)
            .filter_map(|(_, d)| d)
            .collect::<Vec<_>>(),
    );
    // Unwrapped, so that a heading error through ±180° stays one line.
    let mut prev = None;
    let dpsi: Vec<Option<f64>> = yaw_minus_course(s7)
        .split_off(i0)
        .into_iter()
        .map(|d| {
            let d = d.map(|d| prev.map_or(d, |p: f64| p + wrap_pi(d - p)));
            prev = d.or(prev);
            d
        })
        .collect();
    let (_, sigma_psi0) = first.yaw_sigma?;
    let dpsi0 = dpsi.iter().flatten().next().copied()?;
    let sigma_b0 = first.gyro_bias_sigma?.z;
    let bias_change = last.gyro_bias?.z - first.gyro_bias?.z;
    let sigma_b_end = last.gyro_bias_sigma?.z;
    // The heading error's straight line over the outage (least squares): what it drifted at.
    let pts: Vec<(f64, f64)> = out
        .iter()
        .zip(&dpsi)
        .filter_map(|(x, d)| d.map(|d| (x.t - t_loss, d)))
        .collect();
    let mt = mean(&pts.iter().map(|p| p.0).collect::<Vec<_>>());
    let md = mean(&pts.iter().map(|p| p.1).collect::<Vec<_>>());
    let drift = pts.iter().map(|p| (p.0 - mt) * (p.1 - md)).sum::<f64>()
        / pts
            .iter()
            .map(|p| (p.0 - mt).powi(2))
            .sum::<f64>()
            .max(1e-9);
    let intercept = md - drift * mt;
    // The cross-track sums along the reference's steps; S7's error is counted from its error at
    // the loss (which the heading cannot have caused).
    let e0 = (first.estimate - first.reference).xy();
    let j = |d: Vec3| nalgebra::Vector2::new(-d.y, d.x);
    let rot = |a: f64, d: Vec3| {
        nalgebra::Vector2::new(a.cos() * d.x - a.sin() * d.y, a.sin() * d.x + a.cos() * d.y)
    };
    let z = nalgebra::Vector2::<f64>::zeros();
    let (mut eh, mut el, mut up, mut ub) = (z, z, z, z);
    let mut sums = [0.0; 6];
    let mut distance = 0.0;
    let mut held = dpsi0;
    for (k, w) in out.windows(2).enumerate() {
        let (a, b) = (&w[0], &w[1]);
        let dr = b.reference - a.reference;
        distance += dr.xy().norm();
        let tau = a.t - t_loss;
        // Where the car stands (no course) the last heading error stands in: it barely moves.
        held = dpsi[k].unwrap_or(held);
        eh += rot(held, dr) - dr.xy();
        el += rot(intercept + drift * tau, dr) - dr.xy();
        up += j(dr);
        ub += tau * j(dr);
        let e = (b.estimate - b.reference).xy();
        for (s, x) in sums.iter_mut().zip([
            e.norm(),
            eh.norm(),
            el.norm(),
            (e - e0 - eh).norm(),
            up.norm(),
            ub.norm(),
        ]) {
            *s += x * x;
        }
    }
    let n = (out.len() - 1).max(1) as f64;
    let r = |s: f64| (s / n).sqrt();
    Some(Figures {
        duration: last.t - first.t,
        distance,
        rmse: r(sums[0]),
        rmse_heading: r(sums[1]),
        rmse_linear: r(sums[2]),
        rmse_rest: r(sums[3]),
        unit_psi: r(sums[4]),
        unit_bias: r(sums[5]),
        dpsi0,
        sigma_psi0,
        sigma_b0,
        drift,
        bias_change,
        sigma_b_end,
        s1_offset,
        s1_sigma_psi_end: s1.last()?.yaw_sigma?.1,
    })
}

fn run_one(
    p: &FlightPath,
    imu: &ImuStream,
    draw: u32,
    ctx: &RunContext,
    variant: Variant,
) -> Result<Option<Figures>, common::Error> {
    let s7 = eval::run(Scenario::FieldOutage, variant, p, imu, draw, ctx, true)?;
    let s1 = eval::run(Scenario::InsGnss, Variant::Ours, p, imu, draw, ctx, true)?;
    let (_, init, _) = eval::run_span(p, imu, &mqnav::earth::Origin::protocol_default())?;
    Ok(figures(&s7.track, &s1.track, init.t + OUTAGE_AFTER_S))
}

fn main() -> Result<(), common::Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        return Err("usage: car_outage_heading DATA MODEL.onnx PATHS [DRAWS]".into());
    }
    let sel = common::selection(args.get(2))?;
    let draws: u32 = args.get(3).map_or(Ok(1), |s| s.parse())?;
    let variant = match std::env::var("CAR_VARIANT").as_deref() {
        Ok("ins+network") => Variant::InsNetwork,
        Ok("ins") => Variant::Ins,
        Ok("ins+constraints") => Variant::InsConstraints,
        _ => Variant::InsNetworkConstraints,
    };
    let navigator: NavigatorConfig = match std::env::var("OUTAGE_NAV_CONFIG") {
        Ok(f) => mqnav::config::load(std::path::Path::new(&f))?,
        Err(_) => NavigatorConfig::default(),
    };
    let model = Arc::new(Model::load(std::path::Path::new(&args[1]))?);
    let ctx = RunContext {
        estimator: common::estimator_config()?,
        navigator,
        model: Some(model),
    };
    let deg = f64::to_degrees;
    println!(
        "S7 {}: path imu draw | T_s d_m | RMSE_m heading_m linear_m rest_m | dpsi0_deg \
         sigma_psi_deg | drift_deg_s sigma_bz_deg_s | bz_change sigma_bz_end | S1_yaw-course_deg \
         S1_sigma_psi_end | 2%: dpsi0_max_deg db_max_deg_s",
        variant.name()
    );
    let mut all = Vec::new();
    for p in dataset::load_dir(std::path::Path::new(&args[0]), &sel)? {
        for imu in &p.imus {
            for draw in 0..draws {
                let Some(f) = run_one(&p, imu, draw, &ctx, variant)? else {
                    continue;
                };
                println!(
                    "{} {} {draw} | {:.0} {:.0} | {:.1} {:.1} {:.1} {:.1} | {:+.2} {:.2} | \
                     {:+.3} {:.3} | {:+.3} {:.3} | {:+.1} {:.1} | {:.2} {:.4}",
                    p.name,
                    imu.id,
                    f.duration,
                    f.distance,
                    f.rmse,
                    f.rmse_heading,
                    f.rmse_linear,
                    f.rmse_rest,
                    deg(f.dpsi0),
                    deg(f.sigma_psi0),
                    deg(f.drift),
                    deg(f.sigma_b0),
                    deg(f.bias_change),
                    deg(f.sigma_b_end),
                    deg(f.s1_offset),
                    deg(f.s1_sigma_psi_end),
                    deg(TARGET * f.distance / f.unit_psi),
                    deg(TARGET * f.distance / f.unit_bias),
                );
                all.push(f);
            }
        }
    }
    let n = all.len().max(1) as f64;
    let rms =
        |g: &dyn Fn(&Figures) -> f64| (all.iter().map(|f| g(f).powi(2)).sum::<f64>() / n).sqrt();
    let mean = |g: &dyn Fn(&Figures) -> f64| all.iter().map(g).sum::<f64>() / n;
    let d = mean(&|f| f.distance);
    println!("\nover {} runs (RMS over the runs unless said):", all.len());
    println!(
        "  distance {d:.0} m (mean), {:.0} s; RMSE: S7 {:.1} m ({:.1} % of the mean distance), \
         heading {:.1} m, its line {:.1} m, the rest {:.1} m",
        mean(&|f| f.duration),
        rms(&|f| f.rmse),
        100.0 * rms(&|f| f.rmse) / d,
        rms(&|f| f.rmse_heading),
        rms(&|f| f.rmse_linear),
        rms(&|f| f.rmse_rest),
    );
    println!(
        "  at the loss: δψ₀ {:.2}° (σ_ψ {:.2}°, mean z² {:.2}); σ_bz {:.3} °/s",
        deg(rms(&|f| f.dpsi0)),
        deg(rms(&|f| f.sigma_psi0)),
        mean(&|f| (f.dpsi0 / f.sigma_psi0).powi(2)),
        deg(rms(&|f| f.sigma_b0)),
    );
    println!(
        "  over the outage: heading drift {:.3} °/s (against σ_bz at the loss: mean z² {:.2}); \
         z bias changed by {:.3} °/s, σ_bz at the end {:.3} °/s",
        deg(rms(&|f| f.drift)),
        mean(&|f| (f.drift / f.sigma_b0).powi(2)),
        deg(rms(&|f| f.bias_change)),
        deg(rms(&|f| f.sigma_b_end)),
    );
    println!(
        "  S1's yaw − course over its second half {:.1}° (its σ_ψ at the end {:.1}°)",
        deg(rms(&|f| f.s1_offset)),
        deg(rms(&|f| f.s1_sigma_psi_end)),
    );
    println!(
        "  2 % of d alone (mean over runs): δψ₀ ≤ {:.2}°, δb ≤ {:.4} °/s",
        deg(mean(&|f| TARGET * f.distance / f.unit_psi)),
        deg(mean(&|f| TARGET * f.distance / f.unit_bias)),
    );
    Ok(())
}
