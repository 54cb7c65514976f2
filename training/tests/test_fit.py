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
    fit.main(["--windows", str(tiny_windows), "--out", str(out), "--min-windows", "10", "--epochs", "1"])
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
              "--out", str(out), "--min-windows", "10"])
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
