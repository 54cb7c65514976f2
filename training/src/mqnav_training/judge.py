"""The judgement by recording session (issue 12 item 4).

    python -m mqnav_training.judge --platform quadrotor \\
        --smoothed out/windows/quad-smoothed-s60 --reference out/windows/quad-s60 --test out/windows/quad-s120 \\
        --data ../shared/data/ansfl-quadrotor --out training/reports/judge-quadrotor

For each recording session: held-out paths (the paths listed in ``--never-fit`` that belong to it,
else its last third, at least one); the shipped model is fitted on the session's other paths
with smoothed labels (self-fitted: what a user without a reference system has) and with reference
labels (oracle, the upper bound), by ``cvfit.py``'s cross-validated procedure (``--method cv``, the
default: leave-one-path-out within the fitting paths, refusal, variance recalibration) or by the
plain fine-tuning below (``--method finetune``). Each fitted model is exported (ONNX + mqnav-model/1 metadata:
base model, flights, sessions, label source, validation figures) and all three rows - generic,
self-fitted, oracle - are scored on the held-out paths: DRMSE on their stride-120 reference
windows here, and S1/S4/S5/S7 by ``mqnav eval --model FILE --paths HELD-OUT`` whose JSON is read
(not recomputed): S4 RMSE, S5's improvement over S1, S7's outage curve (horizontal error 10/20/30 s
after the loss, median time to 10 m) for the INS + network, for the INS alone and for the INS with
the platform's motion constraints and no network (issue 12's baseline: the self-fitted network's
time to 10 m at least 1.5 times the INS + constraints').

Overfitting on few paths, measured on the training sessions 12.25 / 12.49 (DRMSE self-fitted,
15 epochs): all layers 0.243 / 0.336 m, all layers with early stopping 0.222 / 0.381 m, 8 epochs
0.220 / 0.348 m, the fully connected head alone 0.202 / 0.320 m. The head alone is finetune's default
(``--all-layers`` to fit every layer). With ``--early-stop`` the last
quarter of each fitting path is split off, the fine-tuning runs on the rest and the epoch count
with the lowest DRMSE on that quarter (its own label source, so the self-fitted row never sees the
reference) is kept, then the model is refitted from the base on all the fitting paths for that many
epochs (0 = the base model itself).

The RC car's missions carry no recording date; ``--groups`` joins missions recorded together
(default for the car: the five-IMU snake drives h-m, and n, o, r recorded without DOT 5); its
never-fitted missions (i, o, b, c) are only ever test paths of the fits. The shipped model saw some
of these paths in its own training (b and c are among its training sessions; i and o are held out
of it): its row is in-sample there (marked).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from .data import Windows, load_windows, normalise
from .engine import metrics, predict, targets_for
from . import cvfit, oodstats
from .fit import base_record, export_fitted, fine_tune, fitted_frame, load_compact_from_onnx

PLATFORM_DEFAULTS = {
    # quadrotor: sessions from the dataset's guide.txt (the windows' "session")
    "quadrotor": {"groups": None, "never_fit": []},
    # car: DATA.md gives no recording dates; missions grouped by the DOTs they were recorded with
    # (h-m: five DOTs, ~245-s snake drives; n, o, r: DOT 5 absent). b, c (straights; never fitted
    # here, though the shipped model trained on them) have no fitting paths of their kind and are
    # left out.
    "rc-car": {"groups": "snake-5dot=h,i,j,k,l,m;snake-4dot=n,o,r", "never_fit": ["i", "o", "b", "c"]},
}
ROWS = ("generic", "self_fitted", "oracle")


def path_key(name: str):
    m = re.search(r"(\d+)$", name)
    return (name.rstrip("0123456789"), int(m.group(1)) if m else 0)


def parse_groups(spec: str | None) -> dict[str, str]:
    """"A=h,i;B=n,o" -> {path: session}."""
    out = {}
    for part in filter(None, (spec or "").split(";")):
        name, _, paths = part.partition("=")
        for p in filter(None, paths.split(",")):
            out[p.strip()] = name.strip()
    return out


def paths_of(w: Windows) -> np.ndarray:
    return np.array([m["path"] for m in w.meta])


def sessions_of(w: Windows, groups: dict[str, str]) -> np.ndarray:
    return np.array([groups.get(m["path"], str(m.get("session"))) if groups else str(m.get("session"))
                     for m in w.meta])


def split_session(names: list[str], never_fit: list[str]) -> tuple[list[str], list[str]]:
    """(fitting paths, held-out paths) of one session; never-fit paths are always held out."""
    names = sorted(names, key=path_key)
    held = [n for n in names if n in never_fit or n.rsplit("/", 1)[-1] in never_fit]
    if not held:
        held = names[-max(1, len(names) // 3):]
    return [n for n in names if n not in held], held


def select(w: Windows, groups: dict[str, str], session: str, paths: list[str]) -> Windows:
    return w.subset(np.isin(paths_of(w), paths) & (sessions_of(w, groups) == session))


def fit_one(base: str, norm: dict, src: Windows, fit_paths: list[str], epochs: int, lr: float, seed: int,
            early_stop: bool, head_only: bool = False, method: str = "cv") -> tuple[object, dict]:
    """Fit the base on ``fit_paths`` of ``src``: ``cv`` = cvfit's cross-validated choice (refusal and
    variance recalibration included); ``finetune`` = plain fine-tuning, with early stopping as in the
    module doc."""
    if method == "cv":
        tr = src.subset(np.isin(paths_of(src), fit_paths))
        model, _ = load_compact_from_onnx(base)
        model, rec = cvfit.fit_vehicle(model, normalise(tr.inputs, tr.imus, norm), targets_for("compact", tr.labels),
                                       tr.labels, paths_of(tr), np.array([m["start"] for m in tr.meta], float),
                                       seed)
        return model, {"train": tr, "epochs": rec["epochs"] or 0, "hist": {"loss": []}, "early_stop": None,
                       "cv": rec}
    chosen, inner = epochs, None
    if early_stop:
        # the last quarter of each fitting path (in time) is split off: a split by path would put a
        # tail-first leg against forward ones in a session of three or four paths
        tr_w = src.subset(np.isin(paths_of(src), fit_paths))
        key = [(m["path"], m["imu"]) for m in tr_w.meta]
        start = np.array([m["start"] for m in tr_w.meta], dtype=float)
        cut = {k: np.quantile(start[[i for i, kk in enumerate(key) if kk == k]], 0.75) for k in set(key)}
        late = np.array([start[i] > cut[k] for i, k in enumerate(key)])
        tr, va = tr_w.subset(~late), tr_w.subset(late)
        xv = normalise(va.inputs, va.imus, norm)
        model, _ = load_compact_from_onnx(base)
        curve = [metrics("compact", predict(model, xv), va.labels)["drmse_m"]]
        fine_tune(model, normalise(tr.inputs, tr.imus, norm), targets_for("compact", tr.labels), epochs, lr,
                  seed, on_epoch=lambda _e, m: curve.append(metrics("compact", predict(m, xv), va.labels)["drmse_m"]),
                  head_only=head_only)
        chosen = int(np.argmin(curve))
        inner = {"split": "last quarter of each fitting path and IMU", "val_windows": len(va),
                 "val_drmse_by_epoch": curve, "epochs": chosen}
    tr = src.subset(np.isin(paths_of(src), fit_paths))
    model, _ = load_compact_from_onnx(base)
    hist = fine_tune(model, normalise(tr.inputs, tr.imus, norm), targets_for("compact", tr.labels), chosen, lr,
                     seed, head_only=head_only)
    return model, {"train": tr, "epochs": chosen, "hist": hist, "early_stop": inner, "cv": None}


def eval_figures(ev: dict) -> dict:
    """The judgement's figures from one `mqnav eval --json` report (one dataset)."""

    def scen(sid, variant):
        for s in ev.get("scenarios", []):
            if s["id"] == sid and s["variant"] == variant and s.get("datasets"):
                return s["datasets"][0]
        return None

    def outage(variant):
        d = scen("S7", variant)
        if d is None or not d.get("outage"):
            return None
        o = d["outage"]
        marks = {f"{int(m['after_s'])}s": m["median_m"] for m in o["marks"]}
        curve = o.get("curve") or [{}]
        # at_loss: the median error when GNSS goes; above 10 m the time to 10 m is 0 by definition
        net = d.get("network") or {}
        h = {"at_loss": curve[0].get("median_m"), **{k: marks.get(k) for k in ("10s", "20s", "30s")}}
        # the outage's network windows (issue 12 item 5): the share used (inflated ones count as used)
        # and the RMS displacement error per window of those used and of those left out
        nw = o.get("network_windows") or {}
        share = lambda x: {"share_pct": x.get("share_pct"), "rms_error_m": x.get("rms_error_m")}  # noqa: E731
        windows = nw and {"windows": nw.get("windows"), "used": share(nw.get("used") or {}),
                          "left_out": share(nw.get("left_out") or {}),
                          "inflated_pct": next((f.get("share_pct") for f in nw.get("by_fate", [])
                                                if f.get("fate") == "inflated" and f.get("windows")), 0.0)}
        return {"h_err_median_m": h,
                # how much the network could matter: the periodicity gate decides which windows are fused
                "network_updates": net.get("updates"), "periodic_checks": net.get("periodic_checks"),
                "periodic_fired": net.get("periodic_fired"),
                "time_to_10m_median_s": o["time_to_10m_median_s"], "never_reach_10m": o["never_reach_10m"],
                "runs": o["runs"], "under_10m_30s_pct": o["under_10m_30s_pct"], "hrmse_m": o["hrmse_m"],
                "mean_nees_h": o["mean_nees"], "network_windows": windows or None}

    s4 = scen("S4", "ours")
    tab = (ev.get("tables", {}).get("mqn_ins_gnss") or [None])[0]
    return {
        "draws": ev.get("draws"),
        "s4_rmse_m": s4["rmse_m"] if s4 else None,
        "s4_mean_nees": s4["mean_nees"] if s4 else None,
        "s1_rmse_m": tab["ins_gnss"]["rmse_m"] if tab else None,
        "s5_rmse_m": tab["with_mqn_ours"]["rmse_m"] if tab else None,
        "s5_improvement_pct": tab["improvement_ours_pct"] if tab else None,
        "s5_improvement_sd_pct": tab.get("improvement_ours_sd_pct") if tab else None,
        "s7_ins_network": outage("ins+network"),
        "s7_ins_network_constraints": outage("ins+network+constraints"),
        "s7_ins": outage("ins"),
        "s7_ins_constraints": outage("ins+constraints"),
    }


def run_eval(binary: str, data: str, model: Path, paths: list[str], draws: int, out: Path,
             config: str | None = None) -> dict:
    cmd = [binary, "eval", "--data", data, "--model", str(model), "--paths", ",".join(paths), "--scenario",
           "S1,S4,S5,S7", "--draws", str(draws), "--threads", "1", "--plots", "none", "--json", str(out)]
    if config:
        cmd += ["--config", config]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


def md_report(rep: dict) -> str:
    f = lambda v, n=2: "–" if v is None else f"{v:.{n}f}"  # noqa: E731
    layers = "the fully connected head" if rep["head_only"] else "all layers"
    if rep.get("method", "finetune") == "cv":
        how = ("Fitting: cvfit.py's cross-validated procedure (leave-one-path-out within the fitting paths: the "
               "base, a scale + offset, or the head with L2 to the base, whichever beats the base by 3 % on the "
               "mean and on most folds, else the fit is refused and the base kept; the variance inflated to the "
               "held-out z RMS of the folds)")
    else:
        how = (f"Fine-tuning {layers}, {rep['epochs']} epochs max, lr {rep['lr']}, early stop "
               f"{'on' if rep['early_stop'] else 'off'}")
    lines = [
        f"# Judgement by recording session: {rep['platform']}", "", f"Command: `{rep['command']}`", "",
        f"Base model `{rep['base']}`. {how}; `mqnav eval` with {rep['draws']} GNSS noise draws (PROTOCOL.md: "
        f"20), configuration {rep.get('config') or 'the documented default'}. DRMSE on the held-out paths' "
        "stride-120 reference windows; S4 RMSE, S5 improvement over S1 (paired by draw) and S7 read from eval's "
        "JSON. S7: INS + S7 receiver velocity + barometer for 10 s, then the outage; h-err = median horizontal "
        "error 0 (at the loss), 10, 20, 30 s after the loss; t→10 m = median time to 10 m (a run that never "
        "reaches it counts its outage length). CV choice: the candidate the inner validation chose (base = the "
        "fit refused). z RMS x/y: the held-out residual over the predicted sigma per axis (1 = honest, > 1 = "
        "overconfident). OOD stats: the fitted model's out-of-distribution statistics (windows of its fitting "
        "flights, `mqnav ood-stats --windows`; the generic model's file beside it), which gate its windows as the "
        "shipped model's are; `–`: none, the periodicity detector alone. S7 windows used / left out: of the "
        "outage's network windows in S7 INS + network, the share fused (those at an inflated variance included, "
        "in brackets their share) and left out, each with the RMS error of the network's displacement per "
        "1-s window against the reference.", "",
        "| session | test paths | row | fit windows | CV choice | epochs | DRMSE [m] | z RMS x/y | S4 RMSE [m] | S5 vs S1 [%] (± sd over "
        "draws) | S7 ins+net h-err 0/10/20/30 s [m] | S7 ins+net t→10 m [s] | S7 INS alone t→10 m [s] | S7 INS + constraints t→10 m [s] | ratio | "
        "S7 net updates / gate checks | OOD stats [windows] | S7 windows used [%] (inflated) (RMS [m]) | "
        "S7 windows left out [%] (RMS [m]) | fit wall [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rep["sessions"]:
        for row in ROWS:
            x = r[row]
            e = x.get("eval") or {}
            s7, ins = e.get("s7_ins_network") or {}, e.get("s7_ins") or {}
            insc = e.get("s7_ins_constraints") or {}
            h = s7.get("h_err_median_m") or {}
            t, t0 = s7.get("time_to_10m_median_s"), ins.get("time_to_10m_median_s")
            tc = insc.get("time_to_10m_median_s")
            mark = " (in-sample)" if row == "generic" and r["generic_in_sample"] else ""
            nw = s7.get("network_windows") or {}
            used, out = nw.get("used") or {}, nw.get("left_out") or {}
            windows = (f"{f(used.get('share_pct'), 0)} ({f(nw.get('inflated_pct'), 0)}) ({f(used.get('rms_error_m'))})",
                       f"{f(out.get('share_pct'), 0)} ({f(out.get('rms_error_m'))})")
            ood = (x.get("ood") or {}).get("windows") or "–"
            curve = " / ".join(f(h.get(k), 1) for k in ("at_loss", "10s", "20s", "30s"))
            s5 = f"{f(e.get('s5_improvement_pct'), 1)} ± {f(e.get('s5_improvement_sd_pct'), 1)}"
            lines.append(
                f"| {r['session']} | {', '.join(r['test_paths'])} | {row.replace('_', '-')}{mark} | "
                f"{x.get('windows', '–')} | {x.get('chosen') or '–'} | {x.get('epochs', '–')} | {f(x['drmse_m'], 3)} | "
                f"{' / '.join(f(v) for v in (x.get('z_rms') or [None, None])[:2])} | "
                f"{f(e.get('s4_rmse_m'))} | {s5} | {curve} | {f(t, 1)} | {f(t0, 1)} | {f(tc, 1)} | "
                f"{f(t / tc if t and tc else None)} | {s7.get('network_updates', '–')} / "
                f"{s7.get('periodic_checks', '–')} | {ood} | {windows[0]} | {windows[1]} | {f(x.get('wall_s'), 0)} |")
    models = sorted({r[row]["onnx"] for r in rep["sessions"] for row in ROWS[1:]})
    lines += ["", "ratio: S7 INS + network time to 10 m over the INS + constraints' (issue 12's target: >= 1.5 for "
              "the self-fitted row). S7 net updates / gate checks: network updates fused in S7 INS + network over the "
              "periodicity gate's checks (all runs): where it is small the three rows fly the same S7. Models: "
              + ", ".join(models), ""]
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--platform", choices=sorted(PLATFORM_DEFAULTS), required=True)
    p.add_argument("--smoothed", required=True, help="smoothed-label windows (stride 60)")
    p.add_argument("--reference", required=True, help="reference-label windows (stride 60)")
    p.add_argument("--test", required=True, help="reference-labelled test windows (stride 120)")
    p.add_argument("--data", required=True, help="dataset folder for mqnav eval")
    p.add_argument("--base", help="default: models/<platform>-compact.onnx")
    p.add_argument("--out", required=True, help="report stem: writes OUT.json, OUT.md")
    p.add_argument("--models-dir", default="out/judge/models", help="the fitted models (ONNX + JSON)")
    p.add_argument("--groups", help="sessions as NAME=path,path;NAME=... (default: the platform's)")
    p.add_argument("--never-fit", help="paths only ever held out (default: the platform's held-out missions)")
    p.add_argument("--sessions", help="only these sessions (comma-separated)")
    p.add_argument("--epochs", type=int, default=15)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--method", choices=("cv", "finetune"), default="cv",
                   help="cv: cvfit's cross-validated choice with refusal and variance recalibration (default); "
                   "finetune: the plain fine-tuning of --epochs/--lr/--early-stop/--all-layers")
    p.add_argument("--early-stop", action="store_true", help="pick the epoch count on a split of the fitting paths")
    p.add_argument("--all-layers", dest="head_only", action="store_false",
                   help="fine-tune every layer (default: the fully connected head alone)")
    p.add_argument("--draws", type=int, default=10)
    p.add_argument("--no-eval", dest="eval", action="store_false", help="DRMSE only")
    p.add_argument("--config", help="estimator configuration for mqnav eval (default: the documented one)")
    p.add_argument("--mqnav", help="mqnav binary (default: $MQNAV_BIN/mqnav, else on PATH)")
    p.add_argument("--no-ood-stats", dest="ood", action="store_false",
                   help="export the fitted models without out-of-distribution statistics (as before issue 12's "
                   "fix: the periodicity detector alone gates them)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (the fitting budget is one thread)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    defaults = PLATFORM_DEFAULTS[a.platform]
    groups = parse_groups(a.groups if a.groups is not None else defaults["groups"])
    never_fit = a.never_fit.split(",") if a.never_fit is not None else defaults["never_fit"]
    base = a.base or f"models/{'rccar' if a.platform == 'rc-car' else a.platform}-compact.onnx"
    sm, ref, test = load_windows(a.smoothed), load_windows(a.reference), load_windows(a.test)
    _, base_meta = load_compact_from_onnx(base)
    seen = set(base_meta.get("training", {}).get("train_sessions", []) or [])
    norm = base_meta["normalisation"]
    models_dir = Path(a.models_dir)
    models_dir.mkdir(parents=True, exist_ok=True)
    binary = oodstats.mqnav_bin(a.mqnav)
    base_ood = None
    if oodstats.ood_path(base).exists():
        st = json.loads(oodstats.ood_path(base).read_text())
        base_ood = {"file": oodstats.ood_path(base).name, "windows": st["windows"], "source": st["source"]}
    if a.ood and oodstats.ood_path(base).exists():
        oodstats.check_binary(binary)
    wanted = set(a.sessions.split(",")) if a.sessions else None
    rows = []
    test_sessions = sessions_of(test, groups)
    for session in sorted(set(test_sessions.tolist())):
        if (wanted and session not in wanted) or (groups and session not in set(groups.values())):
            continue
        names = sorted(set(paths_of(test)[test_sessions == session].tolist()), key=path_key)
        fit_paths, held = split_session(names, never_fit)
        if not fit_paths:
            continue
        te = select(test, groups, session, held)
        xt = normalise(te.inputs, te.imus, norm)
        # in-sample: the shipped model trained on the recordings of the held-out paths
        row = {"session": session, "fit_paths": fit_paths, "test_paths": held, "test_windows": len(te),
               "generic_in_sample": bool(seen & {str(m.get("session")) for m in te.meta})}
        model, _ = load_compact_from_onnx(base)
        m = metrics("compact", predict(model, xt), te.labels)
        row["generic"] = {"onnx": base, "drmse_m": m["drmse_m"], "z_rms": m.get("z_rms"), "ood": base_ood}
        models = {"generic": Path(base)}
        for label, src in (("self_fitted", sm), ("oracle", ref)):
            t0 = time.perf_counter()
            model, fit = fit_one(base, norm, select(src, groups, session, fit_paths), fit_paths, a.epochs, a.lr,
                                 a.seed, a.early_stop, a.head_only, a.method)
            wall = time.perf_counter() - t0
            out = models_dir / f"{a.platform}-{session.replace(' ', '_')}-{label.replace('_', '-')}.onnx"
            meta = export_fitted(model, out, platform=base_meta.get("platform"), norm=norm, base=base_record(base),
                                 train_w=fit["train"], data_w=fit["train"], val=te, before=None,
                                 epochs=fit["epochs"], lr=a.lr, seed=a.seed, hist=fit["hist"], wall_s=wall,
                                 recipe=(cvfit.RECIPE if fit["cv"] else "fine-tune (BatchNorm frozen), beta-NLL, "
                                         + ("fully connected head alone" if a.head_only else "all layers")
                                         + (", early stop on the last quarter of each fitting path"
                                            if fit["early_stop"] else "")),
                                 extra={"judgement": {"session": session, "test_paths": held,
                                                      "early_stop": fit["early_stop"]}, "cv": fit["cv"]},
                                 frame=fitted_frame(base_meta, fit["train"],
                                                    refused=bool(fit["cv"] and fit["cv"]["refused"])),
                                 variance_calibrated=fit["cv"] and cvfit.calibration(fit["cv"]))
            # its OOD statistics over the windows it was fitted on (the base's gate, oodstats.py)
            ood = oodstats.complete(out, base=base, windows=[a.smoothed if label == "self_fitted" else a.reference],
                                    binary=binary, enabled=a.ood)
            row[label] = {"onnx": str(out), "sha256": meta["sha256"], "drmse_m": meta["validation"]["drmse_m"],
                          "windows": len(fit["train"]), "epochs": fit["epochs"],
                          "label_source": meta["training"]["label_source"], "wall_s": round(wall, 1),
                          "early_stop": fit["early_stop"], "z_rms": meta["validation"].get("z_rms"),
                          "chosen": (fit["cv"] or {}).get("chosen"),
                          "var_factor": ((fit["cv"] or {}).get("variance") or {}).get("factor"),
                          "ood": ood}
            models[label] = out
        if a.eval:
            for label in ROWS:
                ej = models_dir / f"eval-{a.platform}-{session.replace(' ', '_')}-{label}.json"
                row[label]["eval"] = eval_figures(run_eval(binary, a.data, models[label], held, a.draws, ej,
                                                            a.config))
                if label != "generic":  # the metadata's validation figures gain the eval's
                    mp = models[label].with_suffix(".json")
                    meta = json.loads(mp.read_text())
                    meta["validation"]["eval"] = {"paths": held, **row[label]["eval"]}
                    mp.write_text(json.dumps(meta, indent=2) + "\n")
        rows.append(row)
        print(f"session {session:<12} test {','.join(held):<40} DRMSE generic {row['generic']['drmse_m']:.3f}"
              f"{' (in-sample)' if row['generic_in_sample'] else ''}  self-fitted {row['self_fitted']['drmse_m']:.3f}"
              f" ({row['self_fitted']['epochs']} ep, {row['self_fitted']['wall_s']} s)  oracle "
              f"{row['oracle']['drmse_m']:.3f} ({row['oracle']['epochs']} ep, {row['oracle']['wall_s']} s)",
              flush=True)
    rep = {"tool": "mqnav_training.judge", "platform": a.platform,
           "command": "python -m mqnav_training.judge " + " ".join(argv if argv is not None else sys.argv[1:]),
           "base": base, "base_sha256": base_record(base)["sha256"], "epochs": a.epochs, "lr": a.lr,
           "method": a.method, "early_stop": a.early_stop, "head_only": a.head_only, "config": a.config, "seed": a.seed,
           "draws": a.draws if a.eval else None,
           "groups": groups or None, "never_fit": never_fit,
           "metric": "DRMSE [m] against reference labels of the held-out paths; eval figures from mqnav eval --json",
           "sessions": rows}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(rep, indent=2) + "\n")
    out.with_suffix(".md").write_text(md_report(rep))


if __name__ == "__main__":
    main()
