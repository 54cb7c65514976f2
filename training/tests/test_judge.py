"""The judgement by session: what the exported models record, the splits, and the figures read from eval."""

import json
import shutil

from conftest import REPO
from mqnav_training import judge
from mqnav_training.export import sha256_file

BASE = REPO / "models" / "quadrotor-compact.onnx"


def _smoothed_copy(src, dst):
    shutil.copytree(src, dst)
    rows = [json.loads(line) for line in (src / "windows.jsonl").read_text().splitlines()]
    with open(dst / "windows.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps({**r, "label": "smoothed"}) + "\n")
    return dst


def _run(tiny_windows, tmp_path, *extra):
    """The judgement without eval; without OOD statistics unless ``extra`` says otherwise (24 windows)."""
    sm = _smoothed_copy(tiny_windows, tmp_path / "smoothed")
    out = tmp_path / "judge"
    judge.main(["--platform", "quadrotor", "--smoothed", str(sm), "--reference", str(tiny_windows), "--test",
                str(tiny_windows), "--data", "unused", "--base", str(BASE), "--out", str(out), "--models-dir",
                str(tmp_path / "models"), "--no-eval", "--epochs", "1", *(extra or ["--no-ood-stats"])])
    return json.loads(out.with_suffix(".json").read_text())


def test_each_fitted_model_records_its_base_flights_and_label_source(tiny_windows, tmp_path):
    rep = _run(tiny_windows, tmp_path)
    assert [r["session"] for r in rep["sessions"]] == ["s1", "s2"]
    for r in rep["sessions"]:
        assert r["test_paths"] == ["p2"] and r["fit_paths"] == ["p0", "p1"]
        for row, source in (("self_fitted", "smoothed"), ("oracle", "reference")):
            meta = json.loads((tmp_path / "models" / f"quadrotor-{r['session']}-{row.replace('_', '-')}.json")
                              .read_text())
            t = meta["training"]
            assert meta["format"] == "mqnav-model/1"
            assert t["base_model"]["sha256"] == sha256_file(BASE)
            assert t["flights"] == ["synthetic/p0", "synthetic/p1"]  # the held-out path is not among them
            assert t["sessions"] == [r["session"]]
            assert t["train_sessions"] == sorted({r["session"], "12.23", "12.25", "12.49", "13.52"})
            assert t["label_source"] == source
            assert meta["validation"]["flights"] == ["synthetic/p2"]
            assert meta["validation"]["labels"] == "reference"
            assert abs(meta["validation"]["drmse_m"] - r[row]["drmse_m"]) < 1e-12
            assert meta["sha256"] == sha256_file(tmp_path / "models" / meta["onnx"])


def test_each_fitted_model_carries_ood_statistics_for_its_export(ood_windows, tmp_path, mqnav_binary):
    rep = _run(ood_windows, tmp_path, "--method", "finetune", "--mqnav", mqnav_binary)
    base_ood = json.loads(BASE.with_suffix(".ood.json").read_text())
    for r in rep["sessions"]:
        assert r["generic"]["ood"]["windows"] == base_ood["windows"]
        for row in ("self_fitted", "oracle"):
            onnx = tmp_path / "models" / f"quadrotor-{r['session']}-{row.replace('_', '-')}.onnx"
            meta = json.loads(onnx.with_suffix(".json").read_text())
            st = json.loads(onnx.with_suffix(".ood.json").read_text())
            assert st["model_sha256"] == meta["sha256"] == sha256_file(onnx) == r[row]["sha256"]
            assert meta["ood"] == r[row]["ood"] and meta["ood"]["file"] == onnx.with_suffix(".ood.json").name
            # the session's fitting paths (p0, p1), all IMUs: 480 / 2 sessions * 2 of 3 paths
            assert st["windows"] == r[row]["windows"] == 160
            assert "synthetic/p2" not in st["source"]


def test_never_fit_paths_are_only_ever_held_out(tiny_windows, tmp_path):
    rep = _run(tiny_windows, tmp_path, "--never-fit", "p0", "--no-ood-stats")
    for r in rep["sessions"]:
        assert r["test_paths"] == ["p0"]
        for row in ("self_fitted", "oracle"):
            meta = json.loads((tmp_path / "models" / f"quadrotor-{r['session']}-{row.replace('_', '-')}.json")
                              .read_text())
            assert "synthetic/p0" not in meta["training"]["flights"]


def test_split_and_groups():
    names = [f"Horizontal/path_{n}" for n in (16, 17, 18, 19, 20)]
    assert judge.split_session(names, []) == (names[:4], names[4:])  # a third, at least one
    assert judge.split_session(["h", "i", "j", "k", "l", "m"], ["i", "o", "b", "c"]) == (
        ["h", "j", "k", "l", "m"], ["i"])
    g = judge.parse_groups(judge.PLATFORM_DEFAULTS["rc-car"]["groups"])
    assert g["i"] == g["h"] != g["o"] == g["r"]
    assert "b" not in g and "c" not in g


def _eval_report():
    """The shape of `mqnav eval --json` (the fields the judgement reads), with distinct values."""

    def outage(t10, m10, never):
        return {"runs": 8, "marks": [{"after_s": 5.0, "median_m": 1.0}, {"after_s": 10.0, "median_m": m10},
                                     {"after_s": 20.0, "median_m": m10 * 2}, {"after_s": 30.0, "median_m": None}],
                "time_to_10m_median_s": t10, "never_reach_10m": never, "under_10m_30s_pct": 25.0,
                "hrmse_m": 9.5, "mean_nees": 2.2, "curve": [{"t_s": 0.0, "median_m": 0.7}]}

    def scen(sid, variant, rmse, out=None, net=None):
        return {"id": sid, "variant": variant,
                "datasets": [{"rmse_m": rmse, "mean_nees": 1.5, "outage": out, "network": net}]}

    return {"draws": 3, "scenarios": [
        scen("S4", "paper", 99.0), scen("S4", "ours", 7.25),
        scen("S7", "ins", 50.0, outage(4.5, 30.0, 0)),
        scen("S7", "ins+constraints", 20.0, outage(9.0, 12.0, 1)),
        scen("S7", "ins+network", 8.0, outage(13.5, 6.0, 3), {"updates": 5, "periodic_checks": 40,
                                                                "periodic_fired": 6}),
        scen("S7", "ins+network+constraints", 9.0, outage(11.0, 7.0, 2))],
        "tables": {"mqn_ins_gnss": [{"ins_gnss": {"rmse_m": 4.0}, "with_mqn_ours": {"rmse_m": 3.0},
                                     "improvement_ours_pct": 24.5, "improvement_ours_sd_pct": 3.5}]}}


def test_the_eval_figures_are_read_from_evals_json():
    f = judge.eval_figures(_eval_report())
    assert f["draws"] == 3
    assert f["s4_rmse_m"] == 7.25  # ours, not the paper's
    assert (f["s1_rmse_m"], f["s5_rmse_m"], f["s5_improvement_pct"]) == (4.0, 3.0, 24.5)
    net, ins = f["s7_ins_network"], f["s7_ins"]
    assert net["h_err_median_m"] == {"at_loss": 0.7, "10s": 6.0, "20s": 12.0, "30s": None}
    assert (net["time_to_10m_median_s"], net["never_reach_10m"]) == (13.5, 3)
    assert (net["network_updates"], net["periodic_checks"], net["periodic_fired"]) == (5, 40, 6)
    assert ins["time_to_10m_median_s"] == 4.5 and ins["h_err_median_m"]["10s"] == 30.0
    assert f["s7_ins_network_constraints"]["time_to_10m_median_s"] == 11.0
    assert f["s7_ins_constraints"]["time_to_10m_median_s"] == 9.0


def test_missing_scenarios_read_as_none():
    f = judge.eval_figures({"scenarios": [], "tables": {}})
    assert f["s4_rmse_m"] is None and f["s5_improvement_pct"] is None and f["s7_ins"] is None


def test_the_report_table_has_one_row_per_session_and_model(tiny_windows, tmp_path):
    rep = _run(tiny_windows, tmp_path)
    md = (tmp_path / "judge.md").read_text()
    assert md == judge.md_report(rep)
    rows = [line for line in md.splitlines() if line.startswith(("| s1 ", "| s2 "))]
    assert [line.split(" | ")[2] for line in rows] == ["generic", "self-fitted", "oracle"] * 2
