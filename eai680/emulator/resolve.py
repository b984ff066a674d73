"""Evaluate a patch's numbers for one case: parameters, machine settings, pot settings.

Order of precedence: [parameters] < [case NAME] < overrides (``--set``). Parameters may
be expressions of other parameters, so setting P_s recomputes every pot that uses it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ..errors import Diagnostic, UsageError
from .expr import ExprError, evaluate_all, parse_expr
from .patchfile import MACHINE_KEYS, NAME_RE, Patch

#: Machine settings and their defaults. Those marked "assumed" in docs/EAI680.md are
#: facts not known for certain about the 680; each can be changed in [machine].
MACHINE_DEFAULTS = {
    "time_scale": 1.0,
    "until": 1.0,
    "sample": 0.001,
    "overload": 1.0,          # MU; the console's overload lamp threshold
    "clip": 0.0,              # off; e.g. 1.1 MU to model amplifiers saturating
    "halt": 0.0,              # off; 1 = drop to HOLD at the first overload
    "reference_volts": 100.0,  # assumed: a 100 V machine; display only
    "pot_resolution": 0.0,    # exact; 0.0001 models the 4-decimal pot dials
    "gains": None,            # (1, 10): assumed input networks
    "inputs_per_gain": 4.0,   # assumed: inputs of each gain per amplifier
    "rtol": 1e-8,
    "atol": 1e-10,
    "max_step": 0.0,
    "sqrt_negative": 0.0,     # 0 = fault (latch-up), 1 = output 0
    "hysteresis": 0.0,        # MU, default for comparators without hyst=
}
DEFAULT_GAINS = (1.0, 10.0)
MAX_TRACE_ROWS = 5e6  # rows of a trace a run may hold (~ until / sample)
#: (setting, test, what is expected): checked for every case
RANGES = [
    ("time_scale", lambda v: v > 0, "> 0"), ("until", lambda v: v > 0, "> 0"),
    ("sample", lambda v: v > 0, "> 0"), ("overload", lambda v: v > 0, "> 0"),
    ("clip", lambda v: v >= 0, ">= 0 (0 = off)"), ("rtol", lambda v: 0 < v < 1, "between 0 and 1"),
    ("atol", lambda v: v > 0, "> 0"), ("max_step", lambda v: v >= 0, ">= 0 (0 = no limit)"),
    ("pot_resolution", lambda v: 0 <= v < 1, ">= 0 and < 1 (0 = exact)"),
    ("inputs_per_gain", lambda v: v >= 1 and v == int(v), "a whole number >= 1"),
    ("hysteresis", lambda v: v >= 0, ">= 0"), ("reference_volts", lambda v: v > 0, "> 0"),
    ("halt", lambda v: v in (0, 1), "0 or 1"), ("sqrt_negative", lambda v: v in (0, 1), "0 or 1"),
]


@dataclass
class Values:
    """Every number of one case of a patch, evaluated."""

    case: str | None
    params: dict
    machine: dict
    gains: tuple
    set_pots: dict = field(default_factory=dict)   # pot id -> setting forced by case/--set
    bad_params: frozenset = frozenset()              # parameters whose own error is reported
    set_pot_src: dict = field(default_factory=dict)  # pot id -> "case" | "--set"


def parse_overrides(items) -> dict:
    """``["P_s=1000", "P035=0.1"]`` -> {name: Expr}; a bad item is a UsageError."""
    out = {}
    for item in items or []:
        if isinstance(item, tuple):
            name, text = item
        else:
            name, eq, text = str(item).partition("=")
            if not eq:
                raise UsageError(f"--set {item}: expected NAME=VALUE")
        name = name.strip()
        if not NAME_RE.match(name):
            raise UsageError(f"--set {name}: expected a parameter or pot name")
        if name == "default_case":
            raise UsageError("--set default_case: choose the case with --case NAME")
        if name == "gains":
            raise UsageError("--set gains: the input gains are a [machine] setting of the patch")
        if isinstance(text, (int, float)):
            text = repr(float(text))
        try:
            out[name] = parse_expr(str(text))
        except ExprError as exc:
            raise UsageError(f"--set {name}={text}: {exc}") from None
    return out


def default_case(patch: Patch) -> str | None:
    a = patch.machine_setting("default_case")
    return a.text if a is not None else None


def resolve(patch: Patch, case: str | None = None, overrides: dict | None = None):
    """Return (Values, diagnostics). ``case=None`` uses the patch's default_case."""
    diags: list = []
    overrides = dict(overrides or {})
    if case is None:
        case = default_case(patch)
    if case is not None and case not in patch.cases:
        raise UsageError(f"{patch.path}: no case '{case}' (cases: "
                         f"{', '.join(patch.cases) or 'none'})")
    pots = {e.id for e in patch.elements if e.kind == "pot"}
    params = {a.name for a in patch.parameters}
    for name in overrides:
        if name not in params and name not in pots and name not in MACHINE_KEYS:
            raise UsageError(f"--set {name}: not a parameter, pot or machine setting of "
                             f"{patch.path}")
    where: dict = {}
    pexprs = {a.name: a.expr for a in patch.parameters}
    for a in patch.parameters:
        where[a.name] = (a.loc.line, a.value_col, "")
    mexprs = {a.name: a.expr for a in patch.machine if a.expr is not None}
    mwhere = {a.name: (a.loc.line, a.value_col, "") for a in patch.machine}
    set_pots, set_src = {}, {}
    if case is not None:
        c = patch.cases[case]
        for a in c.assignments:
            tag = f" (in case '{case}')"
            if a.name in params:
                pexprs[a.name] = a.expr
                where[a.name] = (a.loc.line, a.value_col, tag)
            elif a.name in MACHINE_KEYS:
                if a.expr is not None:
                    mexprs[a.name] = a.expr
                    mwhere[a.name] = (a.loc.line, a.value_col, tag)
            else:
                set_pots[a.name] = (a.expr, a.loc.line, a.value_col, tag)
                set_src[a.name] = "case"
    for name, ex in overrides.items():
        if name in params:
            pexprs[name] = ex
            where[name] = (None, None, f" (from --set {name})")
        elif name in MACHINE_KEYS:
            mexprs[name] = ex
            mwhere[name] = (None, None, f" (from --set {name})")
        else:
            set_pots[name] = (ex, None, None, f" (from --set {name})")
            set_src[name] = "--set"

    def report(line, col, msg):
        if line is None:
            raise UsageError(msg)
        diags.append(Diagnostic(patch.path, line, col, msg))

    values, errors = evaluate_all(pexprs)
    for name, exc in errors.items():
        line, col, tag = where[name]
        report(line, col, f"parameter '{name}': {exc}{tag}")
    machine = dict(MACHINE_DEFAULTS)
    for name, ex in mexprs.items():
        if name == "gains":
            continue
        try:
            machine[name] = ex.evaluate(values)
        except ExprError as exc:
            line, col, tag = mwhere[name]
            report(line, col, f"machine setting '{name}': {exc}{tag}")
    gains = DEFAULT_GAINS
    g = patch.machine_setting("gains")
    if g is not None:
        try:
            gains = tuple(float(parse_expr(t).evaluate(values)) for t in g.text.split(","))
            if any(not x > 0 for x in gains):
                raise ExprError("a gain must be > 0")
        except ExprError as exc:
            report(g.loc.line, g.value_col, f"machine setting 'gains': expected numbers "
                                             f"separated by commas ({exc})")
    for key, ok, want in RANGES:
        if not ok(machine[key]):
            line, col, tag = mwhere.get(key, (None, None, ""))
            if line is None and key not in mexprs:
                line, col = 1, 1
            report(line, col, f"machine setting '{key}' must be {want}, got "
                              f"{machine[key]:g}{tag}")
    if machine["sample"] > 0 and machine["until"] > 0 and \
            machine["until"] / machine["sample"] > MAX_TRACE_ROWS:
        line, col, tag = mwhere.get("sample", mwhere.get("until", (None, None, "")))
        report(line, col, f"until/sample asks for {machine['until'] / machine['sample']:.3g} "
                          f"trace rows, more than {MAX_TRACE_ROWS:g}: make sample larger{tag}")
    pot_values = {}
    for pid, (ex, line, col, tag) in set_pots.items():
        try:
            pot_values[pid] = ex.evaluate(values)
        except ExprError as exc:
            report(line, col, f"pot {pid}: {exc}{tag}")
    return Values(case, values, machine, gains, set_pots=pot_values, set_pot_src=set_src,
                  bad_params=frozenset(errors)), diags
