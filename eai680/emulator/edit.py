"""Editing patch files in place, and the semantic difference of two patches.

``set_values`` changes parameters, pot settings, machine settings or case assignments
by replacing only the value text on its line: comments, order and alignment stay as
they were (a trailing comment keeps its column when the new value fits). The edited
text is re-parsed and every case compiled before anything is written; an edit that
leaves an error the file did not have is refused and the file is not touched. The
read-modify-write happens under an exclusive lock (fcntl.flock on a lock file next to
the patch) and the write is atomic (a temporary file in the same folder, then
os.replace), so concurrent edits serialise and none is lost.

``semantic_diff`` compares two parsed patches by meaning: expressions by their syntax
tree with numbers as floats (``0.20`` is ``0.2``), input lists as sets of (source,
gain); comments, whitespace and the order of lines are no difference.
"""
from __future__ import annotations

import ast
import fcntl
import os
import re
from contextlib import contextmanager
from dataclasses import dataclass

from ..blocks import KINDS
from ..blocks.base import Choice, Conn, ExprField, Label, LogicRef, Points
from ..errors import Diagnostic, PatchErrors, UsageError
from .compile import build_model
from ..expr import Expr, ExprError, parse_expr
from . import settings
from .files import atomic_write, check_replaceable, remove_stale_temporaries
from .patchfile import (_FIELD_SPLIT, ELEMENT, MACHINE, NAME_RE, PARAMETER, POT, Patch,
                        parse_text, read_text, split_lines)
from .resolve import configurations

LOCK_PREFIX, LOCK_SUFFIX = ".", ".lock"   # lock file: .NAME.patch.lock beside the patch
_HEADER_RE = re.compile(r"^\s*\[")


@dataclass
class Change:
    name: str
    where: str        # "[parameters]", "[case NAME]", "[machine]", "element P021 k"
    line: int         # 1-based line in the edited file
    old: str | None   # None: a new line was added
    new: str
    kept_by: tuple = ()  # cases that set the name themselves (a base edit does not reach them)

    def __str__(self) -> str:
        if self.old is None:
            return f"{self.line}: {self.name} = {self.new} (added to {self.where})"
        if self.old == self.new:
            return f"{self.line}: {self.name} = {self.new} (unchanged, {self.where})"
        return f"{self.line}: {self.name}: {self.old} -> {self.new} ({self.where})"


# ------------------------------------------------------------------ locking
def lock_path(path: str) -> str:
    real = os.path.realpath(path)
    d, base = os.path.split(real)
    return os.path.join(d, f"{LOCK_PREFIX}{base}{LOCK_SUFFIX}")


@contextmanager
def patch_lock(path: str):
    """Hold an exclusive lock for ``path``; the lock file is removed on release.

    A waiter that wakes on a lock file already removed (or replaced) retries, so
    removing it is safe: at most one process ever holds the lock file at the path.
    """
    lp = lock_path(path)
    while True:
        try:
            fd = os.open(lp, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise UsageError(f"{path}: cannot create the lock file {lp}: {exc.strerror}") from None
        fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            same = os.stat(lp).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        yield
    finally:
        try:
            os.unlink(lp)
        except OSError:
            pass      # gone already, or a folder we may not write in: the lock still ends
        os.close(fd)


def parse_items(items) -> list:
    """``["m=0.1", "P021=0.5"]`` -> [(name, value text)]; a bad item is a UsageError."""
    out, seen = [], set()
    for item in items:
        name, eq, value = str(item).partition("=")
        name, value = name.strip(), value.strip()
        if not eq or not NAME_RE.match(name):
            raise UsageError(f"{item!r}: expected NAME=VALUE (a parameter, pot id or machine "
                             "setting, e.g. m=0.13 or P021=0.5)")
        if name in seen:
            raise UsageError(f"{name} given twice in one edit")
        seen.add(name)
        out.append((name, value))
    return out


def _check_value(name: str, value: str) -> None:
    if not value:
        raise UsageError(f"{name}=: expected a value")
    if any(c in value for c in "#\n\r"):
        raise UsageError(f"{name}={value}: a value cannot contain '#' or a line break")
    s = settings.setting(name)
    if s is not None and s.form != settings.NUMBER:
        return
    try:
        parse_expr(value)
    except ExprError as exc:
        raise UsageError(f"{name}={value}: {exc}") from None


def _split_end(raw: str):
    """(line text, line ending)."""
    body = raw.rstrip("\r\n")
    return body, raw[len(body):]


def _replace_span(raw: str, start: int, end: int, new: str) -> str:
    """Replace raw[start:end] with ``new``; the next token keeps its column if it can."""
    body, nl = _split_end(raw)
    after = body[end:]
    gap = after[:len(after) - len(after.lstrip(" \t"))]
    rest = after[len(gap):]
    if rest and gap and "\t" not in gap:
        col = end + len(gap)
        gap = " " * max(1, col - (start + len(new)))
    return body[:start] + new + gap + rest + nl


def _value_span_assignment(lines, a, what):
    body, _ = _split_end(lines[a.loc.line - 1])
    s = a.value_col - 1
    e = s + len(a.text)
    if body[s:e] != a.text:
        raise UsageError(f"{a.loc.path}:{a.loc.line}: cannot locate the value of {what}")
    return s, e


def _setting(d):
    """(field name, value text) of the setting of element ``d`` (a pot's k=)."""
    name = KINDS[d.kind].setting_field
    return name, d.fields[name].expr.text


def _value_span_setting(lines, d):
    body, _ = _split_end(lines[d.loc.line - 1])
    i = body.find("#")
    code = body if i < 0 else body[:i]
    name, text = _setting(d)
    s = d.field_cols[name] - 1
    m = _FIELD_SPLIT.search(code, s)
    e = m.start() if m else len(code.rstrip())
    if code[s:e] != text:
        raise UsageError(f"{d.loc.path}:{d.loc.line}: cannot locate the {name}= value of {d.id}")
    return s, e


def _new_assignment_line(lines, siblings, name, value, nl):
    """A ``name = value`` line laid out like its section's lines (aligned '=' or not)."""
    shapes = []
    for sib in siblings:
        body, _ = _split_end(lines[sib.loc.line - 1])
        eq = body.index("=", sib.loc.col - 1 + len(sib.name))
        shapes.append((body[:sib.loc.col - 1], eq, body[eq:sib.value_col - 1],
                       eq - (sib.loc.col - 1 + len(sib.name))))
    if not shapes or all(gap == 1 for *_, gap in shapes):
        lead = shapes[0][0] if shapes else ""
        return f"{lead}{name} = {value}{nl}"
    cols = [eq for _, eq, _, _ in shapes]
    eq = max(set(cols), key=cols.count)          # the column most lines align '=' on
    lead, _, sep, _ = next(s for s in shapes if s[1] == eq)
    width = eq - len(lead)
    pad = name.ljust(width) if len(name) < width else name + " "
    return f"{lead}{pad}{sep}{value}{nl}"


def _after_comments(lines, i: int) -> int:
    """Index of the first line from ``i`` on that is not a comment-only line."""
    while i < len(lines) and lines[i].strip().startswith("#"):
        i += 1
    return i


def _newline(lines) -> str:
    for raw in lines:
        _, nl = _split_end(raw)
        if nl:
            return nl
    return "\n"


def plan_edits(text: str, path: str, items: list, case: str | None = None):
    """(new text, [Change]) for ``items`` [(name, value)]; raises UsageError if not possible."""
    bom = "\ufeff" if text.startswith("\ufeff") else ""   # kept as it was
    text = text[len(bom):]
    patch = parse_text(text, path)
    lines = split_lines(text, keepends=True)
    nl = _newline(lines)
    replace: dict = {}     # line index -> (start, end, new)
    inserts: list = []     # (index to insert before, text, Change)
    changes: list = []
    if case is not None and case not in patch.cases:
        raise UsageError(f"{path}: no case '{case}' (cases: {', '.join(patch.cases) or 'none'})")
    for name, value in items:
        _check_value(name, value)
        kind = patch.name_kind(name)
        if kind not in (PARAMETER, POT, MACHINE):
            raise UsageError(_not_settable(patch, name))
        if case is not None:
            c = patch.cases[case]
            a = c.get(name)
            where = f"[case {case}]"
            if a is not None:
                s, e = _value_span_assignment(lines, a, name)
                replace[a.loc.line - 1] = (s, e, value)
                changes.append(Change(name, where, a.loc.line, a.text, value))
            else:
                sib = c.assignments[-1] if c.assignments else None
                at = sib.loc.line if sib else _after_comments(lines, c.loc.line)
                inserts.append((at, _new_assignment_line(lines, c.assignments, name, value, nl),
                                Change(name, where, at + 1, None, value)))
            continue
        if kind == PARAMETER:
            a = patch.parameter(name)
            s, e = _value_span_assignment(lines, a, name)
            replace[a.loc.line - 1] = (s, e, value)
            changes.append(Change(name, "[parameters]", a.loc.line, a.text, value))
        elif kind == POT:
            d = patch.element(name)
            s, e = _value_span_setting(lines, d)
            replace[d.loc.line - 1] = (s, e, value)
            field, text = _setting(d)
            changes.append(Change(name, f"element {name} {field}", d.loc.line, text, value))
        else:
            a = patch.machine_setting(name)
            if a is not None:
                s, e = _value_span_assignment(lines, a, name)
                replace[a.loc.line - 1] = (s, e, value)
                changes.append(Change(name, "[machine]", a.loc.line, a.text, value))
            elif patch.machine:
                sib = patch.machine[-1]
                at = sib.loc.line
                inserts.append((at, _new_assignment_line(lines, patch.machine, name, value, nl),
                                Change(name, "[machine]", at + 1, None, value)))
            else:
                at = next((i for i, raw in enumerate(lines) if _HEADER_RE.match(raw)), len(lines))
                block = f"[machine]{nl}{name} = {value}{nl}{nl}"
                inserts.append((at, block, Change(name, "[machine] (new section)", at + 2, None,
                                                  value)))
    for i, (s, e, value) in replace.items():
        lines[i] = _replace_span(lines[i], s, e, value)
    groups: dict = {}
    for at, new, ch in inserts:
        groups.setdefault(at, []).append((new, ch))
    sizes = {at: sum(len(split_lines(new)) for new, _ in g) for at, g in groups.items()}
    for ch in changes:
        ch.line += sum(n for at, n in sizes.items() if at < ch.line)
    for at in sorted(groups, reverse=True):
        line = at + 1 + sum(n for a2, n in sizes.items() if a2 < at)
        for new, ch in groups[at]:
            ch.line = line + (1 if new.startswith("[") else 0)
            line += len(split_lines(new))
            changes.append(ch)
        if at == len(lines) and lines and not lines[-1].endswith(("\n", "\r")):
            lines[-1] += nl
        lines[at:at] = [new for new, _ in groups[at]]
    changes.sort(key=lambda c: c.line)
    return bom + "".join(lines), changes


def _not_settable(patch: Patch, name: str) -> str:
    el = patch.element(name)
    if patch.name_kind(name) == ELEMENT:
        art = "an" if el.kind[0] in "aeiou" else "a"
        return (f"{name} is {art} {el.kind}, not a pot: only pot settings (k=) are set this way; "
                "edit connections by hand")
    return (f"{name} is not a parameter, pot or machine setting of {patch.path} (new "
            "parameters are added by hand)")


def _error_keys(text: str, path: str):
    """({key: Diagnostic}, Patch or None): the errors of a patch text over every case.

    The key is (message, text of the line), not the line number, so errors that an edit
    merely moves (a line inserted above them) are recognised as the same errors.
    """
    lines = split_lines(text.removeprefix("\ufeff"))

    def key(d):
        return d.message, lines[d.line - 1].strip() if 0 < d.line <= len(lines) else ""

    try:
        patch = parse_text(text, path)
    except PatchErrors as exc:
        return {key(d): d for d in exc.errors}, None
    keys: dict = {}
    for c in configurations(patch):
        try:
            build_model(patch, c)
        except PatchErrors as exc:
            for d in exc.errors:
                keys.setdefault(key(d), d)
        except UsageError as exc:
            d = Diagnostic(path, 1, 1, str(exc))
            keys.setdefault(key(d), d)
    return keys, patch


def overriding_cases(patch: Patch, name: str) -> list:
    """Cases that set ``name`` themselves (an edit of the base value does not reach them)."""
    return [c.name for c in patch.cases.values() if c.get(name) is not None]


def set_values(path: str, items: list, case: str | None = None, dry_run: bool = False):
    """Apply ``items`` [(name, value)] to the patch file at ``path``; return [Change].

    The file is read once; a file that is not a regular file, is read-only, has other
    hard links, or whose owner the rewrite could not keep is refused before anything
    (``files.check_replaceable``), and temporaries a killed edit left are removed first.

    Raises UsageError (file untouched) when a name cannot be set, and PatchErrors (file
    untouched) when the edit would leave an error the file did not have.
    """
    check_replaceable(path)
    with patch_lock(path):
        remove_stale_temporaries(path)
        text = read_text(path)
        new_text, changes = plan_edits(text, path, items, case)
        if new_text == text:
            new_patch = parse_text(text, path)
        else:
            before, _ = _error_keys(text, path)
            after, new_patch = _error_keys(new_text, path)
            added = [d for k, d in after.items() if k not in before]
            if added:
                raise PatchErrors(added)
            _confirm(new_patch, items, case)
            if not dry_run:
                atomic_write(path, new_text)
    if case is None:
        for ch in changes:
            ch.kept_by = tuple(overriding_cases(new_patch, ch.name))
    return changes


def _confirm(patch, items, case):
    """The re-parsed edit says exactly what was asked (a guard against a misplaced edit)."""
    for name, value in items:
        if case is not None:
            got = patch.cases[case].get(name).text
        elif patch.parameter(name) is not None:
            got = patch.parameter(name).text
        elif patch.element(name) is not None:
            got = _setting(patch.element(name))[1]
        else:
            got = patch.machine_setting(name).text
        if got != value:
            raise UsageError(f"{name}: the edit did not land as {value!r} (read back {got!r}); "
                             "file left unchanged")


# ------------------------------------------------------------------ semantic diff
def _norm(node):
    """A syntax tree as nested tuples, numbers as floats: the meaning, not the spelling."""
    if isinstance(node, Expr):
        return _norm(node.tree)
    if isinstance(node, ast.Constant):
        return ("num", float(node.value))
    if isinstance(node, ast.Name):
        return ("name", node.id)
    if isinstance(node, ast.UnaryOp):
        inner = _norm(node.operand)
        if isinstance(node.op, ast.UAdd):
            return inner
        return ("num", -inner[1]) if inner[0] == "num" else ("neg", inner)
    if isinstance(node, ast.BinOp):
        return (type(node.op).__name__, _norm(node.left), _norm(node.right))
    if isinstance(node, ast.Compare):
        return ("cmp", _norm(node.left), tuple(type(o).__name__ for o in node.ops),
                tuple(_norm(c) for c in node.comparators))
    if isinstance(node, ast.IfExp):
        return ("if", _norm(node.test), _norm(node.body), _norm(node.orelse))
    if isinstance(node, ast.Call):
        return ("call", node.func.id, tuple(_norm(a) for a in node.args))
    return ("?", ast.dump(node))


def _field_norm(v):
    if isinstance(v, tuple) and (not v or isinstance(v[0], Conn)):
        return ("ins", tuple(sorted((c.src, c.gain) for c in v)))
    if isinstance(v, Conn):
        return ("conn", v.src, v.gain)
    if isinstance(v, ExprField):
        return ("expr", _norm(v.expr))
    if isinstance(v, LogicRef):
        return ("logic", v.src, v.negate)
    if isinstance(v, Label):
        return ("label", re.sub(r"\s+", "", v.text))
    if isinstance(v, Points):
        return ("points", tuple((_norm(x), _norm(y)) for x, y in v.pts))
    if isinstance(v, Choice):
        return ("choice", v.value)
    return ("?", repr(v))


def _field_text(v):
    if isinstance(v, tuple) and (not v or isinstance(v[0], Conn)):
        return ", ".join(c.src + ("" if c.gain == 1 else f":{c.gain:g}") for c in v)
    if isinstance(v, Conn):
        return v.src + ("" if v.gain == 1 else f":{v.gain:g}")
    if isinstance(v, ExprField):
        return v.expr.text
    if isinstance(v, LogicRef):
        return ("!" if v.negate else "") + v.src
    if isinstance(v, Label):
        return v.text
    if isinstance(v, Points):
        return ", ".join(f"{x.text}:{y.text}" for x, y in v.pts)
    if isinstance(v, Choice):
        return v.value
    return repr(v)


def _assign_norm(a):
    if a.expr is None:
        return ("name", a.text)
    if a.name == "gains":
        try:
            return ("gains", tuple(_norm(parse_expr(t)) for t in a.text.split(",")))
        except ExprError:
            return ("text", a.text)
    return _norm(a.expr)


def _element_text(d):
    return " ".join([d.id, d.kind] + [f"{k}={_field_text(v)}" for k, v in d.fields.items()])


def _diff_assignments(title, la, lb, out, ref_a, ref_b):
    da, db = {a.name: a for a in la}, {a.name: a for a in lb}
    for name in sorted(set(da) | set(db)):
        a, b = da.get(name), db.get(name)
        if b is None:
            out.append(f"{title} {name}: removed (was {a.text}) [{ref_a}:{a.loc.line}]")
        elif a is None:
            out.append(f"{title} {name}: added ({b.text}) [{ref_b}:{b.loc.line}]")
        elif _assign_norm(a) != _assign_norm(b):
            out.append(f"{title} {name}: {a.text} -> {b.text} "
                       f"[{ref_a}:{a.loc.line} {ref_b}:{b.loc.line}]")


def semantic_diff(pa: Patch, pb: Patch, ref_a: str = "a", ref_b: str = "b") -> list:
    """One line per difference in meaning between two parsed patches (empty: the same)."""
    out: list = []
    _diff_assignments("machine", pa.machine, pb.machine, out, ref_a, ref_b)
    _diff_assignments("parameter", pa.parameters, pb.parameters, out, ref_a, ref_b)
    for name in sorted(set(pa.cases) | set(pb.cases)):
        ca, cb = pa.cases.get(name), pb.cases.get(name)
        if cb is None:
            out.append(f"case {name}: removed [{ref_a}:{ca.loc.line}]")
        elif ca is None:
            sets = ", ".join(f"{a.name} = {a.text}" for a in cb.assignments)
            out.append(f"case {name}: added ({sets or 'no assignments'}) [{ref_b}:{cb.loc.line}]")
        else:
            _diff_assignments(f"case {name}:", ca.assignments, cb.assignments, out, ref_a, ref_b)
    ea, eb = {e.id: e for e in pa.elements}, {e.id: e for e in pb.elements}
    for eid in sorted(set(ea) | set(eb)):
        a, b = ea.get(eid), eb.get(eid)
        if b is None:
            out.append(f"element {eid}: removed ({_element_text(a)}) [{ref_a}:{a.loc.line}]")
            continue
        if a is None:
            out.append(f"element {eid}: added ({_element_text(b)}) [{ref_b}:{b.loc.line}]")
            continue
        at = f"[{ref_a}:{a.loc.line} {ref_b}:{b.loc.line}]"
        if a.kind != b.kind:
            out.append(f"element {eid}: kind {a.kind} -> {b.kind} {at}")
        for f in sorted(set(a.fields) | set(b.fields)):
            va, vb = a.fields.get(f), b.fields.get(f)
            what = "setting" if KINDS[a.kind].setting_field == f else ("connection" if isinstance(
                va if va is not None else vb, (tuple, Conn, LogicRef)) else "field")
            if vb is None:
                out.append(f"element {eid} {f}: {what} removed (was {_field_text(va)}) {at}")
            elif va is None:
                out.append(f"element {eid} {f}: {what} added ({_field_text(vb)}) {at}")
            elif _field_norm(va) != _field_norm(vb):
                out.append(f"element {eid} {f}: {what} {_field_text(va)} -> {_field_text(vb)} {at}")
    qa = {(q.target, q.derivative): q for q in pa.equations}
    qb = {(q.target, q.derivative): q for q in pb.equations}
    for key in sorted(set(qa) | set(qb)):
        a, b = qa.get(key), qb.get(key)
        lhs = f"d({key[0]})/dt" if key[1] else key[0]
        if b is None:
            out.append(f"equation {lhs}: removed (was {a.text}) [{ref_a}:{a.loc.line}]")
        elif a is None:
            out.append(f"equation {lhs}: added ({b.text}) [{ref_b}:{b.loc.line}]")
        elif _norm(a.expr) != _norm(b.expr):
            out.append(f"equation {lhs}: {a.text} -> {b.text} "
                       f"[{ref_a}:{a.loc.line} {ref_b}:{b.loc.line}]")
    return out


def settings_diff(pa: Patch, pb: Patch) -> list:
    """Evaluated pot settings (4 decimals) that differ, per case both patches have."""
    from .sheets import pot_sheet

    cases = [c for c in pa.cases if c in pb.cases] or [None]
    out = []
    for c in cases:
        try:
            ra, _ = pot_sheet(pa, c)
            rb, _ = pot_sheet(pb, c)
        except UsageError as exc:
            out.append(f"case {c}: settings not compared ({exc})")
            continue
        except PatchErrors as exc:
            out.append(f"case {c}: settings not compared ({exc.errors[0]})")
            continue
        sa, sb = {r.id: r.setting for r in ra}, {r.id: r.setting for r in rb}
        for pid in sorted(set(sa) & set(sb)):
            if sa[pid] != sb[pid]:
                out.append(f"case {c or '(none)'}: pot {pid} setting {sa[pid] or '?'} -> "
                           f"{sb[pid] or '?'}")
    return out
