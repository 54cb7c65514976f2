import numpy as np
import pytest

from mqnav_training.data import PLATFORMS, compute_normalisation, load_windows, normalise

from conftest import REPO


def test_load_tiny(tiny_windows):
    w = load_windows(tiny_windows)
    assert w.inputs.shape == (24, 6, 120) and w.inputs.dtype == np.float32
    assert w.labels.shape == (24, 5)
    assert sorted(set(w.imus.tolist())) == [1, 2, 3, 4]
    assert len(w.select_sessions(["s1"])) == 12
    assert len(w.select_sessions(["s1"], exclude=True)) == 12


def test_load_rejects_mismatch(tiny_windows):
    np.save(tiny_windows / "labels.npy", np.zeros((3, 5)))
    with pytest.raises(ValueError):
        load_windows(tiny_windows)


def test_normalisation_per_imu_and_default(tiny_windows):
    w = load_windows(tiny_windows)
    norm = compute_normalisation(w)
    assert set(norm["per_imu"]) == {"1", "2", "3", "4"}
    assert len(norm["default"]["mean"]) == 6 and len(norm["default"]["std"]) == 6
    x = normalise(w.inputs, w.imus, norm)
    sel = w.imus == 1
    assert np.allclose(x[sel].mean(axis=(0, 2)), 0, atol=1e-4)
    assert np.allclose(x[sel].std(axis=(0, 2)), 1, atol=1e-3)
    # unknown IMU id -> pooled default entry
    x9 = normalise(w.inputs[:1], np.array([9]), norm)
    m = np.asarray(norm["default"]["mean"], np.float32)[:, None]
    s = np.asarray(norm["default"]["std"], np.float32)[:, None]
    assert np.allclose(x9[0], (w.inputs[0] - m) / s)
    pooled = compute_normalisation(w, per_imu=False)
    assert pooled["per_imu"] == {}


def test_splits_declared():
    assert PLATFORMS["quadrotor"].validation_sessions == ["13.38"]
    assert PLATFORMS["rc-car"].validation_sessions == ["i", "o"]
    for cfg in PLATFORMS.values():
        assert not set(cfg.tune_sessions) & set(cfg.validation_sessions)


@pytest.mark.skipif(not (REPO / "out/windows/sample-s60/inputs.npy").exists(), reason="sample windows not exported")
def test_load_sample():
    w = load_windows(REPO / "out/windows/sample-s60")
    assert w.inputs.shape[1:] == (6, 120) and len(w) > 0
    assert np.all(np.isfinite(w.inputs)) and np.all(np.isfinite(w.labels))
    # d is the horizontal norm of the heading-frame displacement, dh = -dz_h
    assert np.allclose(w.labels[:, 0], np.hypot(w.labels[:, 2], w.labels[:, 3]), atol=1e-6)
    assert np.allclose(w.labels[:, 1], -w.labels[:, 4], atol=1e-6)


def test_the_label_frame_is_the_windows_and_one_for_all(tiny_windows):
    from mqnav_training.data import label_frame

    w = load_windows(tiny_windows)
    # Written before the key: a quadrotor's reference labels are in its heading.
    assert label_frame(w) == "heading"
    for m in w.meta:
        m["frame"] = "chord"
    assert label_frame(w) == "chord"
    w.meta[0]["frame"] = "heading"
    with pytest.raises(ValueError, match="more than one label frame"):
        label_frame(w)
    # The car's reference labels before the key: chords (no reference attitude); smoothed: heading.
    car = [{"platform": "rc-car", "label": "reference"}]
    assert label_frame(type(w)(w.inputs[:1], w.labels[:1], car)) == "chord"
    car = [{"platform": "rc-car", "label": "smoothed"}]
    assert label_frame(type(w)(w.inputs[:1], w.labels[:1], car)) == "heading"
