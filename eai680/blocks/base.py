"""The conventions of the machine, and the typed values of an element's fields.

A kind (kind.Element) declares its fields as a tuple of FieldSpec; the parser turns
the text of each field into the typed values below (Conn, Label, LogicRef, Expr) with
``parse_field``; nothing is evaluated until compile time.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from ..expr import Expr, ExprError, parse_expr

# --- conventions, named once -------------------------------------------------
#: Summers and integrators invert: out = -(sum of gain_i * x_i).
INVERTING = -1.0
#: An integrator in IC mode outputs minus its IC input.
IC_SIGN = -1.0
#: Multipliers give out = -x*y in machine units (EAI quarter-square convention).
MULTIPLIER_SIGN = -1.0
#: Reference sources written in a patch as inputs: "+1" and "-1" machine units.
REFERENCES = {"+1": 1.0, "-1": -1.0, "+REF": 1.0, "-REF": -1.0}

ID_RE = re.compile(r"^[A-Z][A-Z0-9_]*$")


@dataclass(frozen=True)
class Conn:
    """One input wire: the source (an element id or a reference) and the input gain."""

    src: str
    gain: float
    col: int  # 1-based column of the source text in the line

    @property
    def is_reference(self) -> bool:
        return self.src in REFERENCES


@dataclass(frozen=True)
class LogicRef:
    """A logic signal from a comparator, optionally negated (``!C34``)."""

    src: str
    negate: bool
    col: int


@dataclass(frozen=True)
class Label:
    """A computer variable bound to an output, e.g. ``[-Ydot_c/10]``.

    ``name`` is None when the text is not of the linear form [±name/scale]
    (such labels describe the output but give no problem-unit trace column).
    """

    text: str
    name: str | None
    sign: float
    scale: Expr | None
    col: int


@dataclass(frozen=True)
class ExprField:
    expr: Expr
    col: int


@dataclass(frozen=True)
class Points:
    """Breakpoints (x, y) of a diode function generator, in MU, as expressions."""

    pts: tuple
    col: int


@dataclass(frozen=True)
class Choice:
    value: str
    col: int


@dataclass(frozen=True)
class FieldSpec:
    name: str
    type: str                 # src | srclist | ref | expr | icin | logic | label | points | choice
    required: bool = False
    doc: str = ""
    choices: tuple = ()


def field_names(fields) -> frozenset:
    """Every name the expressions among an element's field values read (its numbers, its
    breakpoints, its label's scale): what its compiled numbers may depend on, besides the
    setting its id is given (a case, --set) and the machine settings."""
    out = set()
    for v in fields.values():
        if isinstance(v, ExprField):
            out |= v.expr.names
        elif isinstance(v, Label) and v.scale is not None:
            out |= v.scale.names
        elif isinstance(v, Points):
            for x, y in v.pts:
                out |= x.names | y.names
    return frozenset(out)


#: The label field every kind with an analog output takes.
LABEL = FieldSpec("label", "label", doc="computer variable, e.g. [-Ydot_c/10]")


@dataclass
class FieldParseError(Exception):
    message: str
    col: int  # 1-based


_LABEL_RE = re.compile(r"^\[\s*([+-]?)\s*([A-Za-z_][A-Za-z0-9_]*)\s*/\s*([^\]]+?)\s*\]$")
_SRC_RE = re.compile(r"^(?:[A-Z][A-Z0-9_]*|[+-]1|[+-]REF)$")


def _split_list(text: str, col: int):
    """Split 'a, b:10' into (item, col) pairs; col is 1-based."""
    out, start = [], 0
    for i, ch in enumerate(text + ","):
        if ch == ",":
            item = text[start:i]
            stripped = item.strip()
            lead = len(item) - len(item.lstrip())
            out.append((stripped, col + start + lead))
            start = i + 1
    return out


def parse_conn(text: str, col: int, gains: bool = True) -> Conn:
    src, sep, gain = text.partition(":")
    src = src.strip()
    if not src:
        raise FieldParseError("expected a source (an element id such as A012, or +1 / -1)", col)
    if not _SRC_RE.match(src):
        raise FieldParseError(f"expected a source (an element id such as A012, or +1 / -1), "
                              f"found '{src}'", col)
    g = 1.0
    if sep:
        if not gains:
            raise FieldParseError(f"'{text}': this input takes no gain", col)
        try:
            g = float(gain)
        except ValueError:
            raise FieldParseError(f"expected an input gain after ':' (1 or 10), found "
                                  f"'{gain.strip()}'", col + len(src) + 1) from None
    return Conn(src, g, col)


def parse_field(spec: FieldSpec, text: str, col: int):
    """Turn the text of one field into its typed value; raise FieldParseError."""
    t = spec.type
    if t == "src":
        items = _split_list(text, col)
        if len(items) != 1:
            raise FieldParseError(f"'{spec.name}' takes one source, found {len(items)} "
                                  "(two outputs on one input would short them together)", col)
        return parse_conn(*items[0], gains=False)
    if t == "ref":
        items = _split_list(text, col)
        if len(items) != 1:
            raise FieldParseError(f"'{spec.name}' takes one element id", col)
        return parse_conn(*items[0])
    if t == "srclist":
        items = _split_list(text, col)
        conns = []
        for item, c in items:
            if not item:
                raise FieldParseError("empty entry in the input list (a stray comma?)", c)
            conns.append(parse_conn(item, c))
        return tuple(conns)
    if t == "icin":
        s = text.strip()
        if _SRC_RE.match(s) and not s.lstrip("+-").isdigit():
            return parse_conn(s, col, gains=False)
        t = "expr"
    if t == "expr":
        try:
            return ExprField(parse_expr(text), col)
        except ExprError as exc:
            raise FieldParseError(str(exc), col + exc.col) from None
    if t == "logic":
        s = text.strip()
        neg = s.startswith("!")
        name = s[1:].strip() if neg else s
        if not ID_RE.match(name or "?"):
            raise FieldParseError(f"expected a comparator id such as C34 or !C34, found '{s}'", col)
        return LogicRef(name, neg, col)
    if t == "label":
        s = text.strip()
        if not (s.startswith("[") and s.endswith("]")):
            raise FieldParseError(f"expected a computer variable in brackets such as "
                                  f"[-Ydot_c/10], found '{s}'", col)
        m = _LABEL_RE.match(s)
        if not m:
            return Label(s, None, 1.0, None, col)
        sign, name, scale = m.groups()
        try:
            scale_expr = parse_expr(scale)
        except ExprError as exc:  # [x/(s_x] is a mistyped scale, not a description
            at = col + len(text) - len(text.lstrip()) + m.start(3) + exc.col
            raise FieldParseError(f"label {s}: the scale '{scale}' is not an expression "
                                  f"({exc})", at) from None
        if scale_expr.calls_function:
            # a function in the scale (e.g. [P_L/sqrt(s_PL)]) marks a nonlinear variable:
            # it describes the output but cannot be unscaled by one factor; parentheses
            # that only group ([Y_c/(2*s_X)]) are a scale like any other
            return Label(s, None, 1.0, None, col)
        return Label(s, name, -1.0 if sign == "-" else 1.0, scale_expr, col)
    if t == "points":
        pts = []
        for item, c in _split_list(text, col):
            xs, sep, ys = item.partition(":")
            if not sep:
                raise FieldParseError(f"expected a breakpoint x:y, found '{item}'", c)
            try:
                pts.append((parse_expr(xs), parse_expr(ys)))
            except ExprError as exc:
                raise FieldParseError(f"breakpoint '{item}': {exc}", c) from None
        if len(pts) < 2:
            raise FieldParseError("a function generator needs at least 2 breakpoints", col)
        return Points(tuple(pts), col)
    if t == "choice":
        s = text.strip()
        if s not in spec.choices:
            raise FieldParseError(f"expected one of {', '.join(spec.choices)} for "
                                  f"'{spec.name}', found '{s}'", col)
        return Choice(s, col)
    raise AssertionError(f"unknown field type {t}")  # a programming error in a block
