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
from ..blocks.base import ID_RE, Conn, FieldParseError, LogicRef, parse_field
from ..errors import Diagnostic, PatchErrors
from . import settings
from ..expr import CONSTANTS, Expr, ExprError, parse_expr
from . import files

MAX_PATCH_BYTES = 2_000_000  # far above any hand-written patch; refuse junk early
NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
CASE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
# a new field starts where whitespace is followed by "name=" (but not "name==")
_FIELD_SPLIT = re.compile(r"\s+(?=[A-Za-z_][A-Za-z0-9_]*\s*=(?!=))")

#: What a name of a patch can be, as Patch.name_kind answers it.
PARAMETER, POT, MACHINE, ELEMENT = "parameter", "pot", "machine setting", "element"
#: Where a line ends: only \n, \r\n and \r. Python's str.splitlines also splits at form
#: feed, vertical tab, \x1c-\x1e, U+0085, U+2028 and U+2029, which an editor shows inside
#: one line: text after them would run as patch text a person does not see as a line.
_LINE_END = re.compile(r"\r\n|\r|\n")
#: Characters refused outside comments: control characters other than tab, and the
#: Unicode line and paragraph separators (shown where they stand, as U+XXXX).
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f\u2028\u2029]")
_SECTIONS = "[machine], [parameters], [case NAME], [elements] or [equations]"


def split_lines(text: str, keepends: bool = False) -> list:
    """The lines of a patch as the parser and the editor count them (see _LINE_END)."""
    out, start = [], 0
    for m in _LINE_END.finditer(text):
        out.append(text[start:m.end() if keepends else m.start()])
        start = m.end()
    if start < len(text):
        out.append(text[start:])
    return out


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


@dataclass(frozen=True)
class Wire:
    """One connection: ``src`` (an element id or a reference such as -1) into ``dst.port``.

    ``index`` counts the wires into one port (an input list); ``gain`` is the input's gain
    (1 where the port takes none); ``logic`` marks a comparator's logic signal.
    """

    src: str
    dst: str
    port: str
    index: int
    gain: float
    logic: bool = False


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

    def name_kind(self, name) -> str | None:
        """What ``name`` is in this patch: PARAMETER, POT, MACHINE (a machine setting),
        ELEMENT (an element that is not a pot), or None. The one answer every stage asks
        (a case's names, --set, eai680 set); the parser refuses names that would be two."""
        if self.parameter(name) is not None:
            return PARAMETER
        el = self.element(name)
        if el is not None:
            return POT if KINDS[el.kind].setting_field else ELEMENT
        if settings.setting(name) is not None:
            return MACHINE
        return None

    def wires(self) -> list:
        """Every connection of the patch, in file order, from the kinds' declared ports.

        The one list of wires: the drawing and the sheets' "input from / output to" both
        read it. A feedback field (fb=) is a wire from the feedback element into the port.
        """
        out = []
        for d in self.elements:
            for spec in KINDS[d.kind].fields:
                v = d.fields.get(spec.name)
                conns = v if isinstance(v, tuple) else (v,)
                for i, c in enumerate(conns):
                    if isinstance(c, Conn):
                        out.append(Wire(c.src, d.id, spec.name, i, c.gain))
                    elif isinstance(c, LogicRef):
                        out.append(Wire(c.src, d.id, spec.name, i, 1.0, logic=True))
        return out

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
    return files.read_text(path, MAX_PATCH_BYTES, "a patch file", "a text patch file")


def parse_file(path: str) -> Patch:
    return parse_text(read_text(path), path)


def parse_text(text: str, path: str = "<patch>") -> Patch:
    """Parse patch text; raise PatchErrors listing every syntax problem."""
    return _Parser(text, path).parse()


class _Parser:
    """One pass over the lines; each line goes to the handler of its section.

    ``section`` is None before the first header and "skip" under a header that is not
    a section: that header is the one error, its lines are not read.
    """

    def __init__(self, text, path):
        if text.startswith("\ufeff"):
            text = text[1:]        # a UTF-8 byte-order mark, as Windows editors write it
        self.text, self.path, self.diags = text, path, []
        self.patch = Patch(path=path, lines=split_lines(text))
        self.section, self.case = None, None
        self.seen_ids, self.seen_names = {}, {}

    def err(self, line, col, msg, sev="error"):
        self.diags.append(Diagnostic(self.path, line, col, msg, sev))

    def parse(self) -> Patch:
        if not self.text.strip():
            self.err(1, 1, "empty patch: expected [parameters], [elements] and other sections")
        for n, raw in enumerate(self.patch.lines, start=1):
            self.line(n, raw)
        _check_names(self.patch, self.err)
        if any(d.severity == "error" for d in self.diags):
            raise PatchErrors(self.diags)
        self.patch.warnings = self.diags
        return self.patch

    def line(self, n, raw):
        body, comment = _strip_comment(raw)
        stripped = body.strip()
        col0 = len(body) - len(body.lstrip()) + 1
        if not stripped:
            if comment and self.section == "case" and not self.case.assignments:
                self.case.doc.append(comment)
            return
        bad = _CONTROL.search(body) or re.search(r"[^\x00-\x7f]", body)
        if bad and self.section != "skip":
            ch = bad.group()
            shown = f"'{ch}' " if ch.isprintable() else ""
            self.err(n, bad.start() + 1, f"unexpected character {shown}(U+{ord(ch):04X}): "
                     "outside comments a patch is ASCII (names are letters, digits and _)")
            return
        if stripped.startswith("["):
            self.header(n, stripped, col0)
        elif self.section is None:
            self.err(n, col0, f"expected a section header ({_SECTIONS}) before this line")
        elif self.section == "skip":
            return
        elif self.section == "elements":
            self.element(n, body, comment, col0)
        elif self.section == "equations":
            eq = _parse_equation(body, n, self.path, comment, self.err)
            if eq is not None:
                self.patch.equations.append(eq)
        else:
            self.assignment(n, body, comment)

    def header(self, n, stripped, col0):
        patch = self.patch
        m = re.match(r"^\[\s*([A-Za-z]+)(?:\s+(\S+))?\s*\]$", stripped)
        if not m:
            self.err(n, col0, f"expected a section header such as [elements] or "
                              f"[case NAME], found '{stripped}'")
            self.section = "skip"
            return
        kind, arg = m.group(1).lower(), m.group(2)
        if kind in ("machine", "parameters", "elements", "equations") and arg is None:
            self.section, self.case = kind, None
        elif kind == "case" and arg:
            if not CASE_RE.match(arg):
                self.err(n, col0, f"case name '{arg}': expected letters, digits, - _ . +")
            if arg in patch.cases:
                self.err(n, col0, f"case '{arg}' defined twice (first at line "
                                  f"{patch.cases[arg].loc.line})")
            self.case = Case(arg, Loc(self.path, n, col0))
            patch.cases.setdefault(arg, self.case)
            self.section = "case"
        else:
            self.err(n, col0, f"unknown section '{stripped}' (expected {_SECTIONS})")
            self.section = "skip"

    def element(self, n, body, comment, col0):
        el = _parse_element(body, n, self.path, comment, self.err)
        if el is None:
            return
        if el.id in self.seen_ids:
            self.err(n, col0, f"element {el.id} declared twice (first at line "
                              f"{self.seen_ids[el.id]})")
        else:
            self.seen_ids[el.id] = n
            self.patch.elements.append(el)

    def assignment(self, n, body, comment):
        section, patch = self.section, self.patch
        a = _parse_assignment(body, n, self.path, comment, self.err, section)
        if a is None:
            return
        if section == "machine":
            if settings.setting(a.name) is None:
                self.err(n, a.loc.col, f"unknown machine setting '{a.name}' (expected one of "
                                       f"{settings.names()})")
                return
            patch.machine.append(a)
        elif section == "parameters":
            if a.name in self.seen_names:
                self.err(n, a.loc.col, f"parameter '{a.name}' defined twice (first at line "
                                       f"{self.seen_names[a.name]})")
                return
            self.seen_names[a.name] = n
            patch.parameters.append(a)
        else:
            if self.case.get(a.name) is not None:
                self.err(n, a.loc.col, f"'{a.name}' set twice in case '{self.case.name}'")
                return
            self.case.assignments.append(a)


def _check_names(patch: Patch, err) -> None:
    """Names that must be one thing: parameters vs element ids, a case's names."""
    for a in patch.parameters:
        if patch.element(a.name) is not None:
            err(a.loc.line, a.loc.col, f"parameter '{a.name}' has the name of element "
                                       f"{a.name}: rename the parameter")
    for case in patch.cases.values():
        for a in case.assignments:
            kind = patch.name_kind(a.name)
            if kind not in (PARAMETER, MACHINE, POT):
                err(a.loc.line, a.loc.col, f"case '{case.name}' sets '{a.name}', which is not a "
                                           "parameter, a machine setting or a pot id")
            elif kind == MACHINE and not settings.setting(a.name).per_case:
                err(a.loc.line, a.loc.col, f"case '{case.name}' cannot set '{a.name}' (it "
                                           "belongs in [machine])")
    dc = patch.machine_setting("default_case")
    if dc is not None and dc.text not in patch.cases:
        err(dc.loc.line, dc.value_col, f"default_case '{dc.text}' is not a case of this patch "
                                       f"(cases: {', '.join(patch.cases) or 'none'})")


def _parse_assignment(body, n, path, comment, err, section):
    """``name = value`` of [machine], [parameters] or a case; None after an error.

    A parameter may not take the name of a machine setting or a constant (it would
    shadow it: ``until = 7`` would leave --until without effect, ``pi = 3`` would be
    ignored). A machine setting written as a list or a case name keeps its text.
    """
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
    s = settings.setting(name)
    if section == "parameters":
        if s is not None:
            err(n, col, f"parameter '{name}' has the name of a machine setting: write it "
                        "under [machine], or rename the parameter")
            return None
        if name in CONSTANTS:
            err(n, col, f"parameter '{name}' would hide the constant {name} = "
                        f"{CONSTANTS[name]:.6g}: rename the parameter")
            return None
    elif s is not None and s.form != settings.NUMBER:
        return Assignment(name, None, rhs.strip(), Loc(path, n, col), vcol + lead, comment)
    try:
        expr = parse_expr(rhs)
    except ExprError as exc:
        err(n, vcol + exc.col, str(exc))
        return None
    return Assignment(name, expr, rhs.strip(), Loc(path, n, col), vcol + lead, comment)


_DERIV_RE = re.compile(r"^\s*d\(\s*([A-Za-z_][A-Za-z0-9_]*)\s*\)\s*/\s*dt\s*$")


def equation_target(lhs: str):
    """(name, is a derivative) of an equation's left-hand side ``d(NAME)/dt`` or ``NAME``,
    or None: the one rule of a patch's [equations] and a problem file's."""
    m = _DERIV_RE.match(lhs)
    if m:
        return m.group(1), True
    if NAME_RE.match(lhs.strip()):
        return lhs.strip(), False
    return None


def _parse_equation(body, n, path, comment, err):
    lhs, eq, rhs = body.partition("=")
    col = len(lhs) - len(lhs.lstrip()) + 1
    if not eq:
        err(n, col, f"expected 'd(NAME)/dt = expression' or 'NAME = expression', found "
                    f"'{body.strip()}'")
        return None
    lhs_of = equation_target(lhs)
    if lhs_of is None:
        err(n, col, f"expected d(NAME)/dt or NAME before '=', found '{lhs.strip()}'")
        return None
    target, deriv = lhs_of
    vcol = len(body) - len(rhs) + 1
    try:
        expr = parse_expr(rhs)
    except ExprError as exc:
        err(n, vcol + exc.col, str(exc))
        return None
    lead = len(rhs) - len(rhs.lstrip())
    return Equation(target, deriv, expr, rhs.strip(), Loc(path, n, col), vcol + lead, comment)



def split_fields(rest: str, col: int) -> list:
    """The ``key=value`` parts of a line's text after its keyword, each with its column
    (``rest`` starts at column ``col``); the one splitting rule of patches and problems."""
    text = rest.strip()
    pos = col + len(rest) - len(rest.lstrip())
    parts, last = [], 0
    for m in _FIELD_SPLIT.finditer(text):
        parts.append((text[last:m.start()], pos + last))
        last = m.end()
    parts.append((text[last:], pos + last))
    return parts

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
        for part, pcol in split_fields(rest, rest_col):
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
    _warn_repeated_sources(eid, fields, n, err)
    for spec in kind.fields:
        if spec.required and spec.name not in fields and ok:
            err(n, col_kw, f"{eid}: '{spec.name}' is not connected (syntax: {kind.syntax})")
            ok = False
    if not ok:
        return None
    return ElementDecl(eid, kw, fields, Loc(path, n, col_id), cols, comment)


def _warn_repeated_sources(eid, fields, n, err) -> None:
    """``in=P003, P003`` wires one output to two inputs: its gains add up. Legal (a gain
    of 2 from two gain-1 inputs), but more often a slip, so it is said."""
    for key, v in fields.items():
        if not (isinstance(v, tuple) and v and isinstance(v[0], Conn)):
            continue
        first: dict = {}
        for c in v:
            if c.src in first:
                same = [x for x in v if x.src == c.src]
                err(n, c.col, f"{eid} {key}: {c.src} is listed {len(same)} times, so its "
                              f"gains add up ({' + '.join(f'{x.gain:g}' for x in same)}); "
                              "write it once if that was not meant", "warning")
                break
            first[c.src] = c
