"""Parse a patch file into plain data. No numerics here: expressions stay unevaluated.

The format (documented in full in docs/PATCH_FORMAT.md) is line-oriented:

    # a comment
    [machine]                      machine settings:   key = expression
    [parameters]                   named parameters:   name = expression
    [case NAME]                    a named case:       name = expression (parameters,
                                                       machine settings or pot ids)
    [elements]                     one element a line: ID KIND field=value ...
    [equations]                    unscaled equations for the static check:
                                   d(NAME)/dt = expression   or   NAME = expression

Every item keeps the path, line and column it came from, and the parsed Patch is a
plain data structure (``Patch.to_dict()``) that other tools can read.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

from ..blocks import KINDS
from ..blocks.base import ID_RE, FieldParseError, parse_field
from ..errors import Diagnostic, PatchErrors, UsageError
from .expr import Expr, ExprError, parse_expr
from .files import read_bytes

MAX_PATCH_BYTES = 2_000_000  # far above any hand-written patch; refuse junk early
NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
CASE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
# a new field starts where whitespace is followed by "name=" (but not "name==")
_FIELD_SPLIT = re.compile(r"\s+(?=[A-Za-z_][A-Za-z0-9_]*\s*=(?!=))")

MACHINE_KEYS = {
    "time_scale": "B_s: computer time T = time_scale * problem time t",
    "until": "run length, problem seconds",
    "sample": "trace sample interval, problem seconds",
    "overload": "overload threshold, MU",
    "clip": "amplifier saturation level in MU, 0 = off",
    "halt": "1 = drop to HOLD at the first overload",
    "reference_volts": "volts per machine unit (display only)",
    "pot_resolution": "round pot settings to this step, 0 = exact",
    "gains": "input gains an amplifier offers (a product of the allowed gains is an error)",
    "inputs_per_gain": "how many inputs of each gain an amplifier offers (assumed)",
    "rtol": "solver relative tolerance",
    "atol": "solver absolute tolerance, MU",
    "max_step": "largest solver step, computer seconds (0 = no limit)",
    "sqrt_negative": "square root of a negative input: 0 = fault (the circuit latches up), 1 = output 0",
    "hysteresis": "default comparator hysteresis, MU",
    "default_case": "case run when none is named (a case name, not an expression)",
}


@dataclass(frozen=True)
class Loc:
    path: str
    line: int
    col: int = 1


@dataclass
class Assignment:
    """``name = expression`` in [machine], [parameters] or a [case]."""

    name: str
    expr: Expr | None      # None only for default_case (a name, not a number)
    text: str              # the expression text as written
    loc: Loc
    value_col: int
    comment: str = ""


@dataclass
class Case:
    name: str
    loc: Loc
    doc: list = field(default_factory=list)       # comment lines right under the header
    assignments: list = field(default_factory=list)

    def get(self, name):
        for a in self.assignments:
            if a.name == name:
                return a
        return None


@dataclass
class ElementDecl:
    """One element line: id, kind keyword, typed fields, and where it came from."""

    id: str
    kind: str
    fields: dict
    loc: Loc
    field_cols: dict
    comment: str = ""


@dataclass
class Equation:
    """An unscaled problem equation, ``d(Ydot_c)/dt = ...`` or ``e = ...``.

    Names in the expression are parameters, labelled problem variables and ``t``.
    """

    target: str
    derivative: bool
    expr: Expr
    text: str
    loc: Loc
    value_col: int
    comment: str = ""


@dataclass
class Patch:
    path: str
    machine: list = field(default_factory=list)
    parameters: list = field(default_factory=list)
    cases: dict = field(default_factory=dict)
    elements: list = field(default_factory=list)
    equations: list = field(default_factory=list)
    lines: list = field(default_factory=list)
    warnings: list = field(default_factory=list)

    def element(self, eid):
        for e in self.elements:
            if e.id == eid:
                return e
        return None

    def parameter(self, name):
        for a in self.parameters:
            if a.name == name:
                return a
        return None

    def machine_setting(self, name):
        for a in self.machine:
            if a.name == name:
                return a
        return None

    def to_dict(self) -> dict:
        """The patch as plain dicts, lists, strings and numbers (JSON-ready)."""
        def conv(v):
            if isinstance(v, Expr):
                return v.text
            if isinstance(v, tuple):
                return [conv(x) for x in v]
            if hasattr(v, "__dataclass_fields__"):
                return {k: conv(getattr(v, k)) for k in v.__dataclass_fields__}
            if isinstance(v, dict):
                return {k: conv(x) for k, x in v.items()}
            if isinstance(v, list):
                return [conv(x) for x in v]
            if isinstance(v, frozenset):
                return sorted(v)
            return v
        d = conv(self)
        d.pop("lines", None)
        return d


def _strip_comment(raw: str):
    i = raw.find("#")
    if i < 0:
        return raw, ""
    return raw[:i], raw[i + 1:].strip()


def read_text(path: str) -> str:
    """Read a patch file as text; a missing, binary or huge file is a UsageError."""
    data = read_bytes(path, MAX_PATCH_BYTES, "a patch file")
    if len(data) > MAX_PATCH_BYTES:
        raise UsageError(f"{path}: larger than {MAX_PATCH_BYTES} bytes, not a patch file")
    if b"\x00" in data:
        raise UsageError(f"{path}: binary data, expected a text patch file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise UsageError(f"{path}:{line}: not UTF-8 text, expected a text patch file") from None


def parse_file(path: str) -> Patch:
    return parse_text(read_text(path), path)


def parse_text(text: str, path: str = "<patch>") -> Patch:
    """Parse patch text; raise PatchErrors listing every syntax problem."""
    diags: list = []
    patch = Patch(path=path, lines=text.splitlines())
    section, case = None, None
    seen_ids: dict = {}
    seen_names: dict = {}

    def err(line, col, msg, sev="error"):
        diags.append(Diagnostic(path, line, col, msg, sev))

    if not text.strip():
        err(1, 1, "empty patch: expected [parameters], [elements] and other sections")
    for n, raw in enumerate(patch.lines, start=1):
        body, comment = _strip_comment(raw)
        stripped = body.strip()
        col0 = len(body) - len(body.lstrip()) + 1
        if not stripped:
            if comment and case is not None and section == "case" and not case.assignments:
                case.doc.append(comment)
            continue
        if stripped.startswith("["):
            m = re.match(r"^\[\s*([A-Za-z]+)(?:\s+(\S+))?\s*\]$", stripped)
            if not m:
                err(n, col0, f"expected a section header such as [elements] or "
                             f"[case NAME], found '{stripped}'")
                section = None
                continue
            kind, arg = m.group(1).lower(), m.group(2)
            if kind in ("machine", "parameters", "elements", "equations") and arg is None:
                section, case = kind, None
            elif kind == "case" and arg:
                if not CASE_RE.match(arg):
                    err(n, col0, f"case name '{arg}': expected letters, digits, - _ . +")
                if arg in patch.cases:
                    err(n, col0, f"case '{arg}' defined twice (first at line "
                                 f"{patch.cases[arg].loc.line})")
                case = Case(arg, Loc(path, n, col0))
                patch.cases.setdefault(arg, case)
                section = "case"
            else:
                err(n, col0, f"unknown section '{stripped}' (expected [machine], "
                             f"[parameters], [case NAME], [elements] or [equations])")
                section = None
            continue
        if section is None:
            err(n, col0, "expected a section header ([machine], [parameters], [case NAME], "
                         "[elements] or [equations]) before this line")
            continue
        if section == "elements":
            el = _parse_element(body, n, path, comment, err)
            if el is not None:
                if el.id in seen_ids:
                    err(n, col0, f"element {el.id} declared twice (first at line "
                                 f"{seen_ids[el.id]})")
                else:
                    seen_ids[el.id] = n
                    patch.elements.append(el)
            continue
        if section == "equations":
            eq = _parse_equation(body, n, path, comment, err)
            if eq is not None:
                patch.equations.append(eq)
            continue
        a = _parse_assignment(body, n, path, comment, err, allow_name=(section != "parameters"))
        if a is None:
            continue
        if section == "machine":
            if a.name not in MACHINE_KEYS:
                err(n, a.loc.col, f"unknown machine setting '{a.name}' (expected one of "
                                  f"{', '.join(MACHINE_KEYS)})")
                continue
            patch.machine.append(a)
        elif section == "parameters":
            if a.name in seen_names:
                err(n, a.loc.col, f"parameter '{a.name}' defined twice (first at line "
                                  f"{seen_names[a.name]})")
                continue
            seen_names[a.name] = n
            patch.parameters.append(a)
        else:
            if case.get(a.name) is not None:
                err(n, a.loc.col, f"'{a.name}' set twice in case '{case.name}'")
                continue
            case.assignments.append(a)
    _check_case_names(patch, err)
    if any(d.severity == "error" for d in diags):
        raise PatchErrors(diags)
    patch.warnings = diags
    return patch


def _check_case_names(patch: Patch, err) -> None:
    params = {a.name for a in patch.parameters}
    pots = {e.id for e in patch.elements if e.kind == "pot"}
    for case in patch.cases.values():
        for a in case.assignments:
            if a.name not in params and a.name not in MACHINE_KEYS and a.name not in pots:
                err(a.loc.line, a.loc.col, f"case '{case.name}' sets '{a.name}', which is not a "
                                           "parameter, a machine setting or a pot id")
            elif a.name in ("default_case", "gains"):
                err(a.loc.line, a.loc.col, f"case '{case.name}' cannot set '{a.name}' (it "
                                           "belongs in [machine])")
    dc = patch.machine_setting("default_case")
    if dc is not None and dc.text not in patch.cases:
        err(dc.loc.line, dc.value_col, f"default_case '{dc.text}' is not a case of this patch "
                                       f"(cases: {', '.join(patch.cases) or 'none'})")


def _parse_assignment(body, n, path, comment, err, allow_name=True):
    name, eq, rhs = body.partition("=")
    col = len(name) - len(name.lstrip()) + 1
    name = name.strip()
    if not eq:
        err(n, col, f"expected 'name = value', found '{body.strip()}'")
        return None
    if not NAME_RE.match(name):
        err(n, col, f"expected a name (letters, digits, _), found '{name}'")
        return None
    vcol = len(body) - len(rhs) + 1
    lead = len(rhs) - len(rhs.lstrip())
    if name == "default_case":
        return Assignment(name, None, rhs.strip(), Loc(path, n, col), vcol + lead, comment)
    if name == "gains":  # a list of numbers, checked when the case is resolved
        return Assignment(name, None, rhs.strip(), Loc(path, n, col), vcol + lead, comment)
    try:
        expr = parse_expr(rhs)
    except ExprError as exc:
        err(n, vcol + exc.col, str(exc))
        return None
    return Assignment(name, expr, rhs.strip(), Loc(path, n, col), vcol + lead, comment)


_DERIV_RE = re.compile(r"^\s*d\(\s*([A-Za-z_][A-Za-z0-9_]*)\s*\)\s*/\s*dt\s*$")


def _parse_equation(body, n, path, comment, err):
    lhs, eq, rhs = body.partition("=")
    col = len(lhs) - len(lhs.lstrip()) + 1
    if not eq:
        err(n, col, f"expected 'd(NAME)/dt = expression' or 'NAME = expression', found "
                    f"'{body.strip()}'")
        return None
    m = _DERIV_RE.match(lhs)
    if m:
        target, deriv = m.group(1), True
    elif NAME_RE.match(lhs.strip()):
        target, deriv = lhs.strip(), False
    else:
        err(n, col, f"expected d(NAME)/dt or NAME before '=', found '{lhs.strip()}'")
        return None
    vcol = len(body) - len(rhs) + 1
    try:
        expr = parse_expr(rhs)
    except ExprError as exc:
        err(n, vcol + exc.col, str(exc))
        return None
    lead = len(rhs) - len(rhs.lstrip())
    return Equation(target, deriv, expr, rhs.strip(), Loc(path, n, col), vcol + lead, comment)


def _parse_element(body, n, path, comment, err):
    m = re.match(r"^(\s*)(\S+)(\s+)(\S+)(.*)$", body)
    if not m:
        s = body.strip()
        col = len(body) - len(body.lstrip()) + 1
        err(n, col, f"expected 'ID KIND field=value ...' (e.g. 'P003 pot in=-1 k=F1/300'), "
                    f"found '{s}'")
        return None
    lead, eid, gap, kw, rest = m.groups()
    col_id = len(lead) + 1
    col_kw = col_id + len(eid) + len(gap)
    ok = True
    if not ID_RE.match(eid):
        err(n, col_id, f"expected an element id such as A010 or P035, found '{eid}'")
        ok = False
    kind = KINDS.get(kw)
    if kind is None:
        err(n, col_kw, f"unknown element kind '{kw}' (expected one of {', '.join(KINDS)})")
        return None
    if ok and not eid.startswith(kind.prefix):
        err(n, col_id, f"{eid}: a {kw} element's id starts with '{kind.prefix}' "
                       f"(syntax: {kind.syntax})")
        ok = False
    fields, cols = {}, {}
    rest_col = col_kw + len(kw)
    if rest.strip():
        lead2 = len(rest) - len(rest.lstrip())
        text = rest.strip()
        pos = rest_col + lead2
        parts, last = [], 0
        for mm in _FIELD_SPLIT.finditer(text):
            parts.append((text[last:mm.start()], pos + last))
            last = mm.end()
        parts.append((text[last:], pos + last))
        for part, pcol in parts:
            key, eq, val = part.partition("=")
            key = key.strip()
            if not eq or not NAME_RE.match(key):
                err(n, pcol, f"expected field=value, found '{part}' (syntax: {kind.syntax})")
                ok = False
                continue
            spec = kind.spec(key)
            if spec is None:
                err(n, pcol, f"{kw} has no field '{key}' (syntax: {kind.syntax})")
                ok = False
                continue
            if key in fields:
                err(n, pcol, f"field '{key}' given twice")
                ok = False
                continue
            vcol = pcol + len(part) - len(val)
            vlead = len(val) - len(val.lstrip())
            if not val.strip():
                err(n, vcol, f"field '{key}' has no value (syntax: {kind.syntax})")
                ok = False
                continue
            try:
                fields[key] = parse_field(spec, val, vcol + vlead)
                cols[key] = vcol + vlead
            except FieldParseError as exc:
                err(n, exc.col, exc.message)
                ok = False
    for spec in kind.fields:
        if spec.required and spec.name not in fields and ok:
            err(n, col_kw, f"{eid}: '{spec.name}' is not connected (syntax: {kind.syntax})")
            ok = False
    if not ok:
        return None
    return ElementDecl(eid, kw, fields, Loc(path, n, col_id), cols, comment)
