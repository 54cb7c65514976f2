#!/usr/bin/env python3
"""Regenerates the figures of docs/RESULTS.md from the project's own commands.

Each reproducible figure in docs/RESULTS.md sits between markers

    <!-- results:NAME -->
    ...table...
    <!-- /results:NAME -->

and NAME is a renderer below. A renderer reads the JSON reports that the project's binaries write
(`mqnav eval --json`, `mqnav-sitl fly --json`, `mqnav-sitl soak`, training/reports/*.json) and
returns the block's text. The commands run first (their reports go to out/results/), then every
block is re-rendered and either written back (--write) or compared (--check: a diff and exit 1 when
a committed figure differs). Timings are not reproducible and stay outside the markers.

Usage: scripts/results [--write | --check] [--subset sample|full] [--reuse] [--blocks NAME,...]

  --subset sample  only the figures of the bundled sample (a few seconds; scripts/test runs this)
  --subset full    every figure (default; minutes: both shared datasets, the soak)
  --reuse          render from the reports already in out/results/ instead of running the commands
  --blocks         only these blocks (with --reuse: their reports must be in out/results/)
  MQNAV_BIN        folder of the binaries (default: $CARGO_TARGET_DIR/debug, or target/debug)

Python 3 standard library only.
"""
import argparse
import difflib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS_MD = ROOT / "docs" / "RESULTS.md"
OUT = Path("out/results")  # relative to ROOT, as the commands are written in RESULTS.md
SHARED = "../shared/data"
QUAD = f"{SHARED}/ansfl-quadrotor"
RCCAR = f"{SHARED}/morpinet-rccar"
SAMPLE = "data/ansfl-quadrotor-sample"
HELD_OUT_QUAD = ",".join(f"Horizontal/path_{i}" for i in range(16, 21))


def bin_dir():
    if "MQNAV_BIN" in os.environ:
        return Path(os.environ["MQNAV_BIN"])
    return Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "debug"


# Every command whose report a figure is rendered from: name -> (subset, argv after the binary,
# report path). `{bin}` is the binary folder. The same lines are quoted in docs/RESULTS.md.
EVAL = ["--plots", "none", "--threads", "1"]
RUNS = {
    "eval-sample": ("sample", ["mqnav", "eval", "--data", SAMPLE, "--json",
                               f"{OUT}/eval-sample.json", "--plots", f"{OUT}/sample-plots",
                               "--threads", "1"], f"{OUT}/eval-sample.json"),
    "fly-sample": ("sample", ["mqnav-sitl", "fly", "--data", SAMPLE, "--daemon", "{bin}/mqnavd",
                              "--jobs", "1", "--plot", "none", "--out", f"{OUT}/fly-sample"],
                   f"{OUT}/fly-sample/report.json"),
    "fly-unsigned": ("sample", ["mqnav-sitl", "fly", "--data", SAMPLE, "--paths", "path_6",
                                "--signing-key", f"{OUT}/signing.key", "--unsigned", "--daemon",
                                "{bin}/mqnavd", "--no-offline", "--plot", "none", "--out",
                                f"{OUT}/fly-unsigned"], f"{OUT}/fly-unsigned/report.json"),
    "eval-quadrotor": ("full", ["mqnav", "eval", "--data", QUAD, "--paths",
                                "Horizontal,StraightLine", "--scenario", "S1,S2", "--json",
                                f"{OUT}/eval-quadrotor.json", *EVAL], f"{OUT}/eval-quadrotor.json"),
    "eval-rccar": ("full", ["mqnav", "eval", "--data", RCCAR, "--scenario", "S1,S2", "--json",
                            f"{OUT}/eval-rccar.json", *EVAL], f"{OUT}/eval-rccar.json"),
    "val-quadrotor": ("full", ["mqnav", "eval", "--data", QUAD, "--paths", HELD_OUT_QUAD,
                               "--json", f"{OUT}/val-quadrotor.json", *EVAL],
                      f"{OUT}/val-quadrotor.json"),
    "val-rccar": ("full", ["mqnav", "eval", "--data", RCCAR, "--paths", "i,o,b,c", "--json",
                           f"{OUT}/val-rccar.json", *EVAL], f"{OUT}/val-rccar.json"),
    "fly-quadrotor": ("full", ["mqnav-sitl", "fly", "--data", QUAD, "--daemon", "{bin}/mqnavd",
                               "--jobs", "1", "--plot", "none", "--out", f"{OUT}/fly-quadrotor"],
                      f"{OUT}/fly-quadrotor/report.json"),
    "fly-quadrotor-fix": ("full", ["mqnav-sitl", "fly", "--data", QUAD, "--initial-fix", "0.5",
                                   "--daemon", "{bin}/mqnavd", "--jobs", "1", "--plot", "none",
                                   "--out", f"{OUT}/fly-quadrotor-fix"],
                          f"{OUT}/fly-quadrotor-fix/report.json"),
    "fly-rccar": ("full", ["mqnav-sitl", "fly", "--data", RCCAR, "--daemon", "{bin}/mqnavd",
                           "--jobs", "1", "--plot", "none", "--out", f"{OUT}/fly-rccar"],
                  f"{OUT}/fly-rccar/report.json"),
    "fly-quadrotor-s7": ("full", ["mqnav-sitl", "fly", "--data", QUAD, "--paths", HELD_OUT_QUAD,
                                  "--imus", "1,2,3,4", "--s7", "--daemon", "{bin}/mqnavd", "--jobs",
                                  "1", "--plot", "none", "--out", f"{OUT}/fly-quadrotor-s7"],
                         f"{OUT}/fly-quadrotor-s7/report.json"),
    "fly-rccar-s7": ("full", ["mqnav-sitl", "fly", "--data", RCCAR, "--paths", "i,o,b,c", "--imus",
                              "1,2,3,4,5", "--s7", "--daemon", "{bin}/mqnavd", "--jobs", "1",
                              "--plot", "none", "--out", f"{OUT}/fly-rccar-s7"],
                     f"{OUT}/fly-rccar-s7/report.json"),
    "soak": ("full", ["mqnav-sitl", "soak", "--hours", "1", "--daemon", "{bin}/mqnavd", "--out",
                      f"{OUT}/soak"], f"{OUT}/soak/soak.json"),
    "soak-s7": ("full", ["mqnav-sitl", "soak", "--s7", "--hours", "1", "--daemon", "{bin}/mqnavd",
                         "--out", f"{OUT}/soak-s7"], f"{OUT}/soak-s7/soak.json"),
    "soak-shipped": ("full", ["mqnav-sitl", "soak", "--s7", "--hours", "1", "--daemon", "{bin}/mqnavd",
                              "--daemon-config", "sitl/soak-shipped.yaml", "--out", f"{OUT}/soak-shipped"],
                     f"{OUT}/soak-shipped/soak.json"),
}


def run_all(names, log):
    b = bin_dir()
    # A passphrase key for the signing check (hashed with SHA-256 as MAVProxy does).
    (ROOT / OUT / "signing.key").write_text("mqnav results\n")
    for name in names:
        _, argv, _ = RUNS[name]
        argv = [str(b / argv[0])] + [a.replace("{bin}", str(b)) for a in argv[1:]]
        start = time.monotonic()
        with open(ROOT / OUT / f"{name}.log", "w") as f:
            rc = subprocess.run(argv, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT).returncode
        print(f"{name}: exit {rc}, {time.monotonic() - start:.1f} s", file=log, flush=True)
        if rc != 0:
            sys.exit(f"results: `{' '.join(argv)}` failed (exit {rc}); see {OUT}/{name}.log")


# ---------------------------------------------------------------------------------------------
# Formatting: the precision a figure is quoted with is part of the check, so it is fixed here.


def m(x):
    """A distance in metres with three significant figures (1,034; 151; 16.3; 4.80)."""
    if x is None:
        return "–"
    if abs(x) >= 1e5:
        e = len(str(int(abs(x)))) - 1
        sup = str(e).translate(str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻"))
        return f"{x / 10**e:.1f} × 10{sup}"
    if abs(x) >= 100:
        return f"{x:,.0f}"
    if abs(x) >= 10:
        return f"{x:.1f}"
    return f"{x:.2f}"


def fig(f):
    """A FIGURE of the eval report: mean ± sd over draws, the sd only where there are draws; a
    figure the report could not write as a number (a run whose error overflowed: null in the
    JSON) says so."""
    if f["rmse_m"] is None:
        return "not finite (diverged)"
    return m(f["rmse_m"]) + (f" ± {m(f['rmse_sd_m'])}" if f["draws"] > 1 else "")


def paper(x):
    """A figure quoted from the paper, as printed there."""
    return f"{x:,g}"


def pct(x, sd=None):
    if x is None:
        return "not finite"
    s = (f"{x:+,.0f} %" if abs(x) >= 100 else f"{x:+.1f} %").replace("-", "−")
    return s if sd is None else f"{s[:-2]} ± {sd:.1f} %"


def n(x):
    return f"{x:,}"


def nees(x):
    """A mean NEES (2 for a consistent 2-D estimate); – where the scenario has no covariance."""
    return "–" if x is None else f"{x:.2f}"


def table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# Reading the reports.


def report(name):
    path = ROOT / RUNS[name][2]
    if not path.exists():
        sys.exit(f"results: {path} is missing: run without --reuse (or `scripts/results`)")
    with open(path) as f:
        return json.load(f)


def tables(name, key):
    (row,) = report(name)["tables"][key]
    return row


def scenario(name, sid, variant=None, trajectory=None):
    for s in report(name)["scenarios"]:
        if s["id"] == sid and s["variant"] == variant:
            (ds,) = s["datasets"]
            return ds["by_trajectory"][trajectory] if trajectory else ds
    sys.exit(f"results: {name} has no scenario {sid} {variant or ''}")


# ---------------------------------------------------------------------------------------------
# The blocks: name -> (subset, renderer). Each renderer returns the text between its markers.


def sample_eval():
    rows = []
    for sid, variant, what in [("S1", None, "INS/GNSS, GNSS at 1 Hz"), ("S2", None, "pure INS"),
                               ("S3", "paper", "network dead reckoning, paper's method"),
                               ("S3", "ours", "network dead reckoning, ours"),
                               ("S4", "paper", "INS + network, no GNSS, paper's method"),
                               ("S4", "ours", "INS + network, no GNSS, ours"),
                               ("S5", "paper", "INS/GNSS + network at +0.5 s, paper's method"),
                               ("S5", "ours", "INS/GNSS + network at +0.5 s, ours"),
                               ("S6", "paper", "outage after 10 s (outage part), paper's method"),
                               ("S6", "ours", "outage after 10 s (outage part), ours"),
                               ("S7", "ins", "field outage (outage part), INS alone"),
                               ("S7", "ins+network", "field outage (outage part), INS + network")]:
        f = scenario("eval-sample", sid, variant)
        rows.append([sid, what, fig(f), m(f["hrmse_m"]), m(f["max_m"]), nees(f["mean_nees"]),
                     n(f["samples"])])
    s1 = tables("eval-sample", "ins_gnss")
    return table(["", "scenario", "RMSE [m]", "horizontal RMSE [m]", "max [m]", "NEES",
                  "samples"], rows) + (f"\n\nS1 by trajectory: straight lines {fig(s1['straight_line'])} m, "
                          f"PTS {fig(s1['pts'])} m, improvement "
                          f"{pct(s1['improvement_pct'], s1['improvement_sd_pct'])}.")


def replay_row(label, name):
    p = report(name)["pooled"]
    return [label, f"{p['aided']['rmse_m']:.2f}", f"{p['outage']['rmse_m']:.2f}",
            f"{p['offline_outage_rmse_m']:.2f}",
            f"{p['outage_vs_offline_pct']:+.0f} %".replace("-", "−"),
            f"{n(p['produced'])} / {n(p['expected'])}", n(p["safety"]["unjustified"])]


REPLAY_HEADER = ["", "aided RMSE [m]", "outage RMSE [m]", "offline S6 [m]", "Δ", "estimates",
                 "unjustified jumps"]


def sample_replay():
    row = replay_row("bundled sample, 3 paths (the main job)", "fly-sample")
    return table(REPLAY_HEADER, [row])


def sample_unsigned():
    (f,) = report("fly-unsigned")["flights"]
    refused = int(f["daemon_final"]["unsigned_rejected"])
    return (f"{n(refused)} of {n(f['shell']['frames_unsigned'])} "
            f"unsigned frames refused, {n(f['coverage']['produced'])} poses sent")


def replay():
    rows = [replay_row("all 56 shared quadrotor paths, IMU 1", "fly-quadrotor"),
            replay_row("the same, starting like `eval` (`--initial-fix 0.5`)", "fly-quadrotor-fix"),
            replay_row("RC car, 12 missions, IMU 1", "fly-rccar")]
    whole = report("fly-quadrotor")["pooled"]["offline_outage_rmse_all_m"]
    return table(REPLAY_HEADER, rows) + (
        f"\n\nOffline S6 of the 56 quadrotor paths over the whole outage, including the samples "
        f"where the daemon withheld its estimate: {whole:.1f} m.")


def replay_s7():
    """The product's outage (S7 receiver velocity and barometer) through the daemon on the held-out
    runs: its outage curve, and its NEES beside the offline filter's on the same runs (at the
    samples the daemon sent, and over the whole outage)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from replay_nees import pool
    rows = []
    for what, name in (("quadrotor 13.38 (Horizontal/path_16-20), IMUs 1-4", "fly-quadrotor-s7"),
                       ("RC car i, o, b, c, IMUs 1-5", "fly-rccar-s7")):
        rep = report(name)
        c, p = rep["pooled"]["curve"], pool([rep])
        marks = [f"{m(md)} / {m(p90)}" if k else "–" for md, p90, k in
                 zip(c["h_error_median_m"], c["h_error_p90_m"], c["h_error_count"])]
        rows.append([what, n(c["outages"]), *marks,
                     f"{c['time_to_bound_median_s']:.1f} s ({n(c['never_reach_bound'])})",
                     f"{100 * c['share_under_bound_first_30s']:.0f} %", m(c["h_rmse_m"]),
                     f"{nees(p['daemon']['nees'])} / {nees(p['same']['nees'])} / "
                     f"{nees(p['whole']['nees'])}",
                     n(rep["pooled"]["safety"]["unjustified"])])
    return table(["", "outages", "5 s", "10 s", "20 s", "30 s", "time to 10 m (never)",
                  "under 10 m for 30 s", "HRMSE [m]",
                  "NEES: daemon / offline, same samples / offline, whole outage",
                  "unjustified jumps"], rows) + (
        "\n\nGNSS noise draw 0; the daemon's samples stop where its horizontal 1-σ passes 50 m "
        "(`output.max_horizontal_sigma_m`), so the offline filter over the whole outage is beside it.")


def s1():
    q, r = tables("eval-quadrotor", "ins_gnss"), tables("eval-rccar", "ins_gnss")
    rows = [["Straight line RMSE [m]", fig(q["straight_line"]), paper(q["paper_straight_line_m"]),
             fig(r["straight_line"]), paper(r["paper_straight_line_m"])],
            ["PTS RMSE [m]", fig(q["pts"]), paper(q["paper_pts_m"]), fig(r["pts"]),
             paper(r["paper_pts_m"])],
            ["Improvement, PTS over straight line",
             pct(q["improvement_pct"], q["improvement_sd_pct"]),
             f"{paper(q['paper_improvement_pct'])} %",
             pct(r["improvement_pct"], r["improvement_sd_pct"]),
             f"{paper(r['paper_improvement_pct'])} %"]]
    nis_q = scenario("eval-quadrotor", "S1")["mean_nis"]
    nis_r = scenario("eval-rccar", "S1")["mean_nis"]
    return table(["", "quadrotor: mqnav", "paper", "RC car: mqnav", "paper"], rows) + (
        f"\n\nMean normalised innovation squared of the GNSS updates: {nis_q:.2f} (quadrotor) and "
        f"{nis_r:.2f} (RC car), against 3 for a consistent 3-D update.")


def s2():
    q, r = tables("eval-quadrotor", "pure_ins"), tables("eval-rccar", "pure_ins")
    return table(["", "mqnav", "paper"], [
        ["quadrotor straight lines, RMSE [m]", m(q["straight_line"]["rmse_m"]),
         paper(q["paper_m"])],
        ["quadrotor Horizontal and StraightLine paths, RMSE [m]", m(q["all"]["rmse_m"]), "–"],
        ["RC car straight lines b, c, RMSE [m]", m(r["straight_line"]["rmse_m"]), "–"],
        ["RC car, all missions, RMSE [m]", m(r["all"]["rmse_m"]), paper(r["paper_m"])]])


def distance():
    q = json.load(open(ROOT / "training/reports/quadrotor.json"))
    r = json.load(open(ROOT / "training/reports/rc-car.json"))

    def cell(rep, model):
        v = rep["models"][model]["validation"]
        return f"{v['drmse_m']:.3f} (max {v['dmax_m']:.2f})"

    def params(model):
        p = q["models"][model]["parameters"]
        return f"{p / 1e6:.{0 if p >= 1e8 else 1}f} M" if p >= 1e6 else f"{p / 1e3:.0f} k"

    rows = [[f"trivial (training-mean distance)", f"{q['trivial']['drmse_m']:.3f}",
             f"{r['trivial']['drmse_m']:.3f}", "–"],
            ["QuadNet (paper's architecture, reduced recipe)", cell(q, "quadnet"),
             cell(r, "quadnet"), params("quadnet")],
            ["MQN (paper's architecture, reduced recipe)", cell(q, "mqn"), cell(r, "mqn"),
             params("mqn")],
            ["**ours, compact**", cell(q, "compact"), cell(r, "compact"),
             f"{params('compact')} ({q['models']['compact']['onnx_bytes'] / 1e3:.0f} kB)"],
            ["paper: QuadNet / MQN", "0.70 / 0.56", "–", "272 M / 32 M"]]
    folds = [f["drmse_m"] for f in q["models"]["compact"]["cv"]["folds"]]
    return table(["", f"quadrotor ({n(q['validation_windows'])} windows)",
                  f"RC car ({n(r['validation_windows'])} windows)", "parameters"], rows) + (
        f"\n\nQuadrotor leave-one-session-out cross-validation of the compact model "
        f"({len(folds)} folds): DRMSE {min(folds):.2f}–{max(folds):.2f} m.")


def judgement():
    """The per-session judgement (issue 12 item 4) from the committed reports that
    `python -m mqnav_training.judge` writes (training/README.md; read, not rerun: it fine-tunes
    and evaluates 18 models, ~15 min)."""
    rows = []
    for platform in ("quadrotor", "rc-car"):
        rep = json.load(open(ROOT / f"training/reports/judge-{platform}.json"))
        for s in rep["sessions"]:
            cells = {k: s[k] for k in ("generic", "self_fitted", "oracle")}
            ev = {k: c["eval"] for k, c in cells.items()}
            t10 = lambda e, k="s7_ins_network": f"{e[k]['time_to_10m_median_s']:.1f}"  # noqa: E731
            rows.append([
                f"{platform} {s['session']}" + (" (generic in-sample)" if s["generic_in_sample"] else ""),
                ", ".join(p.split("/")[-1] for p in s["test_paths"]),
                " / ".join(f"{c['drmse_m']:.3f}" for c in cells.values()),
                " / ".join(f"{e['s4_rmse_m']:.1f}" for e in ev.values()),
                " / ".join(pct(e["s5_improvement_pct"]) for e in ev.values()),
                " / ".join(t10(e) for e in ev.values()) + f" (INS alone {t10(ev['generic'], 's7_ins')}"
                + (f", INS + constraints {t10(ev['generic'], 's7_ins_constraints')})"
                   if ev["generic"].get("s7_ins_constraints") else ")"),
            ])
    return table(["session", "held-out paths", "DRMSE [m]", "S4 RMSE [m]", "S5 vs S1",
                  "S7 INS + network: median time to 10 m [s]"], rows) + (
        "\n\nEach cell: generic (shipped) / self-fitted (smoothed labels, no ground truth) / oracle "
        "(reference labels); draws as the reports state (quadrotor 10, RC car 5).")


def held_out():
    cols = []
    for name in ("val-quadrotor", "val-rccar"):
        dr, s5 = (tables(name, k) for k in ("dead_reckoning", "mqn_ins_gnss"))
        s6p, s6o = (scenario(name, "S6", v, trajectory="pts") for v in ("paper", "ours"))
        cols.append([
            (fig(s5["ins_gnss"]), "", paper(s5["paper"][0])),
            (m(dr["ins_m"]), "", paper(dr["paper"][0])),
            (m(dr["mqn_paper_m"]), m(dr["mqn_ours_m"]), paper(dr["paper"][1])),
            (m(dr["mqn_ekf_paper_m"]), m(dr["mqn_ekf_ours_m"]), paper(dr["paper"][2])),
            (fig(s5["with_mqn_paper"]), fig(s5["with_mqn_ours"]), paper(s5["paper"][1])),
            (pct(s5["improvement_paper_pct"]), pct(s5["improvement_ours_pct"],
                                                   s5["improvement_ours_sd_pct"]),
             f"{paper(s5['paper'][2])} %"),
            (fig(s6p), fig(s6o), "–")])
    labels = ["S1 INS/GNSS", "S2 INS", "S3 MQN dead reckoning", "S4 MQN-EKF (no GNSS)",
              "S5 INS/GNSS + MQN at +0.5 s", "improvement S1 → S5",
              "S6 outage after 10 s (outage part)"]
    rows = [[label, *q, *r] for label, q, r in zip(labels, *cols)]
    text = table(["scenario", "quadrotor: paper's method", "ours", "paper",
                  "RC car: paper's method", "ours", "paper"], rows)
    facts = []
    for name, what in (("val-quadrotor", "quadrotor"), ("val-rccar", "RC car")):
        dr = tables(name, "dead_reckoning")
        # The share of the outage's network windows the gates (out-of-distribution score, or the
        # periodicity detector for a model without statistics) let in; inflated ones count as in.
        w = scenario(name, "S6", "ours")["outage"]["network_windows"]
        inflated = next((f["share_pct"] for f in w["by_fate"]
                         if f["fate"] == "inflated" and f["windows"]), 0.0)
        note = f", {inflated:.0f} % at an inflated variance" if inflated else ""
        facts.append(f"{what}: mean held-out path length {m(dr['length_m'])} m, ours S4 "
                     f"{dr['mqn_ekf_ours_pct_of_length']:.0f} % of it; the network's gates let "
                     f"it in for {w['used']['share_pct']:.0f} % of the outage windows{note}")
    return text + "\n\n" + "; ".join(facts) + "."


OUTAGE_CASES = [("S6", "paper", "S6, paper's method"), ("S6", "ours", "S6, ours"),
                ("S7", "ins", "S7, INS alone"), ("S7", "ins+constraints", "S7, INS + constraints"),
                ("S7", "ins+network", "S7, INS + network"),
                ("S7", "ins+network+constraints", "S7, INS + network + constraints")]


def outage_rows(name, label=""):
    """The outage figures of every S6/S7 configuration a report has, one row each."""
    rows = []
    for s in report(name)["scenarios"]:
        for sid, variant, what in OUTAGE_CASES:
            if s["id"] == sid and s["variant"] == variant:
                (ds,) = s["datasets"]
                o = ds["outage"]
                marks = [f"{m(k['median_m'])} / {m(k['p90_m'])}" if k["runs"] else "–"
                         for k in o["marks"]]
                t10 = o["time_to_10m_median_s"]
                rows.append([f"{label}{what}", n(o["runs"]), *marks,
                             f"{t10:.1f} s ({n(o['never_reach_10m'])})",
                             f"{o['under_10m_30s_pct']:.0f} %", m(o["hrmse_m"]), m(o["hmax_m"]),
                             nees(o["mean_nees"])])
    return rows


OUTAGE_HEADER = ["", "runs", "5 s", "10 s", "20 s", "30 s", "time to 10 m (never)",
                 "under 10 m for 30 s", "HRMSE [m]", "max [m]", "NEES"]


def sample_outage():
    return table(OUTAGE_HEADER, outage_rows("eval-sample"))


def in_sample(name):
    """The paths of a report whose session the network was trained on (`held_out: false`)."""
    return sorted({p["path"] for p in report(name)["paths"] if p.get("held_out") is False})


def held_out_outage():
    rows = outage_rows("val-quadrotor", "quadrotor: ") + outage_rows("val-rccar", "RC car: ")
    car = [s for s in report("val-rccar")["scenarios"] if s["id"] == "S7"]
    dist = car[0]["datasets"][0]["outage"]["mean_distance_m"] if car else None
    seen = {name: in_sample(name) for name in ("val-quadrotor", "val-rccar")}
    note = "; ".join(f"{what}: the runs include {', '.join(seen[name])}, whose sessions are among the shipped "
                     "network's training sessions (its metadata's `train_sessions`): in the rows with the network "
                     "they are not held out"
                     for name, what in (("val-quadrotor", "quadrotor"), ("val-rccar", "RC car")) if seen[name])
    return table(OUTAGE_HEADER, rows) + (
        f"\n\nRC car: mean distance travelled in an outage {m(dist)} m; the RMSE as a share of it: "
        + ", ".join(f"{s['variant']} {s['datasets'][0]['outage']['hrmse_pct_of_distance']:.1f} %"
                    for s in car) + "." + (f" {note[0].upper()}{note[1:]}." if note else ""))


def soak(name="soak"):
    r = report(name)["report"]
    sc = r["score"]
    rec = {k: v for k, v in r["by_fault"].items() if v.get("worst_error_after_m") is not None}
    return table(["", ""], [
        ["flight time", f"{r['flight_h']:.2f} h ({r['paths']} paths × {r['loops']:.2f} loops)"],
        ["faults survived", f"**{r['faults_survived']} / {r['faults_injected']}** (daemon alive, "
                            "poses back within 5 s of each fault's end)"],
        ["estimates received / expected", f"{n(r['produced'])} / {n(r['expected'])} "
                                          f"({100 * r['produced'] / r['expected']:.1f} %)"],
        ["longest output gap outside deliberate outages",
         f"{r['longest_gap_outside_outages_s']:.2f} s ({r['longest_gap_s']:.1f} s overall)"],
        ["GNSS fixes refused / recoveries from dead reckoning / re-anchorings",
         f"{r['gnss_rejected']} / {r['gnss_recoveries']} / {r['resets']}"],
        ["jumps beyond the reported uncertainty without a `reset_counter` change",
         f"**{sc['safety']['unjustified']}** in {n(sc['safety']['pairs'])} pose pairs"],
        ["accuracy under all that",
         f"aided RMSE {sc['aided']['rmse_m']:.1f} m (max {sc['aided']['max_m']:.0f} m), "
         f"outage {sc['outage']['rmse_m']:.1f} m (max {sc['outage']['max_m']:.0f} m)"],
        ["after a GNSS outage or a reboot: worst error within 10 s of the first fix after it "
         "(target 20 m); worst time to under 5 m; dead-reckoning error when it ended",
         ", ".join(f"{k} **{v['worst_error_after_m']:.1f} m**, {v['worst_recovery_s']:.1f} s"
                   for k, v in rec.items())
         + f"; {r['worst_error_at_fault_end_m']:.0f} m"]])


BLOCKS = {
    "sample-eval": ("sample", sample_eval),
    "sample-replay": ("sample", sample_replay),
    "sample-unsigned": ("sample", sample_unsigned),
    "s1": ("full", s1),
    "s2": ("full", s2),
    "distance": ("sample", distance),
    "judgement": ("sample", judgement),
    "held-out": ("full", held_out),
    "sample-outage": ("sample", sample_outage),
    "held-out-outage": ("full", held_out_outage),
    "replay": ("full", replay),
    "replay-s7": ("full", replay_s7),
    "soak": ("full", soak),
    "soak-s7": ("full", lambda: soak("soak-s7")),
    "soak-shipped": ("full", lambda: soak("soak-shipped")),
}


# Plots a command writes that docs/RESULTS.md shows: (subset, written, committed copy). --write
# copies them, --check compares them byte for byte.
PLOTS = [("sample", f"{OUT}/sample-plots/ansfl-quadrotor-outage.svg", "docs/outage-sample.svg")]


def plots(subset, write):
    """Copy (write) or compare the plots of the subset; the ones that differ."""
    differ = []
    for sub, made, kept in PLOTS:
        if subset == "sample" and sub != "sample":
            continue
        new = (ROOT / made).read_bytes()
        old = (ROOT / kept).read_bytes() if (ROOT / kept).exists() else None
        if new != old:
            if write:
                (ROOT / kept).write_bytes(new)
            differ.append(kept)
    return differ


MARKER = re.compile(r"(<!-- results:([a-z0-9-]+) -->\n)(.*?)(<!-- /results:\2 -->)", re.S)


def render(text, subset, only=None):
    """RESULTS.md with every block of the subset (or of `only`) re-rendered."""
    found = []

    def block(match):
        name = match.group(2)
        if name not in BLOCKS:
            sys.exit(f"results: docs/RESULTS.md names an unknown block `{name}`")
        found.append(name)
        if subset == "sample" and BLOCKS[name][0] != "sample" or only and name not in only:
            return match.group(0)
        return match.group(1) + BLOCKS[name][1]() + "\n" + match.group(4)

    new = MARKER.sub(block, text)
    missing = sorted(set(BLOCKS) - set(found))
    if missing:
        sys.exit(f"results: docs/RESULTS.md lacks the blocks {', '.join(missing)}")
    return new


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="rewrite docs/RESULTS.md")
    mode.add_argument("--check", action="store_true", help="exit 1 with a diff if a figure differs")
    ap.add_argument("--subset", choices=["sample", "full"], default="full")
    ap.add_argument("--reuse", action="store_true", help="render the reports in out/results/")
    ap.add_argument("--list", action="store_true", help="print the commands and exit")
    ap.add_argument("--blocks", default="", help="only these blocks (comma-separated)")
    args = ap.parse_args()
    only = set(filter(None, args.blocks.split(",")))
    if only - set(BLOCKS):
        ap.error(f"unknown blocks {', '.join(sorted(only - set(BLOCKS)))}")
    names = [k for k, v in RUNS.items() if args.subset == "full" or v[0] == "sample"]
    if args.list:
        for k in names:
            print(k + ":", " ".join(RUNS[k][1]))
        return
    if not (args.write or args.check):
        ap.error("say --write or --check (or --list)")
    if not args.reuse:
        (ROOT / OUT).mkdir(parents=True, exist_ok=True)
        run_all(names, sys.stderr)
    old = RESULTS_MD.read_text()
    new = render(old, args.subset, only)
    differ = [] if only else plots(args.subset, args.write)
    if args.write:
        if new != old:
            RESULTS_MD.write_text(new)
        print(f"results: docs/RESULTS.md {'rewritten' if new != old else 'unchanged'}"
              + (f"; plots rewritten: {', '.join(differ)}" if differ else ""))
    elif differ:
        sys.exit(f"results: the plots {', '.join(differ)} differ from what the commands give now; "
                 "if the change is intended, run `scripts/results --write` and say why")
    elif new != old:
        sys.stdout.writelines(difflib.unified_diff(
            old.splitlines(True), new.splitlines(True), "docs/RESULTS.md (committed)",
            "docs/RESULTS.md (the commands now)"))
        sys.exit(f"results: figures in docs/RESULTS.md differ from what the commands give now "
                 f"(subset {args.subset}); if the change is intended, run "
                 f"`scripts/results --write{' --subset sample' if args.subset == 'sample' else ''}`"
                 " and say why in the commit")
    else:
        print(f"results: docs/RESULTS.md agrees with the commands (subset {args.subset})")


if __name__ == "__main__":
    # Only the commands, for long runs in the background: scripts/results --run-only NAME...
    if sys.argv[1:2] == ["--run-only"]:
        (ROOT / OUT).mkdir(parents=True, exist_ok=True)
        run_all(sys.argv[2:] or list(RUNS), sys.stdout)
    else:
        main()
