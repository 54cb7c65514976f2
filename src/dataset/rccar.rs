//! Loader for the `morpinet-rccar` layout (.npy): `syncdata/imu/IMU_<m>_<k>.npy` (12·n × 6:
//! f_x, f_y, f_z in m/s², w_x, w_y, w_z in deg/s, body FRD) and `syncdata/rtk/ned_<m>.npy`
//! (n × 3: North, East, Down in m). IMU row j ↔ t = j/120 s, RTK row i ↔ t = i/10 s.
//!
//! Handles DATA.md §2's pitfalls: Fortran-ordered arrays (1), the per-mission lag (3). A mission
//! with RTK but no `syncdata/imu` files whose only IMU data is the segment
//! `syncdata/morpi_train/imu/IMU_<m>.npy` (mission a) is loaded from that segment as IMU 1: its
//! start row is found by locating `morpi_train/rtk/ned_<m>.npy` (an exact slice of `ned_<m>`, not
//! re-zeroed) in `ned_<m>`, so the IMU keeps the time base of `ned_<m>`. The other `morpi_train`
//! files duplicate `syncdata/imu` data and are ignored.

use super::align::lag_from_course_rate;
use super::resample::{check_gaps, clean, resample};
use super::{
    io_err, load_selected, natural_key, path_lag, strip_invisible, Candidate, DatasetError,
    FlightPath, ImuStage, ImuStream, LoadReport, Platform, Selection, Trajectory, IMU_RATE_HZ,
    MAX_ACC_MPS2, MAX_GYR_DPS,
};
use crate::frames::{RefSample, Vec3};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub(super) const DATASET: &str = "morpinet-rccar";
/// RTK rate, Hz.
pub(super) const RTK_RATE_HZ: f64 = 10.0;
/// Course-rate correlation under which the lag estimate is reported as weak (b, c: ~0.1).
const WEAK_R: f64 = 0.5;
/// IMU rows per RTK row.
const IMU_PER_RTK: usize = 12;

pub(super) fn is_layout(dir: &Path) -> bool {
    dir.join("syncdata").join("rtk").is_dir()
}

/// Read a 2-D `f8` .npy array with `cols` columns, honouring `fortran_order`; returns the rows.
pub(crate) fn read_npy_2d(file: &Path, cols: usize) -> Result<Vec<Vec<f64>>, DatasetError> {
    let fmt = |msg: String| DatasetError::Format {
        file: file.to_path_buf(),
        msg,
    };
    let f = std::fs::File::open(file).map_err(|e| io_err(file, e))?;
    let file_len = f.metadata().map_err(|e| io_err(file, e))?.len();
    let npy = npyz::NpyFile::new(std::io::BufReader::with_capacity(1 << 16, f))
        .map_err(|e| fmt(format!("not a readable .npy file: {e}")))?;
    let shape = npy.shape().to_vec();
    if shape.len() != 2 || shape[1] != cols as u64 {
        return Err(fmt(format!("shape {shape:?}; expected (rows, {cols})")));
    }
    let strides = npy.strides().to_vec();
    let dtype = format!("{:?}", npy.dtype());
    // The header's shape must fit in the file (f8: 8 bytes a value) before anything is allocated.
    if shape[0] > file_len / (8 * cols as u64) {
        return Err(fmt(format!(
            "header says {} rows; the file is only {file_len} bytes",
            shape[0]
        )));
    }
    let n = usize::try_from(shape[0]).map_err(|_| fmt("too many rows".into()))?;
    let data: Vec<f64> = npy.into_vec::<f64>().map_err(|e| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            fmt(format!(
                "truncated: fewer values than the header's shape {shape:?}"
            ))
        } else {
            fmt(format!("cannot read the data as f64 (dtype {dtype}): {e}"))
        }
    })?;
    if data.len() != n * cols || strides.len() != 2 {
        return Err(fmt(format!("{} values for shape {shape:?}", data.len())));
    }
    let (s0, s1) = (strides[0] as usize, strides[1] as usize);
    let mut rows = Vec::with_capacity(n);
    for i in 0..n {
        let mut r = Vec::with_capacity(cols);
        for j in 0..cols {
            let k = i * s0 + j * s1;
            r.push(
                *data
                    .get(k)
                    .ok_or_else(|| fmt(format!("index {k} out of range")))?,
            );
        }
        rows.push(r);
    }
    Ok(rows)
}

struct Mission {
    cand: Candidate,
    rtk: PathBuf,
    /// (IMU number, file)
    imus: Vec<(u32, PathBuf)>,
    /// For a mission loaded from a morpi_train segment: (slice of the RTK file).
    segment_rtk: Option<PathBuf>,
}

fn list_files(dir: &Path) -> Result<Vec<(String, PathBuf)>, DatasetError> {
    if !dir.is_dir() {
        return Ok(vec![]);
    }
    let mut out = vec![];
    for ent in std::fs::read_dir(dir).map_err(|e| io_err(dir, e))? {
        let ent = ent.map_err(|e| io_err(dir, e))?;
        if ent.path().is_file() {
            out.push((
                strip_invisible(&ent.file_name().to_string_lossy()),
                ent.path(),
            ));
        }
    }
    out.sort();
    Ok(out)
}

fn list_missions(dir: &Path) -> Result<Vec<Mission>, DatasetError> {
    let sync = dir.join("syncdata");
    let mut rtk: BTreeMap<String, PathBuf> = BTreeMap::new();
    for (name, p) in list_files(&sync.join("rtk"))? {
        if let Some(m) = name
            .strip_prefix("ned_")
            .and_then(|s| s.strip_suffix(".npy"))
        {
            rtk.insert(m.to_string(), p);
        }
    }
    let mut imus: BTreeMap<String, Vec<(u32, PathBuf)>> = BTreeMap::new();
    for (name, p) in list_files(&sync.join("imu"))? {
        let Some(stem) = name
            .strip_prefix("IMU_")
            .and_then(|s| s.strip_suffix(".npy"))
        else {
            continue;
        };
        let Some((m, k)) = stem.rsplit_once('_') else {
            continue;
        };
        let Ok(k) = k.parse::<u32>() else { continue };
        imus.entry(m.to_string()).or_default().push((k, p));
    }
    let mut out = vec![];
    for (m, mut files) in imus {
        let Some(r) = rtk.get(&m) else {
            let want = sync.join("rtk").join(format!("ned_{m}.npy"));
            return Err(io_err(
                &want,
                std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    format!("RTK file missing for {}", files[0].1.display()),
                ),
            ));
        };
        files.sort_by_key(|(k, _)| *k);
        out.push(Mission {
            cand: Candidate {
                set: None,
                bare: m.clone(),
            },
            rtk: r.clone(),
            imus: files,
            segment_rtk: None,
        });
    }
    // Missions with RTK but no synced IMU: use a morpi_train segment where there is one.
    let train = sync.join("morpi_train");
    for (m, r) in &rtk {
        if out.iter().any(|x| &x.cand.bare == m) {
            continue;
        }
        let imu = train.join("imu").join(format!("IMU_{m}.npy"));
        let seg = train.join("rtk").join(format!("ned_{m}.npy"));
        if imu.is_file() && seg.is_file() {
            out.push(Mission {
                cand: Candidate {
                    set: None,
                    bare: m.clone(),
                },
                rtk: r.clone(),
                imus: vec![(1, imu)],
                segment_rtk: Some(seg),
            });
        } else {
            tracing::debug!(mission = %m, "RTK without IMU data: not loaded");
        }
    }
    out.sort_by_key(|a| natural_key(&a.cand.bare));
    Ok(out)
}

pub(super) fn load(dir: &Path, sel: &Selection) -> Result<Vec<FlightPath>, DatasetError> {
    load_selected(&list_missions(dir)?, |x| &x.cand, sel, load_mission)
}

fn read_ned(file: &Path) -> Result<Vec<[f64; 3]>, DatasetError> {
    let rows = read_npy_2d(file, 3)?;
    let mut out = Vec::with_capacity(rows.len());
    for (i, r) in rows.iter().enumerate() {
        if let Some(j) = r.iter().position(|x| !x.is_finite()) {
            return Err(DatasetError::Parse {
                file: file.to_path_buf(),
                row: i + 1,
                column: ["North", "East", "Down"][j].into(),
                msg: format!("not a finite number ({})", r[j]),
            });
        }
        out.push([r[0], r[1], r[2]]);
    }
    if out.len() < 3 {
        return Err(DatasetError::Format {
            file: file.to_path_buf(),
            msg: format!("{} rows; need at least 3", out.len()),
        });
    }
    Ok(out)
}

/// Row of `full` at which `part` starts as an exact slice.
fn find_slice(full: &[[f64; 3]], part: &[[f64; 3]]) -> Option<usize> {
    if part.is_empty() || part.len() > full.len() {
        return None;
    }
    (0..=full.len() - part.len()).find(|&i| full[i..i + part.len()] == *part)
}

fn is_bad(v: &[f64; 6]) -> bool {
    let gmax = MAX_GYR_DPS.to_radians();
    v[0..3].iter().any(|a| a.abs() > MAX_ACC_MPS2) || v[3..6].iter().any(|w| w.abs() > gmax)
}

fn load_mission(m: &Mission, sel: &Selection) -> Result<Option<FlightPath>, DatasetError> {
    let files: Vec<&(u32, PathBuf)> = m
        .imus
        .iter()
        .filter(|(k, _)| sel.imus.is_empty() || sel.imus.contains(k))
        .collect();
    if files.is_empty() {
        return Ok(None);
    }
    let ned = read_ned(&m.rtk)?;
    // Time base: RTK row i ↔ i/10 s; first IMU row ↔ RTK row `row0`.
    let (row0, n_rtk_cover, rtk_for_rows) = match &m.segment_rtk {
        None => (0usize, ned.len(), m.rtk.clone()),
        Some(seg) => {
            let part = read_ned(seg)?;
            let i0 = find_slice(&ned, &part).ok_or_else(|| DatasetError::Format {
                file: seg.clone(),
                msg: format!("is not an exact slice of {}", m.rtk.display()),
            })?;
            (i0, part.len(), seg.clone())
        }
    };
    let ref_t: Vec<f64> = (0..ned.len()).map(|i| i as f64 / RTK_RATE_HZ).collect();
    let ref_n: Vec<f64> = ned.iter().map(|r| r[0]).collect();
    let ref_e: Vec<f64> = ned.iter().map(|r| r[1]).collect();

    let stage1: Vec<ImuStage<6>> = files
        .par_iter()
        .map(|(k, f)| {
            let rows = read_npy_2d(f, 6)?;
            let want = IMU_PER_RTK * n_rtk_cover;
            if rows.len() != want {
                return Err(DatasetError::Format {
                    file: f.clone(),
                    msg: format!(
                        "{} rows, expected {IMU_PER_RTK} × {n_rtk_cover} = {want} (12 per row of {})",
                        rows.len(),
                        rtk_for_rows.display()
                    ),
                });
            }
            let j0 = IMU_PER_RTK * row0;
            let mut report = LoadReport::default();
            let conv = rows.iter().enumerate().map(|(j, r)| {
                (
                    (j0 + j) as f64 / IMU_RATE_HZ,
                    [r[0], r[1], r[2], r[3].to_radians(), r[4].to_radians(), r[5].to_radians()],
                )
            });
            let c = clean(conv, is_bad, &mut report);
            check_gaps(f, &c, &mut report)?;
            super::quadrotor::warn_repairs(f, &report);
            let wz: Vec<f64> = c.v.iter().map(|v| v[5]).collect();
            let lag = lag_from_course_rate(&ref_t, &ref_n, &ref_e, &c.t, &wz);
            Ok((*k, f.clone(), c, report, lag))
        })
        .collect::<Result<_, DatasetError>>()?;
    let est: Vec<Option<(f64, f64)>> = stage1.iter().map(|s| s.4).collect();
    let lag_s = match path_lag(&est, WEAK_R) {
        Some(l) => l,
        None => {
            tracing::warn!(mission = %m.cand.bare, "no IMU gave a lag estimate; using 0");
            0.0
        }
    };
    let mut span = (f64::INFINITY, f64::NEG_INFINITY);
    let imus: Vec<ImuStream> = stage1
        .into_iter()
        .map(|(id, file, c, mut report, lag)| {
            let g = resample(&c.t, &c.v, lag_s, IMU_RATE_HZ);
            report.interpolated_samples = g.filled;
            if let (Some(a), Some(b)) = (g.t.first(), g.t.last()) {
                span = (span.0.min(*a), span.1.max(*b));
            }
            let samples = g.imu_samples();
            let (own, score) = lag.unwrap_or((f64::NAN, f64::NAN));
            if !(score >= WEAK_R) {
                tracing::warn!(file = %file.display(), lag_s = own, r = score,
                    "weak course-rate correlation for the lag estimate");
            }
            ImuStream {
                id,
                file,
                samples,
                ahrs_yaw: None,
                lag_s: own,
                lag_score: score,
                report,
            }
        })
        .collect();
    // A segment covers only part of the RTK: keep the reference rows that cover the IMU samples
    // (time base unchanged), positions re-zeroed at the first kept row.
    let (i_lo, i_hi) = match &m.segment_rtk {
        None => (0, ned.len() - 1),
        Some(_) if span.0.is_finite() => {
            let lo = (span.0 * RTK_RATE_HZ + 1e-9).floor().max(0.0) as usize;
            let hi = ((span.1 * RTK_RATE_HZ - 1e-9).ceil().max(0.0) as usize).min(ned.len() - 1);
            (lo.min(hi), hi)
        }
        Some(_) => (row0, (row0 + n_rtk_cover).min(ned.len()) - 1),
    };
    let p0 = if m.segment_rtk.is_some() {
        ned[i_lo]
    } else {
        [0.0; 3]
    };
    let reference = (i_lo..=i_hi)
        .map(|i| RefSample {
            t: ref_t[i],
            p_n: Vec3::new(ned[i][0] - p0[0], ned[i][1] - p0[1], ned[i][2] - p0[2]),
            att: None,
        })
        .collect();
    let straight = matches!(m.cand.bare.as_str(), "b" | "c");
    Ok(Some(FlightPath {
        dataset: DATASET.to_string(),
        platform: Platform::RcCar,
        name: m.cand.bare.clone(),
        session: Some(m.cand.bare.clone()),
        trajectory: if straight {
            Trajectory::StraightLine
        } else {
            Trajectory::Pts
        },
        reference,
        imus,
        lag_s,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slice_is_found() {
        let full: Vec<[f64; 3]> = (0..50).map(|i| [i as f64, 2.0 * i as f64, 0.0]).collect();
        assert_eq!(find_slice(&full, &full[17..30]), Some(17));
        assert_eq!(find_slice(&full, &[[0.5, 0.0, 0.0]]), None);
        assert_eq!(find_slice(&full[..3], &full[..10]), None);
    }
}
