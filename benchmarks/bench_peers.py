"""The emulator beside its peers, side by side in one process, as one table.

    python benchmarks/bench_peers.py [--repeat N] [--sizes 1,10,100,200,500] [--quick]

Sections (wall time is the median of --repeat runs; the machine is shared, so read
the ratios, which are measured in the same process minutes apart):
  1. ``appendix-c`` as one run (0.5 s problem time = 50 s computer time): the emulator
     at rtol 1e-4, 1e-6 and 1e-8 (its default), and scipy's solve_ivp (RK45, DOP853,
     LSODA) on the hand-written unscaled equations at several tolerances
     (work-precision). Error: the largest |P_L - P_L_ref| over the samples, as a
     fraction of P_L's range, against a tight solution of the unscaled physics
     (tests/reference/physics.py, DOP853 at rtol 1e-12, every kink located). Then the
     ratio emulator / peer at matched accuracy: for the emulator at rtol 1e-6 and at
     1e-8, the peer's cheapest tolerance that is at least as accurate.
     Beside it: trace.csv of a 2 s run written cell by cell (as before the streaming
     writer) and by the streaming writer, with a check that the bytes are identical.
  2. the 1000-variant sweep of ``appendix-c`` (omega 10..300 rad/s x G_a .05..0.2):
     a slot, filled when ``eai680.sweep`` exists.
  3. growth with size: N independent damped oscillators as generated patches, the
     emulator (compile and run) against scipy RK45 on the same linear ODE at the same
     tolerances, both against the exact solution.
  4. with the optional ``bench`` extra (``pip install -e '.[bench]'``): the same scaled
     circuit, element for element, in bdsim (RK45) and PathSim (RKDP54), see
     benchmarks/peer_circuits.py.
  5. the no-load cases (P_L sliding along 0) beside a loaded case run for the same
     computer time (noload-ramp / B-extension, step-noload / step-A).
  6. peak memory of ``eai680 run patches/copying_system.patch --until 20 --out DIR`` (a
     child process; its peak resident set as the kernel counts it).
Last, ``targets``: each target of issue 10 against the figures above, met or not.
``--only`` runs some sections (names: single, writer, sweep, oscillators, block-sims,
noload, memory; the sweep and block-sims sections need single). ``--quick`` runs every
section at tiny sizes (a smoke test, no figures to quote).
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import eai680  # noqa: E402
from eai680.emulator import compiled, report  # noqa: E402
from eai680.emulator.api import Run  # noqa: E402
from eai680.emulator.patchfile import parse_text  # noqa: E402
from eai680.emulator.settings import DEFAULTS  # noqa: E402
from eai680.emulator.solver import simulate  # noqa: E402
from reference.trace_csv import reference_trace_csv  # noqa: E402  (cell by cell, as before)

PATCH = os.path.join(ROOT, "patches", "copying_system.patch")
EMULATOR_RTOLS = (1e-4, 1e-6, 1e-8)    # (1e-8: the default, DEFAULT_RTOL)
SCIPY_RTOLS = (1e-4, 1e-6, 1e-8, 1e-10)
SCIPY_METHODS = ("RK45", "DOP853", "LSODA")
SCIPY_ATOL = [1e-13, 1e-11, 1e-8, 1e-14]   # Y_c in, Ydot_c in/s, P_L psi, CTN in-s
REFERENCE_RTOL = 1e-12
MATCHED_RTOLS = (1e-6, 1e-8)     # emulator runs each peer is matched against
DEFAULT_RTOL = DEFAULTS["rtol"]  # the emulator's own default
OSC_ZETA, OSC_X0, OSC_UNTIL, OSC_SAMPLE = 0.1, 0.5, 10.0, 0.01
# each no-load case and the loaded case run for the same computer time (until in problem s)
NOLOAD_PAIRS = (("noload-ramp", None, "B-extension", 0.4), ("step-noload", None, "step-A", 0.2))
MEMORY_UNTIL = 20.0
SECTIONS = ("single", "writer", "sweep", "oscillators", "block-sims", "noload", "memory")


PATH_NOTE = ""   # set once the compiled path is loaded


class numpy_path:
    """Within: runs take the numpy path (EAI680_JIT=0)."""

    def __enter__(self):
        self.before = os.environ.get(compiled.JIT_ENV)
        os.environ[compiled.JIT_ENV] = "0"

    def __exit__(self, *exc):
        if self.before is None:
            del os.environ[compiled.JIT_ENV]
        else:
            os.environ[compiled.JIT_ENV] = self.before


def median_time(fn, repeat):
    """(median wall seconds, last result) of ``repeat`` calls of fn."""
    ts, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def median_times(fns, repeat):
    """([median wall seconds of each fn], [its last result]): the fns called in turn,
    ``repeat`` rounds, so a change in the shared machine's load falls on all alike. A
    call's previous result is dropped before it, so every call starts alike (a 48 MB
    trace still held makes the next run fault in fresh memory: 25 ms runs took 35-75)."""
    ts, outs = [[] for _ in fns], [None] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            outs[i] = None
            t0 = time.perf_counter()
            outs[i] = fn()
            ts[i].append(time.perf_counter() - t0)
    return [statistics.median(t) for t in ts], outs


class Table:
    """Rows of one printed table: section, what, wall, evaluations, error, ratio."""

    HEAD = ("section", "what", "wall ms", "evals", "error", "note")

    def __init__(self):
        self.rows = []

    def add(self, section, what, wall=None, evals=None, error=None, note=""):
        self.rows.append((section, what,
                          "" if wall is None else f"{wall * 1e3:.1f}",
                          "" if evals is None else str(evals),
                          "" if error is None else f"{error:.1e}", note))

    def print(self, out=sys.stdout):
        w = [max(len(str(r[i])) for r in self.rows + [self.HEAD]) for i in range(6)]
        fmt = "  ".join(f"{{:{'<' if i in (0, 1, 5) else '>'}{w[i]}}}" for i in range(6))
        print(fmt.format(*self.HEAD), file=out)
        print("  ".join("-" * x for x in w), file=out)
        for r in self.rows:
            print(fmt.format(*r).rstrip(), file=out)


# ------------------------------------------------------------ 1. appendix-c
def copying_rhs(p):
    """The unscaled copying-system equations written by hand, as a user of scipy would
    (the equations of tests/reference/physics.py's docstring; ramp or step input, e_o >= 0)."""
    Kv = p["C_d"] * p["G_a"] / math.sqrt(p["rho"])
    Kh = math.sqrt(2.0 / p["rho"]) * p["C_d"] * p["A_h"]
    k = 2.0 * p["beta_e"] / p["V_o"]
    gc = abs(p["G_ctn"] * math.sin(math.radians(p["gamma"])))
    A, B, m, G_m, e_o, P_s, L_t = (p[n] for n in ("A", "B", "m", "G_m", "e_o", "P_s", "L_t"))
    F1, F2, eps, omega, rate, X_total = (p[n] for n in ("F1", "F2", "eps", "omega", "Xdot_c",
                                                        "X_total"))
    t_stop = 0.0 if p.get("step") else X_total / abs(rate)   # a step: X_total from t > 0

    def rhs(t, y):
        Y, V, P, _ = y
        X = rate * t if t < t_stop else math.copysign(X_total, rate)
        e = (X - Y) / G_m
        ee = e - e_o if e > e_o else (e + e_o if e < -e_o else 0.0)
        rad = P_s - math.copysign(P, e) if e != 0 else P_s
        Q_L = Kv * ee * math.sqrt(rad) if rad > 0 else 0.0
        Q_h = Kh * math.copysign(math.sqrt(abs(P)), P)
        F = (F1 + F2 * V) * (1.0 + eps * math.sin(omega * t))
        return (V, (P * A - B * V - F) / m, k * (Q_L - A * V - L_t * P - Q_h), gc * abs(e))
    return rhs


def range_error(got, ref):
    return float(np.max(np.abs(got - ref)) / (np.max(ref) - np.min(ref)))


def bench_single(table, repeat, quick):
    from scipy.integrate import solve_ivp
    from reference import physics

    case = "appendix-c"
    base = eai680.compile_patch(PATCH, case=case)
    until = base.values.machine["until"] * (0.1 if quick else 1.0)
    model = eai680.compile_patch(PATCH, case=case, until=until)
    t_eval = simulate(model).t
    p = dict(model.values.params)
    t_ref, ref = median_time(lambda: physics.solve(p, until, t_eval, rtol=REFERENCE_RTOL), 1)
    P_ref = ref["P_L"]
    table.add("appendix-c", f"reference: physics.py DOP853 rtol {REFERENCE_RTOL:g}", t_ref,
              note="every kink located; the yardstick")
    emu, lsoda, models = {}, (None, None), {}
    for rtol in EMULATOR_RTOLS:
        m = models[rtol] = eai680.compile_patch(PATCH, case=case, until=until,
                                                set={"rtol": rtol})
        t_run, res = median_time(lambda: simulate(m), repeat)
        err = range_error(Run(res).trace("P_L"), P_ref)
        emu[rtol] = (t_run, err)
        table.add("appendix-c", f"emulator rtol {rtol:g}{PATH_NOTE}", t_run,
                  res.stats["rhs_evaluations"], err,
                  f"{res.stats['steps']} steps, {res.stats['events']} events")
        if compiled.loaded():      # the same run on the numpy path, beside it
            with numpy_path():
                t_np, res_np = median_time(lambda: simulate(m), repeat)
            err_np = range_error(Run(res_np).trace("P_L"), P_ref)
            table.add("appendix-c", f"emulator rtol {rtol:g}, numpy path", t_np,
                      res_np.stats["rhs_evaluations"], err_np,
                      f"the compiled path {t_np / t_run:.1f}x faster")
    rhs = copying_rhs(p)
    for method in SCIPY_METHODS:
        runs = []
        for rtol in SCIPY_RTOLS[1:3] if quick else SCIPY_RTOLS:
            def solve():
                return solve_ivp(rhs, (0.0, until), [0.0, 0.0, 0.0, 0.0], method=method,
                                 t_eval=t_eval, rtol=rtol, atol=SCIPY_ATOL)
            t_s, sol = median_time(solve, repeat)
            if not sol.success or sol.y.shape[1] != len(t_eval):
                table.add("appendix-c", f"scipy {method} rtol {rtol:g}", t_s,
                          note=f"failed: {sol.message}")
                continue
            err = range_error(sol.y[2], P_ref)
            table.add("appendix-c", f"scipy {method} rtol {rtol:g}", t_s, sol.nfev, err)
            runs.append((t_s, rtol, err))
        for e_rtol in MATCHED_RTOLS:
            t_e, e_e = emu[e_rtol]
            ok = [r for r in runs if r[2] <= e_e]
            what = f"  emulator rtol {e_rtol:g} / {method}, matched accuracy"
            if not ok:
                table.add("appendix-c", what, note=f"{method} never as accurate ({e_e:.1e})")
                continue
            t_s, rtol, _ = min(ok)
            table.add("appendix-c", what, note=f"{t_e / t_s:.2f}x ({method} at rtol {rtol:g})")
            if method == "LSODA" and e_rtol == DEFAULT_RTOL:
                lsoda = (t_e / t_s, rtol)
    t_emu, e_emu = emu[DEFAULT_RTOL]
    return {"model": model, "t_emu": t_emu, "err_emu": e_emu, "P_ref": P_ref, "t_eval": t_eval,
            "emu": emu, "lsoda": lsoda, "models": models}


# ------------------------------------------------------------- trace.csv writer
def bench_writer(table, repeat, quick):
    r = eai680.run(PATCH, case="appendix-c", until=0.05 if quick else 2.0)
    t_old, old = median_time(lambda: reference_trace_csv(r), repeat)
    t_new, new = median_time(lambda: report.trace_csv(r), repeat)
    what = f"trace.csv of {len(r.T)} rows x {len(old.splitlines()[0].split(','))} columns"
    table.add("trace.csv", f"{what}, cell by cell (before)", t_old)
    table.add("trace.csv", f"{what}, streamed writer", t_new,
              note=f"{t_old / t_new:.1f}x faster, bytes {'identical' if old == new else 'DIFFER'}")


# ------------------------------------------------------------------ 2. sweep
def bench_sweep(table, repeat, quick, single):
    """The 1000-variant sweep (omega 10..300 rad/s x G_a .05..0.2): eai680.sweep (one
    vectorised batch) against one single run and a loop of scipy LSODA runs on the
    hand-written equations (benchmarks/bench_sweep.py measures, the three in turns
    ``repeat`` rounds, medians; every 10th LSODA run is timed and scaled, to keep the
    benchmark short)."""
    import bench_sweep
    n_omega, n_ga, until = (2, 2, 0.05) if quick else (40, 25, None)
    f = bench_sweep.measure(n_omega, n_ga, 1 if quick else 10, until=until, out=None,
                            rounds=repeat)
    n = f["variants"]
    table.add("sweep", "appendix-c single run (compile + run)", f["single"])
    table.add("sweep", f"eai680.sweep, {n} variants, one batch", f["sweep"],
              note=f"{f['sweep'] / f['single']:.1f}x the single run (target <= 10x)")
    ratio = f["variant_steps"] / f["single_steps"]
    table.add("sweep", "  steps: the sweep's variant-steps / the single run's",
              note=f"{f['variant_steps']} / {f['single_steps']} = {ratio:.0f}x: at 10x the "
              f"single run a variant-step could cost {1e9 * 10 * f['single'] / f['variant_steps']:.0f}"
              f" ns, the single run's step costs {1e9 * f['single'] / f['single_steps']:.0f} ns "
              "(compile included)")
    table.add("sweep", f"loop of {n} scipy LSODA runs", f["lsoda_loop"],
              note=f"the sweep is {f['lsoda_loop'] / f['sweep']:.2f}x faster (target >= 10x)")
    return f


# ------------------------------------------------------ 3. N oscillators
def oscillator_patch(n: int) -> str:
    """N independent damped oscillators x'' + 2 zeta w x' + w^2 x = 0, w_k in 0.5..1 rad/s.

    Each: A(3k+1) = v (integrator of -(w^2 x + 2 zeta w v)), A(3k+2) = -x, A(3k+3) = x;
    pots P(3k+1) = w^2 x, P(3k+2) = 2 zeta w v, P(3k+3) the IC x0."""
    lines = ["[machine]", f"until = {OSC_UNTIL}", f"sample = {OSC_SAMPLE}", "[elements]"]
    for k in range(n):
        w = oscillator_omega(k, n)
        a, b, c = (f"A{3 * k + i:04d}" for i in (1, 2, 3))
        pa, pb, pc = (f"P{3 * k + i:04d}" for i in (1, 2, 3))
        lines += [f"{a} int in={pa}, {pb}",
                  f"{b} int in={a} ic={pc}",
                  f"{c} sum in={b} label=[x{k}/1]",
                  f"{pa} pot in={c} k={w * w!r}",
                  f"{pb} pot in={a} k={2 * OSC_ZETA * w!r}",
                  f"{pc} pot in=+1 k={OSC_X0}"]
    return "\n".join(lines) + "\n"


def oscillator_omega(k, n):
    return 0.5 + 0.5 * k / max(n - 1, 1)


def oscillator_exact(t, n):
    w = np.array([oscillator_omega(k, n) for k in range(n)])[:, None]
    wd = w * math.sqrt(1 - OSC_ZETA ** 2)
    return OSC_X0 * np.exp(-OSC_ZETA * w * t) * (np.cos(wd * t) + OSC_ZETA / math.sqrt(
        1 - OSC_ZETA ** 2) * np.sin(wd * t))


def bench_oscillators(table, repeat, sizes):
    """{N: (compile s, emulator run s / RK45 s)}."""
    from scipy.integrate import solve_ivp
    out = {}
    for n in sizes:
        patch = parse_text(oscillator_patch(n), f"<{n} oscillators>")
        # every size --repeat times (the median): N = 500 compiles in ~60 ms and runs in
        # ~25 ms, and a single run's wall time varied by +-30 % on the shared machine;
        # the emulator and RK45 take turns (median_times), so the ratio sees one load
        t_comp, model = median_time(lambda: eai680.compile_patch(patch), repeat)
        r = Run(simulate(model))      # (untimed: its sample times are RK45's t_eval)
        t_eval, evals = r.t.copy(), r.result.stats["rhs_evaluations"]
        exact = oscillator_exact(t_eval, n)
        err_emu = float(np.max(np.abs(np.array([r.trace(f"x{k}") for k in range(n)]) - exact)))
        del r                         # (no trace held while the timed runs go)
        w = np.array([oscillator_omega(k, n) for k in range(n)])

        def rhs(t, y):
            xs, vs = y[:n], y[n:]
            return np.concatenate([vs, -w * w * xs - 2 * OSC_ZETA * w * vs])
        y0 = np.concatenate([np.full(n, OSC_X0), np.zeros(n)])
        m = model.values.machine
        (t_run, t_rk), (_, sol) = median_times(
            [lambda: simulate(model),
             lambda: solve_ivp(rhs, (0, OSC_UNTIL), y0, method="RK45", t_eval=t_eval,
                               rtol=m["rtol"], atol=m["atol"])], repeat)
        err_rk = float(np.max(np.abs(sol.y[:n] - exact)))
        label = f"N={n} ({model.n_sig} signals)"
        table.add("oscillators", f"{label} emulator compile", t_comp)
        table.add("oscillators", f"{label} emulator run", t_run, evals, err_emu,
                  f"{t_run / t_rk:.1f}x RK45")
        table.add("oscillators", f"{label} scipy RK45", t_rk, sol.nfev, err_rk)
        out[n] = (t_comp, t_run / t_rk)
    return out


# ------------------------------------------------------------ 4. bdsim, PathSim
def bench_block_simulators(table, repeat, quick, single):
    """{simulator: the least ratio peer time / emulator time over its tolerances, each
    against the cheapest emulator run at least as accurate} (None: never as accurate)."""
    from reference import physics
    import peer_circuits
    least = {}
    model = single["model"]
    p = dict(model.values.params)
    until = model.until_T / model.time_scale
    for name in peer_circuits.SIMULATORS:
        try:
            run = peer_circuits.builder(name)
        except ImportError as exc:
            table.add("block sims", name, note=f"skipped (pip install -e '.[bench]'): {exc}")
            continue
        for rtol in (1e-6,) if quick else (1e-4, 1e-6, 1e-8):
            t_s, (T, P) = median_time(lambda: run(model, rtol), 1)
            t, keep = np.unique(np.clip(T / model.time_scale, 0.0, until), return_index=True)
            ref = physics.solve(p, until, t, rtol=REFERENCE_RTOL)["P_L"]
            err = range_error(P[keep], ref)
            # against the cheapest emulator run that is at least as accurate, the two timed
            # again in turns (``repeat`` rounds), so that the shared machine's load falls on
            # both alike
            t_e, e_rtol = min((t, r) for r, (t, e) in single["emu"].items() if e <= err) \
                if any(e <= err for _, e in single["emu"].values()) else (None, None)
            if t_e is not None:
                m_e = single["models"][e_rtol]
                (t_s, t_e), _ = median_times([lambda: run(model, rtol), lambda: simulate(m_e)],
                                             repeat)
            note = (f"{t_s / t_e:.1f}x the emulator at rtol {e_rtol:g} (as accurate or better)"
                    if t_e else "more accurate than every emulator run")
            table.add("block sims", f"{name} rtol {rtol:g} (build + run)", t_s, None, err, note)
            ratio = t_s / t_e if t_e else None
            if name not in least or (ratio is not None and (least[name] is None
                                                            or ratio < least[name])):
                least[name] = ratio
    return least


# ------------------------------------------------------------------ 5. no load
def bench_noload(table, repeat, quick):
    """({no-load case: its run time / the loaded case's of the same computer time},
    {no-load case: (least, largest) of the same ratio for scipy's solvers on the
    hand-written unscaled equations at the emulator's default rtol}).

    The peers' ratio says what the equations themselves ask: with no load the hydraulic
    resonance rings, undamped, for most of the run, and P_L changes sign again and again
    under the sqrt|P_L| hole flow, so every solver needs many more steps there."""
    from scipy.integrate import solve_ivp
    out, peers = {}, {}
    for case, until, loaded, loaded_until in NOLOAD_PAIRS:
        runs, scipy_runs = [], {}
        for c, u in ((case, until), (loaded, loaded_until)):
            m = eai680.compile_patch(PATCH, case=c, until=u)
            if quick:
                m = eai680.compile_patch(PATCH, case=c, until=m.until_T / m.time_scale / 20)
            t, res = median_time(lambda: simulate(m), repeat)
            st = res.stats
            table.add("no load", f"{c} ({m.until_T:g} s computer time)", t,
                      st["rhs_evaluations"], note=f"{st['steps']} steps, {st['rejected']} "
                      f"rejected, {st['events']} events")
            runs.append(t)
            rhs, rtol = copying_rhs(dict(m.values.params)), m.values.machine["rtol"]
            t_end = m.until_T / m.time_scale
            for method in SCIPY_METHODS:
                ts, sol = median_time(lambda: solve_ivp(rhs, (0.0, t_end), [0.0] * 4,
                                                        method=method, rtol=rtol,
                                                        atol=SCIPY_ATOL), repeat)
                scipy_runs.setdefault(method, []).append((ts, sol.nfev))
        out[case] = runs[0] / runs[1]
        table.add("no load", f"  {case} / {loaded}", note=f"{out[case]:.1f}x (target <= 2x)")
        ratios = []
        for method, ((t_a, n_a), (t_b, n_b)) in scipy_runs.items():
            ratios.append(t_a / t_b)
            table.add("no load", f"  scipy {method} rtol {rtol:g}, unscaled equations",
                      note=f"{case} / {loaded}: {t_a / t_b:.1f}x the time, "
                      f"{n_a / n_b:.1f}x the evaluations ({n_a} / {n_b})")
        peers[case] = (min(ratios), max(ratios))
    return out, peers


# ------------------------------------------------------------------ 6. memory
MEASURE_PEAK = """\
import sys
from eai680.tools.cli import main
rc = main(sys.argv[1:])
peak = None
try:    # the peak of this process's own memory since its exec (Linux)
    with open("/proc/self/status") as f:
        peak = next(int(line.split()[1]) for line in f if line.startswith("VmHWM:"))
except (OSError, StopIteration):
    pass
print(f"peak-kB {peak}", file=sys.stderr)
sys.exit(rc)
"""


def bench_memory(table, quick):
    """Peak resident set (MB) of one CLI run in a child process, trace.csv written, on
    the numpy path (the default install); with numba installed, also as the CLI then
    runs it (EAI680_JIT unset: a run this long loads the compiled path) and, to show
    that what numba adds does not grow with the run, as long again a tenth as long.
    The child reads its own high-water mark: getrusage's figure for a child would
    include the pages it shared with this (large) process between fork and exec."""
    until = 1.0 if quick else MEMORY_UNTIL
    first = None
    modes = [("0", until)] + ([("auto", until), ("1", until / 10)] if compiled.available()
                              else [])
    for mode, u in modes:
        got = _memory_run(table, u, mode)
        first = got if first is None else first
    return first


def _memory_run(table, until, mode):
    what = (f"eai680 run copying_system.patch --until {until:g} --out DIR, EAI680_JIT={mode}"
            + (" (numpy path)" if mode == "0" else ""))
    env = dict(os.environ, EAI680_JIT=mode)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-c", MEASURE_PEAK, "run", PATCH, "--until",
                               str(until), "--out", os.path.join(tmp, "run")],
                              capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
    last = done.stderr.strip().splitlines()[-1] if done.stderr.strip() else ""
    if done.returncode not in (0, 3) or not last.startswith("peak-kB"):   # 3: overloads
        table.add("memory", what, wall, note=f"failed: {done.stderr[-200:]}")
        return None
    if last == "peak-kB None":
        table.add("memory", what, wall, note="peak not measurable here (no /proc)")
        return None
    peak_mb = int(last.split()[1]) / 1024
    table.add("memory", what, wall, note=f"peak RSS {peak_mb:.0f} MB (target < 60 MB)")
    return until, peak_mb


# ------------------------------------------------------------------ targets
def add_targets(table, got):
    """One row per target of issue 10 that the sections run measured: the figure, met?"""
    def row(what, value, ok):
        table.add("targets", what, note=f"{value}: {'met' if ok else 'NOT MET'}")
    if "sweep" in got:
        f = got["sweep"]
        r = f["sweep"] / f["single"]
        row("1000-variant sweep <= 10x one single run", f"{r:.1f}x", r <= 10)
        r = f["lsoda_loop"] / f["sweep"]
        row("sweep >= 10x faster than the LSODA loop", f"{r:.2f}x", r >= 10)
    for name, r in got.get("block-sims", {}).items():
        row(f"single run >= 50x faster than {name} at equal or better accuracy",
            "no emulator run as accurate" if r is None else f"least {r:.1f}x",
            r is not None and r >= 50)
    if "lsoda" in got:
        r, rtol = got["lsoda"]
        row("single run within 10x of LSODA at matched accuracy (default rtol)",
            "LSODA never as accurate" if r is None else f"{r:.2f}x (LSODA at rtol {rtol:g})",
            r is not None and r <= 10)
    if "noload" in got:
        ratios, peers = got["noload"]
        for case, r in ratios.items():
            lo, hi = peers[case]
            row(f"{case}: no-load case within 2x of a loaded case",
                f"{r:.1f}x (scipy on the unscaled equations: {lo:.1f}-{hi:.1f}x)", r <= 2.0)
    osc = got.get("oscillators", {})
    if osc:
        worst = max(osc, key=lambda n: osc[n][1])
        row("oscillators within 3x RK45 at every N", f"worst {osc[worst][1]:.1f}x at N={worst}",
            osc[worst][1] <= 3)
        big = max(osc)
        row(f"compile N={big} under 1 s", f"{osc[big][0] * 1e3:.0f} ms", osc[big][0] < 1.0)
    if got.get("memory") is not None:
        until, mb = got["memory"]
        row(f"CLI run at --until {until:g} under 60 MB (numpy path, the default install)",
            f"{mb:.0f} MB", mb < 60)


def collect(argv=None) -> Table:
    """Run the sections the command line asks for; return the table (not printed)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--sizes", default="1,10,100,200,500",
                    help="numbers of oscillators (comma list)")
    ap.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test")
    ap.add_argument("--no-block-sims", action="store_true", help="leave out bdsim and PathSim")
    ap.add_argument("--only", default=",".join(SECTIONS),
                    help=f"sections to run, comma list of {', '.join(SECTIONS)}")
    args = ap.parse_args(argv)
    only = set(args.only.split(","))
    if only - set(SECTIONS) or (only & {"sweep", "block-sims"} and "single" not in only):
        ap.error(f"--only: sections are {', '.join(SECTIONS)}; sweep and block-sims need single")
    sizes = [int(s) for s in args.sizes.split(",")] if not args.quick else [1, 2]
    repeat = 1 if args.quick else args.repeat
    table, got = Table(), {}
    if compiled.available():    # every in-process run then takes the compiled path
        t0 = time.perf_counter()
        compiled.load()
        global PATH_NOTE
        PATH_NOTE = " (compiled)"
        import numba
        table.add("setup", f"compiled path: numba {numba.__version__} (EAI680_JIT=0 for "
                  "the numpy path alone)", time.perf_counter() - t0, note="loading it")
    single = bench_single(table, repeat, args.quick) if "single" in only else None
    if single:
        got["lsoda"] = single["lsoda"]
    if "writer" in only:
        bench_writer(table, repeat, args.quick)
    if "sweep" in only:
        got["sweep"] = bench_sweep(table, repeat, args.quick, single)
    if "oscillators" in only:
        got["oscillators"] = bench_oscillators(table, repeat, sizes)
    if "block-sims" in only and not args.no_block_sims:
        got["block-sims"] = bench_block_simulators(table, repeat, args.quick, single)
    if "noload" in only:
        got["noload"] = bench_noload(table, repeat, args.quick)
    if "memory" in only:
        got["memory"] = bench_memory(table, args.quick)
    add_targets(table, got)
    return table


def main(argv=None):
    collect(argv).print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
