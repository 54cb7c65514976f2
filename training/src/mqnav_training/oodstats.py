"""A fitted model's out-of-distribution statistics (issue 12): the distribution of its fitting
windows' IMU statistics, beside the model as ``<model>.ood.json`` (``mqnav-ood/1``, keyed by the
ONNX's sha256; src/mqn/ood.rs), so that mqnavd and ``mqnav eval`` gate the fitted network as they
gate the shipped one: near windows used, far ones only where the periodicity detector fires. A model
without them is gated by the detector alone.

The statistics are written by ``mqnav ood-stats --windows DIR`` (the Rust code that scores the
windows at run time computes them, so there is one implementation of the features) over the
windows the model was fitted on: the metadata's ``training.flights`` (a vehicle's own flights,
tlog windows included). A fitted model is gated as its base: a base without statistics (the RC
car's, whose periodicity detector served it better, docs/RESULTS.md) gives a fitted model without
them, recorded as such (``ood.why = "base-has-none"``, the daemon does not warn about it).
The metadata's ``ood`` entry records what was done: the file, its sha256, the window count and
source, or ``file: null`` and why.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

from .export import sha256_file

# src/mqn/model.rs OOD_AS_BASE: gated as the base, which has no statistics (no start-up warning)
AS_BASE = "base-has-none"
SKIPPED = "skipped at the fit (--no-ood-stats)"
# src/mqn/ood.rs MIN_WINDOWS: a 12x12 covariance needs at least 10 windows a feature
MIN_WINDOWS = 120


def mqnav_bin(explicit: str | None = None) -> str:
    """The mqnav binary: ``explicit``, else ``$MQNAV_BIN/mqnav``, else ``mqnav`` on PATH."""
    if explicit:
        return explicit
    if os.environ.get("MQNAV_BIN"):
        return str(Path(os.environ["MQNAV_BIN"]) / "mqnav")
    return shutil.which("mqnav") or "mqnav"


def ood_path(onnx: str | Path) -> Path:
    """``<model>.ood.json`` beside ``<model>.onnx`` (src/mqn/model.rs ``ood_path``)."""
    return Path(onnx).with_suffix(".ood.json")


def check_binary(binary: str, windows: int | None = None) -> None:
    """Refuse before any fitting if the statistics cannot be written (no binary, too few windows)."""
    if windows is not None and windows < MIN_WINDOWS:
        raise SystemExit(f"{windows} fitting windows: the out-of-distribution statistics need at least "
                         f"{MIN_WINDOWS} (--no-ood-stats exports the model without them)")
    if not (Path(binary).is_file() or shutil.which(binary)):
        raise SystemExit(f"{binary}: no mqnav binary, which writes the fitted model's out-of-distribution "
                         "statistics (set MQNAV_BIN to the folder of the binaries, or --mqnav FILE; "
                         "--no-ood-stats exports the model without them, gated by the periodicity detector alone)")


def _record(onnx: Path, rec: dict) -> dict:
    mp = onnx.with_suffix(".json")
    meta = json.loads(mp.read_text())
    meta["ood"] = rec
    mp.write_text(json.dumps(meta, indent=2) + "\n")
    return rec


def write(onnx: str | Path, windows: list[str | Path], binary: str) -> dict:
    """Run ``mqnav ood-stats --windows`` for ``onnx`` (already exported, its metadata beside it)
    over the folders ``windows``, check the file is keyed by the model's sha256, record it."""
    onnx = Path(onnx)
    out = ood_path(onnx)
    cmd = [binary, "ood-stats", "--model", str(onnx), "--windows", ",".join(str(w) for w in windows),
           "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {(r.stderr or r.stdout).strip()}")
    stats = json.loads(out.read_text())
    sha = json.loads(onnx.with_suffix(".json").read_text())["sha256"]
    if stats["model_sha256"] != sha:  # cannot happen unless the export changed under us
        raise SystemExit(f"{out}: written for sha256 {stats['model_sha256']}, the model is {sha}")
    return _record(onnx, {"file": out.name, "sha256": sha256_file(out), "windows": stats["windows"],
                          "source": stats["source"], "tool": "mqnav ood-stats --windows"})


def none(onnx: str | Path, why: str) -> dict:
    """Record that ``onnx`` has no statistics and why; a stale file beside it is removed."""
    onnx = Path(onnx)
    ood_path(onnx).unlink(missing_ok=True)
    return _record(onnx, {"file": None, "why": why})


def complete(onnx: str | Path, *, base: str | Path | None, windows: list[str | Path], binary: str,
             enabled: bool = True) -> dict:
    """Give a freshly exported fitted model its statistics, as its base has them (module doc)."""
    if not enabled:
        print(f"warning: {onnx}: exported without out-of-distribution statistics (--no-ood-stats): "
              "gated by the periodicity detector alone", flush=True)
        return none(onnx, SKIPPED)
    if base is not None and not ood_path(base).exists():
        return none(onnx, AS_BASE)
    return write(onnx, windows, binary)
