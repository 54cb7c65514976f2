//! `mqnav ood-stats`: a model's out-of-distribution statistics from an exported windows folder
//! (what a fitted model was fitted on) equal those from the dataset itself, only the model's
//! fitting flights enter, bad folders are clear errors, and a fitted model without its
//! statistics is warned about where it is loaded (issue 12).

use mqnav::mqn::model::{Model, OodState};
use std::path::{Path, PathBuf};
use std::process::Command;

const MQNAV: &str = env!("CARGO_BIN_EXE_mqnav");

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn sample() -> PathBuf {
    root().join("data/ansfl-quadrotor-sample")
}

fn mqnav(args: &[&str]) -> std::process::Output {
    Command::new(MQNAV).args(args).output().unwrap()
}

fn ok(out: &std::process::Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// The shipped quadrotor model copied into `dir` as m.onnx, its metadata edited by `edit`.
fn model_copy(dir: &Path, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    let onnx = dir.join("m.onnx");
    std::fs::copy(root().join("models/quadrotor-compact.onnx"), &onnx).unwrap();
    let text = std::fs::read_to_string(root().join("models/quadrotor-compact.json")).unwrap();
    let mut meta: serde_json::Value = serde_json::from_str(&text).unwrap();
    edit(&mut meta);
    std::fs::write(dir.join("m.json"), meta.to_string()).unwrap();
    onnx
}

fn stats(file: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A temp folder with a copy of the shipped model and the sample's `paths` exported by `mqnav
/// windows` into `w`.
fn exported(paths: &str, stride: &str) -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let onnx = model_copy(dir.path(), |_| {});
    let w = dir.path().join("w");
    let data = sample();
    let args = [
        "windows",
        "--data",
        s(&data),
        "--paths",
        paths,
        "--stride",
        stride,
        "--out",
    ];
    ok(&mqnav(&[&args[..], &[s(&w)]].concat()));
    (dir, onnx, w)
}

#[test]
fn statistics_from_exported_windows_are_the_datasets_and_only_the_fitted_flights_enter() {
    let (dir, onnx, w) = exported("Horizontal", "60");
    let d = dir.path();
    let (a, b) = (d.join("a.json"), d.join("b.json"));
    ok(&mqnav(&[
        "ood-stats",
        "--data",
        s(&sample()),
        "--paths",
        "Horizontal",
        "--model",
        s(&onnx),
        "--out",
        s(&a),
    ]));
    ok(&mqnav(&[
        "ood-stats",
        "--windows",
        s(&w),
        "--model",
        s(&onnx),
        "--out",
        s(&b),
    ]));
    // The same windows, so the same statistics (the shipped model lists no flights: its
    // training sessions select, as from the dataset).
    let (a, b) = (stats(&a), stats(&b));
    assert!(a["windows"].as_u64().unwrap() >= 120);
    assert_eq!(a["windows"], b["windows"]);
    assert_eq!(a["mean"], b["mean"]);
    assert_eq!(a["covariance"], b["covariance"]);
    // A fitted model names its flights: only their windows enter, keyed by its own export.
    let one = d.join("one");
    std::fs::create_dir(&one).unwrap();
    let fitted = model_copy(&one, |m| {
        m["training"]["flights"] = serde_json::json!(["ansfl-quadrotor/Horizontal/path_6"]);
        m["training"]["sessions"] = serde_json::json!(["12.25"]);
    });
    let said = ok(&mqnav(&[
        "ood-stats",
        "--windows",
        s(&w),
        "--model",
        s(&fitted),
    ]));
    let c = stats(&one.join("m.ood.json"));
    let rows = std::fs::read_to_string(w.join("windows.jsonl")).unwrap();
    let path6 = rows
        .lines()
        .filter(|l| l.contains("\"Horizontal/path_6\""))
        .count();
    assert!(path6 >= 120 && (path6 as u64) < a["windows"].as_u64().unwrap());
    assert_eq!(c["windows"].as_u64(), Some(path6 as u64), "{said}");
    assert!(said.contains("1 skipped"), "{said}");
    let m = Model::load(&fitted).unwrap();
    assert_eq!(m.ood_state, OodState::Loaded { windows: path6 });
    assert!(m.ood_warning().is_none());
    // A flight that is not in the folder: refused, naming the flights it looked for.
    let none = d.join("none");
    std::fs::create_dir(&none).unwrap();
    let other = model_copy(&none, |m| {
        m["training"]["flights"] = serde_json::json!(["tlog/x.tlog#0"]);
    });
    let out = mqnav(&["ood-stats", "--windows", s(&w), "--model", s(&other)]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("tlog/x.tlog#0"), "{e}");
}

#[test]
fn a_broken_windows_folder_is_a_clear_error() {
    let (_dir, onnx, w) = exported("Horizontal/path_6", "120");
    let err = |what: &str| {
        let out = mqnav(&["ood-stats", "--windows", s(&w), "--model", s(&onnx)]);
        assert!(!out.status.success(), "{what}: accepted");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    // One row too few in windows.jsonl.
    let rows = std::fs::read_to_string(w.join("windows.jsonl")).unwrap();
    let fewer: Vec<&str> = rows.lines().skip(1).collect();
    std::fs::write(w.join("windows.jsonl"), fewer.join("\n")).unwrap();
    let e = err("a row short");
    assert!(
        e.contains("windows.jsonl") && e.contains("rows for the"),
        "{e}"
    );
    // A row that is not JSON, named by its line.
    std::fs::write(w.join("windows.jsonl"), format!("{rows}{{not json\n")).unwrap();
    let e = err("bad line");
    assert!(e.contains("windows.jsonl") && e.contains("line"), "{e}");
    std::fs::write(w.join("windows.jsonl"), &rows).unwrap();
    // A truncated inputs.npy.
    let npy = std::fs::read(w.join("inputs.npy")).unwrap();
    std::fs::write(w.join("inputs.npy"), &npy[..npy.len() / 2]).unwrap();
    let e = err("truncated");
    assert!(e.contains("inputs.npy"), "{e}");
    // No folder at all.
    std::fs::remove_file(w.join("inputs.npy")).unwrap();
    let e = err("missing");
    assert!(e.contains("inputs.npy"), "{e}");
}

/// mqnavd with `config` until its link is open, then SIGTERM: its log.
fn run_daemon(config: &Path) -> String {
    use std::io::{BufRead, Read};
    let mut child = Command::new(env!("CARGO_BIN_EXE_mqnavd"))
        .arg("--config")
        .arg(config)
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut log = String::new();
    // The signal handler is in place once the link is open.
    while !log.contains("link open") {
        if err.read_line(&mut log).unwrap() == 0 {
            break;
        }
    }
    let pid = child.id().to_string();
    Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    err.read_to_string(&mut log).unwrap();
    let st = child.wait().unwrap();
    assert_eq!(st.code(), Some(0), "{log}");
    log
}

#[test]
fn a_fitted_model_without_its_statistics_is_warned_about() {
    let dir = tempfile::tempdir().unwrap();
    let fitted = |d: &Path, ood: serde_json::Value| {
        model_copy(d, |m| {
            m["training"]["base_model"] = serde_json::json!({"name": "quadrotor-compact"});
            if !ood.is_null() {
                m["ood"] = ood.clone();
            }
        })
    };
    // Fitted before the fit wrote them (no `ood` entry), and none beside it.
    let a = dir.path().join("a");
    std::fs::create_dir(&a).unwrap();
    let m = Model::load(&fitted(&a, serde_json::Value::Null)).unwrap();
    assert_eq!(m.ood_state, OodState::Absent);
    let w = m.ood_warning().expect("a warning");
    assert!(
        w.contains("m.ood.json") && w.contains("without an out-of-distribution score"),
        "{w}"
    );
    // The fit wrote them, but they belong to another export.
    let b = dir.path().join("b");
    std::fs::create_dir(&b).unwrap();
    let onnx = fitted(&b, serde_json::json!({"file": "m.ood.json"}));
    let text = std::fs::read_to_string(root().join("models/quadrotor-compact.ood.json")).unwrap();
    std::fs::write(
        b.join("m.ood.json"),
        text.replace("\"model_sha256\": \"5b", "\"model_sha256\": \"00"),
    )
    .unwrap();
    let m = Model::load(&onnx).unwrap();
    assert!(matches!(m.ood_state, OodState::OtherExport(_)));
    assert!(m.ood_warning().unwrap().contains("another export"));
    // Gated as its base by choice (the base had none), and the shipped models: no warning.
    let c = dir.path().join("c");
    std::fs::create_dir(&c).unwrap();
    let onnx = fitted(
        &c,
        serde_json::json!({"file": null, "why": "base-has-none"}),
    );
    assert!(Model::load(&onnx).unwrap().ood_warning().is_none());
    let car = Model::load(&root().join("models/rccar-compact.onnx")).unwrap();
    assert!(car.ood_state == OodState::Absent && car.ood_warning().is_none());
    let quad = Model::load(&root().join("models/quadrotor-compact.onnx")).unwrap();
    assert!(matches!(quad.ood_state, OodState::Loaded { windows } if windows > 1000));
    // The daemon says so before it starts, and counts it in its last line.
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let cfg = a.join("mqnavd.yaml");
    std::fs::write(
        &cfg,
        format!("link: {{connection: 'udpin:127.0.0.1:{port}'}}\nmodel: {{path: m.onnx}}\n"),
    )
    .unwrap();
    let log = run_daemon(&cfg);
    assert!(
        log.contains("WARN") && log.contains("without an out-of-distribution score"),
        "{log}"
    );
    assert!(
        log.contains("network_ood_statistics=\"absent\"") && log.contains("network_ood_warnings=1"),
        "{log}"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_mqnavd"))
        .args(["--check-config", "--config", s(&cfg)])
        .output()
        .unwrap();
    let summary = ok(&out);
    assert!(
        summary.contains("gate the periodicity detector alone") && summary.contains("warning"),
        "{summary}"
    );
}
