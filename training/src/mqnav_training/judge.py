"""The judgement by recording session (issue 12 item 4), distance regression only.

    python -m mqnav_training.judge --smoothed out/windows/quad-smoothed-s60 --reference out/windows/quad-s60 \
        --test out/windows/quad-s120 --base models/quadrotor-compact.onnx --json out/judge-quadrotor.json

For each session: its last path(s) (a third, at least one) are held out; the shipped model is
fine-tuned on the session's other paths with smoothed labels (self-fitted) and with reference labels
(oracle); all three are scored against the reference labels of the held-out paths (stride-120
windows). The shipped model saw some of these sessions in its own training: its row is in-sample
there (marked).
"""

from __future__ import annotations

import argparse
import json
import re
import time

import numpy as np

from .data import load_windows, normalise
from .engine import metrics, predict, targets_for
from .fit import fine_tune, load_compact_from_onnx


def path_key(name: str):
    m = re.search(r"(\d+)$", name)
    return (name.rstrip("0123456789"), int(m.group(1)) if m else 0)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--smoothed", required=True)
    p.add_argument("--reference", required=True)
    p.add_argument("--test", required=True, help="reference-labelled test windows (stride 120)")
    p.add_argument("--base", required=True)
    p.add_argument("--epochs", type=int, default=15)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json")
    a = p.parse_args(argv)
    sm, ref, test = load_windows(a.smoothed), load_windows(a.reference), load_windows(a.test)
    _, base_meta = load_compact_from_onnx(a.base)
    seen = set(base_meta.get("training", {}).get("train_sessions", []) or [])
    norm = base_meta["normalisation"]
    rows = []
    paths = lambda w: np.array([m["path"] for m in w.meta])  # noqa: E731
    for session in sorted(set(test.sessions.tolist())):
        names = sorted(set(paths(test)[test.sessions == session].tolist()), key=path_key)
        if len(names) < 2:
            continue
        held = names[-max(1, len(names) // 3):]
        fit_names = [n for n in names if n not in held]
        te = test.subset(np.isin(paths(test), held) & (test.sessions == session))
        xt = normalise(te.inputs, te.imus, norm)
        row = {"session": session, "fit_paths": fit_names, "test_paths": held, "test_windows": len(te),
               "generic_in_sample": session in seen}
        t0 = time.perf_counter()
        model, _ = load_compact_from_onnx(a.base)
        row["generic"] = metrics("compact", predict(model, xt), te.labels)["drmse_m"]
        for label, src in (("self_fitted", sm), ("oracle", ref)):
            tr = src.subset(np.isin(paths(src), fit_names) & (src.sessions == session))
            model, _ = load_compact_from_onnx(a.base)
            x = normalise(tr.inputs, tr.imus, norm)
            fine_tune(model, x, targets_for("compact", tr.labels), a.epochs, a.lr, a.seed)
            row[label] = metrics("compact", predict(model, xt), te.labels)["drmse_m"]
            row[f"{label}_windows"] = len(tr)
        row["wall_s"] = round(time.perf_counter() - t0, 1)
        rows.append(row)
        print(f"session {session:<18} test {','.join(held):<40} generic {row['generic']:.3f}"
              f"{' (in-sample)' if row['generic_in_sample'] else ''}  self-fitted {row['self_fitted']:.3f}"
              f"  oracle {row['oracle']:.3f}  ({row['wall_s']} s)", flush=True)
    rep = {"tool": "mqnav_training.judge", "base": a.base, "epochs": a.epochs, "lr": a.lr, "seed": a.seed,
           "metric": "DRMSE [m] against reference labels of the held-out paths", "sessions": rows}
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rep, f, indent=2)
            f.write("\n")


if __name__ == "__main__":
    main()
