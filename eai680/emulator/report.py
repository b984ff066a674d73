"""Reports of a run: the trace (streamed to CSV), its units, the overload table, the summary.

``eai680 run`` writes four files into its output folder, as one unit (see
``files.OutputSet``): ``trace.csv`` (T, t, each label in problem units, then every
output in MU), ``trace.units.csv`` (the unit of every trace column),
``overloads.csv`` and ``run.csv`` (what was run: patch, case, --set, every parameter
and machine setting in force, so a run folder explains itself). The trace is written by ``TraceWriter``, a sample sink the solver
hands rows to in bounded chunks, so a long run never holds its trace in memory; the
same writer formats an in-memory run (``trace_csv``), so both give the same bytes.
"""
from __future__ import annotations

import csv
import io
import os
import re
import shutil

import numpy as np

from ..errors import UsageError
from .patchfile import NAME_RE
from .solver import trace_rows

TRACE_FILE = "trace.csv"
UNITS_FILE = "trace.units.csv"
OVERLOADS_FILE = "overloads.csv"
RUN_FILE = "run.csv"
OUTPUT_FILES = (TRACE_FILE, UNITS_FILE, OVERLOADS_FILE, RUN_FILE)

TRACE_FIXED = ("T", "t")
UNITS_COLUMNS = ("column", "unit", "what")
OVERLOAD_COLUMNS = ("element", "label", "first_T", "first_t", "peak_MU", "time_over")
RUN_COLUMNS = ("name", "value", "what")
#: run.csv names: the parameters and machine settings carry these prefixes
PARAMETER_PREFIX, MACHINE_PREFIX = "parameter.", "machine."
#: trace.csv numbers: 10 significant digits (the run is good to ~1e-8 of full scale)
TRACE_FORMAT = "%.10g"
#: numbers formatted by one string operation (rows of a chunk are taken this many
#: numbers at a time): bounds what the writer holds at once to a few MB, however wide
FORMAT_VALUES = 65536

# A scale parameter's comment that states a unit: one or more bracketed computer
# variables, a comma, the unit, then optionally " (...)", ": ..." or "; ..." remarks:
#     s_X = 0.6    # [X_c/.6], [Y_c/.6], in
#     s_a = 500    # [a_c/500], m/s^2: fixed by the gain-10 inputs
_UNIT_COMMENT = re.compile(r"^(?:\[[^\]]*\]\s*,\s*)+([^(:;\s][^(:;]*?)\s*(?:[(:;].*)?$")


def label_unit(model, scale_text: str) -> str:
    """The problem unit of a label ``[name/SCALE]``, or "" when the patch does not state it.

    The unit is read from the comment of the scale parameter, when SCALE is one
    parameter name and its comment reads ``[variable/scale], UNIT`` (the convention of
    the shipped patches, docs/PATCH_FORMAT.md "Units of the trace").
    """
    name = scale_text.strip()
    if not NAME_RE.match(name):
        return ""
    a = model.patch.parameter(name)
    if a is None or not a.comment:
        return ""
    m = _UNIT_COMMENT.match(a.comment.strip())
    return m.group(1) if m else ""


#: bytes a trace value takes on average, for the disk check before a run: TRACE_FORMAT
#: of a fraction of full scale with its separator ("-0.1234567891," is 14, "0," is 2)
TYPICAL_VALUE_BYTES = 12


def disk_check(model, directory) -> None:
    """Refuse, before the run, a trace.csv that would not fit on the disk holding
    ``directory``: about rows x columns x TYPICAL_VALUE_BYTES bytes."""
    rows, cols = trace_rows(model), len(TraceLayout(model).names)
    need = rows * cols * TYPICAL_VALUE_BYTES
    where = os.path.abspath(directory)
    while not os.path.isdir(where) and os.path.dirname(where) != where:
        where = os.path.dirname(where)     # the folder is made later: ask its disk
    try:
        free = shutil.disk_usage(where).free
    except OSError:
        return                             # nothing to measure: the writes will say
    if need > free:
        raise UsageError(f"trace.csv would take about {need / 1e9:.3g} GB ({rows:,} rows x "
                         f"{cols:,} columns), more than the {free / 1e9:.3g} GB free in "
                         f"{directory}: raise sample or shorten until")


class TraceLayout:
    """The columns of trace.csv for a compiled model: names, units, and how to compute them."""

    def __init__(self, model):
        self.model = model
        self.time_scale = model.time_scale
        labels = model.label_columns()
        self.label_names = [name for name, _, _ in labels]
        self.label_sigs = np.array([sig for _, sig, _ in labels], dtype=int)
        self.label_factors = np.array([f for _, _, f in labels], dtype=float)
        self.names = list(TRACE_FIXED) + self.label_names + list(model.signals[1:])
        owner = {name: model.elements[model.signals[sig]] for name, sig, _ in labels}
        self.label_units = {n: label_unit(model, owner[n].label.scale.text) for n in self.label_names}
        self.label_texts = {n: owner[n].label.text for n in self.label_names}
        self.label_owners = {n: owner[n].id for n in self.label_names}

    def units_rows(self):
        """(column, unit, what) for every trace column, in trace order."""
        rows = [("T", "s", "computer time"),
                ("t", "s", f"problem time = T / {self.time_scale:g}")]
        for n in self.label_names:
            rows.append((n, self.label_units[n], f"problem variable {self.label_texts[n]} "
                                                  f"on {self.label_owners[n]}"))
        for s in self.model.signals[1:]:
            rows.append((s, "MU", f"output of {s}"))
        return rows

    def table(self, T, Y) -> np.ndarray:
        """The trace rows of samples T (computer s) and Y (MU) as one float array."""
        k, nl = len(T), len(self.label_names)
        M = np.empty((k, 2 + nl + self.model.n_sig - 1))
        M[:, 0] = T
        M[:, 1] = T / self.time_scale
        M[:, 2:2 + nl] = Y[:, self.label_sigs] * self.label_factors
        M[:, 2 + nl:] = Y[:, 1:]
        M += 0.0   # -0.0 prints as 0
        return M


def format_rows(M: np.ndarray) -> str:
    """CSV text of a float array, each number as ``TRACE_FORMAT``.

    Fast with the same bytes as formatting number by number: one % operation for the
    whole array, and a column that is constant over its rows (a pot on a reference, a
    held integrator) is formatted once and written into the row template.
    """
    if not len(M):
        return ""
    const = (M == M[0]).all(axis=0)
    row = ",".join([TRACE_FORMAT % v if c else TRACE_FORMAT
                    for v, c in zip(M[0].tolist(), const)]) + "\n"
    return (row * len(M)) % tuple(M[:, ~const].ravel().tolist())


class LabelStats:
    """Rows so far, the last sample time and each label's final, min and max (problem units)."""

    def __init__(self, layout: TraceLayout):
        self.layout = layout
        n = len(layout.label_names)
        self.rows = 0
        self.T_last = None
        self.final = np.full(n, np.nan)
        self.lo = np.full(n, np.inf)
        self.hi = np.full(n, -np.inf)

    def add(self, T, M):
        """Take trace rows M (from TraceLayout.table) at times T."""
        if not len(T):
            return
        self.rows += len(T)
        self.T_last = float(T[-1])
        labels = M[:, 2:2 + len(self.layout.label_names)]
        self.final = labels[-1].copy()
        self.lo = np.minimum(self.lo, labels.min(axis=0))
        self.hi = np.maximum(self.hi, labels.max(axis=0))

    @classmethod
    def of_run(cls, run):
        """The statistics of an in-memory run."""
        layout = TraceLayout(run.model)
        st = cls(layout)
        st.add(run.T, layout.table(run.T, run.result.Y))
        return st


class TraceWriter:
    """A sample sink that writes trace.csv rows to ``fh`` as the run hands them over.

    The solver calls start(model), then write(T, Y) with chunks of rows in time order,
    then close(). The header is written by start; close flushes but leaves ``fh`` open
    (its owner renames or discards the file). ``stats`` is the running LabelStats.
    """

    def __init__(self, fh):
        self.fh = fh
        self.layout = None
        self.stats = None

    def start(self, model) -> None:
        self.layout = TraceLayout(model)
        self.stats = LabelStats(self.layout)
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(self.layout.names)
        self.fh.write(buf.getvalue())

    def write(self, T, Y) -> None:
        T, Y = np.asarray(T, dtype=float), np.asarray(Y, dtype=float)
        step = max(1, FORMAT_VALUES // len(self.layout.names))
        for i in range(0, len(T), step):
            M = self.layout.table(T[i:i + step], Y[i:i + step])
            self.fh.write(format_rows(M))
            self.stats.add(T[i:i + step], M)

    def close(self) -> None:
        self.fh.flush()


def feed(sink, model, T, Y, chunk: int = 4096) -> None:
    """Hand in-memory samples to a sink in chunks, as a streaming solver does."""
    sink.start(model)
    try:
        for i in range(0, len(T), chunk):
            sink.write(T[i:i + chunk], Y[i:i + chunk])
    finally:
        sink.close()


def trace_csv(run) -> str:
    """The trace.csv text of an in-memory run."""
    buf = io.StringIO()
    feed(TraceWriter(buf), run.model, run.T, run.result.Y)
    return buf.getvalue()


def units_csv(layout: TraceLayout) -> str:
    """trace.units.csv: the unit of every trace.csv column ("" where the patch states none)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(UNITS_COLUMNS)
    w.writerows(layout.units_rows())
    return buf.getvalue()


def overloads_csv(run) -> str:
    """overloads.csv: first_T in computer seconds; first_t and time_over in problem seconds."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(OVERLOAD_COLUMNS)
    for o in run.overloads:
        w.writerow([o.element, o.label, f"{o.first_T:.8g}", f"{o.first_t:.8g}",
                    f"{o.peak_MU:.6g}", f"{o.time_over:.8g}"])
    return buf.getvalue()


def run_csv(model, set_texts=(), version: str = "") -> str:
    """run.csv: what produced the folder, one (name, value, what) row each: the program
    version, the patch, the case, each --set assignment as given, then every parameter
    (``parameter.NAME``) and every machine setting in force (``machine.NAME``), numbers
    as the shortest text that reads back to the same float."""
    from .settings import setting
    v = model.values
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(RUN_COLUMNS)
    w.writerow(["eai680", version, "program version"])
    w.writerow(["patch", model.patch.path, "patch file"])
    w.writerow(["case", v.case or "", "case run (empty: none)"])
    w.writerows(["set", text, "a --set assignment, as given"] for text in set_texts)
    for name in sorted(v.params):
        a = model.patch.parameter(name)
        what = (a.comment or "").strip() if a is not None else ""
        if name in v.overridden:
            what = f"{what} (from {v.overridden[name]})".strip()
        w.writerow([PARAMETER_PREFIX + name, _exact(v.params[name]), what])
    for name, value in v.machine.items():
        s = setting(name)
        what = s.doc if s is not None else ""
        if s is not None and s.unit:
            what += f" ({s.unit})"
        w.writerow([MACHINE_PREFIX + name, _exact(value), what])
    return buf.getvalue()


def _exact(value) -> str:
    """A number as the shortest text that reads back to the same float."""
    return repr(float(value)).removesuffix(".0") if isinstance(value, (int, float)) else str(value)


def summary(run, stats: LabelStats | None = None, verbose: bool = False) -> str:
    """What a person reads after a run: span, each label in its unit, overloads.

    ``stats`` comes from the TraceWriter of a streamed run (default: from the run's
    arrays); ``verbose`` adds the solver's step counts.
    """
    m = run.model
    st = stats if stats is not None else LabelStats.of_run(run)
    T_end = st.T_last if st.T_last is not None else 0.0
    lines = [f"patch {m.patch.path}, case {m.values.case or '(none)'}: "
             f"t = 0..{T_end / m.time_scale:.6g} s problem time, T = 0..{T_end:.6g} s "
             f"computer time (B_s = {m.time_scale:g})"]
    if verbose:
        s = run.result.stats
        implicit = (f" ({s['implicit_steps']} implicit, RODAS4)"
                    if s.get("implicit_steps") else "")
        lines.append(f"solver: {s['steps']} steps{implicit}, {s['rejected']} rejected, "
                     f"{s['events']} events, {s.get('dips', 0)} dips (not crossings), "
                     f"{s['rhs_evaluations']} circuit evaluations")
    lay = st.layout
    for j, name in enumerate(lay.label_names):
        unit = lay.label_units[name] or "unit not stated"
        lines.append(f"  {name:>10s}: final {st.final[j]: .6g}   min {st.lo[j]: .6g}   "
                     f"max {st.hi[j]: .6g}   ({unit})")
    for c in run.result.chatter:
        lines.append("CHATTER: " + c.describe())
    for note in run.result.notes:
        lines.append("note: " + note)
    if run.halted:
        lines.append(f"HALTED to HOLD at the first overload: {run.halted[0]} at "
                     f"T={run.halted[1]:.6g} s")
    if run.overloads:
        thr = m.values.machine["overload"]
        lines.append(f"OVERLOAD (|out| > {thr:g} MU) on {len(run.overloads)} amplifier(s):")
        for o in run.overloads:
            lines.append(f"  {o.element} {o.label}: first at T={o.first_T:.6g} s (t={o.first_t:.6g} s), "
                         f"peak {o.peak_MU:.4g} MU, {o.time_over:.6g} s of problem time over")
    else:
        lines.append("no overloads")
    return "\n".join(lines)


SWEEP_FILE = "sweep.csv"
SWEEP_FIXED = ("variant",)          # then the varied names, then SWEEP_STATUS
SWEEP_STATUS = ("status", "message", "overloads")


def sweep_columns(sw):
    """sweep.csv's header: variant, each varied name, status, message, overloads (the
    overloaded amplifiers' ids), peak_MU_<id> per amplifier, <label>_final and
    <label>_peak (largest magnitude) per label in problem units."""
    return (list(SWEEP_FIXED) + list(sw.names) + list(SWEEP_STATUS)
            + [f"peak_MU_{a}" for a in sw.amplifiers]
            + [f"{lab}_{what}" for lab in sw.labels for what in ("final", "peak")])


def sweep_csv(sw) -> str:
    """One row per variant of a sweep.Sweep; empty numbers for a variant that did not
    compile."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(sweep_columns(sw))
    status, peaks, over = sw.status, sw.peak_mu, sw.overloaded
    finals = [sw.final(lab) for lab in sw.labels]
    tops = [sw.peak(lab) for lab in sw.labels]

    def num(v, fmt=".10g"):
        return "" if not np.isfinite(v) else f"{v + 0.0:{fmt}}"

    for v in range(len(sw)):
        row = [str(v)] + [f"{x:.10g}" for x in sw.values[v]]
        row += [status[v], sw.message(v),
                " ".join(a for a, o in zip(sw.amplifiers, over[v]) if o)]
        row += [num(p, ".6g") for p in peaks[v]]
        for f, t in zip(finals, tops):
            row += [num(f[v]), num(t[v])]
        w.writerow(row)
    return buf.getvalue()

