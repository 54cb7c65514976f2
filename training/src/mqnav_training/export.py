"""ONNX export, model metadata (mqnav-model/1) and the Rust parity fixture."""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .data import CHANNELS, SAMPLE_RATE_HZ, UNITS, WINDOW, Windows, normalise
from .models import DISPLAY, Compact, count_parameters

FORMAT = "mqnav-model/1"
PARITY_FORMAT = "mqnav-parity/1"


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def export_onnx(model: nn.Module, path: str | Path) -> None:
    """opset 17, legacy (TorchScript) exporter, fixed batch 1: input "imu" [1, 6, 120] -> "out"."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = model.eval().cpu()
    dummy = torch.zeros(1, 6, WINDOW, dtype=torch.float32)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the legacy exporter is what we want here
        torch.onnx.export(model, (dummy,), str(path), opset_version=17, input_names=["imu"],
                          output_names=["out"], dynamo=False, do_constant_folding=True)


# The frames a displacement label can be in (``mqnav windows`` writes one per window as ``frame``):
# the body's heading at the window start (a reference with attitude, or the smoother's), or the
# window's chord (a reference without attitude: the course over the window, lateral 0).
LABEL_FRAMES = {"heading": "heading (x nose, y right, z down)",
                "chord": "chord (x along the window's displacement, y right of it, z down)"}


def output_spec(name: str, label_frame: str = "heading", variance_calibrated: dict | None = None) -> dict:
    """The output's meaning. For the compact network, ``label_frame`` (machine-readable: the filter
    reads the displacement in it) and ``variance_calibrated`` (``{"factors": [x, y, z], "method":
    ...}`` where the export inflated the variance to a held-out error, else None: the filter then
    applies its platform's own inflation, and must not on top of a calibration)."""
    if name == "compact":
        if label_frame not in LABEL_FRAMES:
            raise ValueError(f"label frame {label_frame!r} (expected one of {sorted(LABEL_FRAMES)})")
        if variance_calibrated is not None and len(variance_calibrated.get("factors", ())) != 3:
            raise ValueError(f"variance_calibrated needs 3 factors: {variance_calibrated}")
        return {"name": "out", "shape": [1, Compact.N_OUT], "names": list(Compact.OUTPUT_NAMES),
                "frame": LABEL_FRAMES[label_frame], "label_frame": label_frame,
                "variance_calibrated": variance_calibrated, "units": "m; ln(m^2)",
                "derived": {"d": "hypot(dx_h, dy_h)", "dh": "-dz_h"}}
    return {"name": "out", "shape": [1, 2], "names": ["d", "dh"], "frame": "horizontal distance; height change (up +)",
            "units": "m", "note": "one network, two outputs (d and dh) instead of the paper's second model for dh"}


def metadata(*, name: str, architecture: str, platform: str, norm: dict, training: dict, validation: dict | None,
             model: nn.Module, onnx_path: str | Path, label_frame: str = "heading",
             variance_calibrated: dict | None = None) -> dict:
    return {
        "format": FORMAT,
        "name": name,
        "architecture": DISPLAY.get(architecture, architecture),
        "platform": platform,
        "sample_rate_hz": SAMPLE_RATE_HZ,
        "window": WINDOW,
        "input": {"name": "imu", "layout": "NCL", "shape": [1, 6, WINDOW], "channels": list(CHANNELS),
                  "frame": "body FRD", "units": list(UNITS)},
        "normalisation": norm,
        "output": output_spec(architecture, label_frame, variance_calibrated),
        "training": training,
        "validation": validation,
        "parameters": count_parameters(model),
        "onnx": Path(onnx_path).name,
        "onnx_bytes": Path(onnx_path).stat().st_size,
        "sha256": sha256_file(onnx_path),
    }


def write_model(model: nn.Module, onnx_path: str | Path, meta_kwargs: dict) -> dict:
    onnx_path = Path(onnx_path)
    export_onnx(model, onnx_path)
    meta = metadata(model=model, onnx_path=onnx_path, **meta_kwargs)
    with open(onnx_path.with_suffix(".json"), "w") as f:
        json.dump(meta, f, indent=2)
        f.write("\n")
    return meta


def onnx_check(path: str | Path) -> bool | None:
    """onnx.checker round trip when onnx is installed; None otherwise."""
    try:
        import onnx
    except ImportError:
        return None
    onnx.checker.check_model(str(path))
    return True


def onnxruntime_outputs(path: str | Path, x_norm: np.ndarray) -> np.ndarray | None:
    try:
        import onnxruntime as ort
    except ImportError:
        return None
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return np.concatenate([sess.run(None, {"imu": x_norm[i : i + 1]})[0] for i in range(len(x_norm))])


def pick_parity_windows(w: Windows, n: int = 4) -> list[int]:
    """One window per IMU id (then any), from different paths where possible, mid-path."""
    imus, paths = w.imus, [m["path"] for m in w.meta]
    picked, used_paths = [], set()
    for k in sorted(set(imus.tolist())):
        cand = [i for i in np.flatnonzero(imus == k) if paths[i] not in used_paths] or list(np.flatnonzero(imus == k))
        i = int(cand[len(cand) // 2])
        picked.append(i)
        used_paths.add(paths[i])
        if len(picked) == n:
            break
    i = 0
    while len(picked) < n and i < len(w):
        if i not in picked:
            picked.append(i)
        i += 1
    return picked


def parity_fixture(model: nn.Module, meta: dict, w: Windows, onnx_path: str | Path, model_ref: str,
                   out_path: str | Path, n: int = 4, tolerance: float = 1e-4) -> dict:
    idx = pick_parity_windows(w, n)
    raw = w.inputs[idx].astype(np.float32)
    imus = w.imus[idx]
    xn = normalise(raw, imus, meta["normalisation"])
    with torch.no_grad():
        out = model.eval()(torch.from_numpy(xn)).numpy().astype(np.float32)
    ort_out = onnxruntime_outputs(onnx_path, xn)
    cases = []
    for j, i in enumerate(idx):
        m = w.meta[i]
        cases.append({
            "dataset": m.get("dataset"), "path": m.get("path"), "session": m.get("session"),
            "imu": int(imus[j]), "start": m.get("start"),
            "input": [[float(v) for v in row] for row in raw[j]],
            "output": [float(v) for v in out[j]],
        })
    fx = {
        "format": PARITY_FORMAT,
        "model": model_ref,
        "model_sha256": meta["sha256"],
        "tolerance": tolerance,
        "note": ("inputs are raw (un-normalised) float32 windows [6][120] (f_x f_y f_z w_x w_y w_z, body FRD, "
                 "m/s^2 and rad/s) from the CC BY 4.0 ansfl-quadrotor sample; normalise with the model's "
                 "metadata per IMU id, run the ONNX model, compare 'output' (PyTorch, eval, float32)"),
        "output_names": meta["output"]["names"],
        "cases": cases,
    }
    if ort_out is not None:
        fx["onnxruntime_max_abs_diff"] = float(np.max(np.abs(ort_out - out)))
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with open(out_path, "w") as f:
        json.dump(fx, f, separators=(",", ":"))
        f.write("\n")
    return fx
