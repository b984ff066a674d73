"""The 1000-variant sweep of ``appendix-c`` beside one single run and a loop of LSODA runs.

    python benchmarks/bench_sweep.py [--omega 40] [--ga 25] [--lsoda-every 1] [--rounds 1]

In one process, so the ratios hold on a shared machine:
  1. one single run of case ``appendix-c`` (eai680.run: compile and run);
  2. eai680.sweep over omega 10..300 rad/s (--omega values) x G_a 0.05..0.2 (--ga values),
     one vectorised batch, compile of every variant included (and its cost per variant,
     so a change of the single run's speed can be set against it);
  3. a loop of scipy solve_ivp LSODA runs (rtol 1e-8) of the hand-written unscaled
     equations, one per variant (every --lsoda-every-th variant is timed and the time
     scaled to all of them, to keep the benchmark short), with the largest difference of
     the final Y_c between the sweep and LSODA as a check that both solved the same thing.
Targets (issue 10): the sweep at most 10x the single run, at least 10x faster than the
LSODA loop.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import eai680  # noqa: E402
from bench_peers import SCIPY_ATOL, copying_rhs  # noqa: E402  (the hand-written equations)

PATCH = os.path.join(ROOT, "patches", "copying_system.patch")
CASE = "appendix-c"
LSODA_RTOL = 1e-8


def measure(n_omega=40, n_ga=25, lsoda_every=1, until=None, out=sys.stdout, rounds=1):
    """Run the three (``until``: problem seconds, default the case's), print them to
    ``out`` (None: not printed); returns the figures as a dict. With ``rounds`` > 1 the
    three run in turns that many times and each figure is the median of its rounds (the
    machine's speed swings from one minute to the next; each round falls on all three)."""
    from scipy.integrate import solve_ivp
    patch = eai680.load(PATCH)
    vary = {"omega": f"10:300:{n_omega}", "G_a": f"0.05:0.2:{n_ga}"}
    t_singles, t_sweeps, t_loops = [], [], []
    for _ in range(max(rounds, 1)):
        single = sw = None     # (the last round's results go before the next is made)
        t0 = time.perf_counter()
        single = eai680.run(patch, case=CASE, until=until)
        t_singles.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        sw = eai680.sweep(patch, case=CASE, vary=vary, until=until)
        t_sweeps.append(time.perf_counter() - t0)
        n = len(sw)
        base = dict(single.model.values.params)
        t_end = single.t[-1]
        timed, diffs, t_lsoda = 0, [], 0.0
        for v in range(0, n, lsoda_every):
            p = dict(base, omega=sw.value("omega")[v], G_a=sw.value("G_a")[v])
            t0 = time.perf_counter()
            sol = solve_ivp(copying_rhs(p), (0.0, t_end), [0.0, 0.0, 0.0, 0.0],
                            method="LSODA", rtol=LSODA_RTOL, atol=SCIPY_ATOL)
            t_lsoda += time.perf_counter() - t0
            timed += 1
            if sol.success and sw.status[v] in ("ok", "overload"):
                diffs.append(abs(sol.y[0, -1] - sw.final("Y_c")[v]))
        t_loops.append(t_lsoda * n / timed)
    t_single, t_sweep, t_loop = (statistics.median(t) for t in (t_singles, t_sweeps, t_loops))
    status = dict(zip(*np.unique(sw.status, return_counts=True)))
    steps = [r.stats["steps"] for r in sw.runs if r is not None]
    rows = [
        ("single run appendix-c (compile + run)", f"{t_single:.3f} s",
         f"{single.result.stats['steps']} steps"
         + (f"; medians of {len(t_sweeps)} rounds" if len(t_sweeps) > 1 else "")),
        (f"eai680.sweep, {n} variants (omega x G_a), one batch", f"{t_sweep:.3f} s",
         f"{t_sweep / t_single:.1f}x the single run; {1e3 * t_sweep / n:.1f} ms per variant; "
         f"steps per variant {min(steps)}..{max(steps)}; "
         f"{', '.join(f'{c} {s}' for s, c in status.items())}"),
        (f"loop of {n} scipy LSODA runs (rtol {LSODA_RTOL:g})", f"{t_loop:.3f} s",
         f"{timed} timed{' and scaled' if timed < n else ''}; the sweep is "
         f"{t_loop / t_sweep:.1f}x faster; final Y_c agrees within "
         f"{max(diffs) if diffs else float('nan'):.1e} in"),
    ]
    w = max(len(r[0]) for r in rows)
    for what, wall, note in rows if out is not None else ():
        print(f"{what:<{w}}  {wall:>10}  {note}", file=out)
    return {"single": t_single, "sweep": t_sweep, "lsoda_loop": t_loop, "variants": n,
            "per_variant": t_sweep / n, "single_steps": single.result.stats["steps"],
            "variant_steps": sum(steps)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--omega", type=int, default=40, help="omega values (default 40)")
    ap.add_argument("--ga", type=int, default=25, help="G_a values (default 25)")
    ap.add_argument("--lsoda-every", type=int, default=1,
                    help="time every k-th LSODA run and scale (default 1: all)")
    ap.add_argument("--rounds", type=int, default=1,
                    help="run the three in turns this many times, medians (default 1)")
    args = ap.parse_args(argv)
    measure(args.omega, args.ga, max(args.lsoda_every, 1), rounds=args.rounds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
