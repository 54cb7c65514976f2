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


def main(files):
    keys = ("n", "se", "nees", "var")
    daemon, same, whole = (dict.fromkeys(keys, 0.0) for _ in range(3))
    for f in files:
        for fl in json.load(open(f))["flights"]:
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
    mean = lambda d, k: d[k] / max(d["n"], 1)
    for name, d, var in (("daemon", daemon, True), ("offline, same samples", same, True),
                         ("offline, whole outage", whole, False)):
        v = f", mean var_h {mean(d, 'var'):.1f} m2" if var else ""
        print(f"{name}: hRMSE {math.sqrt(mean(d, 'se')):.2f} m{v}, NEES {mean(d, 'nees'):.2f} "
              f"({int(d['n'])} samples)")


if __name__ == "__main__":
    main(sys.argv[1:])
