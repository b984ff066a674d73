"""Run outputs: the streamed trace.csv (same bytes as the number-by-number format), its
units, the summary, and the outputs of one run written as one unit."""
from __future__ import annotations

import csv
import io
import os
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

import eai680
from eai680.emulator import report
from eai680.emulator.report import TraceWriter, feed, label_unit
from reference.trace_csv import reference_trace_csv


class FakeRun:
    """A run's model with arbitrary samples: what the sink sees, without the solver."""

    def __init__(self, model, T, Y):
        self.model, self.T, self.t = model, T, T / model.time_scale
        self.result = type("R", (), {"Y": Y})()
        self._labels = {n: (s, f) for n, s, f in model.label_columns()}
        self.labels = list(self._labels)

    def trace(self, name):
        s, f = self._labels[name]
        return self.result.Y[:, s] * f


@pytest.fixture(scope="module")
def decay_model(patches_dir):
    return eai680.compile_patch(str(patches_dir / "first_order_decay.patch"))


# -------------------------------------------------------------- the trace bytes
def test_streamed_trace_is_the_same_bytes_as_the_cell_by_cell_format(patches_dir):
    r = eai680.run(str(patches_dir / "copying_system.patch"), case="appendix-c", until=0.05)
    assert report.trace_csv(r) == reference_trace_csv(r)
    # and in any chunking the solver may choose
    for chunk in (1, 7, 4096):
        buf = io.StringIO()
        feed(TraceWriter(buf), r.model, r.T, r.result.Y, chunk=chunk)
        assert buf.getvalue() == reference_trace_csv(r)


_values = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                    st.sampled_from([0.0, -0.0, 1.0, -0.8, 1e-300, 5e-324, 1e308, 0.1 + 0.2]))


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_writer_formats_any_numbers_as_the_reference(decay_model, data):
    """Every float (negative zero, nan, inf, subnormal, constant and varying columns,
    chunk borders anywhere) prints exactly as f"{v + 0.0:.10g}" does."""
    n = data.draw(st.integers(0, 40))
    Y = data.draw(arrays(np.float64, (n, decay_model.n_sig), elements=_values))
    if data.draw(st.booleans()) and n:
        Y[:, 1] = Y[0, 1]                       # a constant column
    T = np.sort(data.draw(arrays(np.float64, n, elements=st.floats(0, 1e6))))
    chunk = data.draw(st.integers(1, 50))
    buf = io.StringIO()
    with np.errstate(invalid="ignore", over="ignore"):    # inf * scale, inf - inf
        feed(TraceWriter(buf), decay_model, T, Y, chunk=chunk)
        assert buf.getvalue() == reference_trace_csv(FakeRun(decay_model, T, Y))


def test_rows_are_written_as_they_come(decay_model):
    """Each chunk is on its way to the file before the next one is produced."""
    buf = io.StringIO()
    w = TraceWriter(buf)
    w.start(decay_model)
    assert buf.getvalue() == "T,t,v,P002,A001,P001\n"
    Y = np.tile([1.0, -0.8, 0.5, 0.25], (3, 1))
    w.write(np.array([0.0, 1.0, 2.0]), Y)
    assert buf.getvalue().count("\n") == 4
    w.write(np.array([3.0]), Y[:1])
    w.close()
    assert buf.getvalue().splitlines()[-1] == "3,0.03,50,-0.8,0.5,0.25"
    assert (w.stats.rows, w.stats.T_last) == (4, 3.0)


def test_memory_of_a_streamed_trace_does_not_grow_with_its_length(decay_model, tmp_path):
    """Peak Python memory while writing 40 chunks is that of writing 4 (within 1.5x) and
    a fraction of the file: what is held is one chunk, never the trace."""
    rng = np.random.default_rng(1)
    chunk_Y = rng.standard_normal((512, decay_model.n_sig))
    peaks = []
    for n_chunks in (4, 40):
        with open(tmp_path / "trace.csv", "w", newline="") as fh:
            w = TraceWriter(fh)
            tracemalloc.start()
            w.start(decay_model)
            for k in range(n_chunks):
                w.write(np.arange(512) + 512.0 * k, chunk_Y)
            w.close()
            peaks.append(tracemalloc.get_traced_memory()[1])
            tracemalloc.stop()
    assert peaks[1] < 1.5 * peaks[0], peaks
    assert os.path.getsize(tmp_path / "trace.csv") > 5 * peaks[1]


def test_trace_stays_readable_by_csv_and_numpy(cli, patches_dir, tmp_path):
    """trace.csv has no comment line: the header is the first line for every reader."""
    rc, _, _ = cli("run", patches_dir / "first_order_decay.patch", "--out", tmp_path)
    assert rc == 0
    a = np.genfromtxt(tmp_path / "trace.csv", delimiter=",", names=True)
    assert a.dtype.names == ("T", "t", "v", "P002", "A001", "P001")
    assert a["v"][0] == 80
    with open(tmp_path / "trace.csv", newline="") as fh:
        assert next(csv.reader(fh))[:3] == ["T", "t", "v"]


# ----------------------------------------------------------------------- units
@pytest.mark.parametrize("comment, unit", [
    ("[v/100], V", "V"),
    ("[X_c/.6], [Y_c/.6], in", "in"),
    ("[a_c/500], m/s^2: fixed by the gain-10 inputs of A003 and A001", "m/s^2"),
    ("[-CTN/.05], in-sec (inferred: the text does not print it)", "in-sec"),
    ("[y/1], m (the ball starts at 0.8 MU)", "m"),
    ("[-v/5], m/s (impact speed 3.96 m/s: 0.79 MU)", "m/s"),
    ("[x/.05], N s/m; the spring", "N s/m"),
    ("[Theta2/1.35]", ""),                  # a scale with no unit stated
    ("time scale factor", ""),              # not the convention
    ("", ""),
])
def test_unit_is_read_from_the_scale_parameters_comment(write_patch, comment, unit):
    text = f"[parameters]\ns_q = 2   # {comment}\n[elements]\nP001 pot in=+1 k=0.5 label=[q/s_q]\n"
    model = eai680.compile_patch(write_patch(text))
    assert label_unit(model, "s_q") == unit
    # only a scale that is one parameter names a unit
    assert label_unit(model, "2*s_q") == "" and label_unit(model, "1") == ""


def test_units_file_and_summary(cli, patches_dir, tmp_path):
    rc, stdout, _ = cli("run", patches_dir / "copying_system.patch", "--case", "appendix-c",
                        "--until", 0.01, "--out", tmp_path)
    assert rc == 0
    with open(tmp_path / "trace.units.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    with open(tmp_path / "trace.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert rows[0] == ["column", "unit", "what"]
    assert [r[0] for r in rows[1:]] == header          # one row per trace column, in order
    units = {r[0]: r[1] for r in rows[1:]}
    assert (units["T"], units["t"]) == ("s", "s")
    assert (units["X_c"], units["Y_c"], units["e"], units["P_L"]) == ("in", "in", "in", "psi")
    assert (units["Ydot_c"], units["Q_L"], units["CTN"]) == ("in/sec", "in^3/sec", "in-sec")
    assert units["Theta2"] == "" and units["sin_wt"] == ""
    assert units["A012"] == units["P005"] == "MU"
    lines = stdout.splitlines()
    assert any(ln.strip().startswith("Y_c: final") and ln.endswith("(in)") for ln in lines)
    assert any(ln.strip().startswith("Theta2:") and ln.endswith("(unit not stated)")
               for ln in lines)


def test_summary_keeps_solver_internals_for_verbose(cli, patches_dir, tmp_path):
    p = patches_dir / "first_order_decay.patch"
    rc, stdout, _ = cli("run", p, "--out", tmp_path)
    assert rc == 0 and "steps" not in stdout and "evaluations" not in stdout
    rc, stdout, _ = cli("run", p, "--out", tmp_path, "--verbose")
    assert rc == 0
    assert stdout.splitlines()[1].startswith("solver: ")
    assert "rejected" in stdout and "circuit evaluations" in stdout


def test_summary_says_time_over_is_problem_time(cli, write_patch, tmp_path):
    path = write_patch("""\
        [machine]
        time_scale = 4
        until = 1
        sample = 0.1
        [elements]
        A001 int in=-1 label=[x/1]
        P001 pot in=A001 k=0.2
        A002 sum in=P001:10 label=[-y/2]
        """)
    rc, stdout, _ = cli("run", path, "--out", tmp_path)
    assert rc == 0
    # 2T > 1 from T = 0.5 (t = 0.125) to T = 4: 3.5 s computer, 0.875 s problem time
    assert "A002 [-y/2]: first at T=0.5 s (t=0.125 s), peak 8 MU, 0.875 s of problem time over" \
        in stdout


# --------------------------------------------------- the outputs as one unit
def outputs(d):
    return sorted(os.listdir(d))


def test_unwritable_overloads_csv_replaces_nothing(cli, patches_dir, tmp_path):
    """overloads.csv cannot be written (a folder of that name): trace.csv is not replaced
    by the new run, nothing is said to be "unchanged" that was, no temporary is left."""
    p = patches_dir / "first_order_decay.patch"
    assert cli("run", p, "--out", tmp_path)[0] == 0
    os.unlink(tmp_path / "overloads.csv")
    os.mkdir(tmp_path / "overloads.csv")
    rc, stdout, err = cli("run", p, "--out", tmp_path, "--set", "R=50e3")
    assert rc == 2 and stdout == ""
    assert err.splitlines() == [
        f"this run failed: removed the previous run's {tmp_path / 'trace.csv'}, "
        f"{tmp_path / 'trace.units.csv'}, {tmp_path / 'run.csv'}",
        f"error: {tmp_path / 'overloads.csv'}: cannot write: is a directory"]
    assert outputs(tmp_path) == ["overloads.csv"]


def test_a_failed_run_removes_the_previous_runs_outputs(cli, patches_dir, write_patch, tmp_path):
    good = patches_dir / "first_order_decay.patch"
    faulty = write_patch("""\
        [machine]
        until = 1
        [elements]
        A001 int in=+1 ic=-0.5 label=[x/1]
        A002 hg in=A001 fb=M01 label=[-r/1]
        M01 mul x=A002 y=A002
        """, "faulty.patch")
    out = tmp_path / "out"
    for bad in (["run", faulty], ["run", good, "--set", "R=oops"], ["run", tmp_path / "none"]):
        assert cli("run", good, "--out", out)[0] == 0
        assert outputs(out) == ["overloads.csv", "run.csv", "trace.csv", "trace.units.csv"]
        rc, stdout, err = cli(*bad, "--out", out)
        assert rc == 2 and stdout == ""
        assert err.splitlines()[0] == (f"this run failed: removed the previous run's "
                                       f"{out / 'trace.csv'}, {out / 'trace.units.csv'}, "
                                       f"{out / 'overloads.csv'}, {out / 'run.csv'}")
        assert outputs(out) == []                 # nothing stale, no temporary files
    # with nothing to remove, a failure is still one line
    rc, _, err = cli("run", faulty, "--out", out)
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("run fault: ")


def test_a_full_disk_or_ctrl_c_mid_trace_leaves_no_file_behind(cli, patches_dir, tmp_path,
                                                               monkeypatch):
    p = patches_dir / "first_order_decay.patch"
    assert cli("run", p, "--out", tmp_path)[0] == 0

    def full(self, T, Y):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(TraceWriter, "write", full)
    rc, _, err = cli("run", p, "--out", tmp_path)
    assert rc == 2
    assert err.splitlines()[-1] == (f"error: {tmp_path / 'trace.csv'}: cannot write: "
                                    "No space left on device")
    assert outputs(tmp_path) == []

    def interrupted(self, T, Y):
        raise KeyboardInterrupt
    monkeypatch.undo()
    assert cli("run", p, "--out", tmp_path)[0] == 0
    monkeypatch.setattr(TraceWriter, "write", interrupted)
    rc, _, err = cli("run", p, "--out", tmp_path)
    assert rc == 130
    assert err.startswith("this run failed: removed the previous run's ")
    assert outputs(tmp_path) == []


def test_out_that_is_a_file_is_refused_in_one_line(cli, patches_dir, tmp_path):
    f = tmp_path / "f"
    f.write_text("mine\n")
    rc, stdout, err = cli("run", patches_dir / "first_order_decay.patch", "--out", f)
    assert (rc, stdout) == (2, "")
    assert err == f"error: {f}: not a folder, cannot write trace.csv in it\n"
    assert f.read_text() == "mine\n"


def test_cli_run_streams_the_trace_instead_of_keeping_it(cli, tmp_path, monkeypatch):
    """eai680 run hands rows to the trace writer as the run goes: the in-memory sink (and
    its rows x columns cap) is never used, and the file is the same as an in-memory run's."""
    from eai680.emulator import api, solver

    patch = "patches/first_order_decay.patch"
    ref = report.trace_csv(api.run(patch))

    class NoMemory:
        def __init__(self):
            raise AssertionError("eai680 run kept the trace in memory")

    monkeypatch.setattr(solver, "MemorySink", NoMemory)
    rc, out, err = cli("run", patch, "--out", tmp_path)
    assert rc == 0, err
    assert (tmp_path / "trace.csv").read_text() == ref


def test_run_csv_records_every_number_in_force_exactly(cli, patches_dir, tmp_path):
    """run.csv: version, patch, case, --set as given, then every parameter and machine
    setting of the run; each number reads back to the very float the run used."""
    p = patches_dir / "copying_system.patch"
    out = tmp_path / "out"
    assert cli("run", p, "--case", "appendix-c", "--set", "P_s=900", "--set", "rtol=1e-7",
               "--until", "0.01", "--out", out)[0] == 0
    with open(out / "run.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["name", "value", "what"]
    got = {r[0]: r[1] for r in rows[1:]}
    whats = {r[0]: r[2] for r in rows[1:]}
    assert (got["eai680"], got["patch"], got["case"]) == (eai680.__version__, str(p), "appendix-c")
    assert [r[1] for r in rows if r[0] == "set"] == ["P_s=900", "rtol=1e-7"]
    model = eai680.compile_patch(str(p), case="appendix-c", set=["P_s=900", "rtol=1e-7"],
                                 until=0.01)
    params = {k[len("parameter."):]: float(v) for k, v in got.items() if k.startswith("parameter.")}
    machine = {k[len("machine."):]: float(v) for k, v in got.items() if k.startswith("machine.")}
    assert params == model.values.params and machine == model.values.machine
    assert params["P_s"] == 900 and machine["rtol"] == 1e-7 and machine["until"] == 0.01
    assert whats["parameter.P_s"].endswith("(from --set P_s)")
    assert whats["machine.overload"].startswith("overload threshold")
