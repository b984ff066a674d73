"""The small Python API a notebook user reaches for; the CLI is a thin layer over it.

    patch = load("patches/copying_system.patch")        # parse (raises PatchErrors)
    r = run(patch, case="B-extension", set={"P_s": 1000}, until=0.3)
    r.t, r.trace("e"), r.mu("A012"), r.overloads        # numpy arrays and records
"""
from __future__ import annotations

import numpy as np

from ..errors import UsageError
from .compile import CompiledModel, compile_patch as _compile
from .patchfile import Patch, parse_file
from .resolve import parse_overrides
from .solver import RunResult, simulate


def load(path: str) -> Patch:
    """Parse a patch file into plain data; raises PatchErrors or UsageError."""
    return parse_file(path)


def compile_patch(patch, case: str | None = None, set: dict | list | None = None,
                  until: float | None = None) -> CompiledModel:
    """Compile ``patch`` (a Patch or a path) for ``case`` with ``set`` overrides.

    ``set`` maps a parameter, pot id or machine setting to a number or expression
    text (or is a list of "NAME=VALUE" strings); ``until`` is problem seconds.
    """
    if isinstance(patch, str):
        patch = load(patch)
    items = list(set.items()) if isinstance(set, dict) else list(set or [])
    overrides = parse_overrides(items)
    if until is not None:
        import math
        if not (until > 0 and math.isfinite(until)):
            raise UsageError(f"--until {until}: expected a positive number of problem seconds")
        overrides["until"] = parse_overrides([("until", repr(float(until)))])["until"]
    return _compile(patch, case, overrides)


class Run:
    """A finished run: samples, labelled traces in problem units, overloads."""

    def __init__(self, result: RunResult):
        self.result = result
        self.model = result.model
        self.T = result.T
        self.t = result.t
        self._labels = {name: (sig, f) for name, sig, f in self.model.label_columns()}

    @property
    def labels(self):
        return list(self._labels)

    def trace(self, name: str) -> np.ndarray:
        """A labelled variable in problem units, e.g. trace("Y_c")."""
        if name not in self._labels:
            raise KeyError(f"no label '{name}' (labels: {', '.join(self._labels)})")
        sig, f = self._labels[name]
        return self.result.Y[:, sig] * f

    def mu(self, element: str) -> np.ndarray:
        """An element's output in machine units."""
        return self.result.Y[:, self.model.sig_index[element]]

    def peak(self, element: str) -> float:
        return float(self.result.peaks[self.model.sig_index[element]])

    @property
    def overloads(self):
        return self.result.overloads

    @property
    def events(self):
        return self.result.events

    @property
    def halted(self):
        return self.result.halted


def run(patch, case: str | None = None, set: dict | list | None = None,
        until: float | None = None) -> Run:
    """Compile and run; returns a Run."""
    model = patch if isinstance(patch, CompiledModel) else compile_patch(patch, case, set, until)
    return Run(simulate(model))
