"""The static check: integrators held at test values, every output and input computed.

With the integrators held (at test values by default, see held_state; or at their ICs),
the circuit settles to one static state: every amplifier output y and every integrator's input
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

Test values: at the ICs most circuits are nearly all zeros, and a wrong pot whose input
is 0 is invisible. So by default integrator i (state order) is held at the i-th value of
a fixed sequence of distinct non-zero values (test_values), all scaled back together by
halves until the held state is legal: no amplifier past the overload level, every
square-root input >= 0 and every divisor < 0 (Circuit.domain_margins), every stated
equation evaluable. Whatever the chosen state still leaves at 0 (an element output, an
input a switch, limiter or dead zone does not pass) is reported as not tested.
"""
from __future__ import annotations

import ast
import math
from dataclasses import dataclass, field

import numpy as np

from ..blocks import KINDS
from ..errors import Diagnostic, PatchErrors, UsageError
from ..expr import ExprError, parse_expr
from .circuit import Circuit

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
#: The test-value sequence: value i is (-1)**i * (TEST_LOW + TEST_SPAN * frac((i+1) *
#: TEST_STEP)) of the overload level. frac(k * golden ratio) never repeats, so the
#: magnitudes are distinct, between 0.2 and 0.8 of full scale, and alternate in sign.
TEST_STEP = 0.6180339887498949
TEST_LOW, TEST_SPAN = 0.2, 0.6
#: How often the test values are halved (together) before giving up and holding the
#: ICs: 2**-20 of full scale is still far above rounding (1e-15 MU).
TEST_HALVINGS = 20
#: A static value this small (MU) counts as 0: the terms it carries are not tested.
ZERO_MU = 1e-12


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
    held: str = ""            # how x was chosen, in words
    untested: list = field(default_factory=list)   # notes: what the held state leaves at 0

    @property
    def differing(self):
        return [r for r in self.rows if r.status == "DIFFERS"]

    @property
    def not_evaluated(self):
        return [r for r in self.rows if r.status == "NOT EVALUATED"]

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


def initial_state(model, ic: dict | None = None) -> tuple[np.ndarray, set]:
    """(x, named): the IC state with ``ic`` overrides, {integrator id: MU} or {label:
    problem units}, and the state indices the overrides name."""
    x = np.array(model.x0, dtype=float)
    named = set()
    for name, value in (ic or {}).items():
        el = model.elements.get(name)
        if el is not None:
            if el.state is None:
                raise UsageError(f"--ic {name}: {name} is a {el.kind.keyword}, not an "
                                 "integrator (only integrators are held at test values)")
            x[el.state] = value
            named.add(el.state)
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
        x[el.state] = value / (el.label.sign * el.label_scale)
        named.add(el.state)
    return x, named


def test_values(n: int, full_scale: float = 1.0) -> np.ndarray:
    """The fixed sequence of distinct non-zero test values, MU (see TEST_STEP)."""
    i = np.arange(n)
    frac = np.mod((i + 1) * TEST_STEP, 1.0)
    return np.where(i % 2 == 0, 1.0, -1.0) * (TEST_LOW + TEST_SPAN * frac) * full_scale


def _legal(model, circ, x, eqs) -> bool:
    """No overload, no square-root or division fault, every equation evaluable at x."""
    with np.errstate(all="ignore"):
        y = circ.settle(x)
    if not np.all(np.isfinite(y)):
        return False
    if np.any(np.abs(y[model.amplifiers]) > model.values.machine["overload"]):
        return False
    sqrt = model.values.machine["sqrt_negative"] == 0
    if any(margin >= 0 for *_, margin in circ.domain_margins(y, sqrt)):
        return False
    env = _equation_env(model, y)
    try:
        for eq in eqs:
            eq.expr.evaluate(env)
    except ExprError:
        return False
    return True


def held_state(model, circ, ic: dict | None = None, at_ic: bool = False,
               eqs=()) -> tuple[np.ndarray, str]:
    """(x, how): the integrator outputs (MU) the static check holds, and how they were
    chosen. ``ic`` names fix single integrators; the others take the test values,
    halved together until the state is legal (``_legal``), or, with ``at_ic`` or when
    no halving is legal, their ICs."""
    x, named = initial_state(model, ic)
    free = [i for i in range(len(x)) if i not in named]
    if not free:
        return x, "at --ic"
    if at_ic:
        return x, "at IC" + (" and --ic" if named else "")
    v = test_values(len(x), model.values.machine["overload"])
    for k in range(TEST_HALVINGS + 1):
        trial = x.copy()
        trial[free] = v[free] * 0.5 ** k
        if _legal(model, circ, trial, eqs):
            scale = "" if k == 0 else f", scaled by 2^-{k}"
            return trial, f"at test values{scale}" + (" and --ic" if named else "")
    return x, (f"at IC: no test values were legal (an overload, a square-root or division "
               f"input, or an equation that cannot be evaluated, down to 2^-{TEST_HALVINGS})")


def untested(model, circ, y) -> list:
    """What the held state leaves unexercised, as notes: outputs at 0 (every term through
    them reads 0) and inputs that a switch, limiter or dead zone does not pass."""
    notes = []
    zero = set()
    for el in model.elements.values():
        if el.sig is not None and abs(y[el.sig]) <= ZERO_MU:
            zero.add(el.sig)
            held = "held" if el.is_state else "is"
            notes.append(f"{el.id} {held} at 0: terms through it are not tested")
    for el in model.elements.values():
        if not el.ordered or el.group is not None:
            continue    # only elements computed by a linear row pass or block an input
        used = {s for s, _ in el.row(circ.bits)}
        for s in el.deps():
            if s not in used and s not in zero:
                notes.append(f"{el.id}: its input from {model.signals[s]} is not passed at "
                             "these values (switch position, limit or dead zone): not tested")
    return notes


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


def equation_diagnostics(patch, equations: list | None = None) -> list:
    """Errors of [equations] (``equations`` defaults to the patch's), one Diagnostic
    each at file:line:col: a target no label defines (for d(NAME)/dt: no integrator's
    label), a name that is neither a parameter, a labelled variable nor t. The one
    home of this rule: `eai680 check` and the static check both ask it."""
    eqs = patch.equations if equations is None else equations
    labels, int_labels = set(), set()
    for d in patch.elements:
        lab = d.fields.get("label")
        if lab is not None and lab.name:
            labels.add(lab.name)
            if KINDS[d.kind].is_state:
                int_labels.add(lab.name)
    known = labels | {a.name for a in patch.parameters} | {"t"}
    out = []
    for eq in eqs:
        if eq.target not in (int_labels if eq.derivative else labels):
            what = "an integrator's label" if eq.derivative else "a labelled variable"
            out.append(Diagnostic(eq.loc.path, eq.loc.line, eq.loc.col,
                                  f"equation for '{eq.target}': '{eq.target}' is not "
                                  f"{what} of the patch, so it cannot be checked"))
        unknown = eq.expr.names - known
        first = {}
        for node in ast.walk(eq.expr.tree):   # the first column of each unknown name
            if isinstance(node, ast.Name) and node.id in unknown:
                first[node.id] = min(first.get(node.id, node.col_offset), node.col_offset)
        for name, col in sorted(first.items(), key=lambda kv: kv[1]):
            out.append(Diagnostic(eq.loc.path, eq.loc.line, eq.value_col + col,
                                  f"equation for '{eq.target}': unknown name '{name}' "
                                  "(expected a parameter, a labelled variable or t)"))
    return out


def static_check(model, ic: dict | None = None, tol: float = DEFAULT_TOL,
                 equations: list | None = None, at_ic: bool = False) -> StaticResult:
    """Hold the integrators, settle the circuit, compare with the unscaled equations.

    The integrators are held at test values (held_state; ``at_ic``: at their ICs),
    with ``ic`` overrides. ``equations`` defaults to the patch's [equations]; an
    equation_diagnostics error raises PatchErrors (bad input, never a disagreement).
    """
    if not tol > 0:
        raise UsageError(f"--tol {tol}: expected a positive tolerance in MU")
    eqs = model.patch.equations if equations is None else equations
    diags = equation_diagnostics(model.patch, eqs)
    if diags:
        raise PatchErrors(diags)
    circ = Circuit(model)
    x, held = held_state(model, circ, ic, at_ic, eqs)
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
        if el.state is not None:
            rd = float(rawdot[el.state])
            name = f"d({lab.name})/dt" if f is not None else ""
            ri = Row(el.id, el.kind.keyword, "in", name, rd, None if f is None else f * Bs * rd)
            rows.append(ri)
            in_row[el.id] = ri

    for eq in eqs:
        if eq.derivative:
            el = _integrator_by_label(model, eq.target)
            row, scale = in_row[el.id], el.label_scale * Bs
        else:
            el = model.elements[sig_owner[canon[eq.target][0]]]
            row, scale = out_row[el.id], el.label_scale
        src = (f"d({eq.target})/dt = " if eq.derivative else f"{eq.target} = ") + eq.text
        try:
            expected = eq.expr.evaluate(env)
        except ExprError as exc:
            row.source, row.status, row.check = src, "NOT EVALUATED", "equation"
            row.note = str(exc)
            continue
        _compare(row, expected, src, scale, tol)
    thr = model.values.machine["overload"]
    over = [r.element for r in rows if r.quantity == "out" and abs(r.mu) > thr]
    return StaticResult(rows, x, tol, model.values.case, over, held, untested(model, circ, y))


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
