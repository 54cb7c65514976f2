"""Full training run for one platform: search, train, validate, export, report.

    python -m mqnav_training.train --platform quadrotor
    python -m mqnav_training.train --platform rc-car
"""

from __future__ import annotations

import argparse
import json
import platform as pyplatform
import time
from pathlib import Path

import numpy as np
import torch

from . import engine
from .data import CITATIONS, PLATFORMS, compute_normalisation, label_frame, load_windows, normalise, sessions_of
from .engine import TrainConfig, metrics, optuna_search, predict, targets_for, train, trivial_metrics
from .export import onnx_check, parity_fixture, write_model
from .models import DISPLAY, MiniQuadNet, count_parameters

REPO = Path(__file__).resolve().parents[3]

DEFAULTS = {  # name: (lr, dropout)
    "compact": (2e-3, 0.1),
    "mqn": (1e-4, 0.2),
    "quadnet": (1e-4, 0.2),
}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--platform", choices=sorted(PLATFORMS), required=True)
    p.add_argument("--windows-root", default=str(REPO / "out" / "windows"))
    p.add_argument("--models", default="compact,mqn,quadnet", help="comma list of compact,mqn,quadnet")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default $MQNAV_TORCH_THREADS or 2)")
    # compact (full recipe)
    p.add_argument("--epochs", type=int, default=70, help="compact: final training epochs")
    p.add_argument("--trials", type=int, default=8, help="compact: Optuna trials (paper: 50)")
    p.add_argument("--trial-epochs", type=int, default=15, help="compact: epochs per Optuna trial")
    p.add_argument("--ablation-epochs", type=int, default=None, help="per-IMU vs pooled normalisation ablation "
                   "(default: --epochs, reusing the final model; 0 = skip)")
    p.add_argument("--cv-epochs", type=int, default=None, help="leave-one-session-out CV epochs (0 = skip; "
                   "default 30 for the quadrotor, skipped for the car)")
    # paper baselines (reduced recipe on CPU)
    p.add_argument("--mqn-epochs", type=int, default=6)
    p.add_argument("--mqn-max-batches", type=int, default=40, help="batches of 64 per epoch (0 = all)")
    p.add_argument("--mqn-trials", type=int, default=2)
    p.add_argument("--mqn-trial-epochs", type=int, default=2)
    p.add_argument("--mqn-trial-max-batches", type=int, default=20)
    p.add_argument("--quadnet-epochs", type=int, default=2)
    p.add_argument("--quadnet-max-batches", type=int, default=20)
    p.add_argument("--quadnet-trials", type=int, default=1, help="<= 1: no search, paper-style defaults")
    p.add_argument("--quadnet-trial-epochs", type=int, default=1)
    p.add_argument("--quadnet-trial-max-batches", type=int, default=10)
    # outputs
    p.add_argument("--models-dir", default=str(REPO / "models"), help="compact models (shipped)")
    p.add_argument("--big-models-dir", default=str(REPO / "out" / "models"), help="paper-size exports (gitignored)")
    p.add_argument("--reports-dir", default=str(REPO / "training" / "reports"))
    p.add_argument("--fixtures-dir", default=str(REPO / "tests" / "fixtures"))
    p.add_argument("--no-export-random", action="store_true", help="skip out/models/mqn-random.onnx")
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def _fmt(v, nd=3):
    return "–" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def human_bytes(n):
    return f"{n / 1e6:.2f} MB" if n >= 1e5 else f"{n / 1e3:.1f} kB"


def main(argv=None):
    a = parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    t_start = time.perf_counter()
    cfg = PLATFORMS[a.platform]
    root = Path(a.windows_root)
    s60 = load_windows(root / f"{cfg.prefix}-s60")
    s120 = load_windows(root / f"{cfg.prefix}-s120")
    train_w = s60.select_sessions(cfg.validation_sessions, exclude=True)
    val_w = s120.select_sessions(cfg.validation_sessions)
    train_sessions = sessions_of(train_w)
    print(f"[{a.platform}] train windows {len(train_w)} (s60, sessions {train_sessions}); validation windows "
          f"{len(val_w)} (s120, sessions {cfg.validation_sessions}); torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads", flush=True)
    norm = compute_normalisation(train_w, per_imu=True)
    x_train = normalise(train_w.inputs, train_w.imus, norm)
    x_val = normalise(val_w.inputs, val_w.imus, norm)
    fit_w = train_w.select_sessions(cfg.tune_sessions, exclude=True)
    tune_w = s120.select_sessions(cfg.tune_sessions)
    x_fit = normalise(fit_w.inputs, fit_w.imus, norm)
    x_tune = normalise(tune_w.inputs, tune_w.imus, norm)

    report = {
        "platform": a.platform, "dataset": cfg.dataset, "citation": CITATIONS[cfg.dataset],
        "torch": torch.__version__, "threads": torch.get_num_threads(), "python": pyplatform.python_version(),
        "seed": a.seed, "train_sessions": train_sessions, "validation_sessions": cfg.validation_sessions,
        "tune_sessions": cfg.tune_sessions, "train_windows": len(train_w), "validation_windows": len(val_w),
        "trivial": trivial_metrics(train_w.labels, val_w.labels), "models": {},
    }
    print(f"trivial predictor (training-mean d = {report['trivial']['d_mean_m']:.3f} m): "
          f"DRMSE {report['trivial']['drmse_m']:.3f} m", flush=True)

    names = [n.strip() for n in a.models.split(",") if n.strip()]
    progress = not a.no_progress
    prefix = cfg.prefix
    for name in names:
        t0 = time.perf_counter()
        lr0, do0 = DEFAULTS[name]
        if name == "compact":
            epochs, trials, trial_epochs, mb, tmb = a.epochs, a.trials, a.trial_epochs, None, None
        else:
            g = lambda k: getattr(a, f"{name}_{k}")  # noqa: E731
            epochs, trials, trial_epochs = g("epochs"), g("trials"), g("trial_epochs")
            mb, tmb = g("max_batches") or None, g("trial_max_batches") or None
        y_train, y_fit = targets_for(name, train_w.labels), targets_for(name, fit_w.labels)
        base = TrainConfig(name=name, lr=lr0, dropout=do0, epochs=trial_epochs, seed=a.seed, max_batches=tmb,
                           progress=progress)
        search = None
        if trials > 1:
            print(f"== {name}: Optuna, {trials} trials x {trial_epochs} epochs (fit {len(fit_w)} windows, "
                  f"tune on sessions {cfg.tune_sessions}: {len(tune_w)} windows)", flush=True)
            search = optuna_search(base, trials, x_fit, y_fit, x_tune, tune_w.labels, seed=a.seed,
                                   prune=(name == "compact"))
            lr, dropout = search["best"]["lr"], search["best"]["dropout"]
            print(f"   best lr {lr:.3g} dropout {dropout:.3f} (tune DRMSE {search['best_value_drmse_m']:.3f} m, "
                  f"{search['wall_s']:.0f} s)", flush=True)
        else:
            lr, dropout = lr0, do0
        final = TrainConfig(name=name, lr=lr, dropout=dropout, epochs=epochs, seed=a.seed, max_batches=mb,
                            progress=progress, desc=f"{name} final")
        print(f"== {name}: final training, {epochs} epochs" + (f" x {mb} batches" if mb else ""), flush=True)
        t_fit = time.perf_counter()
        model, hist = train(final, x_train, y_train)
        fit_s = time.perf_counter() - t_fit
        val = metrics(name, predict(model, x_val), val_w.labels)
        print(f"   {name}: DRMSE {val['drmse_m']:.3f} m, max {val['dmax_m']:.3f} m, dh RMSE {val['dh_rmse_m']:.3f} m "
              f"({fit_s:.0f} s)", flush=True)
        n_batches_full = int(np.ceil(len(train_w) / 64))
        if name == "compact":
            reduced = None
            onnx_path = Path(a.models_dir) / f"{prefix}-compact.onnx"
        else:
            reduced = (f"CPU-reduced recipe: {epochs} epochs x {mb or n_batches_full} of {n_batches_full} batches of 64 "
                       f"(random subset each epoch), "
                       + (f"Optuna {trials} trials x {trial_epochs} epochs x {tmb} batches" if trials > 1
                          else f"no Optuna search (lr {lr0:g}, dropout {do0:g})")
                       + "; paper: 70 epochs over all windows, 50 trials")
            onnx_path = Path(a.big_models_dir) / f"{prefix}-{name}.onnx"
        training_meta = {
            "data": [CITATIONS[cfg.dataset]],
            "train_sessions": train_sessions, "validation_sessions": cfg.validation_sessions,
            "tune_sessions": cfg.tune_sessions,
            "train_windows": len(train_w), "window_stride_train": 60, "window_stride_validation": 120,
            "epochs": epochs, "trials": trials if trials > 1 else 0, "trial_epochs": trial_epochs if trials > 1 else 0,
            "lr": lr, "dropout": dropout, "batch": 64, "optimizer": "Adam",
            "scheduler": "ReduceLROnPlateau(factor=0.7, patience=4) on the training loss",
            "loss": ("MSE warm-up %d epochs, then beta-NLL (beta=%g) on (dx_h, dy_h, dz_h)" % (final.warmup_epochs, final.beta))
            if name == "compact" else "MSE on (d, dh)",
            "augmentation": "input noise 0.03, bias 0.05, scale 0.02 (normalised units)" if name == "compact" else None,
            "seed": a.seed, "torch": torch.__version__, "reduced_recipe": reduced,
        }
        meta = write_model(model, onnx_path, dict(
            name=onnx_path.stem, architecture=name, platform=a.platform, norm=norm, training=training_meta,
            validation=val, label_frame=label_frame(train_w)))
        checked = onnx_check(onnx_path)
        entry = {
            "architecture": DISPLAY[name], "parameters": count_parameters(model), "onnx": str(onnx_path),
            "onnx_bytes": onnx_path.stat().st_size, "float32_weight_bytes": 4 * count_parameters(model),
            "onnx_checked": checked, "validation": val, "epochs": epochs, "epochs_run": hist["epochs_run"],
            "max_batches_per_epoch": mb, "full_batches_per_epoch": n_batches_full,
            "trials": trials if trials > 1 else 0, "search": search, "lr": lr, "dropout": dropout,
            "fit_s": fit_s, "epoch_s_mean": float(np.mean(hist["epoch_s"])), "reduced_recipe": reduced,
            "final_train_loss": hist["loss"][-1],
        }
        if name == "compact":
            if a.platform == "quadrotor":
                sample = load_windows(root / "sample-s60")
                fx_path = Path(a.fixtures_dir) / "parity-quadrotor-compact.json"
                fx = parity_fixture(model, meta, sample, onnx_path, f"models/{onnx_path.name}", fx_path)
                entry["parity_fixture"] = {"path": str(fx_path), "bytes": fx_path.stat().st_size,
                                           "onnxruntime_max_abs_diff": fx.get("onnxruntime_max_abs_diff")}
                print(f"   parity fixture {fx_path} (onnxruntime max |diff| {fx.get('onnxruntime_max_abs_diff')})")
            entry["ablation"] = ablation(a, final, model, val, train_w, val_w, norm, progress)
            cv_epochs = a.cv_epochs if a.cv_epochs is not None else (30 if a.platform == "quadrotor" else 0)
            if cv_epochs:
                entry["cv"] = cross_validate(final, cv_epochs, s60, s120, progress)
        entry["wall_s"] = time.perf_counter() - t0
        report["models"][name] = entry
        del model
        write_report(a, report)  # keep partial results

    if "mqn" in names and a.platform == "quadrotor" and not a.no_export_random:
        torch.manual_seed(a.seed)
        rnd = MiniQuadNet().eval()
        p = Path(a.big_models_dir) / "mqn-random.onnx"
        write_model(rnd, p, dict(name="mqn-random", architecture="mqn", platform=a.platform, norm=norm,
                                 training={"data": [], "train_sessions": [], "validation_sessions": [], "epochs": 0,
                                           "trials": 0, "seed": a.seed, "torch": torch.__version__,
                                           "reduced_recipe": "untrained: random initialisation, latency benchmark only"},
                                 validation=None))
        report["mqn_random"] = {"onnx": str(p), "onnx_bytes": p.stat().st_size, "parameters": count_parameters(rnd)}
    report["wall_s"] = time.perf_counter() - t_start
    write_report(a, report)
    print(markdown(report))


def ablation(a, final: TrainConfig, model_per_imu, val_per_imu, train_w, val_w, norm, progress) -> dict | None:
    epochs = a.ablation_epochs if a.ablation_epochs is not None else final.epochs
    if not epochs:
        return None
    t0 = time.perf_counter()
    y = targets_for("compact", train_w.labels)
    res = {"epochs": epochs}
    if epochs == final.epochs:
        res["per_imu"] = val_per_imu
    else:
        cfg = TrainConfig(**{**final.__dict__, "epochs": epochs, "desc": "ablation per-IMU"})
        m, _ = train(cfg, normalise(train_w.inputs, train_w.imus, norm), y)
        res["per_imu"] = metrics("compact", predict(m, normalise(val_w.inputs, val_w.imus, norm)), val_w.labels)
    pooled = compute_normalisation(train_w, per_imu=False)
    cfg = TrainConfig(**{**final.__dict__, "epochs": epochs, "desc": "ablation pooled"})
    m, _ = train(cfg, normalise(train_w.inputs, train_w.imus, pooled), y)
    res["pooled"] = metrics("compact", predict(m, normalise(val_w.inputs, val_w.imus, pooled)), val_w.labels)
    res["wall_s"] = time.perf_counter() - t0
    print(f"   ablation ({epochs} epochs): per-IMU DRMSE {res['per_imu']['drmse_m']:.3f} m vs pooled "
          f"{res['pooled']['drmse_m']:.3f} m", flush=True)
    return res


def cross_validate(final: TrainConfig, epochs: int, s60, s120, progress) -> dict:
    t0 = time.perf_counter()
    folds = []
    for s in sessions_of(s60):
        tr = s60.select_sessions([s], exclude=True)
        te = s120.select_sessions([s])
        nrm = compute_normalisation(tr)
        cfg = TrainConfig(**{**final.__dict__, "epochs": epochs, "desc": f"cv {s}"})
        m, _ = train(cfg, normalise(tr.inputs, tr.imus, nrm), targets_for("compact", tr.labels))
        r = metrics("compact", predict(m, normalise(te.inputs, te.imus, nrm)), te.labels)
        r["trivial_drmse_m"] = trivial_metrics(tr.labels, te.labels)["drmse_m"]
        r["session"] = s
        folds.append(r)
        print(f"   cv fold {s}: DRMSE {r['drmse_m']:.3f} m (trivial {r['trivial_drmse_m']:.3f}, {r['windows']} windows)",
              flush=True)
    d = np.array([f["drmse_m"] for f in folds])
    w = np.array([f["windows"] for f in folds])
    pooled = float(np.sqrt(np.sum(w * d**2) / np.sum(w)))
    return {"epochs": epochs, "folds": folds, "drmse_mean_m": float(d.mean()), "drmse_std_m": float(d.std(ddof=1)),
            "drmse_min_m": float(d.min()), "drmse_max_m": float(d.max()), "drmse_pooled_m": pooled,
            "wall_s": time.perf_counter() - t0}


def markdown(r: dict) -> str:
    L = [f"# {r['platform']} — displacement networks (validation split)", "",
         f"Dataset {r['dataset']}; train sessions {', '.join(r['train_sessions'])} ({r['train_windows']} windows, "
         f"stride 60); validation sessions {', '.join(r['validation_sessions'])} ({r['validation_windows']} windows, "
         f"stride 120); Optuna tuned on held-out training session(s) {', '.join(r['tune_sessions'])}. "
         f"torch {r['torch']}, {r['threads']} CPU threads, seed {r['seed']}.", "",
         "| model | parameters | ONNX size | DRMSE [m] | max abs d err [m] | dh RMSE [m] | epochs | trials | wall [s] | recipe |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    t = r["trivial"]
    L.append(f"| trivial (train mean d = {t['d_mean_m']:.3f} m) | 0 | – | {t['drmse_m']:.3f} | {t['dmax_m']:.3f} | "
             f"{t['dh_rmse_m']:.3f} | – | – | – | – |")
    for name, e in r["models"].items():
        v = e["validation"]
        ep = f"{e['epochs']}" + (f" x {e['max_batches_per_epoch']}/{e['full_batches_per_epoch']} batches"
                                 if e["max_batches_per_epoch"] else "")
        L.append(f"| {e['architecture']} | {e['parameters']:,} | {human_bytes(e['onnx_bytes'])} | {v['drmse_m']:.3f} | "
                 f"{v['dmax_m']:.3f} | {v['dh_rmse_m']:.3f} | {ep} | {e['trials']} | {e['wall_s']:.0f} | "
                 f"{'reduced' if e['reduced_recipe'] else 'full'} |")
    L.append("")
    for name, e in r["models"].items():
        if e["reduced_recipe"]:
            L.append(f"- {e['architecture']}: {e['reduced_recipe']}.")
        if e.get("search"):
            s = e["search"]
            L.append(f"- {e['architecture']} Optuna: {s['trials']} trials ({s['completed']} completed, {s['pruned']} pruned), "
                     f"best lr {s['best']['lr']:.3g}, dropout {s['best']['dropout']:.3f}, tune-split DRMSE "
                     f"{_fmt(s['best_value_drmse_m'])} m, {s['wall_s']:.0f} s.")
        v = e["validation"]
        if "z_rms" in v:
            L.append(f"- {e['architecture']} uncertainty: z RMS (x, y, z) = {', '.join(f'{z:.2f}' for z in v['z_rms'])}; "
                     f"within 2 sigma = {', '.join(f'{q:.0%}' for q in v['within_2sigma'])}.")
        ab = e.get("ablation")
        if ab:
            p, q = ab["per_imu"], ab["pooled"]
            gain = 100 * (q["drmse_m"] - p["drmse_m"]) / q["drmse_m"]
            L.append(f"- Normalisation ablation ({ab['epochs']} epochs, same hyper-parameters): per-IMU DRMSE "
                     f"{p['drmse_m']:.3f} m (dh {p['dh_rmse_m']:.3f}) vs pooled {q['drmse_m']:.3f} m (dh {q['dh_rmse_m']:.3f}): "
                     f"per-IMU is {gain:+.1f} % better.")
        cv = e.get("cv")
        if cv:
            L.append(f"- Leave-one-session-out CV ({cv['epochs']} epochs): DRMSE mean {cv['drmse_mean_m']:.3f} ± "
                     f"{cv['drmse_std_m']:.3f} m (min {cv['drmse_min_m']:.3f}, max {cv['drmse_max_m']:.3f}, pooled "
                     f"{cv['drmse_pooled_m']:.3f}):")
            L.append("")
            L.append("| held-out session | windows | DRMSE [m] | max [m] | dh RMSE [m] | trivial DRMSE [m] |")
            L.append("|---|---|---|---|---|---|")
            for f in cv["folds"]:
                L.append(f"| {f['session']} | {f['windows']} | {f['drmse_m']:.3f} | {f['dmax_m']:.3f} | "
                         f"{f['dh_rmse_m']:.3f} | {f['trivial_drmse_m']:.3f} |")
            L.append("")
    if "mqn_random" in r:
        L.append(f"- Random-init paper-size MQN for latency benchmarks: {r['mqn_random']['onnx']} "
                 f"({human_bytes(r['mqn_random']['onnx_bytes'])}).")
    if "wall_s" in r:
        L.append(f"- Total wall time: {r['wall_s']:.0f} s.")
    return "\n".join(L) + "\n"


def write_report(a, report: dict) -> None:
    d = Path(a.reports_dir)
    d.mkdir(parents=True, exist_ok=True)
    with open(d / f"{report['platform']}.json", "w") as f:
        json.dump(report, f, indent=2)
        f.write("\n")
    with open(d / f"{report['platform']}.md", "w") as f:
        f.write(markdown(report))


if __name__ == "__main__":
    main()
