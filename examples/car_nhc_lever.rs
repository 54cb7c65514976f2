//! Does the RC car's IMU slide sideways with the yaw rate while GNSS aids, as an IMU off the rear
//! axle would (v_y = ω_z·l)? Per path and IMU, the least-squares line of the aided filter's
//! lateral vehicle-frame velocity at the IMU on the bias-corrected yaw rate
//! ([`mqnav::nav::aiding::nhc::LeverFit`]): its slope l (m, + ahead of the axle), its standard
//! error and the correlation, from S1 (GNSS throughout) and from S7's 10-s aided start (too short
//! to tell: the heading still converges). The constraints run as in S7's outages (`use:
//! outages`) but not while aided, so that no lever arm is assumed in what is fitted.
//!
//! `cargo run --example car_nhc_lever -- DATA MODEL.onnx PATHS` (configuration as
//! `car_outage_heading`'s: `OUTAGE_CONFIG`, `OUTAGE_IMUS`). Training missions (h, j-n) only.

mod common;

use mqnav::dataset;
use mqnav::eval::{self, RunContext, Scenario, Variant};
use mqnav::mqn::model::Model;
use std::sync::Arc;

fn main() -> Result<(), common::Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        return Err("usage: car_nhc_lever DATA MODEL.onnx PATHS".into());
    }
    let sel = common::selection(args.get(2))?;
    let model = Arc::new(Model::load(std::path::Path::new(&args[1]))?);
    let mut estimator = common::estimator_config()?;
    eval::enable_constraints(&mut estimator);
    estimator.constraints.nhc.while_aided = false;
    let ctx = RunContext {
        estimator,
        navigator: Default::default(),
        model: Some(model),
    };
    println!("path imu | scenario n l_m se_m corr");
    for p in dataset::load_dir(std::path::Path::new(&args[0]), &sel)? {
        for imu in &p.imus {
            for (name, sc, v) in [
                ("S1", Scenario::InsGnss, Variant::InsNetworkConstraints),
                ("S7", Scenario::FieldOutage, Variant::InsNetworkConstraints),
            ] {
                let out = eval::run(sc, v, &p, imu, 0, &ctx, false)?;
                let f = out.nav.constraints.lever_fit;
                match f.slope() {
                    Some((l, se, r)) => println!(
                        "{} {} | {name} {} {l:+.3} {se:.3} {r:+.2}",
                        p.name, imu.id, f.n
                    ),
                    None => println!("{} {} | {name} {} -", p.name, imu.id, f.n),
                }
            }
        }
    }
    Ok(())
}
