"""Time-scale (speed) augmentation judged leave-one-session-out (issue 12).

The sessions fly at different speeds (12.49 at 4.2 m/s mean, the others about 3.4) and the Compact
model trained on the other sessions misjudges the speed of a new one. ``mqnav windows --time-scale
0.8,1,1.25`` exports every training window also as the same trajectory flown a times faster
(``time_scaled_windows`` in src/dataset/windows.rs: rates x a, kinematic specific force x a^2 about
the reference attitude's gravity, label over a seconds). This module trains the Compact with and
without those windows on the same sessions, epochs, seed and hyper-parameters and scores each on
the held-out session's recorded stride-120 windows (never time-scaled):

    python -m mqnav_training.speedaug --windows out/windows/quad-s60-ts --test out/windows/quad-s120 \\
        --epochs 10 --arms none,aug --out training/reports/speedaug

Arms: ``none`` (recorded windows only, a = 1), ``aug`` (every exported scale), ``aug-vib`` (every
scale, but the scaled windows' content above 10 Hz replaced by the recorded window's at the same
start: ``vibration_as_recorded``), ``none-steps``
(recorded windows, epochs x the number of scales: the same number of optimiser steps as ``aug``,
so that a gain of ``aug`` is not only more steps). The input normalisation is computed on the
recorded (a = 1) training windows in every arm, so it describes the sensors as they fly. The
learning rate and dropout are the shipped model's (its Optuna search), read from --base-meta.

Also per fold, for the ``none`` model: DRMSE on the held-out inputs low-passed at --lowpass-hz
(FFT over the window, every channel), which says how much the network relies on content above
that frequency (rotor vibration, which the time scaling compresses in time instead of leaving
at the rotors' frequencies), and the mean predicted minus mean true distance (the speed bias).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from .data import SAMPLE_RATE_HZ, compute_normalisation, load_windows, normalise
from .engine import TrainConfig, derived, metrics, predict, targets_for, train, trivial_metrics

REPO = Path(__file__).resolve().parents[3]
CV_SESSIONS = ["12.23", "12.25", "12.49", "13.52"]  # the training sessions; 13.38 stays held out


def time_scales(w) -> np.ndarray:
    return np.array([float(m.get("time_scale", 1.0)) for m in w.meta])


def space_scales(w) -> np.ndarray:
    return np.array([float(m.get("space_scale", 1.0)) for m in w.meta])


def recorded(w) -> np.ndarray:
    """Mask of the recorded (unscaled) windows."""
    return (time_scales(w) == 1.0) & (space_scales(w) == 1.0)


def lowpass(x: np.ndarray, cutoff_hz: float) -> np.ndarray:
    """Zero every FFT bin above ``cutoff_hz`` along the window (axis 2), keeping the mean."""
    spec = np.fft.rfft(x.astype(np.float64), axis=2)
    freqs = np.fft.rfftfreq(x.shape[2], d=1.0 / SAMPLE_RATE_HZ)
    spec[:, :, freqs > cutoff_hz] = 0.0
    return np.fft.irfft(spec, n=x.shape[2], axis=2).astype(np.float32)


def vibration_as_recorded(w, cutoff_hz: float):
    """The time-scaled windows with their content above ``cutoff_hz`` replaced by the recorded
    window's at the same start (same path and IMU): the flight's motion flown faster, the rotor
    vibration as the IMU recorded it (not amplified by a^2 nor compressed in time by a). A scaled
    window without a recorded one at its start (the end of a path) is dropped."""
    is_rec = recorded(w)
    key = [(m["path"], m["imu"], m["start"]) for m in w.meta]
    rec = {k: i for i, k in enumerate(key) if is_rec[i]}
    keep = [i for i in range(len(w)) if is_rec[i] or key[i] in rec]
    out = w.subset(np.array(keep))
    scaled = np.flatnonzero(~recorded(out))
    src = np.array([rec[(out.meta[i]["path"], out.meta[i]["imu"], out.meta[i]["start"])] for i in scaled])
    x = out.inputs.copy()
    if len(scaled):
        x[scaled] = lowpass(x[scaled], cutoff_hz) + w.inputs[src] - lowpass(w.inputs[src], cutoff_hz)
    out.inputs = x
    return out


def fold(train_w, test_w, arm: str, n_scales: int, cfg: TrainConfig, lowpass_hz: float | None,
         vib_hz: float = 10.0) -> dict:
    rec_w = train_w.subset(recorded(train_w))
    if arm == "aug":
        fit_w = train_w
    elif arm == "aug-vib":
        fit_w = vibration_as_recorded(train_w, vib_hz)
    else:
        fit_w = rec_w
    epochs = cfg.epochs * n_scales if arm == "none-steps" else cfg.epochs
    norm = compute_normalisation(rec_w)
    c = TrainConfig(**{**cfg.__dict__, "epochs": epochs})
    t0 = time.perf_counter()
    model, hist = train(c, normalise(fit_w.inputs, fit_w.imus, norm), targets_for("compact", fit_w.labels))
    x_test = normalise(test_w.inputs, test_w.imus, norm)
    out = predict(model, x_test)
    r = metrics("compact", out, test_w.labels)
    d_hat, _ = derived("compact", out)
    r.update({
        "arm": arm, "epochs": epochs, "train_windows": len(fit_w), "fit_s": time.perf_counter() - t0,
        "trivial_drmse_m": trivial_metrics(rec_w.labels, test_w.labels)["drmse_m"],
        "d_mean_m": float(test_w.labels[:, 0].mean()), "d_hat_mean_m": float(d_hat.mean()),
        "speed_bias_m": float(d_hat.mean() - test_w.labels[:, 0].mean()),
        "train_d_mean_m": float(fit_w.labels[:, 0].mean()), "final_train_loss": hist["loss"][-1],
    })
    if lowpass_hz:
        xl = normalise(lowpass(test_w.inputs, lowpass_hz), test_w.imus, norm)
        r["lowpass_hz"] = lowpass_hz
        r["lowpass_drmse_m"] = metrics("compact", predict(model, xl), test_w.labels)["drmse_m"]
    return r


def summary(folds: list[dict]) -> dict:
    d = np.array([f["drmse_m"] for f in folds])
    n = np.array([f["windows"] for f in folds])
    return {"drmse_mean_m": float(d.mean()), "drmse_pooled_m": float(np.sqrt(np.sum(n * d**2) / np.sum(n))),
            "drmse_max_m": float(d.max())}


def markdown(rep: dict) -> str:
    arms = rep["arms"]
    L = [f"# Speed augmentation, leave-one-session-out ({rep['epochs']} epochs, seed {rep['seed']})", "",
         f"Windows {rep['windows']} ((time, space) scales {rep['scales']}), test {rep['test']} (recorded, stride 120); "
         f"sessions {', '.join(rep['sessions'])} (13.38 not used); lr {rep['lr']:.3g}, dropout {rep['dropout']:.3f}; "
         f"torch {rep['torch']}, {rep['threads']} thread(s).", "",
         "| held-out session | windows | trivial | " + " | ".join(f"DRMSE {a} [m]" for a in arms)
         + " | " + " | ".join(f"speed bias {a} [m]" for a in arms) + " |",
         "|---|---|---|" + "---|" * (2 * len(arms))]
    for s in rep["sessions"]:
        row = [rep["folds"][a][s] for a in arms if s in rep["folds"][a]]
        if len(row) != len(arms):
            continue
        L.append(f"| {s} | {row[0]['windows']} | {row[0]['trivial_drmse_m']:.3f} | "
                 + " | ".join(f"{r['drmse_m']:.3f}" for r in row) + " | "
                 + " | ".join(f"{r['speed_bias_m']:+.3f}" for r in row) + " |")
    for a in arms:
        if a in rep["summary"]:
            s = rep["summary"][a]
            L.append(f"\n- {a}: mean DRMSE {s['drmse_mean_m']:.3f} m, pooled {s['drmse_pooled_m']:.3f} m, "
                     f"max {s['drmse_max_m']:.3f} m.")
    lp = [(s, f) for s, f in rep["folds"].get("none", {}).items() if "lowpass_drmse_m" in f]
    if lp:
        L.append(f"- Low-pass check (model `none`, held-out inputs low-passed at {lp[0][1]['lowpass_hz']:g} Hz): "
                 + ", ".join(f"{s} {f['drmse_m']:.3f} -> {f['lowpass_drmse_m']:.3f} m" for s, f in lp) + ".")
    return "\n".join(L) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--windows", required=True, help="stride-60 windows exported with --time-scale")
    p.add_argument("--test", required=True, help="stride-120 recorded windows")
    p.add_argument("--sessions", default=",".join(CV_SESSIONS))
    p.add_argument("--folds", default=None, help="held-out sessions to run (default: all of --sessions)")
    p.add_argument("--arms", default="none,aug", help="comma list of none, aug, aug-vib, none-steps")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--base-meta", default=str(REPO / "models" / "quadrotor-compact.json"))
    p.add_argument("--lowpass-hz", type=float, default=10.0, help="0 = skip the low-pass check")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", required=True, help="report path stem (.json and .md are written)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    sessions = [s for s in a.sessions.split(",") if s]
    folds = [s for s in (a.folds or a.sessions).split(",") if s]
    arms = [x for x in a.arms.split(",") if x]
    bad = set(arms) - {"none", "aug", "aug-vib", "none-steps"}
    if bad:
        raise SystemExit(f"unknown arms {sorted(bad)}")
    base = json.loads(Path(a.base_meta).read_text())["training"]
    w = load_windows(a.windows).select_sessions(sessions)
    test = load_windows(a.test)
    scales = sorted(set(zip(time_scales(w).tolist(), space_scales(w).tolist())))
    cfg = TrainConfig(name="compact", lr=base["lr"], dropout=base["dropout"], epochs=a.epochs, seed=a.seed,
                      progress=False)
    out = Path(a.out)
    rep = {"tool": "python -m mqnav_training.speedaug", "windows": a.windows, "test": a.test, "scales": scales,
           "sessions": sessions, "epochs": a.epochs, "seed": a.seed, "lr": cfg.lr, "dropout": cfg.dropout,
           "torch": torch.__version__, "threads": torch.get_num_threads(), "arms": arms,
           "folds": {x: {} for x in arms}, "summary": {}}
    for arm in arms:
        for s in folds:
            tr = w.select_sessions([s], exclude=True)
            te = test.select_sessions([s])
            te = te.subset(recorded(te))
            r = fold(tr, te, arm, len(scales), cfg, a.lowpass_hz if arm == "none" and a.lowpass_hz else None)
            rep["folds"][arm][s] = r
            print(f"{arm:>10} fold {s}: DRMSE {r['drmse_m']:.3f} m (trivial {r['trivial_drmse_m']:.3f}), speed bias "
                  f"{r['speed_bias_m']:+.3f} m, {r['train_windows']} windows x {r['epochs']} epochs, {r['fit_s']:.0f} s"
                  + (f", low-passed {r['lowpass_drmse_m']:.3f} m" if "lowpass_drmse_m" in r else ""), flush=True)
            if len(rep["folds"][arm]) == len(folds):
                rep["summary"][arm] = summary(list(rep["folds"][arm].values()))
            out.parent.mkdir(parents=True, exist_ok=True)
            out.with_suffix(".json").write_text(json.dumps(rep, indent=2) + "\n")
            out.with_suffix(".md").write_text(markdown(rep))
    print(markdown(rep))


if __name__ == "__main__":
    main()
