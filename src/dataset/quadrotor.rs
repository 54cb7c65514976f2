//! Loader for the `ansfl-quadrotor` layout (CSV): `<set>/path_N/{GT.csv, IMU_k.csv}`.
//!
//! Handles DATA.md §1's pitfalls: invisible marks in folder names (1), spaces in header names (2),
//! position from North/East/Down (3, 4), hand-filled repeated-time rows (5), unfilled gaps (6),
//! the 32-bit µs time wrap (7), the per-path lag (9). CR-only line endings (8) are accepted by the
//! CSV reader. Derived files (`IMU_avg.csv`, …) are ignored: only `IMU_<number>.csv` is an IMU.

use super::align::lag_from_attitude;
use super::resample::{check_gaps, clean, resample, unwrap_in_place, Cleaned};
use super::{
    io_err, load_selected, natural_key, path_lag, strip_invisible, Candidate, DatasetError,
    FlightPath, ImuStage, ImuStream, LoadReport, Platform, Selection, Trajectory, IMU_RATE_HZ,
    MAX_ACC_MPS2, MAX_GYR_DPS,
};
use crate::frames::{wrap_pi, Euler, RefSample, Vec3};
use rayon::prelude::*;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub(super) const DATASET: &str = "ansfl-quadrotor";

const SETS: [(&str, Trajectory); 3] = [
    ("Horizontal", Trajectory::Pts),
    ("StraightLine", Trajectory::StraightLine),
    ("Vertical", Trajectory::VerticalPts),
];

/// Header names of GT.csv that are read (matched without spaces, case and unit suffix).
const GT_COLS: [&str; 7] = [
    "time",
    "compass_heading",
    "pitch",
    "roll",
    "North",
    "East",
    "Down",
];
/// Header names of IMU_k.csv that are read.
const IMU_COLS: [&str; 10] = [
    "time", "Euler_X", "Euler_Y", "Euler_Z", "Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z",
];

/// Cleaned IMU channels: f_b (FRD, m/s²) 0..3, w_b (FRD, rad/s) 3..6, DOT roll (deg), DOT pitch
/// in the aerospace sense (−Euler_Y, deg), DOT yaw clockwise (−Euler_Z, rad, unwrapped).
const NCH: usize = 9;
/// Attitude-fit R² under which the lag estimate is reported as weak (DATA.md: 0.98–1.0 in
/// almost all files).
const WEAK_R2: f64 = 0.9;

struct PathEntry {
    cand: Candidate,
    trajectory: Trajectory,
    dir: PathBuf,
    session: Option<String>,
}

fn read_dir_sorted(dir: &Path) -> Result<Vec<(String, PathBuf, bool)>, DatasetError> {
    let rd = std::fs::read_dir(dir).map_err(|e| io_err(dir, e))?;
    let mut out = vec![];
    for ent in rd {
        let ent = ent.map_err(|e| io_err(dir, e))?;
        let p = ent.path();
        let name = strip_invisible(&ent.file_name().to_string_lossy());
        out.push((name, p.clone(), p.is_dir()));
    }
    out.sort_by_key(|a| natural_key(&a.0));
    Ok(out)
}

fn is_path_dir_name(name: &str) -> bool {
    name.to_lowercase().starts_with("path_")
}

/// The set folders of `dir` that exist, in the order of [`SETS`].
fn set_dirs(dir: &Path) -> Result<Vec<(&'static str, Trajectory, PathBuf)>, DatasetError> {
    let entries = read_dir_sorted(dir)?;
    let mut out = vec![];
    for (set, traj) in SETS {
        for (name, p, is_dir) in &entries {
            if *is_dir && name.eq_ignore_ascii_case(set) {
                out.push((set, traj, p.clone()));
            }
        }
    }
    Ok(out)
}

/// A quadrotor root: at least one set folder holding at least one `path_*` folder.
pub(super) fn is_layout(dir: &Path) -> Result<bool, DatasetError> {
    for (_, _, d) in set_dirs(dir)? {
        if read_dir_sorted(&d)?
            .iter()
            .any(|(n, _, is_dir)| *is_dir && is_path_dir_name(n))
        {
            return Ok(true);
        }
    }
    Ok(false)
}

/// Parse a session guide ("path 8 - path 15 are from 12.49", "path 1 - is from 12.23",
/// "path 15 - path 22 are from 13.05       second_exp") into path number → session. The session
/// is the clock time, followed by the experiment tag where one is given ("13.05 second_exp").
/// Lines without "from" (e.g. the durations table) are ignored.
pub(crate) fn parse_guide(text: &str) -> HashMap<u64, String> {
    let mut map = HashMap::new();
    for line in text.lines() {
        // ASCII lower-casing keeps byte offsets, so `pos` indexes `line` too.
        let lower = line.to_ascii_lowercase();
        let Some(pos) = lower.find(" from ") else {
            continue;
        };
        let (Some(left), Some(right)) = (lower.get(..pos), line.get(pos + 6..)) else {
            continue;
        };
        let toks: Vec<&str> = left
            .split(|c: char| !c.is_alphanumeric())
            .filter(|t| !t.is_empty())
            .collect();
        let nums: Vec<u64> = toks
            .windows(2)
            .filter(|w| w[0] == "path")
            .filter_map(|w| w[1].parse().ok())
            .collect();
        let mut rt = right.split_whitespace();
        let Some(time) = rt.next() else { continue };
        let tag: Vec<&str> = rt.collect();
        let session = if tag.is_empty() {
            time.to_string()
        } else {
            format!("{time} {}", tag.join(" "))
        };
        let (a, b) = match nums.as_slice() {
            [a] => (*a, *a),
            [a, b, ..] => (*a.min(b), *a.max(b)),
            [] => continue,
        };
        for n in a..=b {
            map.insert(n, session.clone());
        }
    }
    map
}

fn read_guides(set_dir: &Path) -> Result<HashMap<u64, String>, DatasetError> {
    let mut map = HashMap::new();
    for (name, p, is_dir) in read_dir_sorted(set_dir)? {
        let l = name.to_lowercase();
        if !is_dir && l.starts_with("guide") && l.ends_with(".txt") {
            let bytes = std::fs::read(&p).map_err(|e| io_err(&p, e))?;
            map.extend(parse_guide(&String::from_utf8_lossy(&bytes)));
        }
    }
    Ok(map)
}

fn list_paths(dir: &Path) -> Result<Vec<PathEntry>, DatasetError> {
    let mut out = vec![];
    for (set, trajectory, set_dir) in set_dirs(dir)? {
        let guide = read_guides(&set_dir)?;
        for (name, p, is_dir) in read_dir_sorted(&set_dir)? {
            if !is_dir || !is_path_dir_name(&name) {
                continue;
            }
            let num: Option<u64> = name.get(5..).and_then(|s| s.parse().ok());
            let session = num.and_then(|n| guide.get(&n).cloned());
            out.push(PathEntry {
                cand: Candidate {
                    set: Some(set.to_string()),
                    bare: name,
                },
                trajectory,
                dir: p,
                session,
            });
        }
    }
    Ok(out)
}

pub(super) fn load(dir: &Path, sel: &Selection) -> Result<Vec<FlightPath>, DatasetError> {
    load_selected(&list_paths(dir)?, |x| &x.cand, sel, load_path)
}

/// Normalised header name: no white space or invisible marks, lower case, unit suffix "(…)" cut.
fn norm_header(h: &str) -> String {
    let s: String = strip_invisible(h)
        .chars()
        .filter(|c| !c.is_whitespace())
        .collect();
    let s = s.to_lowercase();
    match s.find('(') {
        Some(i) => s[..i].to_string(),
        None => s,
    }
}

/// Read the columns `want` (by header name) of a CSV file as numbers. Fields that do not parse
/// are an error naming file, data row and column; "nan"/"inf" parse (the caller decides).
fn read_csv<const K: usize>(file: &Path, want: &[&str; K]) -> Result<Vec<[f64; K]>, DatasetError> {
    let f = std::fs::File::open(file).map_err(|e| io_err(file, e))?;
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .from_reader(std::io::BufReader::with_capacity(1 << 16, f));
    let csv_err = |e: csv::Error, row: usize| -> DatasetError {
        if e.is_io_error() {
            if let csv::ErrorKind::Io(io) = e.into_kind() {
                return io_err(file, io);
            }
            return DatasetError::Format {
                file: file.to_path_buf(),
                msg: "I/O error".into(),
            };
        }
        DatasetError::Parse {
            file: file.to_path_buf(),
            row,
            column: "-".into(),
            msg: e.to_string(),
        }
    };
    let headers = rdr.byte_headers().map_err(|e| csv_err(e, 0))?.clone();
    let names: Vec<String> = headers
        .iter()
        .map(|h| norm_header(&String::from_utf8_lossy(h)))
        .collect();
    let mut idx = [0usize; K];
    for (k, w) in want.iter().enumerate() {
        let nw = norm_header(w);
        idx[k] = names
            .iter()
            .position(|n| *n == nw)
            .ok_or_else(|| DatasetError::Format {
                file: file.to_path_buf(),
                msg: format!(
                    "no column {w:?} in the header ({})",
                    String::from_utf8_lossy(headers.as_slice())
                ),
            })?;
    }
    let mut out = Vec::with_capacity(8192);
    let mut rec = csv::ByteRecord::new();
    let mut row = 0usize;
    loop {
        match rdr.read_byte_record(&mut rec) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => return Err(csv_err(e, row + 1)),
        }
        row += 1;
        let mut vals = [0.0; K];
        for k in 0..K {
            let perr = |msg: String| DatasetError::Parse {
                file: file.to_path_buf(),
                row,
                column: want[k].to_string(),
                msg,
            };
            let field = rec
                .get(idx[k])
                .ok_or_else(|| perr(format!("missing field (the row has {} fields)", rec.len())))?;
            let text = std::str::from_utf8(field)
                .map_err(|_| perr("not UTF-8".into()))?
                .trim();
            vals[k] = text
                .parse::<f64>()
                .map_err(|_| perr(format!("not a number: {text:?}")))?;
        }
        out.push(vals);
    }
    Ok(out)
}

struct Gt {
    file: PathBuf,
    t: Vec<f64>,
    roll: Vec<f64>,
    pitch: Vec<f64>,
    reference: Vec<RefSample>,
}

fn find_file(dir: &Path, want: &str) -> Result<PathBuf, DatasetError> {
    for (name, p, is_dir) in read_dir_sorted(dir)? {
        if !is_dir && name.eq_ignore_ascii_case(want) {
            return Ok(p);
        }
    }
    let p = dir.join(want);
    Err(io_err(
        &p,
        std::io::Error::new(std::io::ErrorKind::NotFound, "file not found"),
    ))
}

fn read_gt(dir: &Path) -> Result<Gt, DatasetError> {
    let file = find_file(dir, "GT.csv")?;
    let rows = read_csv(&file, &GT_COLS)?;
    if rows.len() < 2 {
        return Err(DatasetError::Format {
            file,
            msg: format!("{} data row(s); need 2", rows.len()),
        });
    }
    let mut gt = Gt {
        file: file.clone(),
        t: vec![],
        roll: vec![],
        pitch: vec![],
        reference: vec![],
    };
    for (i, r) in rows.iter().enumerate() {
        if let Some(k) = r.iter().position(|x| !x.is_finite()) {
            return Err(DatasetError::Parse {
                file,
                row: i + 1,
                column: GT_COLS[k].into(),
                msg: format!("not a finite number ({})", r[k]),
            });
        }
        let [t, heading, pitch, roll, n, e, d] = *r;
        if let Some(&tl) = gt.t.last() {
            if !(t > tl) {
                return Err(DatasetError::Parse {
                    file,
                    row: i + 1,
                    column: "time".into(),
                    msg: format!("time {t} does not increase (previous row: {tl})"),
                });
            }
        }
        gt.t.push(t);
        gt.roll.push(roll);
        gt.pitch.push(pitch);
        gt.reference.push(RefSample {
            t,
            p_n: Vec3::new(n, e, d),
            att: Some(Euler {
                roll: roll.to_radians(),
                pitch: pitch.to_radians(),
                yaw: wrap_pi(heading.to_radians()),
            }),
        });
    }
    Ok(gt)
}

fn is_bad(v: &[f64; NCH]) -> bool {
    let gmax = MAX_GYR_DPS.to_radians();
    v[0..3].iter().any(|a| a.abs() > MAX_ACC_MPS2)
        || v[3..6].iter().any(|w| w.abs() > gmax)
        || v[6].abs() > 360.0
        || v[7].abs() > 360.0
        || v[8].abs() > 2.0 * std::f64::consts::TAU
}

/// Read, convert (FLU → FRD, deg/s → rad/s) and clean one IMU file.
pub(crate) fn read_imu(file: &Path) -> Result<(Cleaned<NCH>, LoadReport), DatasetError> {
    let rows = read_csv(file, &IMU_COLS)?;
    let mut report = LoadReport::default();
    let conv = rows.into_iter().map(|r| {
        let [t, ex, ey, ez, ax, ay, az, gx, gy, gz] = r;
        (
            t,
            [
                ax,
                -ay,
                -az,
                gx.to_radians(),
                -gy.to_radians(),
                -gz.to_radians(),
                ex,
                -ey,
                -ez.to_radians(),
            ],
        )
    });
    let mut c = clean(conv, is_bad, &mut report);
    let mut yaw: Vec<f64> = c.v.iter().map(|v| v[8]).collect();
    unwrap_in_place(&mut yaw);
    for (v, y) in c.v.iter_mut().zip(yaw) {
        v[8] = y;
    }
    check_gaps(file, &c, &mut report)?;
    warn_repairs(file, &report);
    Ok((c, report))
}

pub(crate) fn warn_repairs(file: &Path, r: &LoadReport) {
    if r.repeated_time_rows + r.backward_time_rows + r.time_wraps + r.bad_value_rows > 0 {
        tracing::warn!(
            file = %file.display(),
            repeated_time_rows = r.repeated_time_rows,
            backward_time_rows = r.backward_time_rows,
            time_wraps = r.time_wraps,
            bad_value_rows = r.bad_value_rows,
            "IMU rows repaired or dropped"
        );
    }
}

fn imu_files(dir: &Path, sel: &Selection) -> Result<(Vec<(u32, PathBuf)>, usize), DatasetError> {
    let mut all = vec![];
    for (name, p, is_dir) in read_dir_sorted(dir)? {
        if is_dir {
            continue;
        }
        let l = name.to_lowercase();
        if let Some(mid) = l.strip_prefix("imu_").and_then(|s| s.strip_suffix(".csv")) {
            if let Ok(k) = mid.parse::<u32>() {
                all.push((k, p));
            }
        }
    }
    all.sort_by_key(|(k, _)| *k);
    let n_all = all.len();
    all.retain(|(k, _)| sel.imus.is_empty() || sel.imus.contains(k));
    Ok((all, n_all))
}

fn load_path(pe: &PathEntry, sel: &Selection) -> Result<Option<FlightPath>, DatasetError> {
    let (files, n_all) = imu_files(&pe.dir, sel)?;
    if n_all == 0 {
        return Err(DatasetError::Format {
            file: pe.dir.clone(),
            msg: "no IMU_<k>.csv file in this path folder".into(),
        });
    }
    if files.is_empty() {
        return Ok(None);
    }
    let gt = read_gt(&pe.dir)?;
    let stage1: Vec<ImuStage<NCH>> = files
        .par_iter()
        .map(|(k, f)| {
            let (c, rep) = read_imu(f)?;
            let roll: Vec<f64> = c.v.iter().map(|v| v[6]).collect();
            let pitch: Vec<f64> = c.v.iter().map(|v| v[7]).collect();
            let lag = lag_from_attitude(&gt.t, &gt.roll, &gt.pitch, &c.t, &roll, &pitch);
            Ok((*k, f.clone(), c, rep, lag))
        })
        .collect::<Result<_, DatasetError>>()?;
    let est: Vec<Option<(f64, f64)>> = stage1.iter().map(|s| s.4).collect();
    let lag_s = match path_lag(&est, WEAK_R2) {
        Some(l) => l,
        None => {
            tracing::warn!(path = %pe.dir.display(), gt = %gt.file.display(),
                "no IMU of this path gave a lag estimate; using 0");
            0.0
        }
    };
    let imus = stage1
        .into_iter()
        .map(|(id, file, c, mut report, lag)| {
            let g = resample(&c.t, &c.v, lag_s, IMU_RATE_HZ);
            report.interpolated_samples = g.filled;
            let samples = g.imu_samples();
            let ahrs_yaw = Some(g.v.iter().map(|v| v[8]).collect());
            let (own, score) = lag.unwrap_or((f64::NAN, f64::NAN));
            if !(score >= WEAK_R2) {
                tracing::warn!(file = %file.display(), lag_s = own, r2 = score,
                    "weak attitude fit for the lag estimate");
            }
            ImuStream {
                id,
                file,
                samples,
                ahrs_yaw,
                lag_s: own,
                lag_score: score,
                report,
            }
        })
        .collect();
    Ok(Some(FlightPath {
        dataset: DATASET.to_string(),
        platform: Platform::Quadrotor,
        name: pe.cand.full(),
        session: pe.session.clone(),
        trajectory: pe.trajectory,
        reference: gt.reference,
        imus,
        lag_s,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn guides_parse() {
        let h = "path 1 - is from 12.23\npath 2 - path 7 are from 12.25\n\n\ntime:\npath 4 :41    this is the test\npath 8 - path 15 are from 12.49\n";
        let m = parse_guide(h);
        assert_eq!(m.get(&1).map(String::as_str), Some("12.23"));
        assert_eq!(m.get(&7).map(String::as_str), Some("12.25"));
        assert_eq!(m.get(&4).map(String::as_str), Some("12.25"));
        assert_eq!(m.get(&12).map(String::as_str), Some("12.49"));
        assert_eq!(m.get(&16), None);
        let v = "path 1 - path 7 are from 13.05        first_exp\npath 8  -  is from 13.17                     first_exp\n\npath 15 - path 22 are from 13.05       second_exp\n";
        let m = parse_guide(v);
        assert_eq!(m.get(&8).map(String::as_str), Some("13.17 first_exp"));
        assert_eq!(m.get(&3).map(String::as_str), Some("13.05 first_exp"));
        assert_eq!(m.get(&20).map(String::as_str), Some("13.05 second_exp"));
    }

    #[test]
    fn header_names_normalise() {
        assert_eq!(norm_header(" compass_heading(degrees)"), "compass_heading");
        assert_eq!(norm_header("\u{feff}time"), "time");
        assert_eq!(norm_header("North"), "north");
    }
}
