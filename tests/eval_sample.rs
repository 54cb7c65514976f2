//! End-to-end evaluation on the bundled sample flights (data/ansfl-quadrotor-sample, CC BY 4.0):
//! the estimator through the same `eval::run` that `mqnav eval` uses, and the CLI's JSON report.

use mqnav::dataset::{self, Selection, Trajectory};
use mqnav::eval::{self, metrics::ErrorStats, RunContext, Scenario, Variant};
use mqnav::mqn::model::Model;
use mqnav::nav::config::EstimatorConfig;
use mqnav::nav::navigator::NavigatorConfig;
use std::path::{Path, PathBuf};

fn sample_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/ansfl-quadrotor-sample")
}

fn ctx(with_model: bool) -> RunContext {
    let model = with_model.then(|| {
        let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/quadrotor-compact.onnx");
        std::sync::Arc::new(Model::load(&f).unwrap())
    });
    RunContext {
        estimator: EstimatorConfig::default(),
        navigator: NavigatorConfig::default(),
        model,
    }
}

#[test]
fn ins_gnss_beats_raw_gnss_on_every_sample_path() {
    let paths = dataset::load_dir(&sample_dir(), &Selection::default()).unwrap();
    assert_eq!(paths.len(), 3);
    let cfg = EstimatorConfig::default();
    let c = ctx(false);
    for p in &paths {
        let mut pooled = ErrorStats::default();
        let mut raw = ErrorStats::default();
        for imu in &p.imus {
            for d in 0..5 {
                let o = eval::run(Scenario::InsGnss, Variant::Ours, p, imu, d, &c, false).unwrap();
                // No run may lose the track: a diverged filter shows as tens of metres.
                assert!(
                    o.errors.max < 25.0,
                    "{} IMU {} draw {d}: max {:.1} m",
                    p.name,
                    imu.id,
                    o.errors.max
                );
                pooled.merge(&o.errors);
                let fixes =
                    mqnav::eval::gnss_sim::simulate(&cfg.gnss.simulation, p, imu.id, d, 0.0, 1e9);
                for f in &fixes {
                    raw.add(
                        &(f.p_n
                            - mqnav::dataset::interpolate_reference(&p.reference, f.t).unwrap()),
                    );
                }
            }
        }
        // The raw fixes have a 3-D RMSE of √(3²+3²+5²) = 6.6 m; fusing them with the INS must do
        // clearly better (the shared-data figure is 4.5–4.8 m).
        assert!(
            (raw.rmse() - 6.56).abs() < 0.5,
            "raw GNSS {:.2}",
            raw.rmse()
        );
        assert!(
            pooled.rmse() < 5.5,
            "{}: INS/GNSS RMSE {:.2} m",
            p.name,
            pooled.rmse()
        );
    }
}

#[test]
fn pure_ins_drifts_by_tens_to_hundreds_of_metres_on_a_straight_line() {
    let sel = Selection {
        paths: vec!["StraightLine/path_2".into()],
        imus: vec![],
    };
    let paths = dataset::load_dir(&sample_dir(), &sel).unwrap();
    assert_eq!(paths[0].trajectory, Trajectory::StraightLine);
    let c = ctx(false);
    let mut s = ErrorStats::default();
    for imu in &paths[0].imus {
        s.merge(
            &eval::run(Scenario::Ins, Variant::Ours, &paths[0], imu, 0, &c, false)
                .unwrap()
                .errors,
        );
    }
    // 15 s of unaided MEMS INS with ~1 °/s and ~0.5 m/s² turn-on biases: the paper reports 226 m
    // on its straight lines, KF-GINS 147 m on these; we measure 62 m on this path.
    assert!(
        s.rmse() > 10.0 && s.rmse() < 300.0,
        "pure INS RMSE {:.1} m",
        s.rmse()
    );
}

#[test]
fn network_bounds_the_outage_on_the_sample_flights() {
    // S6 with the shipped quadrotor model: GNSS for 10 s, then the navigator alone. (These sample
    // paths are from training sessions of the model: this checks the machinery, not the figure.)
    let sel = Selection {
        paths: vec!["Horizontal".into()],
        imus: vec![],
    };
    let paths = dataset::load_dir(&sample_dir(), &sel).unwrap();
    let (with, without) = (ctx(true), ctx(false));
    let (mut ours, mut ins) = (ErrorStats::default(), ErrorStats::default());
    let mut updates = 0;
    for p in &paths {
        for imu in &p.imus {
            let o = eval::run(Scenario::Outage, Variant::Ours, p, imu, 0, &with, false).unwrap();
            // The periodicity gate decides per window; path_12's slow S-curve mostly keeps it shut.
            updates += o.nav.network_updates;
            ours.merge(&o.errors);
            ins.merge(
                &eval::run(Scenario::Outage, Variant::Ours, p, imu, 0, &without, false)
                    .unwrap()
                    .errors,
            );
        }
    }
    assert!(updates > 20, "{updates} network updates");
    assert!(
        ours.rmse() < 25.0,
        "outage RMSE with the network {:.1} m",
        ours.rmse()
    );
    // Measured: 15.7 m against 36.7 m for the INS alone (with the same AHRS heading updates).
    assert!(
        ours.rmse() < ins.rmse() / 2.0,
        "network {:.1} m vs unaided {:.1} m",
        ours.rmse(),
        ins.rmse()
    );
}

#[test]
fn s7_has_the_receiver_with_velocity_for_10_s_and_the_barometer_throughout() {
    let sel = Selection {
        paths: vec!["StraightLine/path_2".into()],
        imus: vec![1],
    };
    let paths = dataset::load_dir(&sample_dir(), &sel).unwrap();
    let (p, imu) = (&paths[0], &paths[0].imus[0]);
    let o = eval::run(
        Scenario::FieldOutage,
        Variant::InsNetwork,
        p,
        imu,
        0,
        &ctx(true),
        false,
    )
    .unwrap();
    let t0 = eval::initial_state(p, imu, &mqnav::earth::Origin::protocol_default())
        .unwrap()
        .1
        .t;
    let t_end = p
        .reference
        .last()
        .unwrap()
        .t
        .min(imu.samples.last().unwrap().t);
    // 1-Hz fixes in (t0, t0 + 10], each with the receiver's velocity.
    assert_eq!(o.fixes.len(), 10, "{:?}", o.fixes);
    assert!(o
        .fixes
        .iter()
        .all(|f| f.t <= t0 + 10.0 + 1e-9 && f.vel.is_some()));
    // The barometer at 10 Hz to the end of the path.
    let want = ((t_end - t0) * 10.0).floor() as u64;
    assert!(
        o.nav.baro_samples.abs_diff(want) <= 1,
        "{} barometer samples, want {want}",
        o.nav.baro_samples
    );
    // The outage is scored from the loss to the end.
    let s = o.outage.unwrap();
    assert!(
        (s.length_s - (t_end - t0 - 10.0)).abs() < 0.15,
        "{}",
        s.length_s
    );
    assert_eq!(s.errors.len() as u64, o.errors.n);
    assert!(s.distance_m > 10.0);
    // S6 on the same draw has the same position fixes, without velocity, and no barometer.
    let s6 = eval::run(
        Scenario::Outage,
        Variant::Ours,
        p,
        imu,
        0,
        &ctx(true),
        false,
    )
    .unwrap();
    assert!(s6
        .fixes
        .iter()
        .zip(&o.fixes)
        .all(|(a, b)| a.p_n == b.p_n && a.vel.is_none()));
    assert_eq!(s6.nav.baro_samples, 0);
}

#[test]
fn network_scenarios_without_a_model_are_refused_clearly() {
    let paths = dataset::load_dir(&sample_dir(), &Selection::default()).unwrap();
    let e = eval::run(
        Scenario::MqnEkf,
        Variant::Ours,
        &paths[0],
        &paths[0].imus[0],
        0,
        &ctx(false),
        false,
    )
    .unwrap_err();
    assert!(e.to_string().contains("needs a model"), "{e}");
}

#[test]
fn cli_eval_writes_the_documented_json_and_a_plot() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("eval.json");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mqnav"))
        .args(["eval", "--data"])
        .arg(sample_dir())
        .args(["--draws", "2", "--json"])
        .arg(&json)
        .arg("--plots")
        .arg(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("INS/GNSS fusion with 1Hz GNSS position updates"),
        "{stdout}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let s1 = &v["scenarios"][0];
    assert_eq!(s1["id"], "S1");
    let ds = &s1["datasets"][0];
    assert_eq!(ds["dataset"], "ansfl-quadrotor");
    for k in ["rmse_m", "hrmse_m", "max_m", "rmse_sd_m"] {
        assert!(
            ds[k].as_f64().is_some_and(|x| x.is_finite() && x > 0.0),
            "{k}: {}",
            ds[k]
        );
    }
    assert_eq!(ds["draws"], 2);
    assert_eq!(ds["paths"].as_array().unwrap().len(), 3);
    assert_eq!(ds["paths"][0]["imus"].as_array().unwrap().len(), 4);
    assert!(v["tables"]["ins_gnss"][0]["improvement_pct"]
        .as_f64()
        .is_some());
    assert_eq!(v["scenarios"][1]["id"], "S2");
    // S3–S6, each as the paper's method and ours, S7 for the INS alone, with the motion
    // constraints, with the network and with both, and the network tables.
    let ids: Vec<String> = v["scenarios"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| format!("{}/{}", s["id"], s["variant"]))
        .collect();
    assert_eq!(ids.len(), 14, "{ids:?}");
    for id in [
        "\"S6\"/\"ours\"",
        "\"S7\"/\"ins\"",
        "\"S7\"/\"ins+constraints\"",
        "\"S7\"/\"ins+network\"",
    ] {
        assert!(ids.contains(&id.to_string()), "{id} in {ids:?}");
    }
    // The consistency figure where there is a covariance, none for dead reckoning.
    let nees = ds["mean_nees"].as_f64().unwrap();
    assert!(nees > 0.5 && nees < 5.0, "S1 NEES {nees}");
    assert!(v["scenarios"][2]["datasets"][0]["mean_nees"].is_null());
    // The outage figures of S7: 3 paths × 4 IMUs × 2 draws.
    let s7 = v["scenarios"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["id"] == "S7" && s["variant"] == "ins+network")
        .unwrap();
    let o = &s7["datasets"][0]["outage"];
    assert_eq!(o["runs"], 24, "{o}");
    assert_eq!(o["marks"][0]["after_s"], 5.0);
    assert!(o["marks"][0]["median_m"].as_f64().is_some_and(|x| x > 0.0));
    assert!(o["time_to_10m_median_s"].as_f64().is_some());
    assert!(o["curve"].as_array().unwrap().len() > 50);
    assert!(v["scenarios"][0]["datasets"][0]["outage"].is_null());
    assert!(
        stdout.contains("== Outage after 10 s on ansfl-quadrotor"),
        "{stdout}"
    );
    let svg = std::fs::read_to_string(dir.path().join("ansfl-quadrotor-outage.svg")).unwrap();
    assert!(
        svg.contains("S7 field-outage (ins+network)"),
        "outage plot content"
    );
    let dist = &v["tables"]["distance"][0];
    assert!(
        dist["drmse_m"].as_f64().is_some_and(|x| x > 0.0 && x < 3.0),
        "{dist}"
    );
    assert!(v["tables"]["dead_reckoning"][0]["mqn_ekf_ours_m"]
        .as_f64()
        .is_some());
    assert!(v["tables"]["mqn_ins_gnss"][0]["improvement_ours_pct"]
        .as_f64()
        .is_some());
    assert!(v["paths"][0]["lag_s"].as_f64().is_some());
    let svg = std::fs::read_to_string(dir.path().join("ansfl-quadrotor-tracks.svg")).unwrap();
    assert!(
        svg.contains("<svg") && svg.contains("reference") && svg.contains("polyline"),
        "plot content"
    );
}

#[test]
fn cli_rejects_bad_arguments_with_a_clear_message() {
    let run = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_mqnav"))
            .args(args)
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stderr).to_string(),
        )
    };
    let (ok, err) = run(&["eval", "--data", "/nonexistent/folder"]);
    assert!(!ok && err.contains("/nonexistent/folder"), "{err}");
    let (ok, err) = run(&[
        "eval",
        "--data",
        sample_dir().to_str().unwrap(),
        "--scenario",
        "S9",
    ]);
    assert!(!ok && err.contains("S9"), "{err}");
    let (ok, err) = run(&[
        "eval",
        "--data",
        sample_dir().to_str().unwrap(),
        "--paths",
        "path_99",
    ]);
    assert!(!ok && err.contains("path_99"), "{err}");
}

/// `--navigator` sets the navigator's keys (here: the periodicity gate off), the JSON records
/// them, and the outage's network windows are accounted for by fate (issue 12 item 5).
#[test]
fn cli_eval_takes_a_navigator_file_and_reports_the_fate_of_outage_windows() {
    let dir = std::env::temp_dir().join(format!("mqnav-eval-nav-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = |nav: Option<&str>, name: &str| -> serde_json::Value {
        let json = dir.join(format!("{name}.json"));
        let mut args: Vec<String> = [
            "eval",
            "--data",
            sample_dir().to_str().unwrap(),
            "--paths",
            "StraightLine/path_2",
            "--imus",
            "1",
            "--scenario",
            "S6,S7",
            "--draws",
            "1",
            "--plots",
            "none",
            "--threads",
            "1",
            "--json",
            json.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        if let Some(text) = nav {
            let f = dir.join(format!("{name}.yaml"));
            std::fs::write(&f, text).unwrap();
            args.extend(["--navigator".to_string(), f.display().to_string()]);
        }
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_mqnav"))
            .args(&args)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
    };
    // A row's window figures (S7 INS + network unless named).
    let windows_of = |v: &serde_json::Value, id: &str, variant: &str| {
        let sc = v["scenarios"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["id"] == id && s["variant"] == variant)
            .unwrap()
            .clone();
        sc["datasets"][0]["outage"]["network_windows"].clone()
    };
    let windows = |v: &serde_json::Value| windows_of(v, "S7", "ins+network");
    let fate = |w: &serde_json::Value, f: &str| {
        w["by_fate"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["fate"] == f)
            .unwrap()["windows"]
            .as_u64()
            .unwrap()
    };
    let gated = run(Some("ood_gate: {enabled: false}\n"), "detector");
    // Unset: the platform's, on for the quadrotor (the fates below).
    assert_eq!(
        gated["navigator"]["require_periodic"],
        serde_json::Value::Null
    );
    let w = windows(&gated);
    let n = w["windows"].as_u64().unwrap();
    assert!(n >= 2, "{w}");
    assert_eq!(
        w["used"]["windows"].as_u64().unwrap() + w["left_out"]["windows"].as_u64().unwrap(),
        n
    );
    // A straight line is what the periodicity detector is for: it keeps every window out.
    assert_eq!(fate(&w, "periodicity"), n, "{w}");
    // The default: the OOD gate (the model has its statistics) admits the straight line's
    // windows, which lie near the training windows, without asking the detector.
    let default = run(None, "default");
    assert_eq!(default["navigator"]["ood_gate"]["enabled"], true);
    let w = windows(&default);
    assert_eq!(w["windows"].as_u64().unwrap(), n);
    assert_eq!(fate(&w, "periodicity"), 0, "{w}");
    assert!(w["used"]["windows"].as_u64().unwrap() > 0, "{w}");
    // The paper's method keeps the paper's gate, the periodicity detector alone, whatever
    // our OOD gate says: it keeps the straight line's windows out.
    let paper = windows_of(&default, "S6", "paper");
    let n_paper = paper["windows"].as_u64().unwrap();
    assert!(n_paper >= 2, "{paper}");
    assert_eq!(fate(&paper, "periodicity"), n_paper, "{paper}");
    let open = run(Some("require_periodic: false\n"), "open");
    assert_eq!(open["navigator"]["require_periodic"], false);
    let w = windows(&open);
    assert_eq!(w["windows"].as_u64().unwrap(), n);
    assert_eq!(fate(&w, "periodicity"), 0, "{w}");
    assert!(w["used"]["windows"].as_u64().unwrap() > 0, "{w}");
    // An unknown key is refused with its name.
    let f = dir.join("bad.yaml");
    std::fs::write(&f, "require_periodik: false\n").unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_mqnav"))
        .args([
            "eval",
            "--data",
            sample_dir().to_str().unwrap(),
            "--scenario",
            "S7",
        ])
        .args([
            "--draws",
            "1",
            "--plots",
            "none",
            "--navigator",
            f.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("require_periodik"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
