//! The covariance in an outage against recorded truth (issue 11 item 4): S7 on the bundled sample
//! flights (training sessions of the model; the INS alone, so no network is involved), the mean
//! horizontal NEES over the outage with the shipped inflation and without it.

use mqnav::dataset::{self, Selection};
use mqnav::eval::{self, metrics::ErrorStats, RunContext, Scenario, Variant};
use mqnav::nav::aiding::network::LabelFrame;
use mqnav::nav::config::{EstimatorConfig, HeadingChordFloor, OutageInflation};
use mqnav::nav::navigator::NavigatorConfig;
use std::path::Path;

/// Mean horizontal NEES over the outages of every sample path × IMU × `draws` draws.
fn outage_nees(estimator: EstimatorConfig, draws: u32) -> (f64, f64) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/ansfl-quadrotor-sample");
    let paths = dataset::load_dir(&dir, &Selection::default()).unwrap();
    let ctx = RunContext {
        estimator,
        navigator: NavigatorConfig::default(),
        model: None,
    };
    let mut all = ErrorStats::default();
    let mut scale: f64 = 0.0;
    for p in &paths {
        for imu in &p.imus {
            for d in 0..draws {
                let o =
                    eval::run(Scenario::FieldOutage, Variant::Ins, p, imu, d, &ctx, false).unwrap();
                all.merge(&o.errors);
                scale = scale.max(o.nav.outage_covariance_scale);
            }
        }
    }
    (all.mean_nees().unwrap(), scale)
}

#[test]
fn the_outage_covariance_covers_the_recorded_error() {
    let (shipped, scale) = outage_nees(EstimatorConfig::default(), 3);
    // The model before the IMU's noise was calibrated: the datasheet's white noise × 10, no
    // inflation.
    let mut old = EstimatorConfig {
        outage: OutageInflation::none(),
        ..EstimatorConfig::default()
    };
    old.imu.vibration_factor = 10.0;
    old.gnss.velocity_sigma_added_m_s = 0.0;
    let (plain, plain_scale) = outage_nees(old, 3);
    println!("NEES_h shipped {shipped:.2} (scale {scale:.2}), old {plain:.2}");
    // Measured (3 draws): 14.8 with the old model, 1.36 shipped (2.6 before the receiver
    // velocity's added error, `gnss.velocity_sigma_added_m_s`; a consistent 2-D covariance gives
    // 2; issue 11's target is 1–3).
    assert!(plain > 8.0, "with the old model NEES_h {plain:.2}");
    assert!(
        shipped < 0.35 * plain,
        "NEES_h {shipped:.2} vs {plain:.2} with the old model"
    );
    assert!(
        shipped > 0.5,
        "NEES_h {shipped:.2}: inflated far beyond the error"
    );
    // The innovations of some runs' last fixes showed the aided filter overconfident.
    assert!(scale > 1.0 && plain_scale == 0.0, "{scale} {plain_scale}");
}

/// The RC car's training missions (`../shared/data`, else `MQNAV_SHARED_DATA`; skipped, with a
/// line, where neither has it): the errors of `scenario` pooled over their IMUs, one draw.
fn car_errors(
    scenario: Scenario,
    variant: Variant,
    estimator: EstimatorConfig,
    navigator: NavigatorConfig,
    missions: &[&str],
) -> Option<ErrorStats> {
    let root = std::env::var_os("MQNAV_SHARED_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    let dir = root.join("morpinet-rccar");
    if !dir.is_dir() {
        println!("skipped: {} not found", dir.display());
        return None;
    }
    let sel = Selection {
        paths: missions.iter().map(|m| m.to_string()).collect(),
        ..Selection::default()
    };
    let paths = dataset::load_dir(&dir, &sel).unwrap();
    let model = mqnav::mqn::model::Model::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("models/rccar-compact.onnx"),
    )
    .unwrap();
    let ctx = RunContext {
        estimator,
        navigator,
        model: Some(std::sync::Arc::new(model)),
    };
    let mut all = ErrorStats::default();
    for p in &paths {
        for imu in &p.imus {
            let o = eval::run(scenario, variant, p, imu, 0, &ctx, false).unwrap();
            all.merge(&o.errors);
        }
    }
    Some(all)
}

/// S7 with the network on the car's training missions: the mean horizontal NEES over the outage
/// (about 235 s) pooled over its five IMUs, one draw. The receiver's velocity is weighed at its
/// own accuracy (`gnss.velocity_sigma_added_m_s` 0), as when these rules were measured: the
/// added error makes the aided filter less overconfident at the loss, which would hide the
/// collapse the rules are tested against.
fn car_outage_nees(variant: Variant, outage: OutageInflation, missions: &[&str]) -> Option<f64> {
    car_outage_nees_with(variant, outage, NavigatorConfig::default(), missions)
}

/// [`car_outage_nees`] with this navigator configuration.
fn car_outage_nees_with(
    variant: Variant,
    outage: OutageInflation,
    navigator: NavigatorConfig,
    missions: &[&str],
) -> Option<f64> {
    let mut estimator = EstimatorConfig {
        outage,
        ..EstimatorConfig::default()
    };
    // The model these rules were written against: the receiver's velocity at its own accuracy and
    // the non-holonomic constraint in outages only, at the IMU (the added error and the constraint
    // while aided, at the rear axle, each keep the heading honest and hide the collapse).
    estimator.gnss.velocity_sigma_added_m_s = 0.0;
    estimator.constraints.nhc.while_aided = false;
    estimator.constraints.nhc.lever_arm_m = [0.0; 3];
    car_errors(
        Scenario::FieldOutage,
        variant,
        estimator,
        navigator,
        missions,
    )?
    .mean_nees()
}

#[test]
fn a_ground_vehicles_network_in_the_filter_is_no_worse_than_its_dead_reckoning() {
    // S4 (the network's windows from the start, no GNSS) against S3 (the network's displacements
    // summed on the INS's heading) on mission h, all IMUs. Before, the filter read the car
    // network's chord-frame windows in the heading frame with its in-sample variance and let
    // them correct the heading: S4 89 m against S3 36 m, NEES_h 2220 (issue 11).
    let (est, nav) = (EstimatorConfig::default(), NavigatorConfig::default());
    let run = |s, nav| car_errors(s, Variant::Ours, est, nav, &["h"]);
    let (Some(dr), Some(ekf)) = (run(Scenario::MqnDr, nav), run(Scenario::MqnEkf, nav)) else {
        return;
    };
    let nees = ekf.mean_nees().unwrap();
    println!(
        "S3 {:.1} m, S4 {:.1} m, NEES_h {nees:.2}",
        dr.rmse(),
        ekf.rmse()
    );
    assert!(
        ekf.rmse() <= 1.1 * dr.rmse(),
        "S4 {:.1} m vs S3 {:.1} m",
        ekf.rmse(),
        dr.rmse()
    );
    assert!(nees < 3.0 && nees > 0.05, "NEES_h {nees:.2}");
    // The heading frame alone (the variance still the platform's) drags the heading toward
    // every window's chord.
    let mut heading = nav;
    heading.network.frame = Some(LabelFrame::Heading);
    let old = run(Scenario::MqnEkf, heading).unwrap();
    println!("heading frame: S4 {:.1} m", old.rmse());
    assert!(
        old.rmse() > ekf.rmse(),
        "{:.1} vs {:.1}",
        old.rmse(),
        ekf.rmse()
    );
}

#[test]
fn a_ground_vehicles_outage_covariance_does_not_collapse_on_its_own_motion() {
    // The consider rule alone (the heading-chord floor, which also keeps σ_h up, off in both).
    let with = |consider_unobservable| OutageInflation {
        consider_unobservable,
        heading_chord_floor: HeadingChordFloor::Off,
        ..OutageInflation::default()
    };
    // Behind the periodicity detector, as when the collapse was measured (a car's default
    // since leaves it out: its windows run through the outage, NEES_h 4.0 -> 2.2 on h).
    let gated = NavigatorConfig {
        require_periodic: Some(true),
        ..NavigatorConfig::default()
    };
    for variant in [Variant::InsNetwork, Variant::InsNetworkConstraints] {
        let (Some(old), Some(new)) = (
            car_outage_nees_with(variant, with(false), gated, &["h"]),
            car_outage_nees_with(variant, with(true), gated, &["h"]),
        ) else {
            return;
        };
        println!("{variant:?}: NEES_h {old:.1} -> {new:.1}");
        // Without it, σ_h collapses once the network's windows begin (the heading and the
        // position learnt from body-frame motion): NEES_h in the hundreds on the car's missions
        // while the network's chord was read in the heading frame, 16 on h since.
        assert!(old > 10.0, "{variant:?} without: {old:.1}");
        assert!(new < 0.3 * old, "{variant:?}: {new:.1} vs {old:.1}");
    }
}

#[test]
fn a_ground_vehicles_outage_covariance_covers_the_chord_of_its_heading_error() {
    // Linearised about one wrong heading, P_h grows as (distance)·σ_ψ at best, and on mission h
    // its cross-covariance with the heading is a fifth of that (issue 11 item 4): σ_ψ tens of
    // degrees, σ_h a quarter of the error after 60 s. The floor covers the chord.
    let without = OutageInflation {
        heading_chord_floor: HeadingChordFloor::Off,
        ..OutageInflation::default()
    };
    // The network alone on mission j (on h it is already within 3 there), with the constraints
    // on h, and the constraints alone (no network: the no-slip track turns with the heading as
    // the network's does) on l.
    for (variant, mission) in [
        (Variant::InsNetwork, "j"),
        (Variant::InsNetworkConstraints, "h"),
        (Variant::InsConstraints, "l"),
    ] {
        let (Some(old), Some(new)) = (
            car_outage_nees(variant, without, &[mission]),
            car_outage_nees(variant, OutageInflation::default(), &[mission]),
        ) else {
            return;
        };
        println!("{variant:?}: NEES_h {old:.2} -> {new:.2}");
        assert!(old > 5.0, "{variant:?} without the floor: {old:.2}");
        assert!(new < 0.4 * old, "{variant:?}: {new:.2} vs {old:.2}");
        assert!(
            new > 0.1,
            "{variant:?}: NEES_h {new:.2}, inflated far beyond the error"
        );
    }
}

/// The track carries the filter's yaw and σ_ψ (the outage diagnostics compare them with the
/// reference's course): with the INS alone nothing observes the heading in the outage, so σ_ψ
/// may only grow there (gyro noise and bias, Groves §14.2.4), and it is the filter's own entry.
#[test]
fn the_track_carries_the_heading_sigma_which_grows_unaided() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/ansfl-quadrotor-sample");
    let paths = dataset::load_dir(&dir, &Selection::default()).unwrap();
    let ctx = RunContext {
        estimator: EstimatorConfig::default(),
        navigator: NavigatorConfig::default(),
        model: None,
    };
    let (p, imu) = (&paths[0], &paths[0].imus[0]);
    let o = eval::run(Scenario::FieldOutage, Variant::Ins, p, imu, 0, &ctx, true).unwrap();
    let t_loss = o.track[0].t + eval::OUTAGE_AFTER_S;
    let sig: Vec<f64> = o
        .track
        .iter()
        .filter(|x| x.t > t_loss + 2.0)
        .map(|x| x.yaw_sigma.expect("the filter's yaw and σ_ψ").1)
        .collect();
    assert!(sig.len() > 10, "{} samples in the outage", sig.len());
    assert!(sig.iter().all(|s| s.is_finite() && *s > 0.0));
    assert!(
        sig.windows(2).all(|w| w[1] >= w[0] * (1.0 - 1e-9)),
        "σ_ψ shrank without heading information"
    );
    assert!(sig[sig.len() - 1] > sig[0], "σ_ψ did not grow: {sig:?}");
}
