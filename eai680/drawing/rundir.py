"""Read a folder written by ``eai680 run``: trace.csv and overloads.csv (and, where the
run wrote them, trace.units.csv and run.csv).

Both the circuit drawing (peaks and overloaded amplifiers) and the strip chart of a
run read a run folder through this one reader. Every malformed field is an error
naming file:line, never a guess.
"""
from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass, field

import numpy as np

from ..emulator.files import finite_number, read_text
from ..emulator.report import (MACHINE_PREFIX, OVERLOAD_COLUMNS, RUN_COLUMNS, RUN_FILE,
                               TRACE_FIXED, UNITS_COLUMNS, UNITS_FILE)
from ..errors import UsageError

MAX_BYTES = 500_000_000
MU_UNIT = "MU"                      # trace.units.csv's unit of an element output


@dataclass
class RunDir:
    """The columns of trace.csv (name -> array) and the rows of overloads.csv."""

    path: str
    names: list
    columns: dict
    overloads: list = field(default_factory=list)   # dicts keyed by OVERLOAD_COLUMNS
    units: dict = field(default_factory=dict)       # column -> unit, where recorded
    labels: list | None = None                      # the problem-variable columns, if recorded
    run: dict = field(default_factory=dict)         # run.csv: name -> value text, if recorded
    sets: list = field(default_factory=list)        # run.csv: the run's --set assignments

    def machine(self, name, default):
        """A machine setting the run used (run.csv), or ``default`` for a folder without one."""
        v = self.run.get(MACHINE_PREFIX + name)
        return default if v is None else float(v)

    def peak(self, name):
        """Peak |value| of a column, or None when the trace has no such column."""
        v = self.columns.get(name)
        return None if v is None or not len(v) else float(np.max(np.abs(v)))

    @property
    def overloaded(self) -> set:
        return {o["element"] for o in self.overloads}


def _rows(path, what):
    reader = csv.reader(io.StringIO(read_text(path, MAX_BYTES, what)))
    try:
        rows = [(reader.line_num, r) for r in reader if r]
    except csv.Error as exc:
        raise UsageError(f"{path}:{reader.line_num}: not readable as CSV: {exc}") from None
    if not rows:
        raise UsageError(f"{path}:1: empty, expected a header row")
    return rows


def read_run_dir(path: str) -> RunDir:
    """Read RUN_DIR/trace.csv and RUN_DIR/overloads.csv; a UsageError on anything amiss."""
    if not os.path.isdir(path):
        raise UsageError(f"{path}: not a folder written by 'eai680 run' (expected a folder "
                         "with trace.csv and overloads.csv)")
    tp = os.path.join(path, "trace.csv")
    rows = _rows(tp, "a trace.csv written by 'eai680 run'")
    (hl, header), body = rows[0], rows[1:]
    if tuple(header[:2]) != TRACE_FIXED:
        raise UsageError(f"{tp}:{hl}: expected the columns to start with "
                         f"{','.join(TRACE_FIXED)}, found {','.join(header[:2])!r}")
    data = np.empty((len(body), len(header)))
    for k, (line, r) in enumerate(body):
        if len(r) != len(header):
            raise UsageError(f"{tp}:{line}: expected {len(header)} fields, found {len(r)}")
        try:
            data[k] = [float(v) for v in r]
        except ValueError:
            bad = next(v for v in r if not _is_number(v))
            raise UsageError(f"{tp}:{line}: expected a number, found {bad!r}") from None
    cols = {}
    for j, name in enumerate(header):
        cols.setdefault(name, data[:, j])
    op = os.path.join(path, "overloads.csv")
    orows = _rows(op, "an overloads.csv written by 'eai680 run'")
    (ol, oh), obody = orows[0], orows[1:]
    if tuple(oh) != OVERLOAD_COLUMNS:
        raise UsageError(f"{op}:{ol}: expected the columns {','.join(OVERLOAD_COLUMNS)}, "
                         f"found {','.join(oh)!r}")
    overloads = []
    for line, r in obody:
        if len(r) != len(oh):
            raise UsageError(f"{op}:{line}: expected {len(oh)} fields, found {len(r)}")
        o = dict(zip(oh, r))
        for key in ("first_T", "first_t", "peak_MU", "time_over"):
            if not _is_number(o[key]):
                raise UsageError(f"{op}:{line}: {key}: expected a number, found {o[key]!r}")
            o[key] = float(o[key])
        overloads.append(o)
    rd = RunDir(path, list(header), cols, overloads)
    _read_units(rd, os.path.join(path, UNITS_FILE))
    _read_run(rd, os.path.join(path, RUN_FILE))
    return rd


def _table(path, what, columns):
    """The body rows (line, fields) of a small CSV table the run wrote, or None when the
    run did not write it: the header must start with ``columns`` and every row have
    that many fields."""
    if not os.path.exists(path):
        return None
    rows = _rows(path, what)
    (hl, head), body = rows[0], rows[1:]
    if tuple(head[:len(columns)]) != columns:
        raise UsageError(f"{path}:{hl}: expected the columns {','.join(columns)}, "
                         f"found {','.join(head)!r}")
    for line, r in body:
        if len(r) < len(columns):
            raise UsageError(f"{path}:{line}: expected {len(columns)} fields, found {len(r)}")
    return body


def _read_run(rd, rp):
    """run.csv (name, value, what), where the run wrote one; machine settings must be numbers."""
    for line, (name, value, *_) in _table(rp, "a run.csv written by 'eai680 run'", RUN_COLUMNS) or ():
        if name.startswith(MACHINE_PREFIX) and not _is_finite(value):
            raise UsageError(f"{rp}:{line}: {name}: expected a finite number, found {value!r}")
        if name == "set":
            rd.sets.append(value)
        else:
            rd.run[name] = value


def _read_units(rd, up):
    """trace.units.csv (column, unit, what), where the run wrote one: units and labels."""
    body = _table(up, "a trace.units.csv written by 'eai680 run'", UNITS_COLUMNS)
    if body is None:
        return
    labels = []
    for line, (column, unit, *_) in body:
        if column not in rd.columns:
            raise UsageError(f"{up}:{line}: column {column!r} is not in trace.csv")
        rd.units[column] = unit
        if column not in TRACE_FIXED and unit != MU_UNIT:
            labels.append(column)
    rd.labels = labels


def _is_number(v):
    """Text that reads as a float (inf and nan included: trace columns may carry them)."""
    try:
        float(v)
    except ValueError:
        return False
    return True


def _is_finite(v):
    return finite_number(v) is not None
