#!/usr/bin/env python3
"""Pool the outage figures of several `mqnav-sitl fly` reports (e.g. one per --draw): the daemon's
horizontal RMSE, mean sigma_N^2 + sigma_E^2 and mean horizontal NEES, the offline `mqnav eval` run's at
the same samples, and the offline run's over the whole outage (which also counts the samples the
daemon withheld above output.max_horizontal_sigma_m). Weighted by samples, as the reports pool.

    scripts/replay_nees.py out/held/quad-s7-d*/report.json
"""
import json
import math
import sys


def pool(reports):
    """The pooled outage figures of fly reports (parsed JSON): for the daemon, the offline run at the
    daemon's samples and the offline run over the whole outage, each {n, hrmse_m, nees, var_m2}."""
    keys = ("n", "se", "nees", "var")
    daemon, same, whole = (dict.fromkeys(keys, 0.0) for _ in range(3))
    for rep in reports:
        for fl in rep["flights"]:
            o, off = fl["outage"], fl["offline_s6"]
            if o["samples"]:
                n = o["samples"]
                daemon["n"] += n
                daemon["se"] += o["hrmse_m"] ** 2 * n
                daemon["nees"] += (o["mean_h_nees"] or 0.0) * n
                daemon["var"] += (o["mean_h_var_m2"] or 0.0) * n
            if off and off["matched_samples"]:
                n = off["matched_samples"]
                same["n"] += n
                same["se"] += off["matched_hrmse_m"] ** 2 * n
                same["nees"] += (off["matched_mean_h_nees"] or 0.0) * n
                same["var"] += (off["matched_mean_h_var_m2"] or 0.0) * n
            if off and off["samples"]:
                n = off["samples"]
                whole["n"] += n
                whole["se"] += off["outage_hrmse_m"] ** 2 * n
                whole["nees"] += (off["outage_mean_h_nees"] or 0.0) * n
    mean = lambda d, k: d[k] / max(d["n"], 1)  # noqa: E731
    return {name: {"n": int(d["n"]), "hrmse_m": math.sqrt(mean(d, "se")), "nees": mean(d, "nees"),
                   "var_m2": mean(d, "var") if name != "whole" else None}
            for name, d in (("daemon", daemon), ("same", same), ("whole", whole))}


def main(files):
    p = pool(json.load(open(f)) for f in files)
    for key, name in (("daemon", "daemon"), ("same", "offline, same samples"),
                      ("whole", "offline, whole outage")):
        d = p[key]
        v = f", mean var_h {d['var_m2']:.1f} m2" if d["var_m2"] is not None else ""
        print(f"{name}: hRMSE {d['hrmse_m']:.2f} m{v}, NEES {d['nees']:.2f} ({d['n']} samples)")


if __name__ == "__main__":
    main(sys.argv[1:])
