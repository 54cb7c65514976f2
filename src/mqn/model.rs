//! A trained network and its metadata (`mqnav-model/1`, written by `training/`), run with tract.
//!
//! Loading validates everything the runtime relies on — sample rate, window length, input layout,
//! frame and units, normalisation, output meaning, the ONNX file's checksum and the graph's shapes —
//! and refuses a model that does not fit with an error naming the file and the field.

use super::ood::{features, OodFile, OodStats};
use super::window::WINDOW;
use crate::frames::Vec3;
use serde::Deserialize;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tract_onnx::prelude::*;

pub const FORMAT: &str = "mqnav-model/1";
pub const CHANNELS: [&str; 6] = ["f_x", "f_y", "f_z", "w_x", "w_y", "w_z"];
pub const UNITS: [&str; 6] = ["m/s^2", "m/s^2", "m/s^2", "rad/s", "rad/s", "rad/s"];
const COMPACT_OUTPUTS: [&str; 6] = ["dx_h", "dy_h", "dz_h", "logvar_x", "logvar_y", "logvar_z"];
const DISTANCE_OUTPUTS: [&str; 2] = ["d", "dh"];

#[derive(Debug, Clone, Deserialize)]
pub struct Normaliser {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Normalisation {
    pub default: Normaliser,
    #[serde(default)]
    pub per_imu: BTreeMap<String, Normaliser>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct InputSpec {
    pub name: String,
    pub layout: String,
    pub shape: Vec<usize>,
    pub channels: Vec<String>,
    pub frame: String,
    pub units: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct OutputSpec {
    pub name: String,
    pub shape: Vec<usize>,
    pub names: Vec<String>,
    /// The frame of the displacement, `heading` or `chord` ([`LabelFrame`]): what the training
    /// labels were expressed in (written by the training export from the windows' `frame`).
    /// None: not stated (a model exported before the key; the filter then takes its
    /// platform's). Read through [`Model::label_frame`], checked at load.
    #[serde(default)]
    pub label_frame: Option<String>,
    /// The variance head's calibration, where the export inflated it to a held-out error
    /// (`training/src/mqnav_training/cvfit.py`). None (or null): the variance as trained.
    #[serde(default)]
    pub variance_calibrated: Option<VarianceCalibration>,
}

/// The frame of a network's displacement: the frame of its training labels
/// ([`crate::dataset::windows::reference_frame`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LabelFrame {
    /// The body's heading at the window start (the quadrotor's labels: its reference has one).
    Heading,
    /// The window's chord, the course over the window (the RC car's labels: its RTK reference
    /// has no attitude). The lateral label is 0 by construction.
    Chord,
}

impl LabelFrame {
    pub fn name(self) -> &'static str {
        match self {
            Self::Heading => "heading",
            Self::Chord => "chord",
        }
    }

    /// The frame a metadata string names.
    pub fn parse(name: &str) -> Option<Self> {
        [Self::Heading, Self::Chord]
            .into_iter()
            .find(|f| f.name() == name)
    }
}

/// A variance head calibrated by the export: its log-variance was raised by ln `factors` per
/// axis (forward, lateral, down of [`OutputSpec::label_frame`]) so that its variance matches
/// the error on windows it was not fitted on.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct VarianceCalibration {
    pub factors: Vec<f64>,
    pub method: String,
}

/// The metadata fields the runtime uses; the file carries more (training data, validation
/// figures), kept verbatim in [`Model::metadata_json`].
#[derive(Debug, Clone, Deserialize)]
pub struct Metadata {
    pub format: String,
    pub name: String,
    pub architecture: String,
    pub platform: String,
    pub sample_rate_hz: f64,
    pub window: usize,
    pub input: InputSpec,
    pub normalisation: Normalisation,
    pub output: OutputSpec,
    pub parameters: u64,
    pub sha256: String,
}

/// What the network regresses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputKind {
    /// Ours: displacement in the heading frame and its log-variance per axis.
    DisplacementWithVariance,
    /// The paper's MQN/QuadNet: horizontal distance d and height change Δh.
    DistanceAndHeight,
}

/// One window's prediction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Horizontal distance, m.
    pub d: f64,
    /// Height change (up positive), m.
    pub dh: f64,
    /// Displacement in the heading frame (x nose, y right, z down), m, where the model gives it.
    pub disp_h: Option<Vec3>,
    /// Its variance per axis, m², where the model gives it.
    pub var_h: Option<Vec3>,
}

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{file}: {msg}")]
    Invalid { file: PathBuf, msg: String },
    #[error("{file}: {source}")]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}: ONNX: {msg}")]
    Onnx { file: PathBuf, msg: String },
}

type Plan = TypedSimplePlan;

/// A loaded, validated, optimised network.
pub struct Model {
    pub meta: Metadata,
    pub kind: OutputKind,
    pub metadata_json: serde_json::Value,
    /// The training windows' statistics for the out-of-distribution score, from
    /// `<model>.ood.json` where it was written for this export ([`super::ood`]).
    pub ood: Option<OodStats>,
    /// What became of that file at load.
    pub ood_state: OodState,
    plan: std::sync::Arc<Plan>,
    onnx: PathBuf,
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("name", &self.meta.name)
            .field("onnx", &self.onnx)
            .finish()
    }
}

/// Path of the metadata file of an ONNX model (same name, `.json`).
pub fn metadata_path(onnx: &Path) -> PathBuf {
    onnx.with_extension("json")
}

/// Path of the out-of-distribution statistics of an ONNX model (same name, `.ood.json`).
pub fn ood_path(onnx: &Path) -> PathBuf {
    onnx.with_extension("ood.json")
}

/// What became of a model's out-of-distribution statistics at load.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OodState {
    /// Loaded from the file beside the model, fitted to this many windows.
    Loaded { windows: usize },
    /// No file beside the model.
    Absent,
    /// A file written for another export (its sha256): ignored.
    OtherExport(String),
}

impl OodState {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Loaded { .. } => "loaded",
            Self::Absent => "absent",
            Self::OtherExport(_) => "other-export",
        }
    }
}

/// The metadata's `ood.why` of a fitted model exported without statistics because its base had
/// none (`training/src/mqnav_training/oodstats.py`): it is gated as its base is, by choice.
pub const OOD_AS_BASE: &str = "base-has-none";

/// The OOD statistics beside a model: None where there is no file, or (with a warning) where it
/// was written for another export of the model; an unreadable or malformed file is an error.
fn load_ood(onnx: &Path, sha256: &str) -> Result<(Option<OodStats>, OodState), ModelError> {
    let file = ood_path(onnx);
    let text = match std::fs::read_to_string(&file) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((None, OodState::Absent)),
        Err(e) => return Err(ModelError::Io { file, source: e }),
    };
    let invalid = |msg: String| ModelError::Invalid {
        file: file.clone(),
        msg,
    };
    let f: OodFile = serde_json::from_str(&text).map_err(|e| invalid(format!("{e}")))?;
    let stats = OodStats::from_file(&f).map_err(invalid)?;
    if !f.model_sha256.eq_ignore_ascii_case(sha256) {
        tracing::warn!(
            file = %file.display(),
            "out-of-distribution statistics written for another export of the model (sha256 {}): \
             ignored, the network is gated as without them",
            f.model_sha256
        );
        return Ok((None, OodState::OtherExport(f.model_sha256)));
    }
    Ok((Some(stats), OodState::Loaded { windows: f.windows }))
}

impl Model {
    /// Load `file` (the .onnx) and its metadata beside it (`.json`).
    pub fn load(file: &Path) -> Result<Self, ModelError> {
        let invalid = |msg: String| ModelError::Invalid {
            file: file.to_path_buf(),
            msg,
        };
        let meta_file = metadata_path(file);
        let text = std::fs::read_to_string(&meta_file).map_err(|e| ModelError::Io {
            file: meta_file.clone(),
            source: e,
        })?;
        let json: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| ModelError::Invalid {
                file: meta_file.clone(),
                msg: format!("not JSON: {e}"),
            })?;
        let meta: Metadata =
            serde_json::from_value(json.clone()).map_err(|e| ModelError::Invalid {
                file: meta_file.clone(),
                msg: format!("metadata: {e}"),
            })?;
        let kind = validate(&meta).map_err(|m| ModelError::Invalid {
            file: meta_file.clone(),
            msg: m,
        })?;
        let bytes = std::fs::read(file).map_err(|e| ModelError::Io {
            file: file.to_path_buf(),
            source: e,
        })?;
        let digest = format!("{:x}", Sha256::digest(&bytes));
        if !digest.eq_ignore_ascii_case(&meta.sha256) {
            return Err(invalid(format!("sha256 {digest} does not match the metadata's {} (model and metadata from different exports?)", meta.sha256)));
        }
        let onnx_err = |e: anyhow::Error| ModelError::Onnx {
            file: file.to_path_buf(),
            msg: format!("{e:#}"),
        };
        let shape: Vec<usize> = meta.input.shape.clone();
        let typed = tract_onnx::onnx()
            .model_for_read(&mut bytes.as_slice())
            .and_then(|m| m.with_input_fact(0, f32::fact(&shape).into()))
            .and_then(|m| m.into_optimized())
            .map_err(onnx_err)?;
        let out_fact = typed.output_fact(0).map_err(onnx_err)?;
        let out_shape: Option<Vec<usize>> = out_fact.shape.as_concrete().map(|s| s.to_vec());
        if out_shape.as_deref() != Some(meta.output.shape.as_slice()) {
            return Err(invalid(format!(
                "graph output shape {:?} differs from metadata output.shape {:?}",
                out_fact.shape, meta.output.shape
            )));
        }
        let plan = typed.into_runnable().map_err(onnx_err)?;
        let (ood, ood_state) = load_ood(file, &meta.sha256)?;
        Ok(Self {
            meta,
            kind,
            metadata_json: json,
            ood,
            ood_state,
            plan,
            onnx: file.to_path_buf(),
        })
    }

    /// The frame of the network's displacement, where its metadata states it.
    pub fn label_frame(&self) -> Option<LabelFrame> {
        self.meta
            .output
            .label_frame
            .as_deref()
            .and_then(LabelFrame::parse)
    }

    /// The normaliser for an IMU (its own when the model was trained with it, else the default).
    pub fn normaliser(&self, imu: Option<u32>) -> &Normaliser {
        imu.and_then(|k| self.meta.normalisation.per_imu.get(&k.to_string()))
            .unwrap_or(&self.meta.normalisation.default)
    }

    /// Why the network will be gated without the statistics it should have (a warning for
    /// start-up): a fitted model (its metadata names a base model, or records an `ood` entry, as
    /// the training's fit does) whose statistics did not load. None where they loaded, where the
    /// model never had any (the shipped RC-car model: its periodicity detector alone, by choice),
    /// or where the fit recorded that it is gated as its base, which has none ([`OOD_AS_BASE`]).
    pub fn ood_warning(&self) -> Option<String> {
        if matches!(self.ood_state, OodState::Loaded { .. }) {
            return None;
        }
        let rec = self.metadata_json.get("ood").filter(|r| !r.is_null());
        let fitted = self.metadata_json["training"]["base_model"].is_object() || rec.is_some();
        if !fitted || rec.is_some_and(|r| r["why"] == OOD_AS_BASE) {
            return None;
        }
        let file = ood_path(&self.onnx);
        let what = match &self.ood_state {
            OodState::OtherExport(sha) => format!("written for another export (sha256 {sha})"),
            _ => "not there".to_string(),
        };
        let why = rec
            .and_then(|r| r["why"].as_str())
            .map_or(String::new(), |w| format!(" (the fit: {w})"));
        Some(format!(
            "{}: this fitted model's out-of-distribution statistics {} are {what}{why}: its network \
             is gated without an out-of-distribution score (by the periodicity detector where the \
             platform requires it, and the learnt agreement with GNSS); `mqnav ood-stats --windows DIR --model {}` over its fitting windows writes them",
            self.onnx.display(),
            file.display(),
            self.onnx.display()
        ))
    }

    /// The out-of-distribution score of one window from IMU `imu` (None without statistics).
    pub fn ood_distance(&self, window: &[[f32; WINDOW]; 6], imu: Option<u32>) -> Option<f64> {
        let st = self.ood.as_ref()?;
        Some(st.distance(&features(window, self.normaliser(imu))))
    }

    /// Run one window (raw FRD/SI samples, channel-major) from IMU `imu`.
    pub fn run(
        &self,
        window: &[[f32; WINDOW]; 6],
        imu: Option<u32>,
    ) -> Result<Prediction, ModelError> {
        let out = self.raw_outputs(window, imu)?;
        Ok(match self.kind {
            OutputKind::DisplacementWithVariance => {
                let disp = Vec3::new(out[0] as f64, out[1] as f64, out[2] as f64);
                // The log-variance is clamped so that a wild output cannot make R zero or infinite.
                let var = Vec3::new(out[3] as f64, out[4] as f64, out[5] as f64)
                    .map(|lv| lv.clamp(-12.0, 6.0).exp());
                Prediction {
                    d: disp.xy().norm(),
                    dh: -disp.z,
                    disp_h: Some(disp),
                    var_h: Some(var),
                }
            }
            OutputKind::DistanceAndHeight => Prediction {
                d: out[0] as f64,
                dh: out[1] as f64,
                disp_h: None,
                var_h: None,
            },
        })
    }

    /// The network's output vector for one window, after normalising it.
    pub fn raw_outputs(
        &self,
        window: &[[f32; WINDOW]; 6],
        imu: Option<u32>,
    ) -> Result<Vec<f32>, ModelError> {
        let n = self.normaliser(imu);
        let mut data = Vec::with_capacity(6 * WINDOW);
        for (c, ch) in window.iter().enumerate() {
            let (m, s) = (n.mean[c] as f32, n.std[c] as f32);
            data.extend(ch.iter().map(|x| (x - m) / s));
        }
        let err = |e: anyhow::Error| ModelError::Onnx {
            file: self.onnx.clone(),
            msg: format!("{e:#}"),
        };
        let input = Tensor::from_shape(&[1, 6, WINDOW], &data).map_err(err)?;
        let result = self.plan.run(tvec!(input.into())).map_err(err)?;
        let view = result[0].to_plain_array_view::<f32>().map_err(err)?;
        let out: Vec<f32> = view.iter().copied().collect();
        if out.iter().any(|x| !x.is_finite()) {
            return Err(ModelError::Onnx {
                file: self.onnx.clone(),
                msg: "non-finite output".into(),
            });
        }
        Ok(out)
    }
}

/// Check the metadata against what this runtime feeds and reads.
fn validate(m: &Metadata) -> Result<OutputKind, String> {
    if m.format != FORMAT {
        return Err(format!(
            "format is {:?}, this mqnav reads {FORMAT:?}",
            m.format
        ));
    }
    if (m.sample_rate_hz - crate::mqn::window::RATE_HZ).abs() > 1e-9 {
        return Err(format!(
            "sample_rate_hz {} (the runtime resamples the IMU to {} Hz)",
            m.sample_rate_hz,
            crate::mqn::window::RATE_HZ
        ));
    }
    if m.window != WINDOW {
        return Err(format!("window {} (expected {WINDOW} samples)", m.window));
    }
    let i = &m.input;
    if i.layout != "NCL" || i.shape != [1, 6, WINDOW] {
        return Err(format!(
            "input.layout {:?} / input.shape {:?} (expected \"NCL\" [1, 6, {WINDOW}])",
            i.layout, i.shape
        ));
    }
    if i.channels != CHANNELS {
        return Err(format!(
            "input.channels {:?} (expected {CHANNELS:?})",
            i.channels
        ));
    }
    if i.units != UNITS {
        return Err(format!("input.units {:?} (expected {UNITS:?})", i.units));
    }
    if i.frame != "body FRD" {
        return Err(format!("input.frame {:?} (expected \"body FRD\")", i.frame));
    }
    let check_norm = |key: &str, n: &Normaliser| -> Result<(), String> {
        if n.mean.len() != 6 || n.std.len() != 6 {
            return Err(format!("normalisation.{key}: mean and std need 6 entries"));
        }
        if n.mean.iter().any(|x| !x.is_finite())
            || n.std.iter().any(|x| !(x.is_finite() && *x > 0.0))
        {
            return Err(format!(
                "normalisation.{key}: mean must be finite and std positive"
            ));
        }
        Ok(())
    };
    check_norm("default", &m.normalisation.default)?;
    for (k, n) in &m.normalisation.per_imu {
        check_norm(&format!("per_imu.{k}"), n)?;
    }
    let names: Vec<&str> = m.output.names.iter().map(String::as_str).collect();
    let kind = if names == COMPACT_OUTPUTS {
        OutputKind::DisplacementWithVariance
    } else if names == DISTANCE_OUTPUTS {
        OutputKind::DistanceAndHeight
    } else {
        return Err(format!(
            "output.names {names:?} (expected {COMPACT_OUTPUTS:?} or {DISTANCE_OUTPUTS:?})"
        ));
    };
    if let Some(c) = &m.output.variance_calibrated {
        if kind != OutputKind::DisplacementWithVariance {
            return Err("output.variance_calibrated: this model has no variance output".into());
        }
        if c.factors.len() != 3 || c.factors.iter().any(|k| !(k.is_finite() && *k > 0.0)) {
            return Err(format!(
                "output.variance_calibrated.factors {:?} (expected 3, finite and positive)",
                c.factors
            ));
        }
    }
    if let Some(f) = &m.output.label_frame {
        if LabelFrame::parse(f).is_none() {
            return Err(format!(
                "output.label_frame {f:?} (expected \"heading\" or \"chord\")"
            ));
        }
    }
    if m.output.shape != [1, names.len()] {
        return Err(format!(
            "output.shape {:?} (expected [1, {}])",
            m.output.shape,
            names.len()
        ));
    }
    Ok(kind)
}
