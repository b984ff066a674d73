"""Interleaved A/B timing of one case in several source trees of the emulator.

    python benchmarks/ab_trees.py [--case appendix-c] [--until T] [--rounds 5] TREE_A TREE_B [...]

A TREE is a checkout of the project (e.g. `git worktree add --detach /tmp/before REV`).
Every round runs each tree once in its own subprocess, in alternating order, so that a
shared, noisy machine slows every tree alike; each subprocess puts its tree first on
sys.path, runs the case once to warm up, then times the best of 3 runs of
``eai680.run(load(patch), case=CASE)``. Prints each tree's median over the rounds and its
ratio to the first tree: compare ratios, not absolute times.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

CHILD = r'''
import json, sys, time
tree, case, until = sys.argv[1], sys.argv[2], sys.argv[3]
sys.path.insert(0, tree)
import eai680
assert eai680.__file__.startswith(tree), eai680.__file__
until = None if until == "-" else float(until)
patch = eai680.load(tree + "/patches/copying_system.patch")
eai680.run(patch, case=case, until=until)
best = float("inf")
for _ in range(3):
    t0 = time.perf_counter()
    eai680.run(patch, case=case, until=until)
    best = min(best, time.perf_counter() - t0)
print(json.dumps(best))
'''


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="appendix-c")
    ap.add_argument("--until", default="-", help="problem seconds (default: the case's)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("trees", nargs="+")
    a = ap.parse_args(argv)
    a.trees = [os.path.abspath(t) for t in a.trees]
    times = {t: [] for t in a.trees}
    for r in range(a.rounds):
        for t in (a.trees if r % 2 == 0 else a.trees[::-1]):
            out = subprocess.run([sys.executable, "-c", CHILD, t, a.case, a.until],
                                 capture_output=True, text=True)
            if out.returncode:
                sys.exit(f"{t}: {out.stderr.strip().splitlines()[-1]}")
            times[t].append(json.loads(out.stdout.strip().splitlines()[-1]))
    first = statistics.median(times[a.trees[0]])
    for t in a.trees:
        m = statistics.median(times[t])
        print(f"{t:40s} median {m * 1000:8.1f} ms  ({m / first:.2f}x the first)  "
              f"rounds {[round(x * 1000) for x in times[t]]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
