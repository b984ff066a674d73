"""All exception types of the emulator, in one place.

A patch problem is a Diagnostic (path, line, column, message) printed as
``file:line:col: message``; a patch with problems raises PatchErrors carrying the
whole list, so a person editing a patch sees every problem at once.
"""
from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class Diagnostic:
    """One problem found in a patch: where it is and what was expected."""

    path: str
    line: int
    col: int
    message: str
    severity: str = "error"  # "error" or "warning"

    def __str__(self) -> str:
        prefix = "" if self.severity == "error" else "warning: "
        return f"{self.path}:{self.line}:{self.col}: {prefix}{self.message}"


class EmulatorError(Exception):
    """Base of every error the emulator raises on purpose."""


class PatchError(EmulatorError):
    """A single problem at a known place; usually collected into PatchErrors."""

    def __init__(self, diag: Diagnostic):
        super().__init__(str(diag))
        self.diag = diag


class PatchErrors(EmulatorError):
    """Every error (and warning) found in a patch, reported together."""

    def __init__(self, diagnostics: list[Diagnostic]):
        self.diagnostics = list(diagnostics)
        self.errors = [d for d in self.diagnostics if d.severity == "error"]
        super().__init__("\n".join(str(d) for d in self.errors) or "patch has errors")


class UsageError(EmulatorError):
    """Bad input that is not inside a patch file: a missing file, a bad --set."""


class RunFault(EmulatorError):
    """A fault while running: names the element, the computer time and the values."""

    def __init__(self, element: str, T: float, t: float, message: str):
        self.element, self.T, self.t = element, T, t
        super().__init__(f"{element} at T={T:.6g} s (t={t:.6g} s): {message}")


#: How a message names the case it was found in (the compiler's suffix).
_CASE_TAG = re.compile(r" \(case '([^']*)'\)")


def case_tag(case: str | None) -> str:
    """The suffix a problem that depends on the case carries: " (case 'NAME')"."""
    return f" (case '{case}')" if case else ""


def merge_cases(diags, configurations=None) -> list:
    """One Diagnostic per problem found in several configurations of a patch.

    The same place and message apart from the case suffix is one problem. It keeps no
    suffix when it was found in every one of ``configurations`` (a case-independent
    problem is not repeated per case), else it names them: " (case 'a')" or
    " (in 3 cases: a, b, c)", where the first occurrence had its suffix. The order is
    that of the first occurrence.
    """
    groups: dict = {}
    first: dict = {}
    for d in diags:
        key = (d.path, d.line, d.col, d.severity, _CASE_TAG.sub("", d.message))
        first.setdefault(key, d.message)
        seen = groups.setdefault(key, [])
        for c in _CASE_TAG.findall(d.message) or [None]:
            if c not in seen:
                seen.append(c)
    every = set(configurations) if configurations is not None else None
    out = []
    for (path, line, col, sev, msg), cases in groups.items():
        named = [c for c in cases if c is not None]
        if not named or (every is not None and every <= set(cases)):
            where = ""
        elif len(named) == 1:
            where = case_tag(named[0])
        else:
            where = (f" (in {len(named)} cases: {', '.join(named[:3])}"
                     f"{', ...' if len(named) > 3 else ''})")
        template = first[(path, line, col, sev, msg)]
        text = _CASE_TAG.sub(lambda _: where, template, count=1) if named else msg + where
        out.append(Diagnostic(path, line, col, text, sev))
    return out
