//! The `model-metadata` target: a model's metadata JSON → `Model::load` (parse and validate).

use crate::engine::Rng;
use mqnav::mqn::window::WINDOW;

const MODELS: [&str; 2] = [
    include_str!("../../../models/quadrotor-compact.json"),
    include_str!("../../../models/rccar-compact.json"),
];

pub(super) fn seeds() -> Vec<Vec<u8>> {
    MODELS.iter().map(|t| t.as_bytes().to_vec()).collect()
}

/// A metadata file with one number, string or array replaced.
pub(super) fn generate(rng: &mut Rng) -> Vec<u8> {
    let mut v: serde_json::Value = serde_json::from_str(MODELS[rng.below(MODELS.len())]).unwrap();
    let repl = [
        serde_json::json!(null),
        serde_json::json!(0),
        serde_json::json!(-1),
        serde_json::json!(1e308),
        serde_json::json!(18446744073709551615u64),
        serde_json::json!(""),
        serde_json::json!([]),
        serde_json::json!([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        serde_json::json!({}),
        serde_json::json!(true),
        serde_json::json!("mqnav-model/1"),
        serde_json::json!([1, 6, 120]),
    ];
    for _ in 0..1 + rng.below(3) {
        // Walk to a random node: a path of keys and indices, then replace it.
        let mut node = &mut v;
        for _ in 0..rng.below(5) {
            let step = match &*node {
                serde_json::Value::Object(o) if !o.is_empty() => Some(serde_json::Value::String(
                    o.keys().nth(rng.below(o.len())).unwrap().clone(),
                )),
                serde_json::Value::Array(a) if !a.is_empty() => {
                    Some(serde_json::json!(rng.below(a.len())))
                }
                _ => None,
            };
            node = match step {
                Some(serde_json::Value::String(k)) => node.get_mut(k.as_str()).unwrap(),
                Some(i) => node.get_mut(i.as_u64().unwrap() as usize).unwrap(),
                None => break,
            };
        }
        *node = repl[rng.below(repl.len())].clone();
    }
    serde_json::to_vec(&v).unwrap()
}

struct ModelDir {
    dir: tempfile::TempDir,
}

thread_local! {
    static MODEL_DIR: ModelDir = {
        let dir = tempfile::tempdir().expect("a temporary directory");
        // An empty ONNX file: loading stops at its checksum, after the metadata is validated.
        std::fs::write(dir.path().join("m.onnx"), b"").expect("writing m.onnx");
        ModelDir { dir }
    };
}

pub(super) fn run(data: &[u8]) -> Result<(), String> {
    MODEL_DIR.with(|d| {
        let onnx = d.dir.path().join("m.onnx");
        let json = d.dir.path().join("m.json");
        std::fs::write(&json, data).map_err(|e| format!("harness: {e}"))?;
        let err = match mqnav::mqn::model::Model::load(&onnx) {
            Ok(_) => return Err("an empty ONNX file loaded".into()),
            Err(e) => e,
        };
        let msg = err.to_string();
        ensure!(
            msg.contains("m.json") || msg.contains("m.onnx"),
            "error without the file: {msg}"
        );
        if msg.contains("does not match the metadata") {
            // The metadata passed validation: it must be what the runtime relies on.
            // As `Model::load` reads it: a JSON value first (the last of duplicate keys wins).
            let m: mqnav::mqn::model::Metadata = serde_json::from_slice(data)
                .and_then(serde_json::from_value)
                .map_err(|e| format!("validated metadata does not parse: {e}"))?;
            ensure!(
                m.format == mqnav::mqn::model::FORMAT,
                "format {:?}",
                m.format
            );
            ensure!(m.window == WINDOW, "window {}", m.window);
            ensure!(m.input.shape == [1, 6, WINDOW], "shape {:?}", m.input.shape);
            let norms =
                std::iter::once(&m.normalisation.default).chain(m.normalisation.per_imu.values());
            for n in norms {
                ensure!(
                    n.mean.len() == 6
                        && n.std.len() == 6
                        && n.mean.iter().all(|x| x.is_finite())
                        && n.std.iter().all(|x| x.is_finite() && *x > 0.0),
                    "validated normaliser {n:?}"
                );
            }
            ensure!(
                m.output.shape.len() == 2 && m.output.shape[1] == m.output.names.len(),
                "output {:?}",
                m.output
            );
        }
        Ok(())
    })
}
