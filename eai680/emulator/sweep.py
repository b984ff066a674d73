"""Parameter sweeps: the cartesian product of the varied values, run as one batch.

``--vary NAME=START:STOP:N`` (N values evenly spaced, both ends included) or
``--vary NAME=v1,v2,...`` names anything ``--set`` takes (a parameter, a pot id or a
machine setting: ``Patch.name_kind`` answers what a name is). Each variant is compiled
by the API's one compile entry, as a single run with those settings would be, so every
check and every number is the single run's; a variant that does not compile is reported
in its row. The compiled
variants are grouped by structure (batch.structure) and each group is advanced as one
batch (batchstep.py). The result holds arrays with one row per variant.
"""
from __future__ import annotations

import gc
import itertools
import math
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from ..errors import PatchErrors, UsageError
from .batch import build
from .batchstep import BatchStepper
from .files import finite_number
from .patchfile import MACHINE, PARAMETER, POT

MAX_VARIANTS = 100_000   # the product of the --vary counts a sweep may hold
VARY_FORMS = "NAME=START:STOP:N or NAME=v1,v2,..."
STATUSES = ("ok", "overload", "halted", "fault", "error")


def vary_flag(words) -> str:
    """How messages name the varied values: --vary on the command line, vary in Python."""
    return "--vary" if words["set"].startswith("--") else "vary"


def _number(item, text, flag="--vary"):
    v = finite_number(text)
    if v is None:
        raise UsageError(f"{flag} {item}: '{text.strip()}' is not a finite number "
                         f"(expected {VARY_FORMS})")
    return v


def parse_vary(items, flag="--vary") -> list:
    """[(name, values)] from "NAME=SPEC" strings or (name, SPEC | numbers) pairs."""
    out, seen = [], set()
    for item in items:
        if isinstance(item, tuple):
            name, spec = item
            item = f"{name}={spec}" if isinstance(spec, str) else str(name)
        else:
            name, eq, spec = str(item).partition("=")
            if not eq:
                raise UsageError(f"{flag} {item}: expected {VARY_FORMS}")
        name = str(name).strip()
        if not name:
            raise UsageError(f"{flag} {item}: expected {VARY_FORMS}")
        if name in seen:
            raise UsageError(f"{flag} {name}: given twice (vary each name once)")
        seen.add(name)
        if not isinstance(spec, str):
            try:
                values = [float(v) for v in np.atleast_1d(np.asarray(spec, dtype=float))]
            except (TypeError, ValueError):
                raise UsageError(f"{flag} {name}: expected numbers or {VARY_FORMS}") from None
            if not values or not all(math.isfinite(v) for v in values):
                raise UsageError(f"{flag} {name}: expected one or more finite numbers")
        elif ":" in spec:
            parts = spec.split(":")
            if len(parts) != 3:
                raise UsageError(f"{flag} {item}: expected START:STOP:N, found {len(parts)} "
                                 "parts")
            a, b = _number(item, parts[0], flag), _number(item, parts[1], flag)
            n = _number(item, parts[2], flag)
            if n != int(n) or n < 1:
                raise UsageError(f"{flag} {item}: N must be a whole number >= 1, found "
                                 f"'{parts[2].strip()}'")
            values = np.linspace(a, b, int(n)).tolist() if n > 1 else [a]
        else:
            if not spec.strip():
                raise UsageError(f"{flag} {item}: no values (expected {VARY_FORMS})")
            values = [_number(item, t, flag) for t in spec.split(",")]
        out.append((name, values))
    if not out:
        raise UsageError(f"sweep: nothing to vary (expected {flag} {VARY_FORMS})")
    total = math.prod(len(v) for _, v in out)
    if total > MAX_VARIANTS:
        raise UsageError(f"{flag}: {total} variants, more than {MAX_VARIANTS}; vary fewer "
                         "values")
    return out


@dataclass
class Sweep:
    """One row per variant (the cartesian product, the first --vary varying slowest)."""

    patch: object
    names: list            # the varied names
    values: np.ndarray     # (n_variants, n_names)
    runs: list             # batchstep.VariantRun, or None for a variant that did not compile
    errors: list           # why a variant did not compile ("" when it did)
    amplifiers: list       # ids, in the order of peak_mu's columns
    labels: list           # label names, in file order

    def __len__(self):
        return len(self.runs)

    def value(self, name) -> np.ndarray:
        return self.values[:, self.names.index(name)]

    @property
    def status(self) -> np.ndarray:
        out = []
        for r, e in zip(self.runs, self.errors):
            out.append("error" if r is None else "fault" if r.fault else "halted" if r.halted
                       else "overload" if r.overloads else "ok")
        return np.array(out)

    def message(self, v) -> str:
        r = self.runs[v]
        if r is None:
            return self.errors[v]
        if r.fault is not None:
            return str(r.fault)
        if r.halted is not None:
            return f"halted to HOLD at the first overload: {r.halted[0]} at T={r.halted[1]:.6g} s"
        return "; ".join(c.describe() for c in r.chatter)

    def _per_run(self, f):
        return np.array([np.nan if r is None else f(r) for r in self.runs], dtype=float)

    @property
    def peak_mu(self) -> np.ndarray:
        """(n_variants, n_amplifiers): the peak |output| of each amplifier, MU."""
        cols = [self._per_run(lambda r, a=a: r.peaks[r.model.sig_index[a]])
                for a in self.amplifiers]
        return np.array(cols).T.reshape(len(self), len(self.amplifiers))

    @property
    def overloaded(self) -> np.ndarray:
        """(n_variants, n_amplifiers) bool: the amplifier overloaded in that variant."""
        pos = {a: j for j, a in enumerate(self.amplifiers)}
        out = np.zeros((len(self), len(self.amplifiers)), dtype=bool)
        for v, r in enumerate(self.runs):
            for o in (r.overloads if r is not None else []):
                out[v, pos[o.element]] = True
        return out

    def _label(self, name):
        if name not in self.labels:
            raise KeyError(f"no label '{name}' (labels: {', '.join(self.labels)})")

    def final(self, name) -> np.ndarray:
        """A label's value in problem units at the end of each variant's run."""
        self._label(name)
        return self._per_run(lambda r: _factor(r, name)[1] * r.final[_factor(r, name)[0]])

    def peak(self, name) -> np.ndarray:
        """A label's largest magnitude in problem units over each variant's run."""
        self._label(name)
        return self._per_run(lambda r: abs(_factor(r, name)[1]) * r.peaks[_factor(r, name)[0]])


def _factor(run, name):
    for lab, sig, f in run.model.label_columns():
        if lab == name:
            return sig, f
    raise KeyError(name)


def _compile_all(compile_one, grid, names, words):
    """A compiled model (or None and why) per variant. When every variant is refused
    before compiling (a bad value for a machine setting, say), that is bad input for the
    whole sweep: raised."""
    models, errors, refused = [], [], []
    flag = vary_flag(words)
    for combo in grid:
        try:
            models.append(compile_one([(n, repr(float(v))) for n, v in zip(names, combo)]))
            errors.append("")
        except PatchErrors as exc:
            models.append(None)
            errors.append(str(exc.errors[0]) if exc.errors else str(exc))
        except UsageError as exc:
            msg = str(exc)
            for n in names:
                msg = msg.replace(f"{words['set']} {n}", f"{flag} {n}")
            models.append(None)
            errors.append(msg)
            refused.append(msg)
    if grid and len(refused) == len(grid):
        raise UsageError(refused[0])
    return models, errors


@contextmanager
def _collector_held():
    """Python's cyclic garbage collector held off while the variants compile, then told
    that everything alive is there to stay (gc.freeze) while the batch runs; as it was
    afterwards. A thousand compiled variants are millions of objects, and each full
    collection walks all of them: measured 0.6 s of the collector in a 6.8 s sweep of
    1000 variants (7 full collections), 0.2 s of 6.1 s held so. Left alone when the
    caller has disabled the collector or frozen objects itself. Yields the call that
    ends the compile phase."""
    if not gc.isenabled() or gc.get_freeze_count():
        yield lambda: None
        return
    frozen = []

    def compiled():
        gc.freeze()
        frozen.append(True)
        gc.enable()

    gc.disable()
    try:
        yield compiled
    finally:
        if frozen:
            gc.unfreeze()
        gc.enable()


def sweep(patch, compile_one, vary, words, traces=False, progress=None) -> Sweep:
    """Run every variant of the cartesian product of ``vary`` as one batch per structure.

    ``compile_one(items)`` compiles the patch with the (name, value) overrides ``items``
    on top of the common settings (api.sweep passes the API's compile entry); ``vary``:
    "NAME=SPEC" strings or (name, SPEC | numbers) pairs; ``words``: how messages name
    the arguments; ``traces``: keep every variant's samples (VariantRun.T / .Y);
    ``progress(fraction, done, total, seconds)`` is called while the batch runs.
    """
    flag = vary_flag(words)
    axes = parse_vary(vary, flag)
    names = [n for n, _ in axes]
    for n in names:
        if patch.name_kind(n) not in (PARAMETER, POT, MACHINE):
            raise UsageError(f"{flag} {n}: not a parameter, pot or machine setting of "
                             f"{patch.path}")
    grid = list(itertools.product(*[v for _, v in axes]))
    with _collector_held() as compiled:
        models, errors = _compile_all(compile_one, grid, names, words)
        runs = [None] * len(grid)
        ok = [v for v, m in enumerate(models) if m is not None]
        batches = build([models[v] for v in ok])
        compiled()
        _run_batches(batches, ok, runs, traces, progress)
    first = next((m for m in models if m is not None), None)
    amps = [first.signals[s] for s in first.amplifiers] if first is not None else []
    labels = [n for n, _, _ in first.label_columns()] if first is not None else []
    return Sweep(patch, names, np.array(grid, dtype=float).reshape(len(grid), len(names)),
                 runs, errors, amps, labels)


def _run_batches(batches, ok, runs, traces, progress):
    """Run each batch, its variants' results into ``runs`` (at the indices ``ok``)."""
    done = [0]

    def report(frac, n_done, n, secs, offset, share):
        if progress is not None:
            progress((offset + frac * share) / max(len(ok), 1), done[0] + n_done, len(ok), secs)

    offset = 0
    for vs, bc in batches:
        share = len(vs)
        cb = (lambda f, d, n, s, o=offset, sh=share: report(f, d, n, s, o, sh))
        for v, run in zip(vs, BatchStepper(bc, traces, cb).run()):
            runs[ok[v]] = run
        offset += share
        done[0] += share
