import json
import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


def write_windows(folder, n, seed=0):
    """A synthetic window folder in the Rust exporter's format (no dataset needed): ``n`` windows of
    paths p0-p2 (i % 3), sessions s1/s2 (i % 2), IMUs 1-4."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 6, 120)).astype(np.float32)
    x[:, 2] -= 9.81
    lab = np.zeros((n, 5))
    lab[:, 2] = rng.uniform(0.5, 2.0, n)
    lab[:, 3] = rng.normal(0, 0.2, n)
    lab[:, 4] = rng.normal(0, 0.05, n)
    lab[:, 0] = np.hypot(lab[:, 2], lab[:, 3])
    lab[:, 1] = -lab[:, 4]
    folder.mkdir(parents=True, exist_ok=True)
    np.save(folder / "inputs.npy", x)
    np.save(folder / "labels.npy", lab)
    with open(folder / "windows.jsonl", "w") as f:
        for i in range(n):
            f.write(json.dumps({"dataset": "synthetic", "platform": "quadrotor", "path": f"p{i % 3}",
                                "session": ["s1", "s2"][i % 2], "trajectory": "pts", "imu": 1 + i % 4,
                                "start": 60 * i, "t_a": 0.5 * i, "t_b": 0.5 * i + 0.99, "psi_a": 0.0}) + "\n")
    return folder


@pytest.fixture
def tiny_windows(tmp_path):
    return write_windows(tmp_path, 24)


@pytest.fixture
def ood_windows(tmp_path):
    """Enough windows per flight for out-of-distribution statistics (at least 120 per fit)."""
    return write_windows(tmp_path / "ood-windows", 480)


@pytest.fixture
def mqnav_binary():
    """The mqnav binary that writes the OOD statistics: $MQNAV_BIN/mqnav (scripts/test sets it, so
    CI never skips), else the cargo build's; skipped where there is none."""
    env = os.environ.get("MQNAV_BIN")
    if env:
        b = Path(env) / "mqnav"
        assert b.is_file(), f"MQNAV_BIN={env}: no mqnav there"
        return str(b)
    for d in filter(None, [os.environ.get("CARGO_TARGET_DIR"), str(REPO / "target")]):
        b = Path(d) / "debug" / "mqnav"
        if b.is_file():
            return str(b)
    pytest.skip("no mqnav binary (cargo build --bins, or MQNAV_BIN)")
