"""The static check: integrators held in IC, every output and integrator input computed.

With the integrators held at their ICs (or at test values), the circuit settles to one
static state: every amplifier output y and every integrator's input
rawdot = D @ y (its scaled derivative, MU per computer second, the integrator's own
inversion included). Where the patch states the unscaled equation behind a labelled
variable ([equations]), the equation is evaluated with the parameters and every labelled
variable in problem units (t = 0) and set beside the circuit's value:

    NAME = expr         against the labelled output:  problem = sign * scale * MU
    d(NAME)/dt = expr   against the labelled integrator's input:
                        d(problem)/dt = sign * scale * B_s * rawdot

Each equation reads the circuit's own values of its inputs, so a disagreement points at
the elements between those inputs and the labelled output (a wrong pot, gain or sign).
Differences are measured in machine units (the difference over the variable's scale,
and for a derivative over scale * B_s, i.e. MU per computer second).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import Diagnostic, PatchErrors, UsageError
from .circuit import Circuit
from .expr import ExprError, parse_expr

#: Default tolerance, MU of the variable's full scale. The static check is exact
#: arithmetic (the same numbers through two routes, rounding only near 1e-15), so any
#: patching error shows far above it; a reading from a real console would need about
#: 1e-3 (0.1 % of full scale: pot resolution, resistor tolerance, meter reading).
DEFAULT_TOL = 1e-6
#: Status of a second output labelled with an already-labelled variable that reads a
#: different value. Advisory, not a failure: the thesis writes some nonlinear computer
#: variables in the bracket notation (``[P_L/sqrt(s_PL)]`` for sqrt(|P_L|/600) sgn P_L),
#: which the label syntax reads as linear. Wiring errors behind it still show in the
#: equations that read the variable.
LABEL_DIFFERS = "label differs"


@dataclass
class Row:
    """One computed quantity: an element's output, or an integrator's input."""

    element: str
    kind: str
    quantity: str            # "out" or "in"
    label: str               # label text, or the derivative's name for an input row
    mu: float                # output MU, or rawdot MU per computer second
    problem: float | None    # in problem units (per problem second for an input row)
    expected: float | None = None
    source: str = ""         # the equation or the element it is compared with
    diff: float | None = None      # problem units
    diff_mu: float | None = None   # MU (MU per computer second for an input row)
    status: str = ""         # "", "ok", "DIFFERS", "NOT EVALUATED", LABEL_DIFFERS
    note: str = ""
    check: str = ""          # "equation" or "label" (a second output labelled the same)


@dataclass
class StaticResult:
    rows: list
    x: np.ndarray             # integrator outputs used, MU
    tol: float
    case: str | None
    overloaded: list          # element ids whose static output is past the overload level

    @property
    def failures(self):
        return [r for r in self.rows if r.status in ("DIFFERS", "NOT EVALUATED")]

    @property
    def equations(self):
        """Rows compared with a stated equation (evaluated or not)."""
        return [r for r in self.rows if r.check == "equation" or r.status == "NOT EVALUATED"]

    @property
    def worst(self):
        """The equation row with the largest difference (MU), or None."""
        rs = [r for r in self.rows if r.diff_mu is not None and r.check == "equation"]
        return max(rs, key=lambda r: r.diff_mu) if rs else None


def _integrator_by_label(model, name):
    for el in model.integrators:
        if el.label is not None and el.label.name == name and el.label_scale is not None:
            return el
    return None


def initial_state(model, ic: dict | None = None) -> np.ndarray:
    """The IC state, with ``ic`` overrides: {integrator id: MU} or {label: problem units}."""
    x = np.array(model.x0, dtype=float)
    for name, value in (ic or {}).items():
        el = model.elements.get(name)
        if el is not None:
            if el.kind.keyword != "int":
                raise UsageError(f"--ic {name}: {name} is a {el.kind.keyword}, not an "
                                 "integrator (only integrators are held at test values)")
            x[el.p["state"]] = value
            continue
        el = _integrator_by_label(model, name)
        if el is None:
            holders = [e.id for e in model.elements.values()
                       if e.label is not None and e.label.name == name]
            why = (f"it labels {', '.join(holders)}, not an integrator" if holders
                   else "not an integrator id or the label of one")
            raise UsageError(f"--ic {name}: {why}")
        if el.label_scale == 0:
            raise UsageError(f"--ic {name}: the scale of {el.id}'s label {el.label.text} is 0")
        x[el.p["state"]] = value / (el.label.sign * el.label_scale)
    return x


def parse_ic(items) -> dict:
    """``["A035=0.25", "Ydot_c=1.2"]`` -> {name: float}; a bad item is a UsageError."""
    out = {}
    for item in items or []:
        name, eq, text = str(item).partition("=")
        name = name.strip()
        if not eq or not name:
            raise UsageError(f"--ic {item}: expected NAME=VALUE (an integrator id in MU or "
                             "a label in problem units)")
        try:
            v = parse_expr(text).evaluate({})
        except ExprError as exc:
            raise UsageError(f"--ic {item}: expected a number ({exc})") from None
        out[name] = v
    return out


def _equation_env(model, y):
    """Parameters plus every labelled variable in problem units, and t = 0."""
    env = dict(model.values.params)
    env.setdefault("t", 0.0)
    for name, sig, f in model.label_columns():
        env[name] = float(f * y[sig])
    return env


def static_check(model, ic: dict | None = None, tol: float = DEFAULT_TOL,
                 equations: list | None = None) -> StaticResult:
    """Hold the integrators, settle the circuit, compare with the unscaled equations.

    ``equations`` defaults to the patch's [equations]; an equation whose target is not
    a labelled variable (or, for d(NAME)/dt, not the label of an integrator) is a
    PatchErrors, since it can never be checked.
    """
    if not tol > 0:
        raise UsageError(f"--tol {tol}: expected a positive tolerance in MU")
    eqs = model.patch.equations if equations is None else equations
    x = initial_state(model, ic)
    circ = Circuit(model)
    y = circ.settle(x)
    rawdot = model.D @ y
    Bs = model.time_scale
    env = _equation_env(model, y)
    canon = {name: (sig, f) for name, sig, f in model.label_columns()}
    sig_owner = {el.sig: el.id for el in model.elements.values() if el.sig is not None}

    rows, out_row, in_row = [], {}, {}
    for el in model.elements.values():
        if not el.kind.amplifier and not (el.label is not None and el.label.name):
            continue
        lab = el.label
        f = lab.sign * el.label_scale if lab is not None and lab.name and \
            el.label_scale is not None else None
        r = Row(el.id, el.kind.keyword, "out", lab.text if lab is not None else "",
                float(y[el.sig]), None if f is None else f * float(y[el.sig]))
        rows.append(r)
        out_row[el.id] = r
        if f is not None and lab.name in canon and canon[lab.name][0] != el.sig:
            sig, f0 = canon[lab.name]
            _compare(r, f0 * float(y[sig]), f"{lab.name} of {sig_owner[sig]}", el.label_scale,
                     tol, "label")
            if r.status == "DIFFERS":
                r.status = LABEL_DIFFERS
                r.note = (f"the label says this output is {lab.name}, but it does not read as "
                          f"{lab.name} of {sig_owner[sig]}: a wiring error, or a label that "
                          "is not linear in its variable")
        if el.kind.keyword == "int":
            rd = float(rawdot[el.p["state"]])
            name = f"d({lab.name})/dt" if f is not None else ""
            ri = Row(el.id, "int", "in", name, rd, None if f is None else f * Bs * rd)
            rows.append(ri)
            in_row[el.id] = ri

    diags = []
    for eq in eqs:
        if eq.derivative:
            el = _integrator_by_label(model, eq.target)
            row = in_row.get(el.id) if el is not None else None
            scale = el.label_scale * Bs if el is not None else None
            what = "an integrator's label"
        else:
            sig = canon.get(eq.target, (None,))[0]
            row = out_row.get(sig_owner.get(sig)) if sig is not None else None
            el = model.elements[sig_owner[sig]] if sig is not None else None
            scale = el.label_scale if el is not None else None
            what = "a labelled variable"
        if row is None:
            diags.append(Diagnostic(eq.loc.path, eq.loc.line, eq.loc.col,
                                    f"equation for '{eq.target}': '{eq.target}' is not "
                                    f"{what} of the patch, so it cannot be checked"))
            continue
        src = (f"d({eq.target})/dt = " if eq.derivative else f"{eq.target} = ") + eq.text
        try:
            expected = eq.expr.evaluate(env)
        except ExprError as exc:
            row.source, row.status, row.check = src, "NOT EVALUATED", "equation"
            row.note = str(exc)
            continue
        _compare(row, expected, src, scale, tol)
    if diags:
        raise PatchErrors(diags)
    thr = model.values.machine["overload"]
    over = [r.element for r in rows if r.quantity == "out" and abs(r.mu) > thr]
    return StaticResult(rows, x, tol, model.values.case, over)


def _compare(row, expected, source, scale, tol, check="equation"):
    row.expected, row.source, row.check = expected, source, check
    row.diff = row.problem - expected
    row.diff_mu = abs(row.diff) / abs(scale) if scale else math.inf
    row.status = "ok" if row.diff_mu <= tol else "DIFFERS"


def table(result: StaticResult, fmt: str = "text") -> str:
    """The static-check table; ``fmt`` is text or csv."""
    from .sheets import format_table

    cols = ("element", "kind", "quantity", "label", "MU", "problem", "equation_value",
            "difference", "diff_MU", "status", "compared_with")

    def num(v, spec=".6g"):
        return "" if v is None else format(v + 0.0, spec)

    cells = []
    for r in result.rows:
        q = "output" if r.quantity == "out" else "input (MU/s)"
        cells.append([r.element, r.kind, q, r.label, num(r.mu, ".6f"), num(r.problem),
                      num(r.expected), num(r.diff, ".3g"), num(r.diff_mu, ".2g"),
                      r.status or "-", r.source])
    return format_table(cols, cells, fmt)
