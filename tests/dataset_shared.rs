//! The dataset loaders on the real data in `../shared/data` (each test is skipped, with a printed
//! message, when that folder is absent) and on the sample bundled in `data/`. Expected values come
//! from `shared/data/DATA.md`.

use mqnav::dataset::*;
use mqnav::frames::wrap_pi;
use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::Instant;

fn shared(name: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(name);
    if p.is_dir() {
        Some(p)
    } else {
        println!("skipped: {} not found", p.display());
        None
    }
}

fn quad() -> Option<&'static [FlightPath]> {
    static Q: OnceLock<Vec<FlightPath>> = OnceLock::new();
    let dir = shared("ansfl-quadrotor")?;
    Some(Q.get_or_init(|| {
        let t = Instant::now();
        let v = load_dir(&dir, &Selection::default()).expect("load quadrotor");
        println!(
            "loaded {} quadrotor paths in {:.2} s",
            v.len(),
            t.elapsed().as_secs_f64()
        );
        v
    }))
}

fn car() -> Option<&'static [FlightPath]> {
    static C: OnceLock<Vec<FlightPath>> = OnceLock::new();
    let dir = shared("morpinet-rccar")?;
    Some(C.get_or_init(|| {
        let t = Instant::now();
        let v = load_dir(&dir, &Selection::default()).expect("load rc car");
        println!(
            "loaded {} rc-car missions in {:.2} s",
            v.len(),
            t.elapsed().as_secs_f64()
        );
        v
    }))
}

fn num(name: &str) -> u32 {
    name.rsplit('_')
        .next()
        .and_then(|s| s.parse().ok())
        .unwrap()
}

/// DATA.md pitfall 9: lag range [lo, hi] and session of a quadrotor path.
fn quad_truth(name: &str) -> ((f64, f64), Option<&'static str>) {
    let n = num(name);
    if name.starts_with("Horizontal/") {
        match n {
            1 => ((0.68, 0.69), Some("12.23")),
            3 | 5 => ((0.06, 0.06), Some("12.25")),
            6 | 7 => ((0.16, 0.17), Some("12.25")),
            8..=15 => ((0.40, 0.42), Some("12.49")),
            16..=21 => ((-0.39, -0.34), Some("13.38")),
            22..=27 => ((-0.65, -0.61), Some("13.52")),
            _ => panic!("unexpected {name}"),
        }
    } else if name.starts_with("Vertical/") {
        match n {
            1..=7 => ((-0.02, 0.01), Some("13.05 first_exp")),
            8 => ((-0.02, 0.01), Some("13.17 first_exp")),
            9..=14 => ((0.03, 0.06), Some("13.23 first_exp")),
            15..=22 => ((0.07, 0.08), Some("13.05 second_exp")),
            23..=30 => ((0.00, 0.01), Some("13.23 second_exp")),
            _ => panic!("unexpected {name}"),
        }
    } else {
        assert!(name.starts_with("StraightLine/"), "{name}");
        ((0.03, 0.16), None)
    }
}

const TOL: f64 = 0.03;

#[test]
fn quadrotor_paths_sessions_and_lags_match_data_md() {
    let Some(q) = quad() else { return };
    assert_eq!(q.len(), 22 + 30 + 4);
    let mut names: Vec<&str> = q.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names[0], "Horizontal/path_1");
    assert_eq!(names[1], "Horizontal/path_3");
    assert!(names.contains(&"Vertical/path_21") && names.contains(&"StraightLine/path_4"));
    names.dedup();
    assert_eq!(names.len(), q.len());
    println!(
        "{:22} {:17} {:>7}  per IMU (lag/R²)",
        "path", "session", "L [s]"
    );
    for p in q {
        let ((lo, hi), session) = quad_truth(&p.name);
        let per: Vec<String> = p
            .imus
            .iter()
            .map(|i| format!("{}:{:+.3}/{:.3}", i.id, i.lag_s, i.lag_score))
            .collect();
        println!(
            "{:22} {:17} {:+7.3}  {}",
            p.name,
            p.session.as_deref().unwrap_or("-"),
            p.lag_s,
            per.join(" ")
        );
        assert_eq!(p.dataset, "ansfl-quadrotor");
        assert_eq!(p.session.as_deref(), session, "{}", p.name);
        let want_traj = match p.name.split('/').next().unwrap() {
            "Horizontal" => Trajectory::Pts,
            "Vertical" => Trajectory::VerticalPts,
            _ => Trajectory::StraightLine,
        };
        assert_eq!(p.trajectory, want_traj);
        assert!(
            p.lag_s >= lo - TOL && p.lag_s <= hi + TOL,
            "{}: L = {} not in [{lo}, {hi}]",
            p.name,
            p.lag_s
        );
        let n_imu = if p.name.starts_with("Vertical/") && num(&p.name) >= 15 {
            1
        } else {
            4
        };
        assert_eq!(p.imus.len(), n_imu, "{}", p.name);
        for i in &p.imus {
            assert!(
                i.lag_s >= lo - TOL && i.lag_s <= hi + TOL,
                "{} IMU_{}: {}",
                p.name,
                i.id,
                i.lag_s
            );
            assert!(
                i.lag_score > 0.94,
                "{} IMU_{}: R² {}",
                p.name,
                i.id,
                i.lag_score
            );
        }
        // The path lag is the median of the IMUs': within the IMUs' range.
        let (mn, mx) = p.imus.iter().fold((f64::MAX, f64::MIN), |a, i| {
            (a.0.min(i.lag_s), a.1.max(i.lag_s))
        });
        assert!(p.lag_s >= mn - 1e-12 && p.lag_s <= mx + 1e-12);
    }
}

/// DATA.md pitfalls 5–7: the rows the loader must repair, by (path, IMU): (repeated-time rows,
/// wraps, grid samples filled across gaps).
fn repairs(name: &str, imu: u32) -> (usize, usize, usize) {
    match (name, imu) {
        ("Horizontal/path_3", 4) => (1, 0, 2), // one hand-filled gap and one unfilled gap
        ("Horizontal/path_9", 2) => (3, 0, 3),
        ("Horizontal/path_13", 1) => (1, 0, 1),
        ("Vertical/path_4", 1) => (1, 0, 1),
        ("Vertical/path_7", 1) => (1, 0, 2), // likewise one filled, one unfilled
        ("Vertical/path_10", 2) => (1, 0, 1),
        ("Vertical/path_14", 1) | ("Vertical/path_14", 3) => (1, 0, 1),
        ("Vertical/path_20", 1) => (1, 0, 1),
        ("Vertical/path_21", 1) => (0, 1, 0),
        _ => (0, 0, 0),
    }
}

#[test]
fn quadrotor_repair_counts_match_data_md() {
    let Some(q) = quad() else { return };
    let (mut rep, mut wraps) = (0, 0);
    for p in q {
        for i in &p.imus {
            let r = &i.report;
            let want = repairs(&p.name, i.id);
            assert_eq!(
                (r.repeated_time_rows, r.time_wraps, r.interpolated_samples),
                want,
                "{} IMU_{}: {r:?}",
                p.name,
                i.id
            );
            assert_eq!(
                (r.backward_time_rows, r.bad_value_rows),
                (0, 0),
                "{} IMU_{}",
                p.name,
                i.id
            );
            assert!(r.max_gap_s < 0.02, "{} IMU_{}: {r:?}", p.name, i.id);
            // Alignment as delivered: n_IMU = 12·(n_GT − 1) + 1, StraightLine 120·whole seconds.
            let n_gt = p.reference.len();
            if p.name.starts_with("StraightLine/") {
                assert_eq!(r.rows % 120, 0, "{}", p.name);
            } else {
                assert_eq!(r.rows, 12 * (n_gt - 1) + 1, "{} IMU_{}", p.name, i.id);
            }
            rep += r.repeated_time_rows;
            wraps += r.time_wraps;
        }
    }
    assert_eq!((rep, wraps), (11, 1));
}

#[test]
fn quadrotor_time_wrap_of_vertical_path_21_is_repaired() {
    let Some(q) = quad() else { return };
    let p = q.iter().find(|p| p.name == "Vertical/path_21").unwrap();
    let s = &p.imus[0].samples;
    // The IMU spans the whole GT (26.9 s) after the repair, shifted by the lag.
    let last_ref = p.reference.last().unwrap().t;
    assert!(
        (s.last().unwrap().t - (last_ref - p.lag_s)).abs() < 0.02,
        "{} {}",
        s.last().unwrap().t,
        last_ref
    );
    assert!(
        (s.len() as f64 - 120.0 * last_ref).abs() < 3.0,
        "{}",
        s.len()
    );
    for w in s.windows(2) {
        assert!((w[1].t - w[0].t - 1.0 / 120.0).abs() < 1e-9);
    }
}

#[test]
fn quadrotor_physical_sanity() {
    let Some(q) = quad() else { return };
    let mut horiz_fz = [(0.0, 0usize); 5];
    let mut all_fz = [(0.0, 0usize); 5];
    let (mut worst_sd, mut min_slope, mut max_slope) = (0.0f64, f64::MAX, f64::MIN);
    for p in q {
        for i in &p.imus {
            let s = &i.samples;
            let n = s.len() as f64;
            let mean_fz = s.iter().map(|x| x.f_b.z).sum::<f64>() / n;
            // About −g. Per file the raw mean Acc_Z spans 8.49 (StraightLine/path_3 IMU_4) to
            // 11.25 m/s² (Horizontal/path_17 IMU_2): per-IMU biases plus the flight itself. Each
            // IMU's mean over all paths is within −9…−11 (checked below).
            assert!(
                (-11.5..=-8.3).contains(&mean_fz),
                "{} IMU_{}: mean f_z {mean_fz}",
                p.name,
                i.id
            );
            all_fz[i.id as usize].0 += s.iter().map(|x| x.f_b.z).sum::<f64>();
            all_fz[i.id as usize].1 += s.len();
            if p.name.starts_with("Horizontal/") {
                horiz_fz[i.id as usize].0 += s.iter().map(|x| x.f_b.z).sum::<f64>();
                horiz_fz[i.id as usize].1 += s.len();
            }
            // Uniform grid on the reference clock, over the shifted IMU span.
            assert!(s
                .windows(2)
                .all(|w| (w[1].t - w[0].t - 1.0 / 120.0).abs() < 1e-9));
            assert!(
                s[0].t >= -p.lag_s - 1e-9 && s[0].t < -p.lag_s + 1.0 / 120.0,
                "{} {}",
                p.name,
                s[0].t
            );
            // Heading: compass ≈ C − Euler_Z, i.e. the reference yaw minus ahrs_yaw is a constant
            // per path and IMU (sd 0.4–2.7° in DATA.md); this also checks the sign and the lag.
            let yaw = i.ahrs_yaw.as_ref().unwrap();
            assert_eq!(yaw.len(), s.len());
            let mut d = vec![];
            for r in &p.reference {
                let k = ((r.t - s[0].t) * 120.0).round();
                if k >= 0.0 && (k as usize) < s.len() {
                    d.push(r.att.unwrap().yaw - yaw[k as usize]);
                }
            }
            let (sx, cx) = d
                .iter()
                .fold((0.0, 0.0), |a, x| (a.0 + x.sin(), a.1 + x.cos()));
            let c = sx.atan2(cx);
            let sd =
                (d.iter().map(|x| wrap_pi(x - c).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
            assert!(
                sd.to_degrees() < 4.0,
                "{} IMU_{}: heading offset sd {:.2}°",
                p.name,
                i.id,
                sd.to_degrees()
            );
            worst_sd = worst_sd.max(sd.to_degrees());
            // Heading changes over 1 s: ahrs_yaw follows the reference with a positive slope
            // (0.55–1.08 on this data: on some Horizontal paths the DJI compass heading swings
            // only ~0.6× as far as the DOT yaw); a sign error would make it negative.
            let (mut sxy, mut sxx) = (0.0, 0.0);
            for w in p.reference.windows(11) {
                let k0 = ((w[0].t - s[0].t) * 120.0).round();
                let k1 = ((w[10].t - s[0].t) * 120.0).round();
                if k0 >= 0.0 && (k1 as usize) < s.len() {
                    let dr = wrap_pi(w[10].att.unwrap().yaw - w[0].att.unwrap().yaw);
                    let di = yaw[k1 as usize] - yaw[k0 as usize];
                    sxy += dr * di;
                    sxx += di * di;
                }
            }
            let slope = sxy / sxx;
            min_slope = min_slope.min(slope);
            max_slope = max_slope.max(slope);
            assert!(
                (0.4..1.3).contains(&slope),
                "{} IMU_{}: heading-change slope {slope}",
                p.name,
                i.id
            );
        }
    }
    println!(
        "heading offset sd ≤ {worst_sd:.2}°, heading-change slope {min_slope:.3}…{max_slope:.3}"
    );
    for (k, (sum, n)) in all_fz.iter().enumerate().skip(1) {
        let m = sum / *n as f64;
        assert!(
            (-11.0..=-9.0).contains(&m),
            "IMU_{k}: mean f_z over all paths {m}"
        );
    }
    // DATA.md pitfall 12: Horizontal mean Acc_Z per IMU.
    for (k, want) in [(1, 10.45), (2, 10.96), (3, 10.24), (4, 9.99)] {
        let m = -horiz_fz[k].0 / horiz_fz[k].1 as f64;
        assert!(
            (m - want).abs() < 0.05,
            "IMU_{k}: mean Acc_Z {m}, DATA.md {want}"
        );
    }
}

#[test]
fn quadrotor_selection_on_real_folder_names() {
    let Some(dir) = shared("ansfl-quadrotor") else {
        return;
    };
    let sel = Selection {
        paths: vec!["Vertical/path_21".into(), "path_2".into()],
        imus: vec![1],
    };
    let v = load_dir(&dir, &sel).unwrap();
    let names: Vec<&str> = v.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(
        names,
        vec!["StraightLine/path_2", "Vertical/path_2", "Vertical/path_21"]
    );
    assert!(v.iter().all(|p| p.imus.len() == 1 && p.imus[0].id == 1));
    // Paths 15–30 of Vertical have only IMU_1: asking for IMU_2 leaves them out.
    let sel = Selection {
        paths: vec!["Vertical".into()],
        imus: vec![2],
    };
    assert_eq!(load_dir(&dir, &sel).unwrap().len(), 14);
}

/// DATA.md §2: yaw-rate lag per mission.
const CAR_LAGS: [(&str, f64); 10] = [
    ("a", 0.48),
    ("h", -0.18),
    ("i", 0.15),
    ("j", 0.74),
    ("k", -0.03),
    ("l", 0.20),
    ("m", -0.43),
    ("n", 0.26),
    ("o", 0.25),
    ("r", -0.05),
];

#[test]
fn rccar_missions_and_lags_match_data_md() {
    let Some(c) = car() else { return };
    let names: Vec<&str> = c.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(
        names,
        vec!["a", "b", "c", "h", "i", "j", "k", "l", "m", "n", "o", "r"]
    );
    for p in c {
        let per: Vec<String> = p
            .imus
            .iter()
            .map(|i| format!("{}:{:+.3}/{:.3}", i.id, i.lag_s, i.lag_score))
            .collect();
        println!("{:3} {:+7.3}  {}", p.name, p.lag_s, per.join(" "));
        assert_eq!(p.dataset, "morpinet-rccar");
        assert_eq!(p.session.as_deref(), Some(p.name.as_str()));
        let straight = p.name == "b" || p.name == "c";
        assert_eq!(
            p.trajectory,
            if straight {
                Trajectory::StraightLine
            } else {
                Trajectory::Pts
            }
        );
        let n_imu = match p.name.as_str() {
            "a" => 1,
            "n" | "o" | "r" => 4,
            _ => 5,
        };
        assert_eq!(p.imus.len(), n_imu, "{}", p.name);
        assert!(p.reference.iter().all(|r| r.att.is_none()));
        assert!(p.imus.iter().all(|i| i.ahrs_yaw.is_none()));
        assert!(p.lag_s.abs() <= 3.0);
        if let Some((_, want)) = CAR_LAGS.iter().find(|(m, _)| *m == p.name) {
            assert!(
                (p.lag_s - want).abs() <= 0.1,
                "{}: L = {} vs DATA.md {want}",
                p.name,
                p.lag_s
            );
            for i in &p.imus {
                assert!(
                    (i.lag_s - want).abs() <= 0.1,
                    "{} IMU_{}: {}",
                    p.name,
                    i.id,
                    i.lag_s
                );
                // Course rate clockwise vs FRD w_z: positively correlated at the peak.
                assert!(
                    i.lag_score > 0.7,
                    "{} IMU_{}: r = {}",
                    p.name,
                    i.id,
                    i.lag_score
                );
            }
        } else {
            // b, c: weak; a best estimate is still returned with its score.
            assert!(p.imus.iter().all(|i| i.lag_score.is_finite()));
        }
        for i in &p.imus {
            let r = &i.report;
            assert_eq!(
                (
                    r.repeated_time_rows,
                    r.backward_time_rows,
                    r.time_wraps,
                    r.bad_value_rows,
                    r.interpolated_samples
                ),
                (0, 0, 0, 0, 0),
                "{} IMU_{}",
                p.name,
                i.id
            );
            let s = &i.samples;
            let mean_fz = s.iter().map(|x| x.f_b.z).sum::<f64>() / s.len() as f64;
            assert!(
                (-11.0..=-9.0).contains(&mean_fz),
                "{} IMU_{}: {mean_fz}",
                p.name,
                i.id
            );
            assert!(s
                .windows(2)
                .all(|w| (w[1].t - w[0].t - 1.0 / 120.0).abs() < 1e-9));
        }
    }
}

#[test]
fn rccar_fortran_order_and_time_bases() {
    let Some(dir) = shared("morpinet-rccar") else {
        return;
    };
    let Some(c) = car() else { return };
    // The files that must be read in Fortran order are Fortran-ordered.
    for f in ["syncdata/rtk/ned_h.npy", "syncdata/imu/IMU_c_2.npy"] {
        let head = std::fs::read(dir.join(f)).unwrap();
        assert!(
            String::from_utf8_lossy(&head[..128]).contains("'fortran_order': True"),
            "{f}"
        );
    }
    let get = |m: &str| c.iter().find(|p| p.name == m).unwrap();
    // RTK (Fortran): starts at exactly 0, no step over 0.5 m per 0.1 s (m's 0.39-m glitch included).
    for p in c.iter().filter(|p| p.name != "a") {
        assert_eq!(
            p.reference[0].p_n,
            mqnav::frames::Vec3::zeros(),
            "{}",
            p.name
        );
        assert!((p.reference[1].t - 0.1).abs() < 1e-12);
        let worst = p
            .reference
            .windows(2)
            .map(|w| (w[1].p_n - w[0].p_n).norm())
            .fold(0.0, f64::max);
        assert!(worst < 0.5, "{}: {worst}", p.name);
        for i in &p.imus {
            assert_eq!(
                i.report.rows,
                12 * p.reference.len(),
                "{} IMU_{}",
                p.name,
                i.id
            );
        }
    }
    // IMU_c_2 (Fortran) reads like its C-ordered siblings: smooth, the same motion.
    let cm = get("c");
    let (c1, c2) = (&cm.imus[0], &cm.imus[1]);
    assert_eq!(c2.id, 2);
    let rough = |s: &[mqnav::frames::ImuSample]| {
        s.windows(2)
            .map(|w| (w[1].f_b - w[0].f_b).norm())
            .sum::<f64>()
            / s.len() as f64
    };
    assert!(
        rough(&c2.samples) < 2.0 * rough(&c1.samples) + 0.1,
        "{} {}",
        rough(&c2.samples),
        rough(&c1.samples)
    );
    // w_z averaged over 0.5 s (60 samples): on a straight run the raw rate is mostly noise.
    let wz = |s: &[mqnav::frames::ImuSample]| {
        let raw: Vec<f64> = s.iter().map(|x| x.w_b.z).collect();
        raw.windows(60)
            .map(|w| w.iter().sum::<f64>() / 60.0)
            .collect::<Vec<_>>()
    };
    let (a, b) = (wz(&c1.samples), wz(&c2.samples));
    let n = a.len().min(b.len());
    let corr = {
        let (ma, mb) = (
            a[..n].iter().sum::<f64>() / n as f64,
            b[..n].iter().sum::<f64>() / n as f64,
        );
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for k in 0..n {
            sab += (a[k] - ma) * (b[k] - mb);
            saa += (a[k] - ma).powi(2);
            sbb += (b[k] - mb).powi(2);
        }
        sab / (saa * sbb).sqrt()
    };
    assert!(corr > 0.95, "w_z of IMU_c_1 vs IMU_c_2: r = {corr}");
    // Mission a: the morpi_train segment starts at RTK row 172 (IMU row 2064) of ned_a.
    let a = get("a");
    let s0 = a.imus[0].samples[0].t;
    assert!(
        s0 >= 17.2 - a.lag_s - 1e-9 && s0 < 17.2 - a.lag_s + 1.0 / 120.0,
        "{s0}"
    );
    assert_eq!(a.imus[0].report.rows, 5532);
    assert!(
        a.reference[0].t <= s0
            && a.reference.last().unwrap().t >= a.imus[0].samples.last().unwrap().t
    );
    assert!(
        (a.reference.len() as i64 - 462).abs() <= 2,
        "{}",
        a.reference.len()
    );
}

#[test]
fn bundled_sample_loads() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/ansfl-quadrotor-sample");
    let v = load_dir(&dir, &Selection::default()).unwrap();
    let names: Vec<&str> = v.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(
        names,
        vec![
            "Horizontal/path_6",
            "Horizontal/path_12",
            "StraightLine/path_2"
        ]
    );
    for p in &v {
        let ((lo, hi), session) = quad_truth(&p.name);
        assert_eq!(p.session.as_deref(), session);
        assert!(
            p.lag_s >= lo - TOL && p.lag_s <= hi + TOL,
            "{}: {}",
            p.name,
            p.lag_s
        );
        assert_eq!(p.imus.len(), 4);
        for i in &p.imus {
            assert_eq!(
                i.report.repeated_time_rows + i.report.interpolated_samples,
                0
            );
            assert!(i.lag_score > 0.96);
        }
    }
    assert!(dir.join("LICENSE-note.txt").is_file());
}
