"""Suggest a time scale B_s from the fastest rate of the linearised problem.

The unscaled equations are evaluated (safe expressions, algebraic equations in dependency
order) at the initial state, the Jacobian of the state derivatives is taken by central
differences with a step of 1e-4 of each variable's maximum, and the fastest rate is the
largest eigenvalue magnitude, or a sine generator's omega if that is larger. B_s is the
power of ten that brings this rate to at most MAX_COMPUTER_RATE rad/s of computer time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..expr import ExprError, parse_expr
from ..errors import UsageError
from .problem import Problem

#: rad/s of computer time: a period of about 0.6 computer seconds, which a strip-chart
#: recorder and a person watching the run follow, and integrator rates stay moderate.
MAX_COMPUTER_RATE = 10.0
REL_STEP = 1e-4


@dataclass
class Suggestion:
    B_s: float
    rate: float                  # rad/s of problem time
    source: str                  # "eigenvalue" or "omega"
    eigenvalues: list
    raised: int = 0              # times B_s was raised tenfold so that the pots fit

    @property
    def final(self) -> float:
        return self.B_s * 10 ** self.raised


def derivatives(problem: Problem, params: dict, state: dict, t: float = 0.0) -> dict:
    """d(x)/dt of every state for ``state`` (problem units), inputs held at their start."""
    env = dict(params)
    env["t"] = t
    env.update(state)
    for name, inp in problem.inputs.items():
        step = parse_expr(inp.fields["step"]).evaluate(env)
        total = parse_expr(inp.fields["total"]).evaluate(env)
        env[name] = step * total
    pending = [q for q in problem.equations if not q.derivative]
    for _ in range(len(pending) + 1):
        left = []
        for q in pending:
            try:
                env[q.target] = q.value.expr.evaluate(env)
            except ExprError:
                left.append(q)
        if len(left) == len(pending):
            break
        pending = left
    if pending:
        q = pending[0]
        q.value.expr.evaluate(env)          # raises the real error
    return {q.target: q.value.expr.evaluate(env) for q in problem.equations if q.derivative}


def suggest(problem: Problem, params: dict, omegas=()) -> Suggestion:
    states = [q.target for q in problem.equations if q.derivative]
    x0 = {}
    for s in states:
        v = problem.variables[s]
        x0[s] = v.init.expr.evaluate(params) if v.init is not None else 0.0
    n = len(states)
    J = np.zeros((n, n))
    try:
        for j, s in enumerate(states):
            h = REL_STEP * params[problem.variables[s].scale]
            up = derivatives(problem, params, {**x0, s: x0[s] + h})
            dn = derivatives(problem, params, {**x0, s: x0[s] - h})
            for i, r in enumerate(states):
                J[i, j] = (up[r] - dn[r]) / (2 * h)
    except ExprError as exc:
        raise UsageError(f"{problem.path}: cannot linearise the problem to suggest B_s "
                         f"({exc}); give time_scale in [machine]") from None
    eig = list(np.linalg.eigvals(J)) if n else []
    rate = max((abs(complex(e)) for e in eig), default=0.0)
    source = "eigenvalue"
    for w in omegas:
        if abs(w) > rate:
            rate, source = abs(w), "omega"
    if not math.isfinite(rate) or rate <= 0:
        return Suggestion(1.0, rate, source, eig)
    bs = 10.0 ** math.ceil(math.log10(rate / MAX_COMPUTER_RATE) - 1e-12)
    return Suggestion(float(f"{bs:.6g}"), rate, source, eig)
