"""The potentiometer assignment sheet, the amplifier sheet, and checking a prepared sheet.

One row per pot: id, the grouping it stands for (as written, and with the scale
parameters s_* replaced by their numbers, as Appendix C writes it), the value k, the
setting to 4 decimals, the gain of each input it feeds, where its input comes from and
its output goes, and flags. The value is the compiled model's (compile evaluates the
grouping and rounds it to pot_resolution: one home, so the sheet shows what a run
uses). A patch that does not compile is refused with its errors, except for pots set
outside 0..1: those are the row a person needs to see, so they are shown, flagged
``impossible``, with the setting the compiler refuses (the pot kind's ``setting``).

The amplifier sheet needs the compiled model: static values at IC (circuit.Circuit) and,
optionally, the expected maximum of each amplifier from a run.
"""
from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass, field

from ..blocks import KINDS
from ..blocks.base import ExprField, Label
from ..errors import PatchErrors, UsageError
from ..expr import parse_expr
from .circuit import Circuit
from .compile import build_model
from .files import finite_number, read_text
from .patchfile import Patch
from .resolve import resolve

SETTING_DECIMALS = 4          # the 680's pot dials read 4 decimals (docs/EAI680.md)
MAX_SHEET_BYTES = 2_000_000   # a prepared pot sheet is a few kilobytes
VERIFY_TOL = 1e-4             # a sheet setting further than one dial step from the patch is wrong
_FLOAT_SLACK = 1e-9           # so 0.9232 vs 0.9231 (one step) is not lost to binary rounding
POT_COLUMNS = ("pot", "stands_for", "scaled", "value", "setting", "gain", "input", "output",
               "flags")
AMP_COLUMNS = ("amplifier", "kind", "output", "scaled", "inputs", "expected_max_MU",
               "static_MU", "static_input_MU_per_s", "flags")
SCALE_PREFIX = "s_"           # parameters named s_* are magnitude scales of computer variables
_NAME_RE = re.compile(r"(?<![A-Za-z0-9_.])([A-Za-z_][A-Za-z0-9_]*)")


@dataclass
class PotRow:
    id: str
    stands_for: str
    scaled: str
    value: float            # the setting a run uses (an impossible pot: its grouping)
    gains: list             # one per consumer: "10", "1", "fb", "ic"
    input: str
    outputs: list           # "A020.in", "A012.fb", ...
    flags: list
    line: int

    @property
    def setting(self) -> str:
        return f"{self.value:.{SETTING_DECIMALS}f}"

    def cells(self) -> list:
        return [self.id, self.stands_for, self.scaled, f"{self.value:.6g}", self.setting,
                "; ".join(self.gains) or "-", self.input, "; ".join(self.outputs) or "-",
                "; ".join(self.flags)]


@dataclass
class AmpRow:
    id: str
    kind: str
    output: str
    scaled: str
    inputs: str
    expected_max: float | None
    static: float | None
    static_input: float | None
    flags: list = field(default_factory=list)

    def cells(self) -> list:
        def num(v):
            return "" if v is None else f"{v + 0.0:.4f}"
        return [self.id, self.kind, self.output, self.scaled, self.inputs,
                num(self.expected_max), num(self.static), num(self.static_input),
                "; ".join(self.flags)]


def substitute_scales(text: str, params: dict) -> str:
    """``s_Q*2*beta_e/(s_PL*B_s*10*V_o)`` -> ``4*2*beta_e/(600*B_s*10*V_o)``."""
    def rep(m):
        name = m.group(1)
        if name.startswith(SCALE_PREFIX) and name in params:
            return f"{params[name]:g}"
        return name
    return _NAME_RE.sub(rep, text)


def consumers(patch: Patch) -> dict:
    """Source id -> [(consumer id, port, gain text)], from the patch's wire list.

    The gain is the input's gain for summer, integrator and high-gain inputs, "fb" for a
    feedback path, "ic" for an integrator's IC input, "logic" for comparator logic, else 1.
    """
    out: dict = {}
    for w in patch.wires():
        gain = "logic" if w.logic else {"fb": "fb", "ic": "ic"}.get(w.port, f"{w.gain:g}")
        out.setdefault(w.src, []).append((w.dst, w.port, gain))
    return out


def _pot_values(patch, case, overrides, values) -> dict:
    """{pot id: the setting a run uses}.

    Raises the patch's PatchErrors unless its only errors are pots outside 0..1; those
    pots are then held at their nearer end stop to compile the rest, and their value
    is the one the compiler refused (the kind's ``setting``)."""
    pots = [d for d in patch.elements if KINDS[d.kind].on_pot_sheet]
    try:
        model = build_model(patch, case, overrides)
        return {d.id: model.elements[d.id].k for d in pots}
    except PatchErrors as exc:
        original = exc
    at_k = {(d.loc.line, d.field_cols["k"]): d for d in pots}
    bad = {}
    for err in original.errors:
        d = at_k.get((err.line, err.col))
        k = KINDS[d.kind].setting(d, values)[0] if d is not None else None
        if k is None or KINDS[d.kind].flag(k) != "impossible":
            raise original
        bad[d.id] = k
    stops = dict(overrides or {})
    stops.update({pid: parse_expr("1" if k > 1 else "0") for pid, k in bad.items()})
    try:
        model = build_model(patch, case, stops)
    except PatchErrors:
        raise original from None
    out = {d.id: model.elements[d.id].k for d in pots}
    out.update(bad)
    return out


def pot_sheet(patch: Patch, case: str | None = None, overrides: dict | None = None):
    """(rows, Values): the pot assignment sheet of one case (see the module docstring)."""
    values, _ = resolve(patch, case, overrides)
    settings = _pot_values(patch, case, overrides, values)
    wires = consumers(patch)
    rows = []
    for d in patch.elements:
        kind = KINDS[d.kind]
        if not kind.on_pot_sheet:
            continue
        k = settings[d.id]
        text = d.fields["k"].expr.text
        scaled = substitute_scales(text, values.params)
        if d.id in values.set_pots:
            text = f"{k:.6g} (set by {values.set_pot_src[d.id]}; the patch says {text})"
            scaled = f"{k:.6g}"
        feeds = wires.get(d.id, [])
        outputs = [f"{who}.{port}" + (" (feedback)" if port == "fb" else "")
                   for who, port, _ in feeds]
        flags = []
        if kind.flag(k):
            flags.append(kind.flag(k))
        if not feeds:
            flags.append("unused")
        if "inferred" in d.comment.lower():
            flags.append("inferred")
        rows.append(PotRow(d.id, text, scaled, k, [g for _, _, g in feeds],
                           d.fields["in"].src, outputs, flags, d.loc.line))
    rows.sort(key=lambda r: r.id)
    return rows, values


def _inputs_text(decl, wires) -> str:
    """The wires into an amplifier as written: ``P021:10, P022, fb=P012``.

    ``wires`` are its analog wires from the patch's one wire list (Patch.wires()), given
    port by port in the order of the patch line, with its IC and limiter values (``ic=0.5``,
    ``max=0.8``) where they stand; a list port shows each gain other than 1, a one-wire
    port its source alone (``in``) or ``port=source``.
    """
    into: dict = {}
    for w in wires:
        into.setdefault(w.port, []).append(w)
    parts = []
    for port, v in decl.fields.items():
        if port in into:
            if isinstance(v, tuple):
                parts.append(", ".join(w.src + ("" if w.gain == 1 else f":{w.gain:g}")
                                       for w in into[port]))
            else:
                src = into[port][0].src
                parts.append(src if port == "in" else f"{port}={src}")
        elif isinstance(v, ExprField) and port != "rate":
            parts.append(f"{port}={v.expr.text}")
    return ", ".join(parts)


def amplifier_sheet(model, peaks: dict | None = None):
    """Rows of the amplifier sheet of a compiled model; ``peaks`` ({amplifier id: the
    largest |output| of a run, MU}) gives the expected maxima."""
    circ = Circuit(model)
    y = circ.settle(model.x0)
    rawdot = model.D @ y
    thr = model.values.machine["overload"]
    params = model.values.params
    into: dict = {}
    for w in model.patch.wires():
        if not w.logic:
            into.setdefault(w.dst, []).append(w)
    rows = []
    for el in model.elements.values():
        if not el.kind.amplifier:
            continue
        d = el.decl
        lab = d.fields.get("label")
        out = lab.text if isinstance(lab, Label) else ""
        peak = peaks.get(el.id) if peaks is not None else None
        static_in = None
        if el.state is not None:
            static_in = float(rawdot[el.state])
        flags = []
        if peak is not None and peak > thr:
            flags.append(f"overload (> {thr:g} MU)")
        if abs(y[el.sig]) > thr:
            flags.append("overloaded at IC")
        if "inferred" in d.comment.lower():
            flags.append("inferred")
        rows.append(AmpRow(el.id, d.kind, out, substitute_scales(out, params),
                           _inputs_text(d, into.get(el.id, [])), peak, float(y[el.sig]), static_in, flags))
    return rows


# ------------------------------------------------------------------ formatting
def format_table(columns, rows, fmt: str) -> str:
    """Rows of cells as aligned text, CSV or a Markdown table."""
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(columns)
        w.writerows(rows)
        return buf.getvalue()
    if fmt == "md":
        def esc(c):
            return str(c).replace("|", "\\|")
        lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
        lines += ["| " + " | ".join(esc(c) for c in r) + " |" for r in rows]
        return "\n".join(lines) + "\n"
    widths = [max(len(str(c)) for c in col) for col in zip(columns, *rows)]
    lines = []
    for r in [list(columns)] + [list(r) for r in rows]:
        lines.append("  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip())
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ verify
@dataclass
class SheetEntry:
    pot: str
    setting: float | None
    line: int


_POT_KEYS = ("pot", "id")
_SETTING_KEYS = ("setting", "k")


def read_sheet(path: str) -> list:
    """Read a prepared pot sheet (CSV with a header row); raise UsageError with the line.

    The pot id column is ``pot`` (or ``id``), the setting column ``setting`` (or ``k``);
    other columns are ignored, as are blank lines and lines starting with '#'. A blank
    setting is kept as None (reported as missing, not as unreadable).
    """
    text = read_text(path, MAX_SHEET_BYTES, "a CSV sheet", encoding="utf-8-sig")
    reader = csv.reader(io.StringIO(text))
    header, hline = None, 0
    entries = []
    try:
        for row in reader:
            line = reader.line_num
            if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
                continue
            if header is None:
                header, hline = [c.strip().lower() for c in row], line
                pc = next((header.index(k) for k in _POT_KEYS if k in header), None)
                sc = next((header.index(k) for k in _SETTING_KEYS if k in header), None)
                if pc is None or sc is None:
                    raise UsageError(f"{path}:{line}: expected a header row with a 'pot' (or "
                                     f"'id') column and a 'setting' (or 'k') column, found "
                                     f"{','.join(row)!r}")
                continue
            if len(row) <= max(pc, sc):
                raise UsageError(f"{path}:{line}: expected at least {max(pc, sc) + 1} columns "
                                 f"(as the header on line {hline}), found {len(row)}")
            pot, s = row[pc].strip(), row[sc].strip()
            if not pot:
                raise UsageError(f"{path}:{line}: empty pot id")
            if not s:
                entries.append(SheetEntry(pot, None, line))
                continue
            v = finite_number(s)
            if v is None:
                raise UsageError(f"{path}:{line}: pot {pot}: expected a setting such as "
                                 f"0.9231, found {s!r}")
            entries.append(SheetEntry(pot, v, line))
    except csv.Error as exc:
        raise UsageError(f"{path}:{reader.line_num}: not readable as CSV: {exc}") from None
    if header is None:
        raise UsageError(f"{path}:1: empty sheet: expected a header row with 'pot' and "
                         "'setting' columns")
    return entries


def verify_sheet(patch: Patch, entries: list, case: str | None = None,
                 overrides: dict | None = None, sheet_path: str = "<sheet>") -> list:
    """Mismatches between a prepared sheet and the patch, as (pot id, message), by pot id."""
    rows, _ = pot_sheet(patch, case, overrides)
    want = {r.id: r for r in rows}
    found: dict = {}
    out = []
    for e in entries:
        where = f"{sheet_path}:{e.line}"
        if e.pot in found:
            out.append((e.pot, f"{where}: {e.pot} listed twice (first on line "
                               f"{found[e.pot].line})"))
            continue
        found[e.pot] = e
        r = want.get(e.pot)
        if r is None:
            what = patch.element(e.pot)
            why = f"a {what.kind}, not a pot" if what is not None else "not an element"
            out.append((e.pot, f"{where}: {e.pot} is on the sheet but is {why} of {patch.path}"))
            continue
        if e.setting is None:
            out.append((e.pot, f"{where}: {e.pot}: no setting given (patch: {r.setting})"))
            continue
        if not 0.0 <= e.setting <= 1.0:
            out.append((e.pot, f"{where}: {e.pot}: setting {e.setting:g} is outside 0..1, "
                               "a pot cannot be set there"))
        if abs(e.setting - r.value) > VERIFY_TOL + _FLOAT_SLACK:
            out.append((e.pot, f"{where}: {e.pot}: sheet {e.setting:.{SETTING_DECIMALS}f}, "
                               f"patch {r.value:.{SETTING_DECIMALS}f} (differs by "
                               f"{abs(e.setting - r.value):.4g})"))
    for r in rows:
        if r.id not in found:
            out.append((r.id, f"{patch.path}:{r.line}: {r.id} is in the patch (setting "
                              f"{r.setting or '?'}) but missing from the sheet"))
    out.sort(key=lambda m: m[0])
    return out
