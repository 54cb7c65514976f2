//! What the outage diagnostics (`outage_nees_diag`, `outage_constraints`) share: which paths and
//! IMUs to run, and the estimator's configuration.

use mqnav::dataset::Selection;
use mqnav::nav::config::EstimatorConfig;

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
