"""Evaluate a patch's numbers for one case: parameters, machine settings, pot settings.

Order of precedence: [parameters] < [case NAME] < overrides (``--set`` on the command
line, ``set=`` in the Python API). Parameters may be expressions of other parameters,
so setting P_s recomputes every pot that uses it. The machine settings, their defaults
and ranges are the table in settings.py.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

from ..errors import Diagnostic, UsageError
from . import settings
from ..expr import ExprError, evaluate_all, parse_expr
from .patchfile import MACHINE, PARAMETER, POT, NAME_RE, Patch

#: How messages name an override, by where it came from: the command line's flags, or
#: the Python API's keyword arguments (an API user never typed "--set").
CLI_WORDS = {"set": "--set", "case": "--case NAME", "until": "--until"}
API_WORDS = {"set": "set", "case": "case=NAME", "until": "until="}
#: How many patches' [parameters] values _base_params keeps: a sweep compiles one patch
#: again and again (evaluating them was 30 of the 800 us of a copying-system compile)
BASE_PARAMS_KEPT = 8
#: How many override texts parse_overrides keeps parsed (an Expr is immutable): a sweep
#: gives the same few values again and again (a 40 x 25 grid, 65 texts for 1,000
#: variants), and parsing one was a fifth of compiling a variant from the template.
OVERRIDES_PARSED_KEPT = 4096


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
    overridden: dict = field(default_factory=dict)   # parameter -> "--set x0" (overrides)

    def overridden_note(self, names) -> str:
        """' (x0 from --set x0)' for the overridden parameters among ``names``."""
        hit = [f"{n} from {self.overridden[n]}" for n in sorted(names) if n in self.overridden]
        return f" ({', '.join(hit)})" if hit else ""


@lru_cache(maxsize=BASE_PARAMS_KEPT)
def _base_params(assignments) -> dict:
    """The [parameters] alone, evaluated (read only): a function of the (name, Expr)
    pairs, which are immutable, so kept for the next compile of the same patch."""
    return evaluate_all(dict(assignments))[0]


@lru_cache(maxsize=OVERRIDES_PARSED_KEPT)
def _parsed(text: str):
    """parse_expr(text), kept (it raises, uncached, for a bad text)."""
    return parse_expr(text)


class Overrides(dict):
    """{name: Expr} of overrides, and the words that name where they came from."""

    def __init__(self, items=(), words=None):
        super().__init__(items)
        self.words = words or CLI_WORDS

    def origin(self, name: str) -> str:
        return f"{self.words['set']} {name}"


def parse_overrides(items, words=None) -> Overrides:
    """``["P_s=1000", "P035=0.1"]`` -> {name: Expr}; a bad item is a UsageError.

    ``items`` may also hold (name, value) pairs, the value a number or expression text.
    """
    out = Overrides(words=words)
    flag = out.words["set"]
    for item in items or []:
        if isinstance(item, tuple):
            name, text = item
        else:
            name, eq, text = str(item).partition("=")
            if not eq:
                raise UsageError(f"{flag} {item}: expected NAME=VALUE")
        name = str(name).strip()
        if not NAME_RE.match(name):
            raise UsageError(f"{flag} {name}: expected a parameter or pot name")
        s = settings.setting(name)
        if s is not None and s.form == settings.CASE_NAME:
            raise UsageError(f"{flag} {name}: choose the case with {out.words['case']}")
        if s is not None and not s.per_case:
            raise UsageError(f"{flag} {name}: the {name} are a [machine] setting of the patch")
        if isinstance(text, (int, float)) and not isinstance(text, bool):
            text = repr(float(text))
        try:
            out[name] = _parsed(str(text))
        except ExprError as exc:
            raise UsageError(f"{flag} {name}={text}: {exc}") from None
    return out


def default_case(patch: Patch) -> str | None:
    a = patch.machine_setting("default_case")
    return a.text if a is not None else None


def configurations(patch: Patch) -> list:
    """Every configuration a patch can be run in: each case, and the no-case one when
    there is no default_case (what a plain ``eai680 run`` uses). ``check`` and ``set``
    both check exactly these."""
    cases = list(patch.cases)
    return cases if default_case(patch) is not None else [None] + cases


def resolve(patch: Patch, case: str | None = None, overrides: dict | None = None):
    """Return (Values, diagnostics). ``case=None`` uses the patch's default_case."""
    return _Resolver(patch, case, overrides).run()


class Revalue:
    """The Values of a sweep's variants from one variant's: every variant overrides the
    same names (``varied``, parameters and pots) with other numbers, so only the
    parameters that read them (``changed``, in the order the resolver evaluated them)
    and the pots they set are evaluated again, each by the resolver's own expression;
    every other number is the base's, bit for bit. ``ok`` is False where that does not
    hold for any variant (a varied machine setting, a machine setting or the gains
    reading a changed parameter, a parameter in error in the base); ``values`` returns
    None for a variant whose evaluation raises (resolve it in full: its messages)."""

    def __init__(self, patch, case, overrides, base: Values, base_diags, varied):
        r = _Resolver(patch, case, overrides)
        r._collect()
        kinds = {n: patch.name_kind(n) for n in varied}
        self.base, self.diags = base, list(base_diags)
        self.params = [n for n in varied if kinds[n] == PARAMETER]
        self.pots = [n for n in varied if kinds[n] == POT]
        # what reads a varied parameter, through any chain of parameters
        changed, grew = set(self.params), True
        while grew:
            grew = False
            for name, ex in r.pexprs.items():
                if name not in changed and ex.names & changed:
                    changed.add(name)
                    grew = True
        self.changed = [n for n in base.params if n in changed]
        self.pexprs = r.pexprs
        #: the pots whose setting is evaluated again: varied, or forced by an expression
        #: reading a changed parameter
        self.pot_exprs = {pid: ex for pid, (ex, _) in r.pot_exprs.items()
                          if pid in self.pots or ex.names & changed}
        g = patch.machine_setting("gains")
        reads = set()
        for ex in r.mexprs.values():
            reads |= ex.names
        self.ok = (len(self.params) + len(self.pots) == len(kinds) and not base.bad_params
                   and len(self.changed) == len(changed) and not reads & changed
                   and all(pid in base.set_pots for pid in self.pot_exprs)
                   and (g is None or not _reads_changed(g.text, changed)))

    def values(self, overrides) -> Values | None:
        """The Values of the variant with ``overrides`` (an Overrides of the same names as
        the base's), or None when one of its evaluations raises."""
        b = self.base
        params = dict(b.params)
        try:
            for name in self.changed:
                ex = overrides[name] if name in self.params else self.pexprs[name]
                params[name] = ex.evaluate(params)
            pots = dict(b.set_pots)
            for pid, ex in self.pot_exprs.items():
                pots[pid] = (overrides[pid] if pid in self.pots else ex).evaluate(params)
        except ExprError:
            return None
        return Values(b.case, params, dict(b.machine), b.gains, set_pots=pots,
                      set_pot_src=dict(b.set_pot_src), bad_params=b.bad_params,
                      overridden=dict(b.overridden))


def _gain_exprs(text) -> list:
    """The gains setting's comma-separated expressions, parsed (raises ExprError)."""
    return [parse_expr(t) for t in text.split(",")]


def _reads_changed(text, changed) -> bool:
    """Whether the gains ``text`` read a changed name (or do not parse: then say yes)."""
    try:
        return any(ex.names & changed for ex in _gain_exprs(text))
    except ExprError:
        return True


class _Resolver:
    """One resolution: where each expression comes from, then each stage of evaluation.

    ``where`` maps a name to (line, col, tag) for the message; line None means the value
    came from an override, whose problems are a UsageError (they are not in the file).
    """

    def __init__(self, patch, case, overrides):
        self.patch, self.diags = patch, []
        self.overrides = overrides if isinstance(overrides, Overrides) else \
            Overrides(overrides or {})
        self.case = default_case(patch) if case is None else case
        if self.case is not None and self.case not in patch.cases:
            raise UsageError(f"{patch.path}: no case '{self.case}' (cases: "
                             f"{', '.join(patch.cases) or 'none'})")

    def run(self):
        self._collect()
        values, errors = evaluate_all(self.pexprs)
        for name, exc in errors.items():
            self._report(self.where[name], f"parameter '{name}': {exc}")
        machine = self._machine(values)
        gains = self._gains(values)
        self._check_base_machine(values)
        pots = {}
        for pid, (ex, where) in self.pot_exprs.items():
            try:
                pots[pid] = ex.evaluate(values)
            except ExprError as exc:
                self._report(where, f"pot {pid}: {exc}")
        overridden = {n: self.overrides.origin(n) for n in self.overrides
                      if self.patch.name_kind(n) == PARAMETER}
        return Values(self.case, values, machine, gains, set_pots=pots,
                      set_pot_src=self.pot_src, bad_params=frozenset(errors),
                      overridden=overridden), self.diags

    # ------------------------------------------------------------------ sources
    def _collect(self):
        """Gather each expression from [parameters]/[machine], the case, the overrides."""
        p = self.patch
        self.pexprs = {a.name: a.expr for a in p.parameters}
        self.where = {a.name: (a.loc.line, a.value_col, "") for a in p.parameters}
        self.mexprs = {a.name: a.expr for a in p.machine if a.expr is not None}
        self.mwhere = {a.name: (a.loc.line, a.value_col, "") for a in p.machine}
        self.pot_exprs, self.pot_src = {}, {}
        if self.case is not None:
            tag = f" (in case '{self.case}')"
            for a in p.cases[self.case].assignments:
                self._assign(a.name, a.expr, (a.loc.line, a.value_col, tag), "case")
        for name, ex in self.overrides.items():
            kind = p.name_kind(name)
            if kind not in (PARAMETER, POT, MACHINE):
                raise UsageError(f"{self.overrides.origin(name)}: not a parameter, pot or "
                                 f"machine setting of {p.path}")
            self._assign(name, ex, (None, None, f" (from {self.overrides.origin(name)})"),
                         self.overrides.words["set"])

    def _assign(self, name, ex, where, source):
        kind = self.patch.name_kind(name)
        if kind == PARAMETER:
            self.pexprs[name], self.where[name] = ex, where
        elif kind == MACHINE:
            if ex is not None:
                self.mexprs[name], self.mwhere[name] = ex, where
        else:
            self.pot_exprs[name] = (ex, where)
            self.pot_src[name] = source

    def _report(self, where, msg):
        line, col, tag = where
        if line is None:
            raise UsageError(msg + tag)
        self.diags.append(Diagnostic(self.patch.path, line, col, msg + tag))

    # ------------------------------------------------------------------ machine
    def _machine(self, values) -> dict:
        """Evaluated numeric settings; a value out of its range is reported and replaced by
        the default, so that later stages never compute with it."""
        machine = dict(settings.DEFAULTS)
        for name, ex in self.mexprs.items():
            if settings.setting(name).form != settings.NUMBER:
                continue
            where = self.mwhere[name]
            try:
                v = ex.evaluate(values)
            except ExprError as exc:
                self._report(where, f"machine setting '{name}': {exc}")
                continue
            if self._in_range(name, v, where):
                machine[name] = v
        return machine

    def _in_range(self, name, v, where) -> bool:
        why = settings.setting(name).problem(v)
        if why is not None:
            self._report(where, f"machine setting '{name}' {why}, got {v:g}")
        return why is None

    def _check_base_machine(self, values):
        """A [machine] value that the case or an override replaces is still checked, with
        the [parameters] values, so that an edit cannot hide a bad base value behind cases."""
        base = {a.name: (a.loc.line, a.value_col, "") for a in self.patch.machine}
        base_params = None
        for a in self.patch.machine:
            if a.expr is None or self.mwhere[a.name] == base[a.name]:
                continue       # not replaced: checked as this configuration's own value
            if base_params is None:
                base_params = _base_params(tuple((b.name, b.expr) for b in
                                                 self.patch.parameters))
            try:
                v = a.expr.evaluate(base_params)
            except ExprError:
                continue       # an unknown name here is reported by the no-case configuration
            self._in_range(a.name, v, base[a.name])

    def _gains(self, values) -> tuple:
        g = self.patch.machine_setting("gains")
        if g is None:
            return settings.setting("gains").default
        spec = settings.setting("gains")
        try:
            gains = tuple(float(ex.evaluate(values)) for ex in _gain_exprs(g.text))
            bad = [x for x in gains if not x > 0 or spec.problem(x)]
            if bad:
                raise ExprError(f"a gain must be {spec.range_text}, got {bad[0]:g}")
        except ExprError as exc:
            self._report((g.loc.line, g.value_col, ""), "machine setting 'gains': expected "
                         f"numbers separated by commas ({exc})")
            return spec.default
        return gains
