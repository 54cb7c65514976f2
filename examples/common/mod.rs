//! What the outage diagnostics (`outage_nees_diag`, `outage_constraints`) share: which paths and
//! IMUs to run, and the estimator's configuration.

use mqnav::dataset::{FlightPath, ImuStream, Selection};
use mqnav::eval::RunContext;
use mqnav::mqn::model::Model;
use mqnav::nav::config::EstimatorConfig;
use mqnav::nav::navigator::NavigatorConfig;

pub type Error = Box<dyn std::error::Error>;

/// Paths from a comma-separated argument (absent: all), IMUs from `OUTAGE_IMUS=1,2` (unset: all).
pub fn selection(paths: Option<&String>) -> Result<Selection, Error> {
    Ok(Selection {
        paths: paths
            .map(|s| s.split(',').map(String::from).collect())
            .unwrap_or_default(),
        imus: match std::env::var("OUTAGE_IMUS") {
            Ok(v) => v.split(',').map(|s| s.parse()).collect::<Result<_, _>>()?,
            Err(_) => vec![],
        },
    })
}

/// `OUTAGE_CONFIG=file.yaml`, else the documented defaults.
pub fn estimator_config() -> Result<EstimatorConfig, Error> {
    Ok(match std::env::var("OUTAGE_CONFIG") {
        Ok(f) => mqnav::config::load(std::path::Path::new(&f))?,
        Err(_) => EstimatorConfig::default(),
    })
}

/// `OUTAGE_NAV_CONFIG=file.yaml`, else the documented defaults.
// Not every example that shares this module runs the navigator.
#[allow(dead_code)]
pub fn navigator_config() -> Result<NavigatorConfig, Error> {
    Ok(match std::env::var("OUTAGE_NAV_CONFIG") {
        Ok(f) => mqnav::config::load(std::path::Path::new(&f))?,
        Err(_) => NavigatorConfig::default(),
    })
}

/// The estimator's and the navigator's configuration (the variables above) with the model at
/// `model`.
#[allow(dead_code)]
pub fn run_context(model: &str) -> Result<RunContext, Error> {
    Ok(RunContext {
        estimator: estimator_config()?,
        navigator: navigator_config()?,
        model: Some(std::sync::Arc::new(Model::load(std::path::Path::new(
            model,
        ))?)),
    })
}

/// Every (path, IMU, draw) of `paths` for draws 0..`draws`.
#[allow(dead_code)]
pub fn jobs(paths: &[FlightPath], draws: u32) -> Vec<(&FlightPath, &ImuStream, u32)> {
    paths
        .iter()
        .flat_map(|p| p.imus.iter().map(move |imu| (p, imu)))
        .flat_map(|(p, imu)| (0..draws).map(move |d| (p, imu, d)))
        .collect()
}
