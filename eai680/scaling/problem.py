"""Parse a problem file: the unscaled equations, the variables' maxima, parameters, cases.

The format (docs/PROBLEM_FORMAT.md) is line-oriented, in the spirit of the patch file:
``#`` comments, ``[section]`` headers, one item a line, every problem reported as
``file:line:col: message`` and all of them at once. Every value is an expression checked
by the project's safe parser (emulator/expr.py), so a problem file can never run code.

    [machine]     time_scale (B_s, optional), until, sample, ... as in a patch
    [parameters]  NAME = EXPRESSION [unit=UNIT]
    [variables]   NAME unit=UNIT [max=EXPRESSION] [scale=NAME] [init=EXPRESSION]
                  [hysteresis=EXPRESSION]
    [inputs]      NAME KIND field=EXPRESSION ...   (template, ramp, step, sawtooth)
    [equations]   d(NAME)/dt = EXPRESSION    or    NAME = EXPRESSION
    [case NAME]   NAME = EXPRESSION   (parameters, scales, machine settings)
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

from ..expr import Expr, ExprError, evaluate_all, parse_expr
from ..emulator.files import read_text
from ..emulator import settings
from ..emulator.patchfile import CASE_RE, NAME_RE, Loc, equation_target, split_fields
from ..emulator.sheets import SCALE_PREFIX
from ..errors import Diagnostic, PatchErrors, UsageError

MAX_PROBLEM_BYTES = 1_000_000
TIME = "t"                      # the problem's independent variable
SECTIONS = ("machine", "parameters", "variables", "inputs", "equations")
VAR_FIELDS = ("unit", "max", "scale", "init", "hysteresis", "sign")
#: input kinds and their fields: (required, optional)
INPUT_KINDS = {
    "template": (("rate", "total"), ("step", "sawtooth")),
    "ramp": (("rate", "stop"), ()),
    "step": (("size",), ()),
    "sawtooth": (("rate", "amplitude"), ()),
}


@dataclass
class Value:
    """An expression as written, with the column where it starts."""

    expr: Expr
    text: str
    col: int


@dataclass
class Assignment:
    name: str
    value: Value | None        # None only for default_case
    text: str
    loc: Loc
    unit: str = ""
    comment: str = ""


@dataclass
class Variable:
    name: str
    unit: str
    scale: str                 # the scale parameter's name, s_NAME unless scale= says
    max: Value | None
    init: Value | None
    hysteresis: Value | None
    loc: Loc
    comment: str = ""
    sign: int = 0              # the output's sign, +1 or -1; 0: the fewest inverters decide


@dataclass
class Input:
    """A template input (the thesis's linkage input), normalised to the template's fields."""

    name: str
    kind: str
    fields: dict               # rate, total, step, sawtooth -> expression text
    loc: Loc
    comment: str = ""


@dataclass
class Equation:
    target: str
    derivative: bool
    value: Value
    loc: Loc
    comment: str = ""

    @property
    def lhs(self) -> str:
        return f"d({self.target})/dt" if self.derivative else self.target


@dataclass
class Problem:
    path: str
    machine: list = field(default_factory=list)
    parameters: list = field(default_factory=list)
    variables: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)
    equations: list = field(default_factory=list)
    cases: dict = field(default_factory=dict)       # name -> (Loc, [Assignment], [doc])
    header: list = field(default_factory=list)      # comment lines before the first section

    def machine_value(self, name):
        for a in self.machine:
            if a.name == name:
                return a
        return None

    def scales(self) -> dict:
        """Scale parameter name -> the Variable that gives its maximum."""
        out = {}
        for v in self.variables.values():
            if v.max is not None:
                out[v.scale] = v
        return out

    def param_exprs(self, case: str | None = None) -> dict:
        """Name -> Expr of every parameter and scale, with ``case``'s values applied."""
        ex = {a.name: a.value.expr for a in self.parameters}
        for s, v in self.scales().items():
            ex[s] = v.max.expr
        if case is not None:
            for a in self.cases[case][1]:
                if a.name not in settings.BY_NAME:
                    ex[a.name] = a.value.expr
        return ex

    def values(self, case: str | None = None) -> dict:
        """Every parameter and scale of ``case``, evaluated; raises UsageError on an error."""
        vals, errs = evaluate_all(self.param_exprs(case))
        if errs:
            name, exc = next(iter(errs.items()))
            raise UsageError(f"{self.path}: parameter '{name}' (case {case or '(none)'}): {exc}")
        return vals

    def case_names(self) -> list:
        """Every configuration a patch of this problem runs: its cases, and the plain
        parameters too unless a default_case stands in for them."""
        if self.machine_value("default_case") is not None:
            return list(self.cases)
        return [None] + list(self.cases)


def read_problem(path: str) -> Problem:
    text = read_text(path, MAX_PROBLEM_BYTES, "a problem file", "a text problem file")
    return parse_problem(text, path)


def _value(text: str, col: int, err, line: int) -> Value | None:
    """Parse an expression that starts at 1-based column ``col``; report at its column."""
    lead = len(text) - len(text.lstrip())
    try:
        expr = parse_expr(text)
    except ExprError as exc:
        err(line, col + exc.col, str(exc))
        return None
    return Value(expr, text.strip(), col + lead)


def _fields(rest: str, col: int, line: int, err) -> dict | None:
    """``unit=in max=0.6`` -> {name: (text, column)}; None after an error."""
    out: dict = {}
    text = rest.strip()
    if not text:
        return out
    for part, pcol in split_fields(rest, col):
        key, eq, val = part.partition("=")
        key = key.strip()
        if not eq or not NAME_RE.match(key):
            err(line, pcol, f"expected field=value, found '{part}'")
            return None
        if key in out:
            err(line, pcol, f"field '{key}' given twice")
            return None
        if not val.strip():
            err(line, pcol, f"field '{key}' has no value")
            return None
        vcol = pcol + len(part) - len(val)
        out[key] = (val, vcol)
    return out


def parse_problem(text: str, path: str = "<problem>") -> Problem:
    """Parse problem text; raise PatchErrors listing every problem found."""
    diags: list = []
    prob = Problem(path)
    section, case = None, None

    def err(line, col, msg):
        diags.append(Diagnostic(path, line, col, msg))

    if not text.strip():
        err(1, 1, "empty problem: expected [parameters], [variables] and [equations]")
    seen_params: dict = {}
    for n, raw in enumerate(text.splitlines(), start=1):
        i = raw.find("#")
        body, comment = (raw, "") if i < 0 else (raw[:i], raw[i + 1:].strip())
        stripped = body.strip()
        col0 = len(body) - len(body.lstrip()) + 1
        if not stripped:
            if comment and section is None and not prob.machine:
                prob.header.append(comment)
            elif comment and section == "case" and not case[1]:
                case[2].append(comment)
            continue
        if stripped.startswith("["):
            m = re.match(r"^\[\s*([A-Za-z]+)(?:\s+(\S+))?\s*\]$", stripped)
            kind, arg = (m.group(1).lower(), m.group(2)) if m else (None, None)
            if kind in SECTIONS and arg is None:
                section = kind
            elif kind == "case" and arg:
                if not CASE_RE.match(arg):
                    err(n, col0, f"case name '{arg}': expected letters, digits, - _ . +")
                if arg in prob.cases:
                    err(n, col0, f"case '{arg}' defined twice (first at line "
                                 f"{prob.cases[arg][0].line})")
                case = (Loc(path, n, col0), [], [])
                prob.cases.setdefault(arg, case)
                section = "case"
            else:
                err(n, col0, f"expected a section header ([machine], [parameters], [variables], "
                             f"[inputs], [equations] or [case NAME]), found '{stripped}'")
                section = "bad"
            continue
        if section is None:
            err(n, col0, "expected a section header ([machine], [parameters], [variables], "
                         "[inputs], [equations] or [case NAME]) before this line")
            continue
        if section == "bad":
            continue
        if section == "variables":
            _parse_variable(prob, body, n, col0, comment, err)
        elif section == "inputs":
            _parse_input(prob, body, n, col0, comment, err)
        elif section == "equations":
            _parse_equation(prob, body, n, col0, comment, err)
        else:
            a = _parse_assignment(body, n, col0, path, comment, err, section)
            if a is None:
                continue
            if section == "machine":
                if a.name not in settings.BY_NAME:
                    err(n, col0, f"unknown machine setting '{a.name}' (expected one of "
                                 f"{settings.names()})")
                elif prob.machine_value(a.name):
                    err(n, col0, f"machine setting '{a.name}' given twice")
                else:
                    prob.machine.append(a)
            elif section == "parameters":
                if a.name in seen_params:
                    err(n, col0, f"parameter '{a.name}' defined twice (first at line "
                                 f"{seen_params[a.name]})")
                elif a.name in (TIME, "pi"):
                    err(n, col0, f"'{a.name}' is reserved (time, or the constant pi)")
                else:
                    seen_params[a.name] = n
                    prob.parameters.append(a)
            else:
                if any(b.name == a.name for b in case[1]):
                    err(n, col0, f"'{a.name}' set twice in this case")
                else:
                    case[1].append(a)
    if not diags:
        _check(prob, err)
    if diags:
        raise PatchErrors(diags)
    return prob


def _parse_assignment(body, n, col0, path, comment, err, section):
    name, eq, rhs = body.partition("=")
    name = name.strip()
    if not eq:
        err(n, col0, f"expected 'name = value', found '{body.strip()}'")
        return None
    if not NAME_RE.match(name):
        err(n, col0, f"expected a name (letters, digits, _), found '{name}'")
        return None
    vcol = len(body) - len(rhs) + 1
    unit = ""
    if section == "parameters":
        m = re.search(r"\s+unit\s*=(?!=)", rhs)
        if m:
            unit = rhs[m.end():].strip()
            rhs = rhs[:m.start()]
            if not unit or " " in unit:
                err(n, vcol + m.start() + 1, "unit= takes one word such as in^2 or lb-sec/in")
                return None
    if name == "default_case" and section == "machine":
        return Assignment(name, None, rhs.strip(), Loc(path, n, col0), comment=comment)
    v = _value(rhs, vcol, err, n)
    if v is None:
        return None
    return Assignment(name, v, v.text, Loc(path, n, col0), unit, comment)


def _parse_variable(prob, body, n, col0, comment, err):
    m = re.match(r"^(\s*)(\S+)(.*)$", body)
    name, rest = m.group(2), m.group(3)
    if not NAME_RE.match(name) or name == TIME:
        err(n, col0, f"expected a variable name (letters, digits, _; not 't'), found '{name}'")
        return
    if name in prob.variables:
        err(n, col0, f"variable '{name}' declared twice (first at line "
                     f"{prob.variables[name].loc.line})")
        return
    f = _fields(rest, col0 + len(name), n, err)
    if f is None:
        return
    for key, (_, c) in f.items():
        if key not in VAR_FIELDS:
            err(n, c - len(key) - 1, f"a variable has no field '{key}' (expected "
                                     f"{', '.join(VAR_FIELDS)})")
            return
    if "unit" not in f:
        err(n, col0, f"variable '{name}' needs unit=UNIT (e.g. unit=in, unit=psi, unit=1)")
        return
    scale = f["scale"][0].strip() if "scale" in f else f"{SCALE_PREFIX}{name}"
    if not NAME_RE.match(scale) or not scale.startswith(SCALE_PREFIX):
        err(n, f["scale"][1], f"scale= takes a parameter name starting with {SCALE_PREFIX} "
                              f"such as s_X, found '{scale}'")
        return
    sign = 0
    if "sign" in f:
        sign = {"+": 1, "-": -1}.get(f["sign"][0].strip(), 0)
        if not sign:
            err(n, f["sign"][1], f"sign= takes + or -, found '{f['sign'][0].strip()}'")
            return
    vals = {}
    for key in ("max", "init", "hysteresis"):
        if key in f:
            vals[key] = _value(f[key][0], f[key][1], err, n)
            if vals[key] is None:
                return
    prob.variables[name] = Variable(name, f["unit"][0].strip(), scale, vals.get("max"),
                                    vals.get("init"), vals.get("hysteresis"),
                                    Loc(prob.path, n, col0), comment, sign)


def _parse_input(prob, body, n, col0, comment, err):
    m = re.match(r"^(\s*)(\S+)\s+(\S+)(.*)$", body)
    if not m:
        err(n, col0, "expected 'NAME KIND field=value ...' (e.g. 'X_c ramp rate=1.5 stop=0.5')")
        return
    name, kind, rest = m.group(2), m.group(3), m.group(4)
    kcol = col0 + body.strip().index(kind, len(name))
    if kind not in INPUT_KINDS:
        err(n, kcol, f"unknown input kind '{kind}' (expected one of {', '.join(INPUT_KINDS)})")
        return
    if name in prob.inputs:
        err(n, col0, f"input '{name}' defined twice")
        return
    f = _fields(rest, kcol + len(kind), n, err)
    if f is None:
        return
    req, opt = INPUT_KINDS[kind]
    for key, (_, c) in f.items():
        if key not in req + opt:
            err(n, c - len(key) - 1, f"a {kind} input has no field '{key}' (expected "
                                     f"{', '.join(req + opt)})")
            return
    for key in req:
        if key not in f:
            err(n, kcol, f"a {kind} input needs {key}= (fields: {', '.join(req + opt)})")
            return
    texts = {}
    for key, (text, c) in f.items():
        v = _value(text, c, err, n)
        if v is None:
            return
        texts[key] = v.text
    prob.inputs[name] = Input(name, kind, _template_fields(kind, texts), Loc(prob.path, n, col0),
                              comment)


def _template_fields(kind: str, f: dict) -> dict:
    """Every input kind as the thesis's template circuit: rate, total, step, sawtooth."""
    if kind == "template":
        return {"rate": f["rate"], "total": f["total"], "step": f.get("step", "0"),
                "sawtooth": f.get("sawtooth", "0")}
    if kind == "ramp":
        return {"rate": f["rate"], "total": f["stop"], "step": "0", "sawtooth": "0"}
    if kind == "step":
        return {"rate": "0", "total": f["size"], "step": "1", "sawtooth": "0"}
    return {"rate": f["rate"], "total": f["amplitude"], "step": "0", "sawtooth": "1"}


def _parse_equation(prob, body, n, col0, comment, err):
    lhs, eq, rhs = body.partition("=")
    if not eq:
        err(n, col0, f"expected 'd(NAME)/dt = expression' or 'NAME = expression', found "
                     f"'{body.strip()}'")
        return
    lhs_of = equation_target(lhs)
    if lhs_of is None:
        err(n, col0, f"expected d(NAME)/dt or NAME before '=', found '{lhs.strip()}'")
        return
    target, deriv = lhs_of
    v = _value(rhs, len(body) - len(rhs) + 1, err, n)
    if v is not None:
        prob.equations.append(Equation(target, deriv, v, Loc(prob.path, n, col0), comment))


def _name_col(value: Value, name: str) -> int:
    m = re.search(rf"(?<![A-Za-z0-9_.]){re.escape(name)}(?![A-Za-z0-9_])", value.text)
    return value.col + (m.start() if m else 0)


def _check(prob: Problem, err) -> None:
    """Cross-references: every name known, every variable defined once, every scale set."""
    params = {a.name for a in prob.parameters}
    owner: dict = {}
    for v in prob.variables.values():
        if v.name in params:
            err(v.loc.line, v.loc.col, f"'{v.name}' is both a parameter and a variable")
        if v.max is not None:
            if v.scale in owner:
                err(v.loc.line, v.max.col, f"scale {v.scale} already has its "
                    f"maximum from {owner[v.scale].name} (line {owner[v.scale].loc.line}); "
                    "give max= once per scale")
            owner[v.scale] = v
        if v.scale in params or v.scale in prob.variables:
            err(v.loc.line, v.loc.col, f"scale name {v.scale} of '{v.name}' is already a "
                                       "parameter or a variable")
    for v in prob.variables.values():
        if v.scale not in owner:
            err(v.loc.line, v.loc.col, f"variable '{v.name}' has no maximum: give max=ESTIMATE "
                                       "(the largest magnitude it will reach, in its unit) or "
                                       "scale=NAME of a variable that has one")
    known = params | set(owner)
    for v in prob.variables.values():
        for key in ("max", "init", "hysteresis"):
            val = getattr(v, key)
            for nm in (sorted(val.expr.names) if val else ()):
                if nm not in known:
                    err(v.loc.line, _name_col(val, nm), f"{key}= of '{v.name}': unknown name "
                                                        f"'{nm}' (expected a parameter or scale)")
    defined: dict = {}
    for name, inp in prob.inputs.items():
        if name not in prob.variables:
            err(inp.loc.line, inp.loc.col, f"input '{name}' is not a declared variable (declare "
                                           "it in [variables] with unit= and max=)")
        defined[name] = inp.loc.line
    for q in prob.equations:
        if q.target not in prob.variables:
            err(q.loc.line, q.loc.col, f"'{q.target}' is not a declared variable (declare it in "
                                       "[variables] with unit= and max=)")
            continue
        if q.target in defined:
            err(q.loc.line, q.loc.col, f"'{q.target}' is defined twice (first at line "
                                       f"{defined[q.target]})")
            continue
        defined[q.target] = q.loc.line
        for nm in sorted(q.value.expr.names):
            if nm not in params and nm not in prob.variables and nm != TIME and nm not in owner:
                err(q.loc.line, _name_col(q.value, nm), f"unknown name '{nm}' (expected a "
                                                        "parameter, a variable or t)")
    for v in prob.variables.values():
        if v.name not in defined:
            err(v.loc.line, v.loc.col, f"variable '{v.name}' has no equation and is not an input")
    for cname, (loc, assigns, _) in prob.cases.items():
        for a in assigns:
            if a.name not in known and a.name not in settings.BY_NAME:
                err(a.loc.line, a.loc.col, f"case '{cname}' sets '{a.name}', which is not a "
                                           "parameter, a scale or a machine setting")
            elif a.name in ("default_case", "gains"):
                err(a.loc.line, a.loc.col, f"case '{cname}' cannot set '{a.name}' (it belongs "
                                           "in [machine])")
    dc = prob.machine_value("default_case")
    if dc is not None and dc.text not in prob.cases:
        err(dc.loc.line, dc.loc.col, f"default_case '{dc.text}' is not a case of this problem")
    if not [e for e in prob.equations if e.derivative] and not prob.inputs:
        err(1, 1, "no differential equation and no input: nothing changes in time")
    _check_values(prob, err)


def _check_values(prob: Problem, err) -> None:
    """Every parameter and scale evaluates in every case, and every maximum is > 0."""
    where = {a.name: (a.loc.line, a.value.col) for a in prob.parameters}
    for v in prob.variables.values():
        if v.max is not None:
            where[v.scale] = (v.loc.line, v.max.col)
    for c in prob.case_names():
        if c is not None:
            for a in prob.cases[c][1]:
                if a.value is not None and a.name not in settings.BY_NAME:
                    where[a.name] = (a.loc.line, a.value.col)
        vals, errs = evaluate_all(prob.param_exprs(c))
        tag = f" (case '{c}')" if c else ""
        for name, exc in errs.items():
            ln, col = where.get(name, (1, 1))
            err(ln, col, f"{name}: {exc}{tag}")
        for s, v in prob.scales().items():
            if s in vals and not vals[s] > 0:
                ln, col = where[s]
                err(ln, col, f"the maximum of '{v.name}' must be > 0, got {vals[s]:g}{tag}")
        if c is not None:
            where = {a.name: (a.loc.line, a.value.col) for a in prob.parameters}
            for v in prob.variables.values():
                if v.max is not None:
                    where[v.scale] = (v.loc.line, v.max.col)
