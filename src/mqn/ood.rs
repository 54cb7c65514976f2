//! Is a window like the ones the network was trained on? An out-of-distribution (OOD) score of the
//! network's input (issue 12 item 5): the Mahalanobis distance of the window's summary statistics
//! from their distribution over the model's training windows.
//!
//! The statistics of a window are, per channel after the model's own normalisation (its per-IMU
//! mean and standard deviation), the window's mean and the logarithm of its standard deviation:
//! 12 numbers that say how the vehicle was tilted, accelerating and turning, and how hard it was
//! manoeuvring or vibrating. Over the training windows they are fitted with a Gaussian (mean μ,
//! covariance C); a window's score is D = √((x − μ)ᵀ C⁻¹ (x − μ)). For windows drawn from the
//! training distribution D² follows roughly χ² with 12 degrees of freedom (median D ≈ 3.4);
//! motion the network never saw (climbing and descending, long straight runs at another speed)
//! lies far out. This is the classical Mahalanobis novelty score on hand-made features (Bishop,
//! "Novelty detection and neural network validation", 1994); it needs no change to the network.
//!
//! The fitted statistics live beside the model, `<model>.ood.json` (format [`FORMAT`], written
//! by `mqnav ood-stats` from the model's training sessions), keyed by the model's sha256: a file
//! written for another export of the model is ignored with a warning, so a re-exported model
//! falls back to the periodicity detector until its statistics are recomputed.

use super::model::{Normaliser, CHANNELS};
use super::window::WINDOW;
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

pub const FORMAT: &str = "mqnav-ood/1";
/// Statistics per window: the mean and the log standard deviation of each of the 6 channels.
pub const FEATURES: usize = 12;
/// Fewer training windows than this cannot estimate a 12×12 covariance.
pub const MIN_WINDOWS: usize = 10 * FEATURES;

/// The gate the score drives (`navigator.ood_gate`): a window close to the training windows is
/// admitted on its own; one further out only where the periodicity detector also recognises the
/// motion (the detector was built for the periodic paths the network was trained on); one far
/// out is refused, or fused at an inflated variance. A model without statistics is gated by the
/// detector alone, as before.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OodGateConfig {
    pub enabled: bool,
    /// The score is the mean distance D of the last this many consecutive windows (this one
    /// included; fewer after a start or a gap): the recent motion, not one second of it, as the
    /// detector looks at 8 s (a climb has single windows that look like level flight).
    pub windows: usize,
    /// At or below this score the window is admitted without the detector.
    pub admit_below: f64,
    /// Above `admit_below` and up to this, admitted only if the detector fires (where
    /// `require_periodic` is on; else admitted); above, refused.
    pub refuse_above: f64,
    /// 0: a window above `refuse_above` is refused. Above 1: it is fused with the network's
    /// variance multiplied by this instead (inflated, never deflated): a network far from its
    /// training motion still bounds an INS that nothing else aids (no barometer), at the weight
    /// its error there has earned. The default 30 was chosen on the training sessions' Vertical
    /// paths, where the network's per-window z² is 7-10 and its errors persist from window to
    /// window: with 10 the S7 outage NEES there stayed at 3.7, with 30 it is 2.3 (5 draws).
    pub far_variance_scale: f64,
    /// A far window is inflated only if the periodicity detector also fires (where
    /// `require_periodic` is on), else it is kept out as not periodic. The score cannot tell a
    /// vehicle at rest from a climb: a still IMU with a little noise scores 10-19, the training
    /// sessions' Vertical windows 5-25; beside ArduCopter SITL a vehicle on the ground after an
    /// autopilot reboot was pushed 9 m in 3 s by inflated windows (the detector alone: 0.02 m).
    pub far_needs_detector: bool,
}

impl Default for OodGateConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            windows: 5,
            admit_below: 4.5,
            refuse_above: 4.5,
            far_variance_scale: 30.0,
            far_needs_detector: true,
        }
    }
}

impl crate::config::Validate for OodGateConfig {
    fn check(&self, p: &mut crate::config::Problems) {
        p.check("windows", self.windows >= 1, || "must be at least 1".into());
        p.positive("admit_below", self.admit_below);
        p.positive("refuse_above", self.refuse_above);
        p.check(
            "far_variance_scale",
            self.far_variance_scale == 0.0 || self.far_variance_scale >= 1.0,
            || "must be 0 (refuse) or at least 1 (inflate, never deflate)".into(),
        );
        p.check(
            "refuse_above",
            self.refuse_above >= self.admit_below,
            || "must not be below admit_below".into(),
        );
    }
}

/// What the gate makes of a window's distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OodDecision {
    Admit,
    /// Up to the periodicity detector.
    AskDetector,
    Refuse,
    /// Admitted with the network's variance multiplied by this.
    Inflate(f64),
}

impl OodGateConfig {
    pub fn decide(&self, d: f64) -> OodDecision {
        // A NaN distance (it cannot arise from finite input) is refused, not admitted.
        if d <= self.admit_below {
            OodDecision::Admit
        } else if d <= self.refuse_above {
            OodDecision::AskDetector
        } else if self.far_variance_scale >= 1.0 && !d.is_nan() {
            OodDecision::Inflate(self.far_variance_scale)
        } else {
            OodDecision::Refuse
        }
    }
}

/// The distances of the last [`OodGateConfig::windows`] consecutive windows.
#[derive(Debug, Clone, Default)]
pub struct RecentDistances {
    d: std::collections::VecDeque<f64>,
}

impl RecentDistances {
    /// Add the latest window's distance, keeping the last `k`.
    pub fn push(&mut self, d: f64, k: usize) {
        self.d.push_back(d);
        while self.d.len() > k.max(1) {
            self.d.pop_front();
        }
    }

    /// A break in the windows (a gap in the IMU): what came before is another stretch of motion.
    pub fn clear(&mut self) {
        self.d.clear();
    }

    /// Their mean (None before the first).
    pub fn mean(&self) -> Option<f64> {
        (!self.d.is_empty()).then(|| self.d.iter().sum::<f64>() / self.d.len() as f64)
    }
}

type Feature = SVector<f64, FEATURES>;
type Square = SMatrix<f64, FEATURES, FEATURES>;

/// A standard deviation below this (a channel stuck at one value) is taken as this, in
/// normalised units, so that its logarithm stays finite.
const MIN_STD: f64 = 1e-4;

/// The summary statistics of one window (raw FRD/SI samples, channel-major), normalised as the
/// model normalises its input.
pub fn features(window: &[[f32; WINDOW]; 6], norm: &Normaliser) -> [f64; FEATURES] {
    let mut out = [0.0; FEATURES];
    let n = WINDOW as f64;
    for (c, ch) in window.iter().enumerate() {
        let z = |x: f32| (x as f64 - norm.mean[c]) / norm.std[c];
        let m = ch.iter().map(|&x| z(x)).sum::<f64>() / n;
        let v = ch.iter().map(|&x| (z(x) - m).powi(2)).sum::<f64>() / n;
        out[c] = m;
        out[6 + c] = v.sqrt().max(MIN_STD).ln();
    }
    out
}

/// The names of [`features`]' entries, in order.
pub fn feature_names() -> Vec<String> {
    let mean = CHANNELS.iter().map(|c| format!("mean_{c}"));
    mean.chain(CHANNELS.iter().map(|c| format!("log_std_{c}")))
        .collect()
}

/// The file beside a model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OodFile {
    pub format: String,
    /// The model the statistics were computed for (its name and the sha256 of its ONNX).
    pub model: String,
    pub model_sha256: String,
    /// What the training windows were (dataset, sessions, stride).
    pub source: String,
    pub windows: usize,
    pub features: Vec<String>,
    pub mean: Vec<f64>,
    /// Row-major, FEATURES × FEATURES.
    pub covariance: Vec<Vec<f64>>,
}

/// The fitted distribution, ready to score windows.
#[derive(Debug, Clone)]
pub struct OodStats {
    mean: Feature,
    /// C⁻¹ from the Cholesky factor (C is checked positive definite).
    inv: Square,
}

impl OodStats {
    /// Fit μ and C (unbiased) to the training windows' statistics.
    pub fn fit(samples: &[[f64; FEATURES]]) -> Result<(Vec<f64>, Vec<Vec<f64>>), String> {
        if samples.len() < MIN_WINDOWS {
            return Err(format!(
                "{} windows: fitting the statistics needs at least {MIN_WINDOWS}",
                samples.len()
            ));
        }
        let n = samples.len() as f64;
        let mean = samples
            .iter()
            .fold(Feature::zeros(), |a, x| a + Feature::from(*x))
            / n;
        let cov = samples.iter().fold(Square::zeros(), |a, x| {
            let d = Feature::from(*x) - mean;
            a + d * d.transpose()
        }) / (n - 1.0);
        let rows = (0..FEATURES)
            .map(|i| (0..FEATURES).map(|j| cov[(i, j)]).collect())
            .collect();
        Ok((mean.iter().copied().collect(), rows))
    }

    /// Check a file's contents and prepare them for scoring.
    pub fn from_file(f: &OodFile) -> Result<Self, String> {
        if f.format != FORMAT {
            return Err(format!(
                "format is {:?}, this mqnav reads {FORMAT:?}",
                f.format
            ));
        }
        if f.features != feature_names() {
            return Err(format!(
                "features {:?} (expected {:?})",
                f.features,
                feature_names()
            ));
        }
        if f.mean.len() != FEATURES
            || f.covariance.len() != FEATURES
            || f.covariance.iter().any(|r| r.len() != FEATURES)
        {
            return Err(format!(
                "mean needs {FEATURES} entries and covariance {FEATURES} rows of {FEATURES}"
            ));
        }
        let all = f.mean.iter().chain(f.covariance.iter().flatten());
        if all.into_iter().any(|x| !x.is_finite()) {
            return Err("mean and covariance must be finite".into());
        }
        let cov = Square::from_fn(|i, j| f.covariance[i][j]);
        if (cov - cov.transpose()).abs().max() > 1e-9 * cov.abs().max().max(1e-300) {
            return Err("covariance is not symmetric".into());
        }
        let chol = cov
            .cholesky()
            .ok_or_else(|| "covariance is not positive definite".to_string())?;
        Ok(Self {
            mean: Feature::from_iterator(f.mean.iter().copied()),
            inv: chol.inverse(),
        })
    }

    /// The Mahalanobis distance D of one window's statistics.
    pub fn distance(&self, x: &[f64; FEATURES]) -> f64 {
        let d = Feature::from(*x) - self.mean;
        (d.transpose() * self.inv * d)[(0, 0)].max(0.0).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A window whose channel c is m_c + s_c · (±1 alternating): mean m_c, std s_c exactly.
    fn window(m: [f32; 6], s: [f32; 6]) -> [[f32; WINDOW]; 6] {
        let mut w = [[0f32; WINDOW]; 6];
        for c in 0..6 {
            for (j, x) in w[c].iter_mut().enumerate() {
                *x = m[c] + s[c] * if j % 2 == 0 { 1.0 } else { -1.0 };
            }
        }
        w
    }

    fn file(mean: Vec<f64>, cov: Vec<Vec<f64>>) -> OodFile {
        OodFile {
            format: FORMAT.into(),
            model: "test".into(),
            model_sha256: "0".into(),
            source: "test".into(),
            windows: 1000,
            features: feature_names(),
            mean,
            covariance: cov,
        }
    }

    #[test]
    fn features_are_the_normalised_mean_and_log_std() {
        let norm = Normaliser {
            mean: vec![1.0, 0.0, -9.8, 0.0, 0.0, 0.0],
            std: vec![2.0, 1.0, 1.0, 0.5, 1.0, 1.0],
        };
        let x = features(
            &window(
                [5.0, 0.0, -9.8, 0.25, 0.0, 0.0],
                [4.0, 1.0, 0.0, 0.5, 2.0, 1.0],
            ),
            &norm,
        );
        // f_x: (5 − 1)/2 = 2, std 4/2 = 2; f_z exactly at the mean with no spread: the floor.
        assert!(
            (x[0] - 2.0).abs() < 1e-6 && (x[6] - 2f64.ln()).abs() < 1e-6,
            "{x:?}"
        );
        assert!(
            x[2].abs() < 1e-5 && (x[8] - MIN_STD.ln()).abs() < 1e-6,
            "{x:?}"
        );
        assert!(
            (x[3] - 0.5).abs() < 1e-6 && (x[9] - 0.0).abs() < 1e-6,
            "{x:?}"
        );
        assert!((x[10] - 2f64.ln()).abs() < 1e-6, "{x:?}");
    }

    #[test]
    fn the_distance_is_mahalanobis_against_an_independent_computation() {
        // A correlated Gaussian fitted from deterministic samples; the distance of a point
        // checked against the closed form for a diagonal-plus-one-correlation covariance solved
        // by hand: C = diag(σ²) except C[0][1] = C[1][0] = ρσ₀σ₁.
        let (s0, s1, rho) = (2.0, 0.5, 0.6);
        let mut cov = vec![vec![0.0; FEATURES]; FEATURES];
        for (i, r) in cov.iter_mut().enumerate() {
            r[i] = 1.0;
        }
        cov[0][0] = s0 * s0;
        cov[1][1] = s1 * s1;
        cov[0][1] = rho * s0 * s1;
        cov[1][0] = cov[0][1];
        let st = OodStats::from_file(&file(vec![0.0; FEATURES], cov)).unwrap();
        let mut x = [0.0; FEATURES];
        x[0] = 1.0;
        x[1] = -0.5;
        x[5] = 3.0;
        // Bivariate part: (a²/σ₀² − 2ρab/(σ₀σ₁) + b²/σ₁²)/(1 − ρ²); the rest is unit variance.
        let (a, b) = (x[0], x[1]);
        let biv = (a * a / (s0 * s0) - 2.0 * rho * a * b / (s0 * s1) + b * b / (s1 * s1))
            / (1.0 - rho * rho);
        let want = (biv + 9.0).sqrt();
        assert!(
            (st.distance(&x) - want).abs() < 1e-9,
            "{} {want}",
            st.distance(&x)
        );
        assert_eq!(st.distance(&[0.0; FEATURES]), 0.0);
    }

    #[test]
    fn fitting_recovers_the_samples_moments_and_refuses_too_few() {
        // Samples ±a_k on one feature at a time: mean 0, no correlation, and each feature's
        // variance Σ_k 2·a_k² / (n − 1).
        let mut samples = Vec::new();
        for k in 0..20 {
            for i in 0..FEATURES {
                let mut x = [0.0; FEATURES];
                x[i] = 1.0 + k as f64 * 0.1;
                samples.push(x);
                x[i] = -x[i];
                samples.push(x);
            }
        }
        let (mean, cov) = OodStats::fit(&samples).unwrap();
        let n = samples.len() as f64;
        let var: f64 = (0..20)
            .map(|k| 2.0 * (1.0 + k as f64 * 0.1).powi(2))
            .sum::<f64>()
            / (n - 1.0);
        assert!(mean.iter().all(|m| m.abs() < 1e-12), "{mean:?}");
        for (i, r) in cov.iter().enumerate() {
            for (j, c) in r.iter().enumerate() {
                let want = if i == j { var } else { 0.0 };
                assert!((c - want).abs() < 1e-12, "{i} {j} {c} {want}");
            }
        }
        assert!(OodStats::fit(&samples[..MIN_WINDOWS - 1]).is_err());
    }

    #[test]
    fn a_bad_file_is_refused_with_the_reason() {
        let eye = |s: f64| {
            (0..FEATURES)
                .map(|i| {
                    (0..FEATURES)
                        .map(|j| if i == j { s } else { 0.0 })
                        .collect()
                })
                .collect::<Vec<Vec<f64>>>()
        };
        let ok = file(vec![0.0; FEATURES], eye(1.0));
        assert!(OodStats::from_file(&ok).is_ok());
        let cases: Vec<(OodFile, &str)> = vec![
            (
                OodFile {
                    format: "x".into(),
                    ..ok.clone()
                },
                "format",
            ),
            (file(vec![0.0; 3], eye(1.0)), "entries"),
            (file(vec![f64::NAN; FEATURES], eye(1.0)), "finite"),
            (file(vec![0.0; FEATURES], eye(-1.0)), "positive definite"),
            (
                OodFile {
                    features: vec!["a".into()],
                    ..ok.clone()
                },
                "features",
            ),
        ];
        for (f, why) in cases {
            let e = OodStats::from_file(&f).unwrap_err();
            assert!(e.contains(why), "{e} (wanted {why})");
        }
        let mut asym = eye(1.0);
        asym[0][1] = 0.5;
        let e = OodStats::from_file(&file(vec![0.0; FEATURES], asym)).unwrap_err();
        assert!(e.contains("symmetric"), "{e}");
    }
}
