import hashlib
import json

import numpy as np
import pytest
import torch

from mqnav_training.data import compute_normalisation, load_windows, normalise
from mqnav_training.export import (FORMAT, LABEL_FRAMES, onnx_check, onnxruntime_outputs, output_spec,
                                   parity_fixture, write_model)
from mqnav_training.models import Compact

from conftest import REPO

TOP_KEYS = {"format", "name", "architecture", "platform", "sample_rate_hz", "window", "input", "normalisation",
            "output", "training", "validation", "parameters", "sha256"}
TRAINING_KEYS = {"data", "train_sessions", "validation_sessions", "epochs", "trials", "seed", "torch", "reduced_recipe"}


def check_schema(meta, onnx_path=None):
    assert TOP_KEYS <= set(meta)
    assert meta["format"] == FORMAT
    assert meta["platform"] in ("quadrotor", "rc-car")
    assert meta["sample_rate_hz"] == 120 and meta["window"] == 120
    inp = meta["input"]
    assert inp["name"] == "imu" and inp["layout"] == "NCL" and inp["shape"] == [1, 6, 120]
    assert inp["channels"] == ["f_x", "f_y", "f_z", "w_x", "w_y", "w_z"]
    assert inp["frame"] == "body FRD"
    assert inp["units"] == ["m/s^2"] * 3 + ["rad/s"] * 3
    nrm = meta["normalisation"]
    assert len(nrm["default"]["mean"]) == 6 and len(nrm["default"]["std"]) == 6
    for k, e in nrm["per_imu"].items():
        assert k.isdigit() and len(e["mean"]) == 6 and all(s > 0 for s in e["std"])
    out = meta["output"]
    assert out["name"] == "out" and out["shape"][0] == 1 and out["shape"][1] == len(out["names"])
    if meta["architecture"] == "Compact":
        assert out["names"] == ["dx_h", "dy_h", "dz_h", "logvar_x", "logvar_y", "logvar_z"]
        assert out["label_frame"] in LABEL_FRAMES and out["frame"] == LABEL_FRAMES[out["label_frame"]]
        assert out["units"] == "m; ln(m^2)"
        cal = out["variance_calibrated"]
        assert cal is None or (len(cal["factors"]) == 3 and all(k > 0 for k in cal["factors"]) and cal["method"])
    assert TRAINING_KEYS <= set(meta["training"])
    if meta["validation"] is not None:
        assert {"drmse_m", "dmax_m", "dh_rmse_m", "windows"} <= set(meta["validation"])
    if onnx_path is not None:
        assert hashlib.sha256(onnx_path.read_bytes()).hexdigest() == meta["sha256"]


def test_export_round_trip(tiny_windows, tmp_path):
    w = load_windows(tiny_windows)
    norm = compute_normalisation(w)
    torch.manual_seed(0)
    model = Compact().eval()
    p = tmp_path / "m.onnx"
    meta = write_model(model, p, dict(name="m", architecture="compact", platform="quadrotor", norm=norm,
                                      training={k: None for k in TRAINING_KEYS}, validation=None))
    check_schema(json.loads(p.with_suffix(".json").read_text()), p)
    assert meta["parameters"] <= 50_000
    if onnx_check(p) is None:
        pytest.skip("onnx not installed")
    fx = parity_fixture(model, meta, w, p, "m.onnx", tmp_path / "fx.json")
    assert len(fx["cases"]) == 4 and sorted(c["imu"] for c in fx["cases"]) == [1, 2, 3, 4]
    if "onnxruntime_max_abs_diff" in fx:
        assert fx["onnxruntime_max_abs_diff"] < 1e-4


@pytest.mark.parametrize("name", ["quadrotor-compact", "rccar-compact"])
def test_shipped_models(name):
    p = REPO / "models" / f"{name}.onnx"
    if not p.exists():
        pytest.skip(f"{p} not trained yet")
    assert p.stat().st_size <= 512 * 1024
    meta = json.loads(p.with_suffix(".json").read_text())
    check_schema(meta, p)
    assert meta["parameters"] <= 50_000
    assert meta["platform"] == ("quadrotor" if name.startswith("quadrotor") else "rc-car")
    # The car's labels are chords (its RTK reference has no attitude), the quadrotor's headings;
    # neither variance was calibrated at export (the filter inflates the car's itself).
    assert meta["output"]["label_frame"] == ("heading" if name.startswith("quadrotor") else "chord")
    assert meta["output"]["variance_calibrated"] is None


def test_the_output_spec_carries_the_label_frame_and_calibration():
    cal = {"factors": [20.0, 1.0, 5.0], "method": "test"}
    out = output_spec("compact", "chord", cal)
    assert out["label_frame"] == "chord" and out["frame"].startswith("chord")
    assert out["variance_calibrated"] == cal
    assert output_spec("compact")["label_frame"] == "heading"
    with pytest.raises(ValueError):
        output_spec("compact", "course")
    with pytest.raises(ValueError):
        output_spec("compact", "chord", {"factors": [1.0], "method": "x"})


def test_parity_fixture_matches_shipped_model():
    fx_path = REPO / "tests/fixtures/parity-quadrotor-compact.json"
    if not fx_path.exists():
        pytest.skip("no parity fixture yet")
    assert fx_path.stat().st_size < 100 * 1024
    fx = json.loads(fx_path.read_text())
    assert fx["format"] == "mqnav-parity/1" and len(fx["cases"]) == 4
    onnx_path = REPO / fx["model"]
    meta = json.loads(onnx_path.with_suffix(".json").read_text())
    assert meta["sha256"] == fx["model_sha256"]
    x = np.array([c["input"] for c in fx["cases"]], dtype=np.float32)
    assert x.shape == (4, 6, 120)
    xn = normalise(x, np.array([c["imu"] for c in fx["cases"]]), meta["normalisation"])
    got = onnxruntime_outputs(onnx_path, xn)
    if got is None:
        pytest.skip("onnxruntime not installed")
    want = np.array([c["output"] for c in fx["cases"]], dtype=np.float32)
    assert np.max(np.abs(got - want)) <= fx["tolerance"]
