"""The fitting command: the shipped model read back from its ONNX, and the refusal."""

import numpy as np
import pytest

from conftest import REPO
from mqnav_training import fit
from mqnav_training.engine import predict
from mqnav_training.export import onnxruntime_outputs


def test_the_shipped_model_read_back_from_onnx_matches_onnxruntime():
    onnx_path = REPO / "models" / "quadrotor-compact.onnx"
    model, meta = fit.load_compact_from_onnx(onnx_path)
    x = np.random.default_rng(1).normal(size=(5, 6, 120)).astype(np.float32)
    want = onnxruntime_outputs(onnx_path, x)
    if want is None:
        pytest.skip("onnxruntime not installed")
    got = predict(model, x)
    assert np.abs(got - want).max() < 1e-4


def test_too_few_windows_are_refused_with_the_count_needed(tiny_windows, tmp_path):
    with pytest.raises(SystemExit) as e:
        fit.main(["--windows", str(tiny_windows), "--out", str(tmp_path / "m.onnx"), "--min-windows", "100"])
    msg = str(e.value)
    assert "at least 100 needed" in msg and "training windows" in msg


def test_fit_from_no_model_records_its_provenance(tiny_windows, tmp_path):
    import json

    out = tmp_path / "m.onnx"
    fit.main(["--windows", str(tiny_windows), "--out", str(out), "--min-windows", "10", "--epochs", "1",
              "--no-ood-stats"])
    meta = json.loads(out.with_suffix(".json").read_text())
    t = meta["training"]
    assert t["base_model"] is None and t["label_source"] == "reference"
    assert t["flights"] and meta["validation"]["windows"] > 0
    # Not calibrated: the filter applies its platform's inflation; the frame is the windows'.
    assert meta["output"]["variance_calibrated"] is None
    assert meta["output"]["label_frame"] == "heading"


def test_fitting_a_base_is_cross_validated_and_records_the_choice(tiny_windows, tmp_path):
    import json

    out = tmp_path / "m.onnx"
    fit.main(["--windows", str(tiny_windows), "--base", str(REPO / "models" / "quadrotor-compact.onnx"),
              "--out", str(out), "--min-windows", "10", "--no-ood-stats"])
    meta = json.loads(out.with_suffix(".json").read_text())
    cv = meta["training"]["cv"]
    # the folds are the training flights (one of the three is held out for validation by default)
    assert cv["folds"] == meta["training"]["flights"] and len(cv["folds"]) == 2
    assert cv["chosen"] in cv["candidates"] and cv["refused"] == (cv["chosen"] == "base")
    assert meta["training"]["base_model"]["sha256"] and all(k >= 1.0 for k in cv["variance"]["factor"])
    # The variance factors folded into the model are in its output's metadata, for the filter.
    cal = meta["output"]["variance_calibrated"]
    assert cal["factors"] == cv["variance"]["factor"] and "cvfit" in cal["method"]
    assert meta["output"]["label_frame"] == "heading"


def test_a_refused_fit_keeps_the_base_models_frame():
    car = {"platform": "rc-car", "output": {"label_frame": "chord"}}
    w = type("W", (), {"meta": [{"frame": "heading"}]})()
    assert fit.fitted_frame(car, w, refused=True) == "chord"
    assert fit.fitted_frame(car, w, refused=False) == "heading"
    # A base exported before the key: its platform's labels.
    assert fit.fitted_frame({"platform": "rc-car", "output": {}}, w, refused=True) == "chord"
    assert fit.fitted_frame({"platform": "quadrotor", "output": {}}, w, refused=True) == "heading"


def _features(x: np.ndarray, imus: np.ndarray, norm: dict) -> np.ndarray:
    """src/mqn/ood.rs's window statistics, computed here independently: per channel after the
    model's normalisation (per IMU, else the default), the mean and the log standard deviation."""
    out = []
    for w, k in zip(x.astype(np.float64), imus):
        n = norm["per_imu"].get(str(int(k)), norm["default"])
        z = (w - np.array(n["mean"])[:, None]) / np.array(n["std"])[:, None]
        out.append(np.concatenate([z.mean(axis=1), np.log(np.maximum(z.std(axis=1), 1e-4))]))
    return np.array(out)


def test_a_fitted_model_carries_ood_statistics_of_its_fitting_windows(ood_windows, tmp_path, mqnav_binary):
    import json

    from mqnav_training.data import load_windows
    from mqnav_training.export import sha256_file
    from mqnav_training.oodstats import ood_path

    out = tmp_path / "m.onnx"
    fit.main(["--windows", str(ood_windows), "--base", str(REPO / "models" / "quadrotor-compact.onnx"),
              "--out", str(out), "--min-windows", "10", "--method", "finetune", "--epochs", "1",
              "--mqnav", mqnav_binary])
    meta = json.loads(out.with_suffix(".json").read_text())
    st = json.loads(ood_path(out).read_text())
    # keyed by this export, as mqnavd checks; recorded in the metadata
    assert st["format"] == "mqnav-ood/1" and st["model_sha256"] == meta["sha256"] == sha256_file(out)
    rec = meta["ood"]
    assert rec["file"] == "m.ood.json" and rec["sha256"] == sha256_file(ood_path(out))
    # over the fitting flights only (p0 is the held-out validation flight)
    assert meta["training"]["flights"] == ["synthetic/p1", "synthetic/p2"]
    assert st["windows"] == rec["windows"] == meta["training"]["windows"] == 320
    assert "synthetic/p1" in st["source"] and "synthetic/p0" not in st["source"]
    w = load_windows(ood_windows)
    keep = np.array([m["path"] != "p0" for m in w.meta])
    f = _features(w.inputs[keep], w.imus[keep], meta["normalisation"])
    assert np.abs(np.array(st["mean"]) - f.mean(axis=0)).max() < 1e-9
    assert np.abs(np.array(st["covariance"]) - np.cov(f, rowvar=False)).max() < 1e-9


def test_a_fitted_model_is_gated_as_its_base_and_a_skip_is_recorded(ood_windows, tmp_path):
    import json

    from mqnav_training import oodstats

    # The car's shipped model has no statistics (its detector served it better): neither has its fit,
    # recorded so that mqnavd does not warn; no binary is needed for it.
    out = tmp_path / "car.onnx"
    fit.main(["--windows", str(ood_windows), "--base", str(REPO / "models" / "rccar-compact.onnx"),
              "--out", str(out), "--min-windows", "10", "--method", "finetune", "--epochs", "1",
              "--mqnav", "/nonexistent/mqnav"])
    assert json.loads(out.with_suffix(".json").read_text())["ood"] == {"file": None, "why": oodstats.AS_BASE}
    assert not oodstats.ood_path(out).exists()
    # Without a binary the fit of a base with statistics is refused before it starts, unless told to skip.
    quad = ["--windows", str(ood_windows), "--base", str(REPO / "models" / "quadrotor-compact.onnx"),
            "--out", str(tmp_path / "q.onnx"), "--min-windows", "10", "--method", "finetune", "--epochs", "1",
            "--mqnav", "/nonexistent/mqnav"]
    with pytest.raises(SystemExit) as e:
        fit.main(quad)
    assert "MQNAV_BIN" in str(e.value) and not (tmp_path / "q.onnx").exists()
    fit.main(quad + ["--no-ood-stats"])
    assert json.loads((tmp_path / "q.json").read_text())["ood"] == {"file": None, "why": oodstats.SKIPPED}
