//! Dataset loaders: recorded flights in the published layouts of `ansfl-quadrotor` (CSV) and
//! `morpinet-rccar` (.npy), converted to the conventions of [`crate::frames`] and time-aligned.
//!
//! Every quirk listed in `shared/data/DATA.md` is handled here and counted in [`LoadReport`];
//! nothing is dropped silently. Errors name the file, row and column.
//!
//! Time alignment: the IMU content is late against the reference by a lag L (reference time =
//! IMU time − L). Loaders estimate L per path and return IMU samples already on the reference
//! clock, resampled onto a uniform 120-Hz grid.
//!
//! * Quadrotor: L from the attitude ([`lag_from_attitude`]: GT roll/pitch vs the DOT's
//!   Euler_X / −Euler_Y), per IMU; the path's L is the median of its IMUs' estimates.
//! * RC car: L from the course rate ([`lag_from_course_rate`]: RTK course rate vs the 1-Hz
//!   low-passed w_z), per IMU; the mission's L is the median.
//! * Applying L: an IMU sample of IMU time t moves to reference time t − L, and the IMU is
//!   linearly interpolated onto the grid points k/120 s that fall inside its shifted span. So
//!   with L > 0 the first IMU samples precede the first reference sample (negative t), with
//!   L < 0 the IMU ends early; users start at the first reference sample they need.
//!
//! Every loader is parallel (rayon) over paths and IMUs and prints nothing; repairs are also
//! reported through `tracing::warn!`.

// `!(x > 0.0)` is used on purpose throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::frames::{ImuSample, RefSample, Vec3};
use std::path::{Path, PathBuf};

mod align;
pub mod exported;
mod quadrotor;
mod rccar;
mod resample;
#[cfg(test)]
mod tests;
pub mod windows;

pub use align::{lag_from_attitude, lag_from_course_rate, LAG_MAX_S, LAG_STEP_S};
pub use resample::{MAX_GAP_S, TIME_WRAP_S};

/// The loaders resample every IMU onto the networks' rate.
pub use crate::mqn::window::RATE_HZ as IMU_RATE_HZ;

#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Platform {
    Quadrotor,
    RcCar,
}

/// Kind of trajectory, for the paper's straight-line vs periodic (PTS) comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Trajectory {
    /// Horizontal periodic trajectory (quadrotor Horizontal/, RC-car snake drives).
    Pts,
    /// Vertical periodic trajectory (quadrotor Vertical/).
    VerticalPts,
    /// Straight line (quadrotor StraightLine/, RC-car missions b and c).
    StraightLine,
}

/// What a loader found and did to one file, so that no repair goes unreported.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LoadReport {
    /// Data rows read.
    pub rows: usize,
    /// Rows whose time equals the previous row's (DATA.md pitfall 5: hand-filled rows), dropped.
    pub repeated_time_rows: usize,
    /// Rows whose time goes backwards (other than a 32-bit wrap), dropped.
    pub backward_time_rows: usize,
    /// 32-bit microsecond time wraps repaired (DATA.md pitfall 7).
    pub time_wraps: usize,
    /// Rows with NaN/inf or physically absurd values, dropped.
    pub bad_value_rows: usize,
    /// Grid samples filled by interpolation across gaps (dropped rows or missing samples).
    pub interpolated_samples: usize,
    /// Longest gap between consecutive kept rows, seconds.
    pub max_gap_s: f64,
}

/// One IMU of one path.
#[derive(Debug, Clone)]
pub struct ImuStream {
    /// IMU number as in the file name (IMU_k).
    pub id: u32,
    /// File it came from.
    pub file: PathBuf,
    /// Samples on a uniform 120-Hz grid, FRD/SI, time on the **reference** clock (lag applied):
    /// the grid points k/120 s inside the IMU's span shifted by the path's lag.
    pub samples: Vec<ImuSample>,
    /// The IMU's own yaw output per sample (radians, clockwise from north in NED convention, i.e.
    /// −Euler_Z for the DOT), *uncalibrated*: a constant offset to true heading remains
    /// (DATA.md pitfall 10). **Unwrapped** (continuous, not limited to ±π; wrap with
    /// [`crate::frames::wrap_pi`] where needed), on the same grid as `samples`, lag applied.
    /// None where the dataset has no orientation output (RC car).
    pub ahrs_yaw: Option<Vec<f64>>,
    /// Lag estimated from this IMU alone, seconds (reference time = IMU time − lag); NaN if it
    /// could not be estimated (too short, constant signals).
    pub lag_s: f64,
    /// Quality of the lag fit: R² of the attitude regression (quadrotor), or the correlation of
    /// w_z with the course rate (RC car; weak, ~0.06–0.16, on the straight runs b and c). NaN
    /// with a NaN `lag_s`.
    pub lag_score: f64,
    pub report: LoadReport,
}

/// One recorded path: reference trajectory and all its IMUs.
#[derive(Debug, Clone)]
pub struct FlightPath {
    /// Dataset name, e.g. "ansfl-quadrotor", "morpinet-rccar" (used in GNSS seeds).
    pub dataset: String,
    pub platform: Platform,
    /// Path name relative to the dataset root with invisible marks stripped, e.g.
    /// "Horizontal/path_1", "Vertical/path_21", "StraightLine/path_2", "h" (RC-car mission).
    pub name: String,
    /// Recording session (for splits by session), where known: quadrotor from the set's guide
    /// file, the clock time plus the experiment tag where the guide gives one ("12.49",
    /// "13.05 second_exp"); None for StraightLine (no guide). RC car: the mission letter.
    pub session: Option<String>,
    pub trajectory: Trajectory,
    /// Reference samples, 10 Hz, NED metres about the first sample, reference clock.
    /// Quadrotor: GT.csv's rows, `t` = its `time` column, position = North/East/Down, attitude
    /// from roll/pitch/compass_heading (yaw wrapped to (−π, π]). RC car: `ned_<m>.npy`,
    /// t = row/10 s, no attitude; for a mission loaded from a `morpi_train` segment (a), only the
    /// rows that cover the IMU samples, time base of `ned_<m>` kept, positions re-zeroed.
    pub reference: Vec<RefSample>,
    pub imus: Vec<ImuStream>,
    /// Lag applied to every IMU of this path, seconds (common to all IMUs, DATA.md pitfall 9):
    /// the median of the IMUs' own estimates (0 with a warning if none could be made).
    pub lag_s: f64,
}

/// Which paths and IMUs to load. Empty lists mean "all".
#[derive(Debug, Clone, Default)]
pub struct Selection {
    /// Path names ("Horizontal/path_1"), bare names matched within any set ("path_1"), or whole
    /// sets ("Horizontal", "StraightLine", "Vertical"); RC-car missions by letter ("h"). Case
    /// and invisible marks are ignored. Every entry must match at least one path, else
    /// [`DatasetError::NothingSelected`] lists the entries that matched nothing.
    pub paths: Vec<String>,
    /// IMU numbers (the k of IMU_k). Paths with none of them are left out; if that leaves no
    /// path, [`DatasetError::NothingSelected`].
    pub imus: Vec<u32>,
}

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{file}: {source}")]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
    /// `row` is the 1-based data row: the header, where there is one, is not counted.
    #[error("{file}, data row {row} (1-based, header not counted), column {column}: {msg}")]
    Parse {
        file: PathBuf,
        row: usize,
        column: String,
        msg: String,
    },
    #[error("{file}: {msg}")]
    Format { file: PathBuf, msg: String },
    #[error("{dir}: not a dataset folder in a known layout ({msg})")]
    UnknownLayout { dir: PathBuf, msg: String },
    #[error("no path matched {0:?}")]
    NothingSelected(Vec<String>),
}

/// Detect the layout of `dir` (a dataset root such as `shared/data/ansfl-quadrotor`) and load the
/// selected paths, sorted by name.
///
/// * A quadrotor root (dataset "ansfl-quadrotor") has subfolders `Horizontal/`, `StraightLine/`
///   and/or `Vertical/` (invisible marks in folder names are ignored) holding `path_N/` folders with
///   `GT.csv` and `IMU_k.csv`.
/// * An RC-car root (dataset "morpinet-rccar") has `syncdata/rtk/ned_<m>.npy` and
///   `syncdata/imu/IMU_<m>_<k>.npy`.
///
/// Paths are sorted by set, then path number (natural order: path_2 before path_10), then name.
/// A non-empty `sel.paths` entry that matches no path, or an IMU selection that leaves no path with
/// an IMU, is [`DatasetError::NothingSelected`]; paths without any selected IMU are left out.
pub fn load_dir(dir: &Path, sel: &Selection) -> Result<Vec<FlightPath>, DatasetError> {
    let meta = std::fs::metadata(dir).map_err(|e| DatasetError::Io {
        file: dir.to_path_buf(),
        source: e,
    })?;
    if !meta.is_dir() {
        return Err(DatasetError::UnknownLayout {
            dir: dir.to_path_buf(),
            msg: "not a folder".into(),
        });
    }
    let out = if quadrotor::is_layout(dir)? {
        quadrotor::load(dir, sel)?
    } else if rccar::is_layout(dir) {
        rccar::load(dir, sel)?
    } else {
        return Err(DatasetError::UnknownLayout {
            dir: dir.to_path_buf(),
            msg: "expected Horizontal/, StraightLine/ or Vertical/ with path_N/ folders \
                  (ansfl-quadrotor), or syncdata/rtk/ and syncdata/imu/ (morpinet-rccar)"
                .into(),
        });
    };
    if out.is_empty() {
        let mut what = sel.paths.clone();
        what.extend(sel.imus.iter().map(|k| format!("IMU_{k}")));
        if what.is_empty() {
            what.push(format!("any path under {}", dir.display()));
        }
        return Err(DatasetError::NothingSelected(what));
    }
    Ok(out)
}

/// Remove the invisible marks that some folder names carry (U+200F RIGHT-TO-LEFT MARK, DATA.md
/// pitfall 1; also U+200E, U+200B and a BOM) and surrounding white space.
pub(crate) fn strip_invisible(s: &str) -> String {
    s.chars()
        .filter(|c| !matches!(c, '\u{200f}' | '\u{200e}' | '\u{200b}' | '\u{feff}'))
        .collect::<String>()
        .trim()
        .to_string()
}

/// One loadable path as seen by the selection.
#[derive(Debug, Clone)]
pub(crate) struct Candidate {
    /// Set folder ("Horizontal"), if the layout has sets.
    pub set: Option<String>,
    /// Name within the set ("path_1") or mission letter ("h").
    pub bare: String,
}

impl Candidate {
    pub fn full(&self) -> String {
        match &self.set {
            Some(s) => format!("{s}/{}", self.bare),
            None => self.bare.clone(),
        }
    }
}

/// The items (paths, missions) that `sel` selects, loaded in parallel in their listed order; one
/// that loads as None (nothing usable, logged by its loader) is left out. The loaders of every
/// layout share this.
pub(crate) fn load_selected<T: Sync>(
    items: &[T],
    candidate: impl Fn(&T) -> &Candidate,
    sel: &Selection,
    load_one: impl Fn(&T, &Selection) -> Result<Option<FlightPath>, DatasetError> + Sync,
) -> Result<Vec<FlightPath>, DatasetError> {
    use rayon::prelude::*;
    let cands: Vec<Candidate> = items.iter().map(|x| candidate(x).clone()).collect();
    let idx = select(&cands, sel)?;
    let loaded: Vec<Option<FlightPath>> = idx
        .par_iter()
        .map(|&i| load_one(&items[i], sel))
        .collect::<Result<_, _>>()?;
    Ok(loaded.into_iter().flatten().collect())
}

/// Natural-order key: the name with its trailing number parsed ("path_10" → ("path_", 10)).
pub(crate) fn natural_key(s: &str) -> (String, u64, String) {
    let digits: String = s.chars().rev().take_while(|c| c.is_ascii_digit()).collect();
    let num: String = digits.chars().rev().collect();
    let stem = s[..s.len() - num.len()].to_string();
    (stem, num.parse().unwrap_or(0), s.to_string())
}

/// Indices of the candidates that `sel.paths` selects (all when empty). Matching ignores case and
/// invisible marks; an entry matching nothing is an error listing every such entry.
pub(crate) fn select(cands: &[Candidate], sel: &Selection) -> Result<Vec<usize>, DatasetError> {
    if sel.paths.is_empty() {
        return Ok((0..cands.len()).collect());
    }
    let mut chosen = vec![false; cands.len()];
    let mut unmatched = vec![];
    for want in &sel.paths {
        let w = strip_invisible(want).trim_matches('/').to_lowercase();
        let mut hit = false;
        for (i, c) in cands.iter().enumerate() {
            let m = w == c.full().to_lowercase()
                || w == c.bare.to_lowercase()
                || c.set.as_ref().is_some_and(|s| w == s.to_lowercase());
            if m {
                chosen[i] = true;
                hit = true;
            }
        }
        if !hit {
            unmatched.push(want.clone());
        }
    }
    if !unmatched.is_empty() {
        return Err(DatasetError::NothingSelected(unmatched));
    }
    Ok((0..cands.len()).filter(|&i| chosen[i]).collect())
}

/// Median of the finite values (mean of the middle two for an even count).
pub(crate) fn median(xs: impl IntoIterator<Item = f64>) -> Option<f64> {
    let mut v: Vec<f64> = xs.into_iter().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// The path lag from the IMUs' `(lag, score)` estimates: the median of those scoring at least
/// `good`, or of all estimates if none does; None without any estimate.
pub(crate) fn path_lag(est: &[Option<(f64, f64)>], good: f64) -> Option<f64> {
    let strong = median(est.iter().flatten().filter(|e| e.1 >= good).map(|e| e.0));
    strong.or_else(|| median(est.iter().flatten().map(|e| e.0)))
}

/// Largest plausible specific force per axis, m/s² (16 g, the DOT's range).
pub(crate) const MAX_ACC_MPS2: f64 = 16.0 * 9.80665;
/// Largest plausible angular rate per axis, deg/s (the DOT's range).
pub(crate) const MAX_GYR_DPS: f64 = 2000.0;

/// One IMU after reading, cleaning and its own lag estimate: (id, file, rows, report, (lag, score)).
pub(crate) type ImuStage<const N: usize> = (
    u32,
    PathBuf,
    resample::Cleaned<N>,
    LoadReport,
    Option<(f64, f64)>,
);

pub(crate) fn io_err(file: &Path, e: std::io::Error) -> DatasetError {
    DatasetError::Io {
        file: file.to_path_buf(),
        source: e,
    }
}

/// Reference position at time t by linear interpolation (None outside the reference span).
pub fn interpolate_reference(reference: &[RefSample], t: f64) -> Option<Vec3> {
    let first = reference.first()?;
    let last = reference.last()?;
    if t < first.t - 1e-9 || t > last.t + 1e-9 {
        return None;
    }
    let i = reference.partition_point(|r| r.t <= t);
    if i == 0 {
        return Some(first.p_n);
    }
    if i >= reference.len() {
        return Some(last.p_n);
    }
    let (a, b) = (&reference[i - 1], &reference[i]);
    let w = if b.t > a.t {
        (t - a.t) / (b.t - a.t)
    } else {
        0.0
    };
    Some(a.p_n + (b.p_n - a.p_n) * w)
}
