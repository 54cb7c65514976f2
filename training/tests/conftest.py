import json
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def tiny_windows(tmp_path):
    """A synthetic window folder in the Rust exporter's format (no dataset needed)."""
    rng = np.random.default_rng(0)
    n = 24
    x = rng.normal(size=(n, 6, 120)).astype(np.float32)
    x[:, 2] -= 9.81
    lab = np.zeros((n, 5))
    lab[:, 2] = rng.uniform(0.5, 2.0, n)
    lab[:, 3] = rng.normal(0, 0.2, n)
    lab[:, 4] = rng.normal(0, 0.05, n)
    lab[:, 0] = np.hypot(lab[:, 2], lab[:, 3])
    lab[:, 1] = -lab[:, 4]
    np.save(tmp_path / "inputs.npy", x)
    np.save(tmp_path / "labels.npy", lab)
    with open(tmp_path / "windows.jsonl", "w") as f:
        for i in range(n):
            f.write(json.dumps({"dataset": "synthetic", "platform": "quadrotor", "path": f"p{i % 3}",
                                "session": ["s1", "s2"][i % 2], "trajectory": "pts", "imu": 1 + i % 4,
                                "start": 60 * i, "t_a": 0.5 * i, "t_b": 0.5 * i + 0.99, "psi_a": 0.0}) + "\n")
    return tmp_path
