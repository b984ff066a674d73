"""All exception types of the emulator, in one place.

A patch problem is a Diagnostic (path, line, column, message) printed as
``file:line:col: message``; a patch with problems raises PatchErrors carrying the
whole list, so a person editing a patch sees every problem at once.
"""
from __future__ import annotations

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
