//! The network runtime: parity of tract against PyTorch on committed fixtures, and refusal of
//! models whose metadata or shapes do not fit.

use mqnav::mqn::model::{Model, ModelError};
use mqnav::mqn::window::WINDOW;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Compare a model's outputs with a parity fixture written by `training/` (PyTorch, float32).
fn check_parity(model_file: &Path, fixture: &Path) {
    let model = Model::load(model_file).unwrap_or_else(|e| panic!("{e}"));
    let fx: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture).unwrap()).unwrap();
    assert_eq!(fx["format"], "mqnav-parity/1");
    assert_eq!(
        fx["model_sha256"].as_str().unwrap(),
        model.meta.sha256,
        "fixture made for another export"
    );
    let tol = fx["tolerance"].as_f64().unwrap();
    assert!(tol <= 1e-4);
    let cases = fx["cases"].as_array().unwrap();
    assert!(!cases.is_empty());
    for (n, c) in cases.iter().enumerate() {
        let mut w = [[0f32; WINDOW]; 6];
        for (ch, row) in c["input"].as_array().unwrap().iter().enumerate() {
            for (j, v) in row.as_array().unwrap().iter().enumerate() {
                w[ch][j] = v.as_f64().unwrap() as f32;
            }
        }
        let imu = c["imu"].as_u64().map(|x| x as u32);
        let got = model.raw_outputs(&w, imu).unwrap();
        let want: Vec<f64> = c["output"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(got.len(), want.len());
        for (g, e) in got.iter().zip(&want) {
            assert!(
                (*g as f64 - e).abs() <= tol,
                "case {n}: tract {g} vs PyTorch {e} (tolerance {tol})"
            );
        }
    }
}

#[test]
fn shipped_quadrotor_model_matches_pytorch() {
    check_parity(
        &root().join("models/quadrotor-compact.onnx"),
        &root().join("tests/fixtures/parity-quadrotor-compact.json"),
    );
}

#[test]
fn shipped_models_are_small_and_validated() {
    for name in ["quadrotor-compact", "rccar-compact"] {
        let f = root().join(format!("models/{name}.onnx"));
        let m = Model::load(&f).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            m.meta.parameters <= 50_000,
            "{name}: {} parameters",
            m.meta.parameters
        );
        assert!(
            std::fs::metadata(&f).unwrap().len() <= 512 * 1024,
            "{name} over 0.5 MB"
        );
        let train = &m.metadata_json["training"]["data"];
        assert!(
            train.as_array().is_some_and(|a| !a.is_empty()),
            "{name}: metadata must cite its training data"
        );
    }
    let car = Model::load(&root().join("models/rccar-compact.onnx")).unwrap();
    let cites = car.metadata_json["training"]["data"].to_string();
    assert!(
        cites.contains("2411.17430"),
        "the RC-car model must cite the MoRPINet paper: {cites}"
    );
}

/// A copy of the shipped model in a temp folder, with its metadata edited by `edit`.
fn with_metadata(edit: impl Fn(&mut serde_json::Value)) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let onnx = dir.path().join("m.onnx");
    std::fs::copy(root().join("models/quadrotor-compact.onnx"), &onnx).unwrap();
    let mut meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("models/quadrotor-compact.json")).unwrap(),
    )
    .unwrap();
    edit(&mut meta);
    std::fs::write(dir.path().join("m.json"), meta.to_string()).unwrap();
    (dir, onnx)
}

fn refusal(edit: impl Fn(&mut serde_json::Value)) -> String {
    let (_dir, onnx) = with_metadata(edit);
    match Model::load(&onnx) {
        Ok(_) => panic!("model was accepted"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn models_that_do_not_fit_are_refused_with_the_field_named() {
    assert!(refusal(|m| m["window"] = 100.into()).contains("window 100"));
    assert!(refusal(|m| m["sample_rate_hz"] = 100.into()).contains("sample_rate_hz"));
    assert!(refusal(|m| m["input"]["channels"][0] = "w_x".into()).contains("input.channels"));
    assert!(refusal(|m| m["input"]["frame"] = "body FLU".into()).contains("input.frame"));
    assert!(refusal(|m| m["input"]["units"][3] = "deg/s".into()).contains("input.units"));
    assert!(refusal(|m| m["output"]["names"][0] = "speed".into()).contains("output.names"));
    assert!(
        refusal(|m| m["normalisation"]["default"]["std"][2] = 0.into())
            .contains("normalisation.default")
    );
    assert!(refusal(|m| m["format"] = "other/2".into()).contains("format"));
    assert!(refusal(|m| m["sha256"] = "00".into()).contains("sha256"));
    assert!(refusal(|m| {
        m.as_object_mut().unwrap().remove("normalisation");
    })
    .contains("normalisation"));
    // Metadata claiming a different output width than the graph has.
    let e = refusal(|m| {
        m["output"]["names"] = serde_json::json!(["d", "dh"]);
        m["output"]["shape"] = serde_json::json!([1, 2]);
    });
    assert!(e.contains("output shape"), "{e}");
}

#[test]
fn the_metadata_says_the_label_frame_and_the_variance_calibration() {
    use mqnav::mqn::model::LabelFrame;
    use mqnav::nav::navigator::Regressor;
    // The shipped models: the quadrotor's labels in its heading, the car's in the chord (its
    // RTK reference has no attitude); neither variance calibrated at export.
    for (name, frame) in [
        ("quadrotor-compact", LabelFrame::Heading),
        ("rccar-compact", LabelFrame::Chord),
    ] {
        let m = Model::load(&root().join(format!("models/{name}.onnx"))).unwrap();
        let out = m.output();
        assert_eq!(out.frame, Some(frame), "{name}");
        assert!(!out.variance_calibrated, "{name}");
    }
    // A calibrated export, and one from before the keys (no frame stated).
    let (_d, onnx) = with_metadata(|m| {
        m["output"]["variance_calibrated"] =
            serde_json::json!({"factors": [18.0, 1.0, 5.5], "method": "cvfit"});
    });
    assert!(Model::load(&onnx).unwrap().output().variance_calibrated);
    let (_d, onnx) = with_metadata(|m| {
        let o = m["output"].as_object_mut().unwrap();
        o.remove("label_frame");
        o.remove("variance_calibrated");
    });
    let out = Model::load(&onnx).unwrap().output();
    assert_eq!((out.frame, out.variance_calibrated), (None, false));
    // What the filter cannot read is refused with the key named.
    let e = refusal(|m| m["output"]["label_frame"] = "course".into());
    assert!(
        e.contains("output.label_frame") && e.contains("course"),
        "{e}"
    );
    for bad in [
        serde_json::json!([2.0, 1.0]),
        serde_json::json!([2.0, 0.0, 1.0]),
    ] {
        let e = refusal(|m| {
            m["output"]["variance_calibrated"] = serde_json::json!({"factors": bad, "method": "x"})
        });
        assert!(e.contains("output.variance_calibrated"), "{e}");
    }
}

#[test]
fn missing_or_broken_files_are_clear_errors() {
    let e = Model::load(Path::new("/nonexistent/model.onnx")).unwrap_err();
    assert!(
        matches!(e, ModelError::Io { .. }) && e.to_string().contains("/nonexistent/model.json"),
        "{e}"
    );
    let (dir, onnx) = with_metadata(|_| {});
    std::fs::write(&onnx, b"not an onnx file").unwrap();
    let e = Model::load(&onnx).unwrap_err().to_string();
    assert!(e.contains("sha256"), "{e}");
    drop(dir);
}

#[test]
fn a_prediction_is_physical() {
    // A level hover (specific force −g on z, no rotation): the shipped model must predict a small
    // finite displacement with a finite, positive variance.
    let m = Model::load(&root().join("models/quadrotor-compact.onnx")).unwrap();
    let mut w = [[0f32; WINDOW]; 6];
    w[2] = [-9.79; WINDOW];
    let p = m.run(&w, Some(1)).unwrap();
    assert!(p.d.is_finite() && p.d < 8.0, "{p:?}");
    let v = p.var_h.unwrap();
    assert!(v.iter().all(|x| x.is_finite() && *x > 0.0));
}

/// The CI smoke path: a model exported by `python -m mqnav_training.smoke` must load and match
/// PyTorch. scripts/test runs the smoke export first and then this test with MQNAV_SMOKE_DIR set.
#[test]
#[ignore = "needs the Python smoke export; scripts/test runs it"]
fn smoke_export_matches_pytorch() {
    let dir = PathBuf::from(
        std::env::var("MQNAV_SMOKE_DIR").expect("MQNAV_SMOKE_DIR: folder of the smoke export"),
    );
    let onnx = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "onnx"))
        .expect("an .onnx in the smoke folder");
    let fixture = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("parity"))
        })
        .expect("a parity fixture in the smoke folder");
    check_parity(&onnx, &fixture);
}

/// The shipped quadrotor model's out-of-distribution statistics (`models/quadrotor-compact.ood.json`,
/// written by `mqnav ood-stats` from its training sessions) score recorded windows as the gate
/// needs: the bundled sample's periodic Horizontal paths (training sessions 12.25, 12.49) lie
/// within the gate's `admit_below` (4.5), its straight line further out, and a window unlike any
/// flight (a perfectly still IMU) far beyond `refuse_above` (6).
#[test]
fn the_shipped_ood_statistics_tell_training_motion_from_other_motion() {
    use mqnav::dataset::{self, windows::windows, Selection};
    let m = Model::load(&root().join("models/quadrotor-compact.onnx")).unwrap();
    assert!(m.ood.is_some(), "no OOD statistics loaded beside the model");
    let paths = dataset::load_dir(
        &root().join("data/ansfl-quadrotor-sample"),
        &Selection::default(),
    )
    .unwrap();
    let median = |set: &str| {
        let mut d: Vec<f64> = paths
            .iter()
            .filter(|p| p.name.starts_with(set))
            .flat_map(|p| {
                let m = &m;
                (0..p.imus.len()).flat_map(move |ii| {
                    windows(p, ii, WINDOW)
                        .into_iter()
                        .map(move |w| m.ood_distance(&w.input, Some(p.imus[ii].id)).unwrap())
                })
            })
            .collect();
        assert!(d.len() > 50, "{set}: {} windows", d.len());
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    };
    let (pts, straight) = (median("Horizontal"), median("StraightLine"));
    assert!(pts < 4.0, "Horizontal median D {pts}");
    assert!(
        straight > pts + 0.5,
        "StraightLine median D {straight} vs Horizontal {pts}"
    );
    let mut still = [[0f32; WINDOW]; 6];
    still[2] = [-9.79; WINDOW];
    let d = m.ood_distance(&still, Some(1)).unwrap();
    assert!(d > 20.0, "a still IMU at D {d}");
}

/// A copy of the shipped quadrotor model with an edited OOD file beside it.
fn with_ood(edit: impl Fn(&mut String)) -> (tempfile::TempDir, PathBuf) {
    let (dir, onnx) = with_metadata(|_| {});
    let mut text =
        std::fs::read_to_string(root().join("models/quadrotor-compact.ood.json")).unwrap();
    edit(&mut text);
    std::fs::write(dir.path().join("m.ood.json"), text).unwrap();
    (dir, onnx)
}

#[test]
fn ood_statistics_for_another_export_are_ignored_and_broken_ones_refused() {
    let (_d, onnx) = with_ood(|_| {});
    assert!(Model::load(&onnx).unwrap().ood.is_some());
    // Written for another export (a retrained model): ignored, the model still loads.
    let (_d, onnx) =
        with_ood(|t| *t = t.replace("\"model_sha256\": \"5b", "\"model_sha256\": \"00"));
    assert!(Model::load(&onnx).unwrap().ood.is_none());
    // Not JSON, or a covariance that is not one: the model is refused, naming the file.
    let (_d, onnx) = with_ood(|t| t.truncate(10));
    let e = Model::load(&onnx).unwrap_err().to_string();
    assert!(e.contains("m.ood.json"), "{e}");
    let (_d, onnx) = with_ood(|t| {
        *t = t.replacen(
            "\"covariance\": [\n    [\n      ",
            "\"covariance\": [\n    [\n      -",
            1,
        )
    });
    let e = Model::load(&onnx).unwrap_err().to_string();
    assert!(
        e.contains("m.ood.json") && e.contains("positive definite"),
        "{e}"
    );
}
