"""Window loading, splits and per-IMU input normalisation.

The windows are exported by the Rust tool (`mqnav windows ...`); this module only reads them:
``inputs.npy`` float32 [N, 6, 120] (f_x f_y f_z in m/s^2, w_x w_y w_z in rad/s, body FRD),
``labels.npy`` float64 [N, 5] (d, dh, dx_h, dy_h, dz_h) and ``windows.jsonl`` (one JSON per row).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CHANNELS = ["f_x", "f_y", "f_z", "w_x", "w_y", "w_z"]
UNITS = ["m/s^2", "m/s^2", "m/s^2", "rad/s", "rad/s", "rad/s"]
LABELS = ["d", "dh", "dx_h", "dy_h", "dz_h"]
WINDOW = 120
SAMPLE_RATE_HZ = 120

CITATIONS = {
    "ansfl-quadrotor": (
        "ansfl-quadrotor: D. Hurwitz, I. Klein, \"Quadrotor Dead Reckoning with Multiple Inertial "
        "Sensors\", arXiv:2310.13452, 2023 (data CC BY 4.0)"
    ),
    "morpinet-rccar": (
        "morpinet-rccar: A. Etzion, N. Cohen, O. Levy, Z. Yampolsky, I. Klein, \"Snake-Inspired Mobile "
        "Robot Positioning with Hybrid Learning\", arXiv:2411.17430, 2024, github.com/ansfl/MoRPINet "
        "(data not redistributed; weights only)"
    ),
}


@dataclass
class PlatformConfig:
    platform: str  # "quadrotor" | "rc-car"
    prefix: str  # window folder prefix under out/windows
    dataset: str
    validation_sessions: list[str]
    tune_sessions: list[str]  # inner hold-out (from the training sessions) used by the Optuna search


PLATFORMS = {
    "quadrotor": PlatformConfig("quadrotor", "quadrotor", "ansfl-quadrotor", ["13.38"], ["13.52"]),
    "rc-car": PlatformConfig("rc-car", "rccar", "morpinet-rccar", ["i", "o"], ["h"]),
}


@dataclass
class Windows:
    inputs: np.ndarray  # float32 [N, 6, 120]
    labels: np.ndarray  # float64 [N, 5]
    meta: list[dict] = field(repr=False)

    @property
    def sessions(self) -> np.ndarray:
        return np.array([str(m.get("session")) for m in self.meta])

    @property
    def imus(self) -> np.ndarray:
        return np.array([int(m["imu"]) for m in self.meta], dtype=np.int64)

    def __len__(self) -> int:
        return len(self.meta)

    def subset(self, mask_or_idx) -> "Windows":
        idx = np.flatnonzero(mask_or_idx) if np.asarray(mask_or_idx).dtype == bool else np.asarray(mask_or_idx)
        return Windows(self.inputs[idx], self.labels[idx], [self.meta[i] for i in idx])

    def select_sessions(self, sessions, exclude: bool = False) -> "Windows":
        mask = np.isin(self.sessions, list(sessions))
        return self.subset(~mask if exclude else mask)


def load_windows(folder: str | Path) -> Windows:
    folder = Path(folder)
    inputs = np.load(folder / "inputs.npy").astype(np.float32, copy=False)
    labels = np.load(folder / "labels.npy").astype(np.float64, copy=False)
    with open(folder / "windows.jsonl") as f:
        meta = [json.loads(line) for line in f if line.strip()]
    if inputs.ndim != 3 or inputs.shape[1:] != (6, WINDOW):
        raise ValueError(f"{folder}/inputs.npy: expected [N, 6, {WINDOW}], got {inputs.shape}")
    if labels.shape != (inputs.shape[0], 5):
        raise ValueError(f"{folder}/labels.npy: expected [{inputs.shape[0]}, 5], got {labels.shape}")
    if len(meta) != inputs.shape[0]:
        raise ValueError(f"{folder}/windows.jsonl: {len(meta)} rows for {inputs.shape[0]} windows")
    return Windows(inputs, labels, meta)


# ----------------------------------------------------------------------------------------------
# normalisation
# ----------------------------------------------------------------------------------------------


def _stats(x: np.ndarray) -> dict:
    x64 = x.astype(np.float64)
    mean = x64.mean(axis=(0, 2))
    std = x64.std(axis=(0, 2))
    std = np.maximum(std, 1e-6)
    # stored as float32 values so that PyTorch, the metadata and the Rust runner agree bit-for-bit
    return {"mean": [float(np.float32(v)) for v in mean], "std": [float(np.float32(v)) for v in std]}


def compute_normalisation(w: Windows, per_imu: bool = True) -> dict:
    """{"default": {mean, std}, "per_imu": {"<id>": {mean, std}}} over the given (training) windows.

    With ``per_imu=False`` only the pooled "default" entry is returned (ablation)."""
    norm = {"default": _stats(w.inputs), "per_imu": {}}
    if per_imu:
        imus = w.imus
        for k in sorted(set(imus.tolist())):
            norm["per_imu"][str(k)] = _stats(w.inputs[imus == k])
    return norm


def normalise(inputs: np.ndarray, imus: np.ndarray, norm: dict) -> np.ndarray:
    """(x - mean) / std per channel, using the window's IMU entry or "default"; float32."""
    out = np.empty_like(inputs, dtype=np.float32)
    imus = np.asarray(imus)
    for k in set(imus.tolist()):
        entry = norm["per_imu"].get(str(k), norm["default"])
        m = np.asarray(entry["mean"], dtype=np.float32)[None, :, None]
        s = np.asarray(entry["std"], dtype=np.float32)[None, :, None]
        sel = imus == k
        out[sel] = (inputs[sel].astype(np.float32) - m) / s
    return out


def label_frame(w: Windows) -> str:
    """The frame the windows' displacement labels are in (``windows.jsonl``'s ``frame``, written by
    ``mqnav windows``): one for all, else an error (a network cannot be trained on both). Windows
    written before the key: the frame ``mqnav windows`` used then, the chord for reference labels of
    the RC car (its reference has no attitude), else the heading."""
    def of(m: dict) -> str:
        if "frame" in m:
            return str(m["frame"])
        chord = m.get("platform") == "rc-car" and m.get("label", "reference") == "reference"
        return "chord" if chord else "heading"
    frames = sorted({of(m) for m in w.meta})
    if len(frames) != 1:
        raise ValueError(f"windows in more than one label frame ({', '.join(frames) or 'none'}): "
                         "a network's output has one frame")
    return frames[0]


def sessions_of(w: Windows) -> list[str]:
    return sorted(set(w.sessions.tolist()))
