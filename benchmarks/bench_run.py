"""Speed of the emulator, as ratios measured side by side in one process.

    python benchmarks/bench_run.py [--repeat N]

Compares, on the Fig. A3-1 patch (appendix-c case, 0.5 s problem time = 50 s computer
time):
  1. one circuit evaluation of the compiled form (per-level matrices + vectorised
     nonlinear kinds) against a walk of the diagram in Python, element by element, with
     the same latched regime (what block-diagram simulators do per evaluation);
  2. a whole run of the emulator against the independent scipy solution of the unscaled
     equations in tests/reference/physics.py (DOP853 with every kink located; needs
     scipy), at the same rtol 1e-8.
The machine is shared and noisy: read the ratios, not the absolute times; each figure
is the median of --repeat runs.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import eai680  # noqa: E402
from eai680.blocks.fngen import FunctionGen  # noqa: E402
from eai680.blocks.highgain import HighGain  # noqa: E402
from eai680.blocks.multiplier import Multiplier  # noqa: E402
from eai680.emulator.circuit import Circuit  # noqa: E402
from eai680.emulator.solver import simulate  # noqa: E402

PATCH = os.path.join(os.path.dirname(HERE), "patches", "copying_system.patch")


def walk_diagram(model, circ, x):
    """Evaluate every element one at a time in Python (the slow reference)."""
    y = {0: 1.0}
    for el, xi in zip(model.integrators, x):
        y[el.sig] = float(xi)
    bits = circ.bits
    for lin, nl in model.levels:
        for el in lin:
            y[el.sig] = sum(c * y.get(s, 0.0) for s, c in el.row(bits))
        for els in nl.values():
            for el in els:
                if isinstance(el, Multiplier):
                    (a, ga), (b, gb) = el.ins
                    y[el.sig] = -ga * y[a] * gb * y[b] / el.fb_k
                elif isinstance(el, HighGain) and el.form == "sqrt":
                    S = sum(g * y[s] for s, g in el.ins)
                    y[el.sig] = -np.sqrt(max(S * el.mul_k / el.fb_gain, 0.0))
                elif isinstance(el, HighGain):
                    S = sum(g * y[s] for s, g in el.ins)
                    y[el.sig] = S * el.mul_k / el.fb_gain / y[el.divisor]
                elif isinstance(el, FunctionGen):
                    xs = [p[0] for p in el.points]
                    ys = [p[1] for p in el.points]
                    y[el.sig] = float(np.interp(el.ins[0][1] * y[el.ins[0][0]], xs, ys))
                else:
                    raise NotImplementedError(f"no reference for {el.id} ({el.keyword})")
    out = []
    for el in model.integrators:
        out.append(-el.rate * sum(g * y[s] for s, g in el.ins))
    return np.array(out)


def median_time(fn, repeat, inner=1):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        ts.append((time.perf_counter() - t0) / inner)
    return statistics.median(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    model = eai680.compile_patch(PATCH, case="appendix-c")
    circ = Circuit(model)
    x = model.x0 + 0.1
    circ.set_bits(circ.consistent_bits(x))
    ref = walk_diagram(model, circ, x)
    got = circ.deriv(x)[1] @ model.D.T
    assert np.allclose(ref, got, rtol=1e-12, atol=1e-14), "walk and compiled form disagree"

    t_comp = median_time(lambda: circ.deriv(x), args.repeat, inner=2000)
    t_walk = median_time(lambda: walk_diagram(model, circ, x), args.repeat, inner=200)
    print(f"circuit evaluation ({len(model.elements)} elements):")
    print(f"  compiled form  {t_comp * 1e6:8.1f} us")
    print(f"  diagram walk   {t_walk * 1e6:8.1f} us   ratio walk/compiled = {t_walk / t_comp:.1f}")

    res = simulate(model)
    t_run = median_time(lambda: simulate(model), args.repeat)
    print(f"whole run, appendix-c, 0.5 s problem time ({res.stats['steps']} steps, "
          f"{res.stats['rhs_evaluations']} evaluations):")
    print(f"  emulator       {t_run * 1e3:8.1f} ms")
    try:
        sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))
        from reference import physics
    except Exception as exc:  # scipy missing, or the reference not importable
        print(f"  (no reference comparison: {exc})")
        return 0
    p = dict(model.values.params)
    t_eval = res.t
    t_phys = median_time(lambda: physics.solve(p, 0.5, t_eval, rtol=1e-8), args.repeat)
    print(f"  scipy reference on unscaled equations, rtol 1e-8 "
          f"{t_phys * 1e3:8.1f} ms   ratio emulator/reference = {t_run / t_phys:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
