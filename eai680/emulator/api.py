"""The small Python API a notebook user reaches for; the CLI is a thin layer over it.

    patch = load("patches/copying_system.patch")        # parse (raises PatchErrors)
    r = run(patch, case="B-extension", set={"P_s": 1000}, until=0.3)
    r.t, r.trace("e"), r.mu("A012"), r.overloads        # numpy arrays and records

This module is the one entry to the engine: the ``eai680`` command's subcommands call
these functions (and the edit functions re-exported below), never the compiler.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import PatchErrors, UsageError, merge_cases
from . import static
from .compile import CompiledModel, build_model
from .edit import parse_items, semantic_diff, set_values, settings_diff
from .patchfile import Patch, parse_file
from .resolve import API_WORDS, CLI_WORDS, configurations, default_case, parse_overrides
from .solver import RunResult, simulate
from .variants import Variants

__all__ = ["load", "compile_patch", "check", "run", "Run", "default_case", "configurations",
           "set_values", "parse_items", "semantic_diff", "settings_diff", "API_WORDS",
           "CLI_WORDS", "sweep"]


def load(path: str) -> Patch:
    """Parse the patch file at ``path`` into plain data (``patch.to_dict()`` is JSON-ready).

    Raises PatchErrors (every syntax problem, with file:line:col) or UsageError (a
    missing, binary or oversized file).
    """
    return parse_file(path)


def _items(set, words) -> list:
    """``set`` as a list of (name, value) pairs or "NAME=VALUE" strings."""
    if set is None:
        return []
    if isinstance(set, str):
        return [set]            # one "NAME=VALUE", not a sequence of characters
    if isinstance(set, dict):
        return list(set.items())
    if isinstance(set, (list, tuple)):
        return list(set)
    raise UsageError(f"{words['set']}: expected a dict {{name: value}}, a list of "
                     f"'NAME=VALUE' strings or one such string, got {type(set).__name__}")


def overrides(set=None, *, words: dict = API_WORDS) -> dict:
    """``set`` (as compile_patch takes it) parsed into the overrides the sheets and the
    static check take; raises UsageError naming the bad item."""
    return parse_overrides(_items(set, words), words)


def compile_patch(patch, case: str | None = None, set=None, until: float | None = None, *,
                  words: dict = API_WORDS) -> CompiledModel:
    """Compile ``patch`` (a Patch or a path) for ``case`` with ``set`` overrides.

    ``case``: a case name (None: the patch's default_case, or none). ``set``: a dict
    mapping a parameter, pot id or machine setting to a number or expression text, a
    list of "NAME=VALUE" strings, or one such string. ``until``: the run length in
    problem seconds. ``words``: how messages name these arguments (the eai680 command
    passes CLI_WORDS, so its messages say --set and --until).

    Raises PatchErrors (every problem of this configuration) or UsageError.
    """
    if isinstance(patch, str):
        patch = load(patch)
    return build_model(patch, case, _overrides(set, until, words))


def _overrides(set, until, words):
    """compile_patch's ``set`` and ``until`` as one Overrides; raises UsageError."""
    overrides = parse_overrides(_items(set, words), words)
    if until is not None:
        try:
            ok = until > 0 and math.isfinite(until)
        except TypeError:
            ok = False
        if not ok:
            raise UsageError(f"{words['until']} {until}: expected a positive number of problem "
                             "seconds")
        overrides.update(parse_overrides([("until", repr(float(until)))], words))
    return overrides


def check(patch) -> tuple[Patch, list]:
    """Every problem of ``patch`` (a Patch or a path) in every configuration it can run in
    (each case, and no case when there is no default_case): (patch, diagnostics).

    A problem found in several configurations is listed once; one found in all of them
    carries no case suffix. The [equations] are checked too (static.equation_diagnostics).
    Errors and warnings both; a syntax error raises PatchErrors.
    """
    if isinstance(patch, str):
        patch = load(patch)
    configs = configurations(patch)
    found = []
    for case in configs:
        try:
            found += build_model(patch, case).diagnostics
        except PatchErrors as exc:
            found += exc.diagnostics
    return patch, merge_cases(found, configs) + static.equation_diagnostics(patch)


class Run:
    """A finished run: samples, labelled traces in problem units, overloads.

    ``t`` / ``T``: problem and computer time of each sample (numpy arrays);
    ``trace(label)``: a labelled variable in problem units; ``mu(element)``: an element
    output in machine units; ``peak(element)``: its largest magnitude; ``overloads``,
    ``events``, ``halted``: what happened during the run.
    """

    def __init__(self, result: RunResult):
        self.result = result
        self.model = result.model
        self.T = result.T
        self.t = result.t
        self._labels = {name: (sig, f) for name, sig, f in self.model.label_columns()}

    @property
    def labels(self) -> list:
        """The names trace() accepts: every labelled variable of the patch."""
        return list(self._labels)

    def trace(self, name: str) -> np.ndarray:
        """A labelled variable in problem units, e.g. trace("Y_c")."""
        if name not in self._labels:
            raise KeyError(f"no label '{name}' (labels: {', '.join(self._labels)})")
        sig, f = self._labels[name]
        return self.result.Y[:, sig] * f

    def _signal(self, element: str) -> int:
        if element in self.model.sig_index and element != "+1":
            return self.model.sig_index[element]
        hint = ""
        if element in self._labels:
            owner = self.model.signals[self._labels[element][0]]
            hint = f"; '{element}' is the label of {owner}: use {owner}, or trace('{element}')"
        ids = [s for s in self.model.signals if s != "+1"]
        raise KeyError(f"no element '{element}' with an analog output{hint} (elements: "
                       f"{', '.join(ids)})")

    def mu(self, element: str) -> np.ndarray:
        """An element's output in machine units, e.g. mu("A012")."""
        return self.result.Y[:, self._signal(element)]

    def peak(self, element: str) -> float:
        """The largest magnitude an element's output reached during the run, in MU."""
        return float(self.result.peaks[self._signal(element)])

    def plot(self, vars=None, path=None):
        """This run as a strip chart (a matplotlib Figure); ``path`` saves it (.png, .svg)."""
        from ..drawing import chart
        return chart.plot(*chart.from_run(self, vars), path, title=chart.title(self.model))

    @property
    def overloads(self):
        """[Overload(element, label, first_T, first_t, peak_MU, time_over)], one per
        amplifier whose output magnitude exceeded the overload threshold."""
        return self.result.overloads

    @property
    def events(self):
        """The switching events located during the run (comparators, limiter corners...)."""
        return self.result.events

    @property
    def halted(self):
        """True when the run dropped to HOLD at the first overload (machine ``halt = 1``)."""
        return self.result.halted


def sweep(patch, case: str | None = None, vary=(), set=None, until: float | None = None,
          traces: bool = False, progress=None, *, words: dict = API_WORDS):
    """Run every combination of the ``vary`` values as one batch; returns a sweep.Sweep.

    ``vary``: {name: "START:STOP:N" | "v1,v2,..." | numbers}, "NAME=SPEC" strings or
    (name, SPEC) pairs, any name ``set`` takes; ``case``, ``set`` and ``until`` as for
    compile_patch, common to every variant (each variant compiled to the model
    compile_patch gives it: variant_compiler).
    The result has one row per variant: ``values``, ``status``, ``message(v)``,
    ``peak_mu``, ``overloaded``, ``final(label)``, ``peak(label)``, and ``runs`` (with
    ``traces``, each variant's samples). ``progress(fraction, done, total, seconds)`` is
    called while the batch runs.
    """
    from .sweep import sweep as _sweep
    if isinstance(patch, str):
        patch = load(patch)
    base = _items(set, words)
    items = list(vary.items()) if isinstance(vary, dict) else \
        [vary] if isinstance(vary, str) else list(vary)

    return _sweep(patch, variant_compiler(patch, case, base, until, words), items, words,
                  traces, progress)


def variant_compiler(patch, case, set, until, words=API_WORDS):
    """``compile_one(varied)``: compile_patch(patch, case, set + varied, until) for the
    variants of a sweep, the (name, value) pairs ``varied`` naming the same names each
    time: each is compiled from the first that compiled (variants.Variants), to the
    same model and the same errors."""
    if isinstance(patch, str):
        patch = load(patch)
    base, by_names = _items(set, words), {}

    def compile_one(varied):
        names = tuple(n for n, _ in varied)
        v = by_names.get(names)
        if v is None:
            v = by_names[names] = Variants(patch, case, names)
        return v.compile(_overrides(base + list(varied), until, words))
    return compile_one


def run(patch, case: str | None = None, set=None, until: float | None = None, *,
        words: dict = API_WORDS, progress=None, sink=None) -> Run:
    """Compile and run ``patch`` (a Patch, a path, or a CompiledModel); return a Run.

    ``case``, ``set`` and ``until`` are as for compile_patch. A CompiledModel is already
    fixed to one case and its settings, so it is run as it is: giving it ``case``,
    ``set`` or ``until`` is refused (compile the Patch again for each variant instead).
    ``progress``, if given, is called now and then as progress(T, T_end, steps,
    wall_seconds) during the run. ``sink``, if given, receives the sampled rows as the
    run goes (solver.SampleSink: start, write, close); the Run then holds no trace
    arrays (its peaks, overloads and events as always).
    """
    if isinstance(patch, CompiledModel):
        given = [n for n, v in (("case", case), ("set", set), ("until", until))
                 if v is not None and not (n == "set" and not v)]
        if given:
            raise UsageError(f"run(model, {'=..., '.join(given)}=...): a compiled model is "
                             "fixed to one case and its settings and would ignore them; pass "
                             "the patch (a Patch or a path) to run a variant")
        return Run(simulate(patch, sink=sink, progress=progress))
    model = compile_patch(patch, case, set, until, words=words)
    return Run(simulate(model, sink=sink, progress=progress))
