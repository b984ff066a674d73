"""A compiled patch rebuilt element for element in the block-diagram simulators bdsim and
PathSim (the optional ``bench`` extra), for benchmarks/bench_peers.py.

Each element becomes one block of the peer, a function of its inputs' values as the
emulator defines it (docs/PATCH_FORMAT.md), each integrator an integrator block fed by
a block computing -rate * (sum of gain * input). What a block-diagram user would do:
comparators, switches, limiters and absolute values are evaluated inside every
derivative, not located as events. Only the kinds and modes the Fig. A3-1 patch uses
are translated; anything else raises NotImplementedError.
"""
from __future__ import annotations

import contextlib
import io
import math

import numpy as np

SIMULATORS = ("bdsim", "PathSim")
ONE = "+1"


def element_functions(model):
    """[(node, [input nodes], f(*values))] in evaluation order, integrators excluded; and
    [(integrator node, x0, [input nodes], f(*values) = dx/dT)]."""
    if model.values.machine["clip"] > 0:
        raise NotImplementedError("amplifier clipping")
    name = model.signals
    nodes, integ = {}, []
    for el in model.elements.values():
        k = el.keyword
        srcs = [name[s] for s, _ in el.ins]
        gains = [g for _, g in el.ins]
        if k == "int":
            if el.mode != "OP" or el.surf:
                raise NotImplementedError(f"{el.id}: integrator mode, logic or limiter")
            continue
        if k == "pot":
            c = el.k * gains[0]
            nodes[el.id] = (srcs, lambda v, c=c: c * v)
        elif k in ("sum", "hg") and getattr(el, "form", "") in ("", "pot"):
            div = el.fb_gain * el.fb_k
            cs = [-g / div for g in gains]
            hi = math.inf if el.hi is None else el.hi
            lo = -math.inf if el.lo is None else el.lo
            nodes[el.id] = (srcs, lambda *v, cs=cs, hi=hi, lo=lo:
                            min(max(sum(c * x for c, x in zip(cs, v)), lo), hi))
        elif k == "hg" and el.form == "sqrt":
            c = el.mul_k / el.fb_gain
            nodes[el.id] = (srcs, lambda *v, c=c, g=gains:
                            -math.sqrt(max(c * sum(a * x for a, x in zip(g, v)), 0.0)))
        elif k == "mul":
            c = gains[0] * gains[1] / el.fb_k
            nodes[el.id] = (srcs, lambda x, y, c=c: -c * x * y)
        elif k == "abs":
            nodes[el.id] = (srcs, lambda v, g=gains[0]: abs(g * v))
        elif k == "cmp":
            if el.hyst:
                raise NotImplementedError(f"{el.id}: comparator hysteresis")
            nodes[el.id] = (srcs, lambda *v, g=gains: 1.0 if sum(
                a * x for a, x in zip(g, v)) > 0 else 0.0)
        elif k == "switch":
            deps = [srcs[0], el.ctl.cmp.id] + ([name[el.alt]] if el.alt is not None else [])
            nodes[el.id] = (deps, lambda v, ctl, alt=0.0, g=gains[0], a=el.alt_sign,
                            neg=el.ctl.negate: g * v if (ctl > 0.5) != neg else a * alt)
        else:
            raise NotImplementedError(f"{el.id}: kind {k} {getattr(el, 'form', '')}")
    for i, el in enumerate(model.integrators):
        cols = np.flatnonzero(model.D[i])
        cs = [float(model.D[i, j]) for j in cols]
        integ.append((el.id, float(model.x0[i]), [name[j] for j in cols],
                      fixed_arity(lambda *v, cs=cs: sum(c * x for c, x in zip(cs, v)),
                                  len(cols))))
    order, done = [], {ONE} | {n for n, *_ in integ}

    def visit(n, path=()):
        if n in done:
            return
        if n in path:
            raise NotImplementedError(f"algebraic loop through {n}")
        for d in nodes[n][0]:
            visit(d, path + (n,))
        done.add(n)
        order.append((n, nodes[n][0], fixed_arity(nodes[n][1], len(nodes[n][0]))))
    for n in nodes:
        visit(n)
    return order, integ


def evaluate(model, x):
    """Every node's value at integrator state x, through the peers' element functions
    (what both peers compute; tests compare it with the emulator's own evaluation)."""
    order, integ = element_functions(model)
    v = {ONE: 1.0}
    v.update({n: float(xi) for (n, *_), xi in zip(integ, x)})
    for n, deps, f in order:
        v[n] = f(*(v[d] for d in deps))
    return v


def fixed_arity(f, n):
    """f as a function of exactly n positional arguments (the peers read the arity)."""
    args = ", ".join(f"u{i}" for i in range(n))
    return eval(f"lambda {args}: f({args})", {"f": f})  # noqa: S307 (our own text)


def _watched(model, label):
    for name, sig, factor in model.label_columns():
        if name == label:
            return model.signals[sig], factor
    raise KeyError(label)


def run_bdsim(model, rtol, label="P_L"):
    """(T, values of ``label`` in problem units) from bdsim's RK45 (solve_ivp)."""
    import bdsim
    order, integ = element_functions(model)
    with contextlib.redirect_stdout(io.StringIO()):
        sim = bdsim.BDSim(graphics=False)
        bd = sim.blockdiagram()
        blk = {ONE: bd.CONSTANT(1.0)}
        feeds = []
        for n, x0, deps, f in integ:
            blk[n] = bd.INTEGRATOR(x0=x0)
            feeds.append((n, deps, bd.FUNCTION(f, nin=len(deps))))
        for n, deps, f in order:
            blk[n] = bd.FUNCTION(f, nin=len(deps))
        for n, deps, fb in feeds:
            for i, d in enumerate(deps):
                bd.connect(blk[d], fb[i])
            bd.connect(fb, blk[n][0])
        for n, deps, _ in order:
            for i, d in enumerate(deps):
                bd.connect(blk[d], blk[n][i])
        node, factor = _watched(model, label)
        bd.compile(verbose=False)
        out = sim.run(bd, T=model.until_T, solver="RK45", watch=[blk[node]],
                      solver_args={"rtol": rtol, "atol": model.values.machine["atol"]})
    return np.asarray(out.t), factor * np.asarray(out.y)[:, 0]


def run_pathsim(model, rtol, label="P_L"):
    """(T, values of ``label`` in problem units) from PathSim's RKDP54."""
    from pathsim import Connection, Simulation
    from pathsim.blocks import Constant, Function, Integrator, Scope
    from pathsim.solvers import RKDP54
    order, integ = element_functions(model)
    blk = {ONE: Constant(1.0)}
    conns, extra = [], []
    for n, x0, deps, f in integ:
        blk[n] = Integrator(x0)
        extra.append((n, deps, Function(f)))
    for n, deps, f in order:
        blk[n] = Function(f)
    for n, deps, fb in extra:
        conns += [Connection(blk[d], fb[i]) for i, d in enumerate(deps)]
        conns.append(Connection(fb, blk[n]))
    for n, deps, _ in order:
        conns += [Connection(blk[d], blk[n][i]) for i, d in enumerate(deps)]
    node, factor = _watched(model, label)
    scope = Scope()
    conns.append(Connection(blk[node], scope))
    sim = Simulation(list(blk.values()) + [fb for *_, fb in extra] + [scope], conns, dt=model.sample_T,
                     Solver=RKDP54, tolerance_lte_rel=rtol,
                     tolerance_lte_abs=model.values.machine["atol"], log=False)
    sim.run(model.until_T)
    t, data = scope.read()
    return np.asarray(t), factor * np.asarray(data[0])


def builder(name):
    """The runner of a peer; ImportError when its package is not installed."""
    if name == "bdsim":
        import bdsim
        with contextlib.redirect_stdout(io.StringIO()):
            bdsim.BDSim(graphics=False)     # its first construction sets up (~1 s), untimed
        return run_bdsim
    if name == "PathSim":
        import pathsim  # noqa: F401
        return run_pathsim
    raise KeyError(name)
