"""CI smoke test: 1 epoch of the compact model on the bundled sample windows, export, parity fixture.

    python -m mqnav_training.smoke --windows out/windows/sample-s60 --out out/smoke
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from . import engine  # noqa: F401  (sets torch threads)
from .data import CITATIONS, compute_normalisation, label_frame, load_windows, normalise, sessions_of
from .engine import TrainConfig, metrics, predict, targets_for, train
from .export import onnx_check, parity_fixture, write_model


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--windows", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--epochs", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    w = load_windows(a.windows)
    norm = compute_normalisation(w)
    x = normalise(w.inputs, w.imus, norm)
    cfg = TrainConfig(name="compact", lr=2e-3, dropout=0.1, epochs=a.epochs, seed=a.seed, warmup_epochs=0,
                      desc="smoke")
    model, hist = train(cfg, x, targets_for("compact", w.labels))
    val = metrics("compact", predict(model, x), w.labels)  # smoke: in-sample, not a validation figure
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    onnx_path = out / "smoke-compact.onnx"
    sessions = sessions_of(w)
    meta = write_model(model, onnx_path, dict(
        name="smoke-compact", architecture="compact", platform="quadrotor", norm=norm,
        training={"data": [CITATIONS["ansfl-quadrotor"]], "train_sessions": sessions, "validation_sessions": [],
                  "epochs": a.epochs, "trials": 0, "seed": a.seed, "torch": torch.__version__,
                  "reduced_recipe": "smoke test: 1 epoch on the bundled sample; metrics are in-sample"},
        validation=val, label_frame=label_frame(w)))
    fx = parity_fixture(model, meta, w, onnx_path, onnx_path.name, out / "parity-smoke-compact.json")
    checked = onnx_check(onnx_path)
    summary = {"onnx": str(onnx_path), "metadata": str(onnx_path.with_suffix(".json")),
               "parity": str(out / "parity-smoke-compact.json"), "windows": len(w), "loss": hist["loss"],
               "in_sample": val, "onnx_checked": checked,
               "onnxruntime_max_abs_diff": fx.get("onnxruntime_max_abs_diff"), "wall_s": time.perf_counter() - t0}
    print(json.dumps(summary, indent=2))
    d = fx.get("onnxruntime_max_abs_diff")
    if d is not None and d > 1e-4:
        raise SystemExit(f"onnxruntime differs from PyTorch by {d}")


if __name__ == "__main__":
    main()
