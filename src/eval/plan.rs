//! The run plan of `mqnav eval`: which network drives which platform, which (scenario, method)
//! cases run, the independent runs they expand to, and the distance-regression rows per model.
//! The binary only parses arguments, shows progress and prints.

use super::report::DistanceRow;
use super::{distance_errors, Case, Scenario, Variant};
use crate::dataset::{FlightPath, Platform, Trajectory};
use crate::mqn::model::{Model, ModelError};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Debug, thiserror::Error)]
#[error("loading model {}: {source}", file.display())]
pub struct PlanError {
    pub file: PathBuf,
    pub source: ModelError,
}

/// A network with the name it was given by (its file).
#[derive(Clone)]
pub struct LoadedModel {
    pub label: String,
    pub model: Arc<Model>,
}

impl LoadedModel {
    pub fn load(file: &Path) -> Result<Self, PlanError> {
        let model = Model::load(file).map_err(|source| PlanError {
            file: file.to_path_buf(),
            source,
        })?;
        if let Some(w) = model.ood_warning() {
            tracing::warn!("{w}");
        }
        Ok(Self {
            label: file.display().to_string(),
            model: Arc::new(model),
        })
    }

    /// Training sessions (from the metadata), to tell held-out paths from training paths.
    pub fn train_sessions(&self) -> Option<Vec<String>> {
        let v = self
            .model
            .metadata_json
            .get("training")?
            .get("train_sessions")?
            .as_array()?;
        Some(
            v.iter()
                .filter_map(|x| x.as_str().map(String::from))
                .collect(),
        )
    }

    fn platform_matches(&self, p: Platform) -> bool {
        self.model.meta.platform.replace('-', "") == format!("{p:?}").to_lowercase()
    }
}

/// The shipped model for a platform: `models/<platform>-compact.onnx` under the current folder,
/// the source tree this crate was built from, or where the Debian package installs it (the
/// first that exists; the source tree's path, to be reported, when none does).
pub fn default_model(platform: Platform) -> PathBuf {
    let name = match platform {
        Platform::Quadrotor => "quadrotor-compact.onnx",
        Platform::RcCar => "rccar-compact.onnx",
    };
    let tree = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(name);
    [
        Path::new("models").join(name),
        tree.clone(),
        Path::new("/usr/share/mqnav/models").join(name),
    ]
    .into_iter()
    .find(|p| p.exists())
    .unwrap_or(tree)
}

/// The networks of a run: one per platform drives the network scenarios; every one gets a
/// distance-regression row.
pub struct Models {
    by_platform: BTreeMap<Platform, LoadedModel>,
    extra: Vec<LoadedModel>,
    /// Chosen on the command line (then the first drives every platform and all rows are kept).
    explicit: bool,
}

impl Models {
    /// `files` given: the first drives every platform of `paths`, the others only get rows.
    /// None given: the shipped model of each platform, loaded only when `needed`.
    pub fn choose(
        files: &[PathBuf],
        paths: &[FlightPath],
        needed: bool,
    ) -> Result<Self, PlanError> {
        let mut platforms: Vec<Platform> = paths.iter().map(|p| p.platform).collect();
        platforms.sort();
        platforms.dedup();
        let mut by_platform = BTreeMap::new();
        let mut extra = Vec::new();
        if let Some((first, rest)) = files.split_first() {
            let m = LoadedModel::load(first)?;
            for pl in &platforms {
                by_platform.insert(*pl, m.clone());
            }
            for f in rest {
                extra.push(LoadedModel::load(f)?);
            }
        } else if needed {
            for pl in &platforms {
                by_platform.insert(*pl, LoadedModel::load(&default_model(*pl))?);
            }
        }
        Ok(Self {
            by_platform,
            extra,
            explicit: !files.is_empty(),
        })
    }

    /// The model that drives a path's network scenarios.
    pub fn for_path(&self, p: &FlightPath) -> Option<&LoadedModel> {
        self.by_platform.get(&p.platform)
    }

    /// Whether the path's session was outside its model's training data (None: unknown).
    pub fn held_out(&self, p: &FlightPath) -> Option<bool> {
        let sessions = self.for_path(p)?.train_sessions()?;
        Some(!p.session.as_ref().is_some_and(|s| sessions.contains(s)))
    }

    /// The model driving each platform, in platform order.
    pub fn driving(&self) -> impl Iterator<Item = &LoadedModel> {
        self.by_platform.values()
    }

    /// The driving models (one per platform, in platform order), then the extra ones.
    pub fn all(&self) -> Vec<&LoadedModel> {
        self.by_platform.values().chain(&self.extra).collect()
    }

    /// The distance regression of every model on the PTS paths' test windows, per dataset.
    pub fn distance_rows(&self, paths: &[FlightPath]) -> Vec<DistanceRow> {
        let mut datasets: Vec<(String, Platform)> = paths
            .iter()
            .map(|p| (p.dataset.clone(), p.platform))
            .collect();
        datasets.dedup();
        let mut rows = Vec::new();
        for (ds, pl) in &datasets {
            for m in self.all() {
                if !self.explicit && !m.platform_matches(*pl) {
                    continue;
                }
                let per_path: Vec<(bool, Vec<(f64, f64)>)> = paths
                    .par_iter()
                    .filter(|p| &p.dataset == ds && p.trajectory == Trajectory::Pts)
                    .flat_map(|p| (0..p.imus.len()).into_par_iter().map(move |ii| (p, ii)))
                    .map(|(p, ii)| {
                        (
                            self.held_out(p).unwrap_or(true),
                            distance_errors(m.model.as_ref(), p, ii),
                        )
                    })
                    .collect();
                if let Some(row) = distance_row(ds, m, &per_path) {
                    rows.push(row);
                }
            }
        }
        rows
    }
}

fn distance_row(
    ds: &str,
    m: &LoadedModel,
    per_path: &[(bool, Vec<(f64, f64)>)],
) -> Option<DistanceRow> {
    let all: Vec<(f64, f64)> = per_path
        .iter()
        .flat_map(|(_, e)| e.iter().copied())
        .collect();
    let ho: Vec<f64> = per_path
        .iter()
        .filter(|(h, _)| *h)
        .flat_map(|(_, e)| e.iter().map(|x| x.0))
        .collect();
    if all.is_empty() {
        return None;
    }
    let rms = |v: &mut dyn Iterator<Item = f64>| {
        let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
        (s / n.max(1) as f64).sqrt()
    };
    let file = Path::new(&m.label)
        .file_name()
        .map_or(m.label.clone(), |f| f.to_string_lossy().to_string());
    Some(DistanceRow {
        dataset: ds.to_string(),
        model: format!("{} ({file})", m.model.meta.name),
        parameters: m.model.meta.parameters,
        windows: all.len(),
        drmse_m: rms(&mut all.iter().map(|x| x.0)),
        dmax_m: all.iter().map(|x| x.0.abs()).fold(0.0, f64::max),
        dh_rmse_m: rms(&mut all.iter().map(|x| x.1)),
        held_out_windows: ho.len(),
        held_out_drmse_m: (!ho.is_empty()).then(|| rms(&mut ho.iter().copied())),
        held_out_dmax_m: (!ho.is_empty()).then(|| ho.iter().map(|x| x.abs()).fold(0.0, f64::max)),
    })
}

/// The cases of the chosen scenarios: the network scenarios run the paper's method and ours; S7
/// each of its configurations ([`Variant::field_outage`]).
pub fn cases(scenarios: &[Scenario]) -> Vec<Case> {
    let mut cases = Vec::new();
    for &s in scenarios {
        if s == Scenario::FieldOutage {
            cases.extend(
                Variant::field_outage()
                    .into_iter()
                    .map(|v| Case::new(s, Some(v))),
            );
        } else if s.uses_network() {
            cases.push(Case::new(s, Some(Variant::Paper)));
            cases.push(Case::new(s, Some(Variant::Ours)));
        } else {
            cases.push(Case::new(s, None));
        }
    }
    cases
}

/// One independent run: a case on one IMU of one path, for one GNSS noise draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Task {
    pub case: Case,
    pub path: usize,
    pub imu_index: usize,
    pub draw: u32,
}

/// Every run of the plan; GNSS-aided cases run `draws` draws, the others one.
pub fn tasks(cases: &[Case], paths: &[FlightPath], draws: u32) -> Vec<Task> {
    let mut tasks = Vec::new();
    for &case in cases {
        let n = if case.scenario.uses_gnss() { draws } else { 1 };
        for (path, p) in paths.iter().enumerate() {
            for imu_index in 0..p.imus.len() {
                for draw in 0..n {
                    tasks.push(Task {
                        case,
                        path,
                        imu_index,
                        draw,
                    });
                }
            }
        }
    }
    tasks
}
