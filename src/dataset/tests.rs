//! Tests of the loaders on small synthetic datasets written into a temporary folder, one per
//! pitfall of DATA.md: each fixture has a known truth (lag, counts, values) to compare against.

use super::*;
use crate::frames::Vec3;
use std::f64::consts::PI;
use std::fmt::Write as _;
use std::fs;

const GT_HEADER: &str = "time,distance(meters),speed(m/s), compass_heading(degrees), pitch(degrees), roll(degrees),height_above_takeoff(meters),North,East,Down";
const IMU_HEADER: &str = "time,Euler_X,Euler_Y,Euler_Z,Acc_X,Acc_Y,Acc_Z,Gyr_X,Gyr_Y,Gyr_Z";
const RLM2: &str = "\u{200f}\u{200f}";
const LAG: f64 = 0.37;
const DUR: f64 = 20.0;

fn roll(t: f64) -> f64 {
    8.0 * (0.9 * t).sin() + 3.0 * (2.3 * t + 1.0).sin()
}
fn pitch(t: f64) -> f64 {
    -6.0 + 7.0 * (0.7 * t + 0.5).sin() + 2.0 * (1.7 * t).cos()
}
fn heading(t: f64) -> f64 {
    (350.0 + 30.0 * (0.3 * t).sin()).rem_euclid(360.0)
}
/// DOT yaw (CCW, degrees, wrapped to ±180), sweeping through the ±180 seam.
fn euler_z(t: f64) -> f64 {
    (100.0 + 40.0 * t + 180.0).rem_euclid(360.0) - 180.0
}
fn acc(t: f64) -> [f64; 3] {
    [
        0.1 + 0.3 * (1.1 * t).sin(),
        0.2 + 0.5 * (2.0 * t).sin(),
        9.81 + 0.2 * (0.5 * t).cos(),
    ]
}
fn gyr(t: f64) -> [f64; 3] {
    [
        5.0 * t.sin(),
        10.0 + 3.0 * (0.8 * t).cos(),
        30.0 * (0.4 * t).sin(),
    ]
}

/// GT.csv of a `DUR`-second path, as the DJI log writes it (note the spaces in the header).
fn gt_csv() -> String {
    let mut s = format!("{GT_HEADER}\n");
    let n = (DUR * 10.0).round() as usize;
    for i in 0..=n {
        let t = i as f64 * 0.1;
        let (no, ea, dn) = (
            0.5 * t,
            -0.2 * t + (0.4 * t).sin() - 0.0,
            -(0.3 * t).sin() * 0.1,
        );
        let d0 = if i == 0 { 0.0 } else { dn };
        writeln!(
            s,
            "{t},{},{},{},{},{},{},{no},{ea},{d0}",
            100.0 + t, // distance from home: must not be used
            0.5,
            heading(t),
            pitch(t),
            roll(t),
            17.0 - dn
        )
        .unwrap();
    }
    s
}

/// IMU rows (as text fields) of a DOT late by `LAG` against GT, step 0.008333 s as the DOT's.
fn imu_rows() -> Vec<Vec<String>> {
    let n = 12 * (DUR * 10.0).round() as usize;
    (0..=n)
        .map(|j| {
            let t = j as f64 * 0.008333;
            let u = t - LAG; // IMU content at IMU time t is the GT state of time t − L
            let (a, g) = (acc(u), gyr(u));
            [
                t,
                roll(u),
                -pitch(u),
                euler_z(u),
                a[0],
                a[1],
                a[2],
                g[0],
                g[1],
                g[2],
            ]
            .iter()
            .map(|x| format!("{x}"))
            .collect()
        })
        .collect()
}

fn imu_csv(rows: &[Vec<String>]) -> String {
    let mut s = format!("{IMU_HEADER}\n");
    for r in rows {
        s.push_str(&r.join(","));
        s.push('\n');
    }
    s
}

/// Write `<root>/<set>/<folder>/{GT.csv, IMU_k.csv}`.
fn write_path(root: &Path, set: &str, folder: &str, imus: &[(u32, Vec<Vec<String>>)]) -> PathBuf {
    let d = root.join(set).join(folder);
    fs::create_dir_all(&d).unwrap();
    fs::write(d.join("GT.csv"), gt_csv()).unwrap();
    for (k, rows) in imus {
        fs::write(d.join(format!("IMU_{k}.csv")), imu_csv(rows)).unwrap();
    }
    d
}

fn load_one(root: &Path) -> FlightPath {
    let mut v = load_dir(root, &Selection::default()).unwrap();
    assert_eq!(v.len(), 1);
    v.remove(0)
}

fn sel(paths: &[&str], imus: &[u32]) -> Selection {
    Selection {
        paths: paths.iter().map(|s| s.to_string()).collect(),
        imus: imus.to_vec(),
    }
}

/// Value of a sample at reference time τ: the IMU content of IMU time τ + L.
fn truth_f(tau: f64, lag: f64) -> Vec3 {
    let a = acc(tau + lag - LAG);
    Vec3::new(a[0], -a[1], -a[2])
}

#[test]
fn rlm_folder_header_spaces_frames_units_and_lag() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    write_path(
        root,
        "Vertical",
        &format!("{RLM2}path_3"),
        &[(1, imu_rows()), (2, imu_rows())],
    );
    fs::write(
        root.join("Vertical").join("guide vertical indoor.txt"),
        "path 1 - path 7 are from 13.05        first_exp\n",
    )
    .unwrap();
    let p = load_one(root);
    assert_eq!(p.name, "Vertical/path_3");
    assert_eq!(p.dataset, "ansfl-quadrotor");
    assert_eq!(p.platform, Platform::Quadrotor);
    assert_eq!(p.trajectory, Trajectory::VerticalPts);
    assert_eq!(p.session.as_deref(), Some("13.05 first_exp"));
    assert_eq!(p.imus.iter().map(|i| i.id).collect::<Vec<_>>(), vec![1, 2]);
    // Lag: found within 0.01 s of the truth, for each IMU and the path.
    assert!((p.lag_s - LAG).abs() < 0.01, "{}", p.lag_s);
    for i in &p.imus {
        assert!(
            (i.lag_s - LAG).abs() < 0.01 && i.lag_score > 0.999,
            "{} {}",
            i.lag_s,
            i.lag_score
        );
        assert_eq!(
            i.report,
            LoadReport {
                rows: 2401,
                max_gap_s: i.report.max_gap_s,
                ..Default::default()
            }
        );
    }
    // Reference: GT time, North/East/Down (not distance), attitude in radians, yaw clockwise
    // from north wrapped to (−π, π].
    assert_eq!(p.reference.len(), 201);
    let r = &p.reference[50];
    let t = 50.0 * 0.1;
    assert!((r.t - t).abs() < 1e-12);
    assert!(
        (r.p_n - Vec3::new(0.5 * t, -0.2 * t + (0.4 * t).sin(), -(0.3 * t).sin() * 0.1)).norm()
            < 1e-9
    );
    let att = r.att.unwrap();
    assert!((att.roll - roll(t).to_radians()).abs() < 1e-9);
    assert!((att.pitch - pitch(t).to_radians()).abs() < 1e-9);
    assert!((att.yaw - crate::frames::wrap_pi(heading(t).to_radians())).abs() < 1e-9);
    assert!(p.reference.iter().all(|r| r.att.unwrap().yaw.abs() <= PI));
    // IMU: uniform 120-Hz grid on the reference clock, FRD, SI.
    let imu = &p.imus[0];
    let s = &imu.samples;
    for w in s.windows(2) {
        assert!((w[1].t - w[0].t - 1.0 / 120.0).abs() < 1e-9);
    }
    assert!((s[0].t * 120.0 - (s[0].t * 120.0).round()).abs() < 1e-6);
    // First grid point: the IMU starts at IMU time 0 = reference time −L.
    assert!(
        s[0].t >= -p.lag_s - 1e-9 && s[0].t < -p.lag_s + 1.0 / 120.0,
        "{}",
        s[0].t
    );
    for smp in s.iter().step_by(97) {
        let want = truth_f(smp.t, p.lag_s);
        assert!(
            (smp.f_b - want).norm() < 0.02,
            "t {} {} {}",
            smp.t,
            smp.f_b,
            want
        );
        let g = gyr(smp.t + p.lag_s - LAG);
        let wb = Vec3::new(g[0], -g[1], -g[2]) * (PI / 180.0);
        assert!((smp.w_b - wb).norm() < 0.01, "{} {}", smp.w_b, wb);
    }
    let mean_fz = s.iter().map(|x| x.f_b.z).sum::<f64>() / s.len() as f64;
    assert!((mean_fz + 9.81).abs() < 0.1, "{mean_fz}");
    // AHRS yaw: −Euler_Z in radians, unwrapped (continuous through the ±180° seam).
    let yaw = imu.ahrs_yaw.as_ref().unwrap();
    assert_eq!(yaw.len(), s.len());
    for w in yaw.windows(2) {
        assert!((w[1] - w[0]).abs() < 0.05);
    }
    let total = yaw[yaw.len() - 1] - yaw[0];
    assert!(
        (total + (40.0 * (s.len() - 1) as f64 / 120.0).to_radians()).abs() < 0.02,
        "{total}"
    );
    for (k, smp) in s.iter().enumerate().step_by(331) {
        let want = -euler_z(smp.t + p.lag_s - LAG).to_radians();
        assert!(crate::frames::wrap_pi(yaw[k] - want).abs() < 0.01);
    }
    // Selection by full name (with or without the marks), bare name, set.
    for s in [
        "Vertical/path_3",
        "path_3",
        "Vertical",
        "\u{200f}\u{200f}path_3",
    ] {
        assert_eq!(load_dir(root, &sel(&[s], &[])).unwrap().len(), 1, "{s}");
    }
    match load_dir(root, &sel(&["path_4"], &[])) {
        Err(DatasetError::NothingSelected(v)) => assert_eq!(v, vec!["path_4"]),
        other => panic!("{other:?}"),
    }
    let only2 = load_dir(root, &sel(&[], &[2])).unwrap();
    assert_eq!(only2[0].imus.len(), 1);
    assert_eq!(only2[0].imus[0].id, 2);
    assert!(matches!(
        load_dir(root, &sel(&[], &[7])),
        Err(DatasetError::NothingSelected(_))
    ));
}

#[test]
fn sets_sessions_and_natural_order() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    for f in ["path_10", "path_2", "path_9"] {
        write_path(root, "Horizontal", f, &[(1, imu_rows())]);
    }
    write_path(root, "StraightLine", "path_1", &[(1, imu_rows())]);
    fs::write(
        root.join("Horizontal/guide.txt"),
        "path 1 - is from 12.23\npath 2 - path 7 are from 12.25\npath 8 - path 15 are from 12.49\n\ntime:\npath 9 :54\n",
    )
    .unwrap();
    // Derived files are not IMUs.
    fs::write(root.join("Horizontal/path_2/IMU_avg.csv"), "garbage\r1,2\r").unwrap();
    let v = load_dir(root, &Selection::default()).unwrap();
    let names: Vec<&str> = v.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(
        names,
        vec![
            "Horizontal/path_2",
            "Horizontal/path_9",
            "Horizontal/path_10",
            "StraightLine/path_1"
        ]
    );
    let sess: Vec<Option<&str>> = v.iter().map(|p| p.session.as_deref()).collect();
    assert_eq!(
        sess,
        vec![Some("12.25"), Some("12.49"), Some("12.49"), None]
    );
    assert_eq!(v[0].trajectory, Trajectory::Pts);
    assert_eq!(v[3].trajectory, Trajectory::StraightLine);
    assert_eq!(v[0].imus.len(), 1);
    let h = load_dir(root, &sel(&["Horizontal"], &[])).unwrap();
    assert_eq!(h.len(), 3);
}

/// A path whose IMU_1 has been edited by `edit`; returns the loaded IMU_1 and its file.
fn load_edited(
    edit: impl FnOnce(&mut Vec<Vec<String>>),
) -> (Result<Vec<FlightPath>, DatasetError>, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let mut rows = imu_rows();
    edit(&mut rows);
    let d = write_path(tmp.path(), "Horizontal", "path_1", &[(1, rows)]);
    let r = load_dir(tmp.path(), &Selection::default());
    (r, d.join("IMU_1.csv"))
}

fn clean_reference() -> ImuStream {
    let (r, _) = load_edited(|_| {});
    r.unwrap().remove(0).imus.remove(0)
}

#[test]
fn hand_filled_repeated_time_rows_are_dropped() {
    // As in the data: a 16.67-ms gap (one sample missing), then a row repeating the previous
    // time with hand-typed values.
    let (r, _) = load_edited(|rows| {
        rows.remove(1000);
        let mut fill = rows[999].clone();
        for (k, v) in ["-4.0", "0.1", "4.0", "35.0", "35.0", "35.0"]
            .iter()
            .enumerate()
        {
            fill[4 + k] = v.to_string();
        }
        rows.insert(1000, fill);
    });
    let imu = r.unwrap().remove(0).imus.remove(0);
    assert_eq!(imu.report.repeated_time_rows, 1);
    assert_eq!(imu.report.rows, 2401);
    assert_eq!(imu.report.interpolated_samples, 1);
    assert!((imu.report.max_gap_s - 2.0 * 0.008333).abs() < 1e-9);
    // No trace of the hand-filled values: every sample is close to the clean file's.
    let clean = clean_reference();
    assert_eq!(imu.samples.len(), clean.samples.len());
    for (a, b) in imu.samples.iter().zip(&clean.samples) {
        assert!(
            (a.f_b - b.f_b).norm() < 0.01 && (a.w_b - b.w_b).norm() < 0.01,
            "{a:?} {b:?}"
        );
    }
}

#[test]
fn unfilled_gap_is_interpolated_by_time() {
    let (r, _) = load_edited(|rows| {
        rows.remove(1973);
    });
    let imu = r.unwrap().remove(0).imus.remove(0);
    assert_eq!(imu.report.rows, 2400);
    assert_eq!(imu.report.repeated_time_rows, 0);
    assert_eq!(imu.report.interpolated_samples, 1);
    let clean = clean_reference();
    assert_eq!(imu.samples.len(), clean.samples.len());
    for (a, b) in imu.samples.iter().zip(&clean.samples) {
        assert!((a.t - b.t).abs() < 1e-12 && (a.f_b - b.f_b).norm() < 0.01);
    }
}

#[test]
fn time_wrap_is_repaired() {
    let (r, _) = load_edited(|rows| {
        for row in rows.iter_mut().skip(680) {
            let t: f64 = row[0].parse().unwrap();
            row[0] = format!("{}", t - 4294.967296);
        }
    });
    let imu = r.unwrap().remove(0).imus.remove(0);
    assert_eq!(imu.report.time_wraps, 1);
    assert_eq!(imu.report.backward_time_rows, 0);
    let clean = clean_reference();
    assert_eq!(imu.samples.len(), clean.samples.len());
    for (a, b) in imu.samples.iter().zip(&clean.samples) {
        assert!((a.t - b.t).abs() < 1e-12 && (a.f_b - b.f_b).norm() < 1e-6);
    }
}

#[test]
fn backward_time_rows_are_dropped() {
    let (r, _) = load_edited(|rows| {
        let t: f64 = rows[598][0].parse().unwrap();
        rows[600][0] = format!("{}", t - 0.001);
    });
    let imu = r.unwrap().remove(0).imus.remove(0);
    assert_eq!(imu.report.backward_time_rows, 1);
    assert_eq!(imu.report.interpolated_samples, 1);
}

#[test]
fn nan_inf_and_absurd_rows_are_dropped() {
    let (r, _) = load_edited(|rows| {
        rows[200][4] = "NaN".into();
        rows[300][9] = "2500".into(); // deg/s, over the DOT's range
        rows[400][5] = "inf".into();
        rows[500][6] = "170".into(); // m/s², over 16 g
        rows[501][1] = "nan".into(); // Euler_X
    });
    let imu = r.unwrap().remove(0).imus.remove(0);
    assert_eq!(imu.report.bad_value_rows, 5);
    assert_eq!(imu.report.interpolated_samples, 5);
    assert!(imu
        .samples
        .iter()
        .all(|s| s.f_b.iter().chain(s.w_b.iter()).all(|x| x.is_finite())));
    assert!(imu
        .samples
        .iter()
        .all(|s| s.w_b.z.abs() < 1.0 && s.f_b.z.abs() < 11.0));
}

#[test]
fn too_long_gap_is_an_error_naming_file_and_time() {
    let (r, file) = load_edited(|rows| {
        rows.drain(300..340); // 0.34 s
    });
    let e = r.unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, DatasetError::Format { .. }), "{e:?}");
    assert!(msg.contains(&file.display().to_string()), "{msg}");
    assert!(
        msg.contains("gap of 0.342 s") && msg.contains("t = 2.4916 s"),
        "{msg}"
    );
}

#[test]
fn malformed_number_names_file_row_and_column() {
    let (r, file) = load_edited(|rows| {
        rows[16][5] = "1.2.3".into();
    });
    match r {
        Err(DatasetError::Parse {
            file: f,
            row,
            column,
            msg,
        }) => {
            assert_eq!(f, file);
            assert_eq!(row, 17);
            assert_eq!(column, "Acc_Y");
            assert!(msg.contains("1.2.3"), "{msg}");
        }
        other => panic!("{other:?}"),
    }
    let (r, _) = load_edited(|rows| rows[3].truncate(6));
    let e = r.unwrap_err().to_string();
    assert!(
        e.contains("data row 4 (1-based") && e.contains("Acc_Z") && e.contains("missing"),
        "{e}"
    );
}

#[test]
fn missing_files_and_columns_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let d = write_path(tmp.path(), "Horizontal", "path_1", &[(1, imu_rows())]);
    fs::remove_file(d.join("GT.csv")).unwrap();
    match load_dir(tmp.path(), &Selection::default()) {
        Err(DatasetError::Io { file, .. }) => assert_eq!(file, d.join("GT.csv")),
        other => panic!("{other:?}"),
    }
    fs::write(d.join("GT.csv"), gt_csv().replace("North", "Nord")).unwrap();
    let e = load_dir(tmp.path(), &Selection::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("GT.csv") && e.contains("\"North\""), "{e}");
    fs::write(d.join("GT.csv"), gt_csv()).unwrap();
    fs::remove_file(d.join("IMU_1.csv")).unwrap();
    let e = load_dir(tmp.path(), &Selection::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("path_1") && e.contains("no IMU"), "{e}");
    // Not a dataset at all; a folder that does not exist.
    let empty = tempfile::tempdir().unwrap();
    assert!(matches!(
        load_dir(empty.path(), &Selection::default()),
        Err(DatasetError::UnknownLayout { .. })
    ));
    let gone = empty.path().join("nope");
    match load_dir(&gone, &Selection::default()) {
        Err(DatasetError::Io { file, .. }) => assert_eq!(file, gone),
        other => panic!("{other:?}"),
    }
}

// ---------------------------------------------------------------- RC car (.npy)

const CAR_LAG: f64 = 0.25;
const CAR_RTK_ROWS: usize = 600; // 60 s

fn chi(t: f64) -> f64 {
    1.2 + 0.6 * (0.9 * t).sin() + 0.3 * (0.35 * t).sin()
}
fn chi_rate(t: f64) -> f64 {
    0.54 * (0.9 * t).cos() + 0.105 * (0.35 * t).cos()
}

/// RTK positions (10 Hz) of a car slithering at 1 m/s, integrated finely; row 0 is (0, 0, 0).
fn car_ned(rows: usize) -> Vec<Vec<f64>> {
    let dt = 0.001;
    let (mut n, mut e) = (0.0, 0.0);
    let mut out = vec![];
    for i in 0..rows * 100 {
        let t = i as f64 * dt;
        if i % 100 == 0 {
            out.push(vec![n, e, 0.01 * (0.1 * t).sin()]);
        }
        n += chi(t).cos() * dt;
        e += chi(t).sin() * dt;
    }
    out
}

/// IMU rows (FRD, m/s², deg/s), late by `CAR_LAG`, rows `j0 .. j0 + n`.
fn car_imu(j0: usize, n: usize) -> Vec<Vec<f64>> {
    (j0..j0 + n)
        .map(|j| {
            let u = j as f64 / 120.0 - CAR_LAG;
            let w = chi_rate(u);
            vec![0.05, w, -9.8, 0.5, -1.0, w.to_degrees()]
        })
        .collect()
}

fn write_npy(path: &Path, rows: &[Vec<f64>], fortran: bool) {
    use npyz::WriterBuilder;
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    let (n, c) = (rows.len(), rows[0].len());
    let f = fs::File::create(path).unwrap();
    let order = if fortran {
        npyz::Order::Fortran
    } else {
        npyz::Order::C
    };
    let mut w = npyz::WriteOptions::<f64>::new()
        .default_dtype()
        .shape(&[n as u64, c as u64])
        .order(order)
        .writer(std::io::BufWriter::new(f))
        .begin_nd()
        .unwrap();
    if fortran {
        for j in 0..c {
            for r in rows {
                w.push(&r[j]).unwrap();
            }
        }
    } else {
        for r in rows {
            for x in r {
                w.push(x).unwrap();
            }
        }
    }
    w.finish().unwrap();
}

fn car_root() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    let s = tmp.path().join("syncdata");
    write_npy(&s.join("rtk/ned_h.npy"), &car_ned(CAR_RTK_ROWS), true);
    write_npy(
        &s.join("imu/IMU_h_1.npy"),
        &car_imu(0, 12 * CAR_RTK_ROWS),
        false,
    );
    write_npy(
        &s.join("imu/IMU_h_2.npy"),
        &car_imu(0, 12 * CAR_RTK_ROWS),
        true,
    );
    tmp
}

#[test]
fn fortran_ordered_npy_is_read_as_such() {
    let tmp = tempfile::tempdir().unwrap();
    let rows: Vec<Vec<f64>> = (0..5)
        .map(|i| (0..3).map(|j| (10 * i + j) as f64).collect())
        .collect();
    let (fp, cp) = (tmp.path().join("f.npy"), tmp.path().join("c.npy"));
    write_npy(&fp, &rows, true);
    write_npy(&cp, &rows, false);
    let head = String::from_utf8_lossy(&fs::read(&fp).unwrap()[..100]).to_string();
    assert!(head.contains("'fortran_order': True"), "{head}");
    assert_eq!(rccar::read_npy_2d(&fp, 3).unwrap(), rows);
    assert_eq!(rccar::read_npy_2d(&cp, 3).unwrap(), rows);
    let e = rccar::read_npy_2d(&cp, 6).unwrap_err().to_string();
    assert!(e.contains("c.npy") && e.contains("shape"), "{e}");
    fs::write(&cp, b"not numpy").unwrap();
    assert!(rccar::read_npy_2d(&cp, 3)
        .unwrap_err()
        .to_string()
        .contains("c.npy"));
}

#[test]
fn rccar_mission_loads_with_lag_units_and_orders() {
    let tmp = car_root();
    let p = load_one(tmp.path());
    assert_eq!((p.name.as_str(), p.session.as_deref()), ("h", Some("h")));
    assert_eq!(p.dataset, "morpinet-rccar");
    assert_eq!(p.platform, Platform::RcCar);
    assert_eq!(p.trajectory, Trajectory::Pts);
    assert_eq!(p.reference.len(), CAR_RTK_ROWS);
    assert!(p.reference.iter().all(|r| r.att.is_none()));
    assert!((p.reference[37].t - 3.7).abs() < 1e-12);
    let ned = car_ned(CAR_RTK_ROWS);
    assert_eq!(
        p.reference[37].p_n,
        Vec3::new(ned[37][0], ned[37][1], ned[37][2])
    );
    assert!((p.lag_s - CAR_LAG).abs() < 0.02, "{}", p.lag_s);
    let (a, b) = (&p.imus[0], &p.imus[1]);
    assert!(a.lag_score > 0.9, "{}", a.lag_score);
    assert!(a.ahrs_yaw.is_none());
    // The C-ordered and the Fortran-ordered copy give the same samples.
    assert_eq!(a.samples, b.samples);
    assert_eq!(a.report.rows, 12 * CAR_RTK_ROWS);
    let s = &a.samples[3000];
    assert!((s.t * 120.0 - (s.t * 120.0).round()).abs() < 1e-6);
    assert!(
        (s.w_b
            - Vec3::new(
                0.5f64.to_radians(),
                -1.0f64.to_radians(),
                chi_rate(s.t + p.lag_s - CAR_LAG)
            ))
        .norm()
            < 1e-3
    );
    assert!((s.f_b.z + 9.8).abs() < 1e-12);
    // Grid inside the shifted span [0 − L, (12n − 1)/120 − L].
    assert!(a.samples[0].t >= -p.lag_s - 1e-9 && a.samples[0].t < -p.lag_s + 1.0 / 120.0);
}

#[test]
fn rccar_row_count_mismatch_is_an_error_naming_the_file() {
    let tmp = car_root();
    let f = tmp.path().join("syncdata/imu/IMU_h_2.npy");
    write_npy(&f, &car_imu(0, 12 * CAR_RTK_ROWS - 5), false);
    let e = load_dir(tmp.path(), &Selection::default()).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("IMU_h_2.npy") && msg.contains("7195 rows") && msg.contains("7200"),
        "{msg}"
    );
    // Only IMU 1 selected: fine.
    assert_eq!(load_dir(tmp.path(), &sel(&["h"], &[1])).unwrap().len(), 1);
}

#[test]
fn rccar_bad_values_and_missing_rtk() {
    let tmp = car_root();
    let f = tmp.path().join("syncdata/imu/IMU_h_1.npy");
    let mut rows = car_imu(0, 12 * CAR_RTK_ROWS);
    rows[100][2] = f64::NAN;
    rows[2000][4] = 5000.0;
    write_npy(&f, &rows, false);
    let p = load_one(tmp.path());
    assert_eq!(p.imus[0].report.bad_value_rows, 2);
    assert_eq!(p.imus[0].report.interpolated_samples, 2);
    assert_eq!(p.imus[1].report.bad_value_rows, 0);
    write_npy(
        &tmp.path().join("syncdata/imu/IMU_q_1.npy"),
        &car_imu(0, 120),
        false,
    );
    match load_dir(tmp.path(), &Selection::default()) {
        Err(DatasetError::Io { file, .. }) => assert!(file.ends_with("syncdata/rtk/ned_q.npy")),
        other => panic!("{other:?}"),
    }
}

#[test]
fn rccar_segment_only_mission_and_straight_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let s = tmp.path().join("syncdata");
    let ned = car_ned(CAR_RTK_ROWS);
    let (i0, m) = (172, 300);
    write_npy(&s.join("rtk/ned_a.npy"), &ned, true);
    write_npy(
        &s.join("morpi_train/rtk/ned_a.npy"),
        &ned[i0..i0 + m],
        false,
    );
    write_npy(
        &s.join("morpi_train/imu/IMU_a.npy"),
        &car_imu(12 * i0, 12 * m),
        false,
    );
    // A straight run "b" with its own files; a duplicate segment of b in morpi_train is ignored.
    write_npy(&s.join("rtk/ned_b.npy"), &ned, true);
    write_npy(
        &s.join("imu/IMU_b_3.npy"),
        &car_imu(0, 12 * CAR_RTK_ROWS),
        false,
    );
    write_npy(&s.join("morpi_train/imu/IMU_b.npy"), &car_imu(0, 12), false);
    write_npy(&s.join("morpi_train/rtk/ned_b.npy"), &ned[..1], false);
    let v = load_dir(tmp.path(), &Selection::default()).unwrap();
    assert_eq!(
        v.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(),
        vec!["a", "b"]
    );
    let a = &v[0];
    assert_eq!(a.trajectory, Trajectory::Pts);
    assert_eq!(v[1].trajectory, Trajectory::StraightLine);
    assert_eq!(v[1].imus[0].id, 3);
    assert_eq!(a.imus.len(), 1);
    assert_eq!(a.imus[0].id, 1);
    assert!((a.lag_s - CAR_LAG).abs() < 0.02, "{}", a.lag_s);
    // Time base of ned_a kept: the segment's first IMU row is at 12·i0/120 = 17.2 s IMU time.
    let s0 = a.imus[0].samples[0].t;
    assert!(
        s0 >= 17.2 - a.lag_s - 1e-9 && s0 < 17.2 - a.lag_s + 1.0 / 120.0,
        "{s0}"
    );
    // Reference: rows covering the IMU samples, time base kept, re-zeroed at its first row.
    let r0 = &a.reference[0];
    assert!(r0.t <= s0 && r0.t > s0 - 0.1 - 1e-9, "{} {s0}", r0.t);
    assert_eq!(r0.p_n, Vec3::zeros());
    let last = a.reference.last().unwrap();
    assert!(last.t >= a.imus[0].samples.last().unwrap().t);
    let k = (r0.t * 10.0).round() as usize;
    let want = Vec3::new(
        ned[k + 5][0] - ned[k][0],
        ned[k + 5][1] - ned[k][1],
        ned[k + 5][2] - ned[k][2],
    );
    assert!((a.reference[5].p_n - want).norm() < 1e-12);
    // A segment that is not a slice of the mission's RTK is an error naming it.
    let mut bad = ned[i0..i0 + m].to_vec();
    bad[3][0] += 1.0;
    write_npy(&s.join("morpi_train/rtk/ned_a.npy"), &bad, false);
    let e = load_dir(tmp.path(), &sel(&["a"], &[]))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("morpi_train/rtk/ned_a.npy") && e.contains("slice"),
        "{e}"
    );
}

#[test]
fn constant_imu_attitude_gives_no_lag_and_path_lag_from_the_others() {
    let tmp = tempfile::tempdir().unwrap();
    let mut flat = imu_rows();
    for r in flat.iter_mut() {
        r[1] = "0.5".into();
        r[2] = "-0.25".into();
    }
    write_path(
        tmp.path(),
        "Horizontal",
        "path_1",
        &[(1, imu_rows()), (2, flat.clone())],
    );
    let p = load_one(tmp.path());
    assert!(p.imus[1].lag_s.is_nan() && p.imus[1].lag_score.is_nan());
    assert!((p.lag_s - LAG).abs() < 0.01, "{}", p.lag_s);
    // With no usable IMU at all the path still loads, with lag 0.
    let tmp = tempfile::tempdir().unwrap();
    write_path(tmp.path(), "Horizontal", "path_1", &[(2, flat)]);
    let p = load_one(tmp.path());
    assert_eq!(p.lag_s, 0.0);
    assert!(p.imus[0].lag_s.is_nan());
    assert!(p.imus[0].samples[0].t == 0.0);
}

#[test]
fn odd_guide_text_does_not_panic() {
    let m = quadrotor::parse_guide(
        "İİİ path 3 - is from 9.99\n\u{200f}from\npath x - path from\n from \n",
    );
    assert_eq!(m.get(&3).map(String::as_str), Some("9.99"));
    assert_eq!(m.len(), 1);
}

#[test]
fn truncated_npy_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let f = tmp.path().join("t.npy");
    let rows: Vec<Vec<f64>> = (0..50).map(|i| vec![i as f64; 6]).collect();
    write_npy(&f, &rows, false);
    let bytes = fs::read(&f).unwrap();
    fs::write(&f, &bytes[..bytes.len() - 2000]).unwrap();
    let e = rccar::read_npy_2d(&f, 6).unwrap_err().to_string();
    assert!(
        e.contains("t.npy") && e.contains("header says 50 rows"),
        "{e}"
    );
    fs::write(&f, &bytes[..bytes.len() - 4]).unwrap();
    let e = rccar::read_npy_2d(&f, 6).unwrap_err().to_string();
    assert!(e.contains("t.npy") && e.contains("truncated"), "{e}");
}

/// Path selection and reference interpolation.
mod paths {
    #[test]
    fn interpolation() {
        let r = |t: f64, x: f64| crate::frames::RefSample {
            t,
            p_n: Vec3::new(x, 0.0, 0.0),
            att: None,
        };
        let refs = vec![r(0.0, 0.0), r(0.1, 1.0), r(0.2, 3.0)];
        assert!((interpolate_reference(&refs, 0.15).unwrap().x - 2.0).abs() < 1e-12);
        assert_eq!(interpolate_reference(&refs, 0.2).unwrap().x, 3.0);
        assert!(interpolate_reference(&refs, 0.3).is_none());
    }
    use super::*;

    fn c(set: Option<&str>, bare: &str) -> Candidate {
        Candidate {
            set: set.map(Into::into),
            bare: bare.into(),
        }
    }

    #[test]
    fn selection_semantics() {
        let cands = vec![
            c(Some("Horizontal"), "path_1"),
            c(Some("Horizontal"), "path_2"),
            c(Some("Vertical"), "path_1"),
            c(Some("StraightLine"), "path_3"),
        ];
        let s = |p: &[&str]| Selection {
            paths: p.iter().map(|x| x.to_string()).collect(),
            imus: vec![],
        };
        assert_eq!(select(&cands, &s(&[])).unwrap(), vec![0, 1, 2, 3]);
        assert_eq!(select(&cands, &s(&["path_1"])).unwrap(), vec![0, 2]);
        assert_eq!(select(&cands, &s(&["Vertical/path_1"])).unwrap(), vec![2]);
        assert_eq!(
            select(&cands, &s(&["\u{200f}\u{200f}Vertical/path_1"])).unwrap(),
            vec![2]
        );
        assert_eq!(
            select(&cands, &s(&["Horizontal", "path_3"])).unwrap(),
            vec![0, 1, 3]
        );
        match select(&cands, &s(&["path_1", "path_9", "Diagonal"])) {
            Err(DatasetError::NothingSelected(v)) => assert_eq!(v, vec!["path_9", "Diagonal"]),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn natural_order_and_median() {
        let mut v = vec!["path_10", "path_2", "path_1"];
        v.sort_by_key(|s| natural_key(s));
        assert_eq!(v, vec!["path_1", "path_2", "path_10"]);
        assert_eq!(median([3.0, f64::NAN, 1.0, 2.0]), Some(2.0));
        assert_eq!(median([4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median([]), None);
        let est = [
            Some((0.4, 0.99)),
            None,
            Some((3.0, 0.1)),
            Some((0.42, 0.98)),
        ];
        assert!((path_lag(&est, 0.9).unwrap() - 0.41).abs() < 1e-12);
        assert_eq!(
            path_lag(&[Some((0.2, 0.1)), Some((0.4, 0.2))], 0.9),
            Some(0.30000000000000004)
        );
        assert_eq!(path_lag(&[None], 0.9), None);
        assert_eq!(strip_invisible("\u{200f}\u{200f}path_21"), "path_21");
    }
}
