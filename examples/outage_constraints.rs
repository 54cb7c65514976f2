//! S6 (GNSS for the first 10 s, then none) with and without the motion constraints, through
//! `mqnav::eval::run` (the same navigator as `mqnav eval`): INS alone, INS + constraints,
//! INS + network (S6 as the paper's scenarios run it), INS + network + constraints. Per dataset
//! and split (the model's training and validation sessions only: never a test session), the
//! outage's horizontal RMSE (pooled over path × IMU × draw), its horizontal maximum, and the
//! RMSE as a share of the distance travelled in the outage.
//!
//! `cargo run --example outage_constraints -- DATA_DIR MODEL.onnx VEHICLE [USE] [DRAWS] [PATHS]`
//! (the estimator's configuration from `OUTAGE_CONFIG=file.yaml`, else the defaults; only some
//! IMUs with `OUTAGE_IMUS=1,2`)
//! e.g. `… ../shared/data/morpinet-rccar models/rccar-compact.onnx ground outages 3`.

mod common;

use mqnav::dataset::{self, FlightPath};
use mqnav::eval::{self, RunContext, Scenario, Variant, OUTAGE_AFTER_S};
use mqnav::mqn::model::Model;
use mqnav::nav::aiding::constraints::{ConstraintUse, Vehicle};
use mqnav::nav::config::EstimatorConfig;
use mqnav::nav::navigator::NavigatorConfig;
use rayon::prelude::*;
use std::sync::Arc;

#[derive(Default, Clone, Copy)]
struct Pooled {
    sse_h: f64,
    n: u64,
    max_h: f64,
    dist: f64,
    runs: u64,
    /// Runs whose outage RMSE exceeded 2 % of their outage distance.
    over_2pct: u64,
    /// The constraints' outcomes (fused/rejected per source).
    fused: [u64; 4],
    rejected: [u64; 4],
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        return Err(
            "usage: outage_constraints DATA MODEL.onnx multirotor|ground [use] [draws] [paths,…]"
                .into(),
        );
    }
    let vehicle = match args[2].as_str() {
        "multirotor" => Vehicle::Multirotor,
        "ground" => Vehicle::Ground,
        v => return Err(format!("unknown vehicle {v}").into()),
    };
    let apply = match args.get(3).map_or("outages", |s| s.as_str()) {
        "network-weak" => ConstraintUse::NetworkWeak,
        "outages" => ConstraintUse::Outages,
        "always" => ConstraintUse::Always,
        u => return Err(format!("unknown use {u}").into()),
    };
    let draws: u32 = args.get(4).map_or(Ok(3), |s| s.parse())?;
    // OUTAGE_IMUS=1,2: only those IMUs; OUTAGE_CONFIG=file.yaml: the constraints' settings.
    let sel = common::selection(args.get(5))?;
    let base = common::estimator_config()?;
    let model = Arc::new(Model::load(std::path::Path::new(&args[1]))?);
    let sessions = |key: &str| -> Vec<String> {
        model.metadata_json["training"][key]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|s| s.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default()
    };
    let (train, val) = (sessions("train_sessions"), sessions("validation_sessions"));
    let paths = dataset::load_dir(std::path::Path::new(&args[0]), &sel)?;
    let split = |p: &FlightPath| -> Option<&'static str> {
        let s = p.session.as_ref()?;
        if train.contains(s) {
            Some("train")
        } else if val.contains(s) {
            Some("validation")
        } else {
            None
        }
    };
    let configs: [(&str, bool, ConstraintUse); 4] = [
        ("INS", false, ConstraintUse::Off),
        ("INS+constraints", false, apply),
        ("INS+network", true, ConstraintUse::Off),
        ("INS+network+constraints", true, apply),
    ];
    // OUTAGE_ONLY=3: only that configuration (0 INS … 3 INS + network + constraints).
    let only: Option<usize> = std::env::var("OUTAGE_ONLY")
        .ok()
        .map(|v| v.parse())
        .transpose()?;
    let mut jobs = Vec::new();
    for p in paths.iter().filter(|p| split(p).is_some()) {
        for imu in &p.imus {
            for draw in 0..draws {
                for c in 0..configs.len() {
                    if only.is_none_or(|o| o == c) {
                        jobs.push((p, imu, draw, c));
                    }
                }
            }
        }
    }
    println!(
        "{} paths of the training/validation sessions, {} runs, constraints `{}`",
        paths.iter().filter(|p| split(p).is_some()).count(),
        jobs.len(),
        args.get(3).map_or("outages", |s| s.as_str())
    );
    let results: Vec<_> = jobs
        .par_iter()
        .map(|&(p, imu, draw, c)| {
            let (_, net, apply) = configs[c];
            let mut est = EstimatorConfig {
                vehicle: Some(vehicle),
                ..base
            };
            est.constraints.apply = apply;
            let ctx = RunContext {
                estimator: est,
                navigator: NavigatorConfig::default(),
                model: net.then(|| model.clone()),
            };
            let out = eval::run(Scenario::Outage, Variant::Ours, p, imu, draw, &ctx, true);
            (p, c, out)
        })
        .collect();
    let mut pooled = std::collections::BTreeMap::<(&str, usize), Pooled>::new();
    for (p, c, out) in results {
        let out = match out {
            Ok(o) => o,
            Err(e) => {
                eprintln!("{}: {e}", p.name);
                continue;
            }
        };
        let Some(t0) = out.track.first().map(|q| q.t) else {
            continue;
        };
        let pts: Vec<_> = out
            .track
            .iter()
            .filter(|q| q.t >= t0 + OUTAGE_AFTER_S - 1e-9)
            .collect();
        let e = pooled.entry((split(p).unwrap(), c)).or_default();
        let (mut sse, mut n) = (0.0, 0u64);
        for q in &pts {
            let h = (q.estimate - q.reference).xy().norm();
            sse += h * h;
            n += 1;
            e.max_h = e.max_h.max(h);
        }
        let dist: f64 = pts
            .windows(2)
            .map(|w| (w[1].reference - w[0].reference).xy().norm())
            .sum();
        e.sse_h += sse;
        e.n += n;
        e.dist += dist;
        e.runs += 1;
        let c = out.nav.constraints;
        for (i, k) in [c.nhc, c.forward_speed, c.drag, c.zupt].iter().enumerate() {
            e.fused[i] += k.fused;
            e.rejected[i] += k.rejected;
        }
        if n > 0 && (sse / n as f64).sqrt() > 0.02 * dist {
            e.over_2pct += 1;
        }
    }
    println!(
        "{:<11} {:<25} {:>10} {:>10} {:>12} {:>6}",
        "split", "configuration", "RMSE_h m", "max_h m", "RMSE/dist", "runs"
    );
    for ((split, c), e) in &pooled {
        let rmse = (e.sse_h / e.n.max(1) as f64).sqrt();
        let per_run_dist = e.dist / e.runs.max(1) as f64;
        println!(
            "{split:<11} {:<25} {rmse:>10.2} {:>10.1} {:>11.1}% {:>6}   (mean outage distance {per_run_dist:.0} m; {} runs over 2 %)",
            configs[*c].0,
            e.max_h,
            100.0 * rmse / per_run_dist,
            e.runs,
            e.over_2pct
        );
        if e.fused.iter().any(|&f| f > 0) {
            println!(
                "{:<37} fused/rejected: nhc {}/{}, forward speed {}/{}, drag {}/{}, zupt {}/{}",
                "",
                e.fused[0],
                e.rejected[0],
                e.fused[1],
                e.rejected[1],
                e.fused[2],
                e.rejected[2],
                e.fused[3],
                e.rejected[3]
            );
        }
    }
    Ok(())
}
