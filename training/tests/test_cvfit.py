"""The cross-validated fit: refused where the vehicle's own paths disagree, accepted where they agree,
the variance inflated to the held-out error, and the scale/offset folded exactly into the network."""

import json

import numpy as np
import torch

from conftest import REPO
from mqnav_training import cvfit, judge
from mqnav_training.engine import predict
from mqnav_training.fit import load_compact_from_onnx

BASE = REPO / "models" / "quadrotor-compact.onnx"
PATHS = ("p0", "p1", "p2")


def _base_and_inputs(n_per_path=80, seed=0):
    """The shipped model, normalised random inputs, the base's outputs on them, their paths and starts."""
    model, _ = load_compact_from_onnx(BASE)
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n_per_path * len(PATHS), 6, 120)).astype(np.float32)
    out = predict(model, x).astype(np.float64)
    paths = np.repeat(np.array(PATHS), n_per_path)
    starts = np.tile(np.arange(n_per_path) * 60.0, len(PATHS))
    return model, x, out, paths, starts


def _labels(y):
    """(d, dh, dx_h, dy_h, dz_h) rows from heading-frame targets."""
    return np.column_stack([np.hypot(y[:, 0], y[:, 1]), -y[:, 2], y])


def test_a_fit_the_other_paths_contradict_is_refused_and_the_base_mean_kept():
    # each path's truth is the base's output shifted along x by a different amount: fitted on two
    # paths, any correction is wrong on the third (the 13.38 case: fitting on 16-19 hurt 20)
    model, x, out, paths, starts = _base_and_inputs()
    shift = {"p0": 3.0, "p1": -3.0, "p2": 0.0}  # metres: beyond the base's own sigma (it must grow)
    y = out[:, :3].copy()
    y[:, 0] += np.array([shift[p] for p in paths])
    fitted, rec = cvfit.fit_vehicle(model, x, y, _labels(y), paths, starts)
    assert rec["refused"] and rec["chosen"] == "base"
    base, _ = load_compact_from_onnx(BASE)
    got, want = predict(fitted, x), predict(base, x)
    assert np.abs(got[:, :3] - want[:, :3]).max() < 1e-5  # the mean is the base's: no fit reaches the filter
    assert np.all(got[:, 3:] >= want[:, 3:] - 1e-5)  # the variance only ever grows
    # the growth is the held-out error: z RMS of the base on these paths becomes 1 per axis (x here)
    z = (y - got[:, :3]) / np.exp(0.5 * got[:, 3:])
    assert 0.95 < np.sqrt(np.mean(z[:, 0] ** 2)) < 1.05


def test_a_scale_error_shared_by_all_paths_is_fitted_and_helps_an_unseen_path():
    # the vehicle flies 30 % further than the base believes, on every path (a per-vehicle scale)
    model, x, out, paths, starts = _base_and_inputs()
    y = out[:, :3].copy()
    y[:, :2] *= 1.3
    fitted, rec = cvfit.fit_vehicle(model, x, y, _labels(y), paths, starts)
    assert not rec["refused"]
    assert rec["candidates"][rec["chosen"]]["mean_drmse"] < 0.5 * rec["candidates"]["base"]["mean_drmse"]
    if rec["chosen"] == "affine":
        assert abs(rec["affine"]["scale"] - 1.3) < 1e-3
    # an unseen path with the same error
    _, x2, out2, _, _ = _base_and_inputs(seed=1)
    y2 = out2[:, :3] * np.array([1.3, 1.3, 1.0])
    err = lambda o: np.sqrt(np.mean((np.hypot(y2[:, 0], y2[:, 1]) - np.hypot(o[:, 0], o[:, 1])) ** 2))  # noqa: E731
    assert err(predict(fitted, x2)) < 0.5 * err(out2)


def test_the_affine_correction_and_variance_factor_fold_exactly_into_the_last_layer():
    model, x, _, _, _ = _base_and_inputs(n_per_path=10)
    feats = cvfit.trunk_features(model, x)
    aff = {"scale": 1.17, "offset": [0.05, -0.2, 0.03]}
    want = cvfit.apply_affine(cvfit.head_out(model.head, feats), aff)
    want[:, 3:] = np.clip(want[:, 3:] + np.log([2.0, 3.0, 1.5]), -12.0, 4.0)
    cvfit.fold_into_head(model.head, aff, [2.0, 3.0, 1.5])
    assert np.abs(predict(model, x) - want).max() < 1e-5


def test_the_judge_records_the_cross_validated_choice(tiny_windows, tmp_path):
    sm = tmp_path / "smoothed"
    import shutil

    shutil.copytree(tiny_windows, sm)
    out = tmp_path / "judge"
    judge.main(["--platform", "quadrotor", "--smoothed", str(sm), "--reference", str(tiny_windows), "--test",
                str(tiny_windows), "--data", "unused", "--base", str(BASE), "--out", str(out), "--models-dir",
                str(tmp_path / "models"), "--no-eval", "--no-ood-stats"])  # 24 windows: too few for them
    rep = json.loads(out.with_suffix(".json").read_text())
    assert rep["method"] == "cv"
    for r in rep["sessions"]:
        meta = json.loads((tmp_path / "models" / f"quadrotor-{r['session']}-self-fitted.json").read_text())
        cv = meta["training"]["cv"]
        assert cv["folds"] == ["p0", "p1"] and cv["chosen"] == r["self_fitted"]["chosen"]
        assert set(cv["candidates"]) == set(cvfit.candidates())
        assert all(k >= 1.0 for k in cv["variance"]["factor"])


def test_a_single_fitting_path_is_split_in_time():
    folds = cvfit.folds_of(np.array(["a"] * 4), np.array([0.0, 60.0, 120.0, 180.0]))
    assert [m.tolist() for _, m in folds] == [[True, True, False, False], [False, False, True, True]]
    torch.manual_seed(0)
