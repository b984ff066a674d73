"""Accuracy of the emulator against the independent unscaled physics, as a table.

    python benchmarks/accuracy_report.py [--rtol R ...]

For each case of the Fig. A3-1 patch (with a few variants), the largest difference
between an emulated trace (unscaled through its label) and tests/reference/physics.py
(scipy, rtol 1e-10), divided by the variable's full scale. Prints markdown; the
numbers in docs/ACCURACY.md come from this script.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests")]

import eai680  # noqa: E402
from reference import physics  # noqa: E402

PATCH = os.path.join(ROOT, "patches", "copying_system.patch")
SCALES = {"e": "s_e", "Y_c": "s_X", "Ydot_c": "s_Yd", "P_L": "s_PL", "Q_L": "s_Q",
          "Q_h": "s_Qh", "F_dyn": "s_F", "CTN": "s_CTN"}
VARIANTS = [{}, {"e_o": 0.001, "omega": 300}]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rtol", type=float, action="append")
    args = ap.parse_args(argv)
    rtols = args.rtol or [1e-8]
    patch = eai680.load(PATCH)
    cols = list(SCALES)
    print("| case | variant | rtol | steps | events | " + " | ".join(cols) + " |")
    print("|---|---|---|---|---|" + "---|" * len(cols))
    worst = 0.0
    for case in patch.cases:
        for extra in VARIANTS:
            for rtol in rtols:
                s = dict(extra, rtol=rtol, atol=rtol * 1e-2)
                r = eai680.run(patch, case=case, set=s)
                p = r.model.values.params
                ref = physics.solve(dict(p), float(r.t[-1]), r.t)
                first = 1 if p["step"] else 0
                d = [np.max(np.abs(r.trace(n)[first:] - ref[n][first:])) / p[SCALES[n]]
                     for n in cols]
                worst = max(worst, max(d))
                st = r.result.stats
                var = ", ".join(f"{k}={v:g}" for k, v in extra.items()) or "-"
                print(f"| {case} | {var} | {rtol:g} | {st['steps']} | {st['events']} | "
                      + " | ".join(f"{x:.1e}" for x in d) + " |")
    print(f"\nlargest difference / full scale: {worst:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
