"""The compiled fast path (emulator/compiled.py) against the numpy path it stands in for.

Tolerances: the two paths sum the same terms in a different order only where the numpy
path hands a sum to BLAS (a small dense map's product, a stage's weighted sum): a few
ulps per step. Over a whole run that stays below compiled.COMPARE_TOL (1e-9 MU), three
orders below the solver's own error at rtol 1e-6; the located instants (events, first
overload) agree within 1e-9 s of computer time for the same reason.
"""
from __future__ import annotations

import glob
import os
import subprocess
import sys

import numpy as np
import pytest

import eai680
from eai680.blocks.kind import Group
from eai680.emulator import compiled, solver
from eai680.emulator.circuit import Circuit
from eai680.emulator.patchfile import parse_file
from eai680.emulator.solver import simulate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PATCHES = sorted(glob.glob(os.path.join(ROOT, "patches", "*.patch")))
COPYING = os.path.join(ROOT, "patches", "copying_system.patch")
TIME_TOL = 1e-9     # s of computer time: located instants (see the module docstring)
# The no-load cases ring undamped through 22 and 35 square-root kinks of P_L = 0: there
# a rounding-level difference in one step's error estimate accepts or rejects a step
# differently, and the two paths part by up to 2.3e-6 MU (measured; 765 against 762
# steps, the same 26 events). That is still 40 times below the run's own error at
# rtol 1e-6 (1e-4 of full scale against the unscaled physics: test_copying_physics.py),
# so these cases are held to SENSITIVE_TOL. Their located instants part by up to
# 2.9e-4 s of computer time (measured): P_L creeps through zero at rest, so a shift of
# 1e-6 MU moves its crossing that much; SENSITIVE_TIME is 1e-3 s (of 20-40 s runs).
SENSITIVE = {"noload-ramp", "step-noload"}
SENSITIVE_TOL, SENSITIVE_TIME = 1e-5, 1e-3

needs_numba = pytest.mark.skipif(not compiled.installed(), reason="numba not installed")


def _cases():
    for path in PATCHES:
        cases = list(parse_file(path).cases) or [None]
        for case in cases:
            yield pytest.param(path, case, id=f"{os.path.basename(path)}:{case}")


def _both(monkeypatch, model):
    """(numpy run, compiled run, the compiled run's Fast) of one model."""
    monkeypatch.setenv(compiled.JIT_ENV, "0")
    ref = simulate(model)
    monkeypatch.setenv(compiled.JIT_ENV, "1")
    seen = []
    real = compiled.Fast

    class Spy(real):
        def __init__(self, stepper):
            super().__init__(stepper)
            seen.append(self)
    monkeypatch.setattr(compiled, "Fast", Spy)
    got = simulate(model)
    return ref, got, (seen[0] if seen else None)


# ------------------------------------------------------------------- the kinds
def _groups_with_laws():
    """Every Group subclass that has a law of its own (blocks/)."""
    import eai680.blocks  # noqa: F401  (registers every kind)
    out, todo = [], list(Group.__subclasses__())
    while todo:
        cls = todo.pop()
        todo += cls.__subclasses__()
        if "law" in {k for c in cls.__mro__ if c is not Group for k in vars(c)}:
            out.append(cls)
    return out


def test_every_kind_with_a_law_has_a_tape():
    classes = _groups_with_laws()
    assert len(classes) >= 4          # multiplier, function generator, square root, division
    for cls in classes:
        assert cls.TAPE, f"{cls.__name__} has a law but no TAPE"
        assert all(op in compiled.OPS for op, *_ in cls.TAPE), cls.__name__


KINDS = """\
[machine]
until = 1
[elements]
A001 int in=P001 ic=+1
P001 pot in=+1 k=0.3
P002 pot in=A001 k=0.5
M01  mul x=A001 y=P002
F01  fn  in=A001 points=-1:-0.5, -0.2:0.1, 0.3:0.2, 1:0.9
P003 pot in=+1 k=0.4
A002 hg  in=P003 fb=M02
M02  mul x=A002 y=A002
P004 pot in=-1 k=0.8
A003 hg  in=P002 fb=M03
M03  mul x=A003 y=P004
"""


def test_each_tape_gives_its_law_bit_for_bit(tmp_path):
    p = tmp_path / "kinds.patch"
    p.write_text(KINDS)
    circ = Circuit(eai680.compile_patch(str(p)))
    rng = np.random.default_rng(7)
    kinds = set()
    for g in circ.all_groups:
        if not g.TAPE:
            continue
        kinds.add(type(g).__name__)
        n = len(g.els)
        special = np.array([0.0, -0.0, 1e-300, -1e-300, np.inf, -np.inf, np.nan, 1e308])
        for _ in range(20):
            u = [np.concatenate((rng.normal(0, 2, (40, n)), np.repeat(special, n).reshape(-1, n)))
                 for _ in range(len(g.ports()))]
            with np.errstate(all="ignore"):
                want = g.law(*u)
            np.testing.assert_array_equal(g.tape_law(*u), want, err_msg=type(g).__name__)
    assert kinds == {"MultiplierGroup", "FnGroup", "SqrtGroup", "DivGroup"}


def test_a_tape_that_reads_a_temporary_before_setting_it_is_refused(tmp_path):
    p = tmp_path / "kinds.patch"
    p.write_text(KINDS)
    circ = Circuit(eai680.compile_patch(str(p)))
    g = next(g for g in circ.all_groups if type(g).__name__ == "MultiplierGroup")

    class Bad(type(g)):
        TAPE = (("mul", "t1", "t0", "u0"),)
    bad = Bad.__new__(Bad)
    bad.__dict__.update(g.__dict__)
    with pytest.raises(ValueError, match="reads t0 before setting it"):
        compiled._tape(bad, len(g.els), 2)


# -------------------------------------------------------------- the evaluation
@needs_numba
@pytest.mark.parametrize("case", ["appendix-c", "noload-ramp", "D-sawtooth", "B-retraction"])
def test_the_program_evaluates_as_the_circuit_in_every_regime_a_run_visits(case):
    model = eai680.compile_patch(COPYING, case=case)
    sink = solver.MemorySink()
    sink.start(model)
    stepper = solver._Stepper(model, model.until_T, sink, None,
                              solver.trace_rows(model, model.until_T))
    stepper.run()
    rng = np.random.default_rng(3)
    n_sig, n_int = model.n_sig, len(model.integrators)
    seen = 0
    for circ in stepper.regimes.values():
        p = compiled.program(circ, True)
        sizes = p[compiled.LAYOUT.index("sizes")]
        b, u, regs = np.empty(sizes[2]), np.empty(sizes[3]), np.empty(sizes[4])
        for _ in range(5):
            x = rng.normal(0, 0.5, n_int)
            f, y, aux, rd = circ.deriv(x)
            ext, f_c, d_c = np.zeros(2 * n_sig + n_int), np.empty(n_int), np.empty(n_int)
            compiled._base(p, x, b, u, regs)
            compiled._signals(p, b, ext, f_c)
            compiled._dx(p, x, b, u, regs, d_c)
            scale = 1.0 + np.abs(np.concatenate((y, aux, rd))).max()
            np.testing.assert_allclose(ext, np.concatenate((y, aux, rd)), rtol=0,
                                       atol=1e-14 * scale)
            np.testing.assert_allclose(f_c, f, rtol=0, atol=1e-14 * scale)
            np.testing.assert_allclose(d_c, circ.dx(x), rtol=0, atol=1e-14 * scale)
            seen += 1
    assert seen >= 5 * 3


# ---------------------------------------------------------------------- runs
@needs_numba
@pytest.mark.parametrize("path,case", list(_cases()))
def test_every_case_runs_alike_on_both_paths(monkeypatch, path, case):
    model = eai680.compile_patch(path, case=case)
    ref, got, fast = _both(monkeypatch, model)
    assert fast is not None and fast.steps > 0, "the compiled path took no step"
    tol, t_tol = (SENSITIVE_TOL, SENSITIVE_TIME) if case in SENSITIVE else \
        (compiled.COMPARE_TOL, TIME_TOL)
    np.testing.assert_array_equal(got.T, ref.T)
    np.testing.assert_allclose(got.Y, ref.Y, rtol=0, atol=tol)
    np.testing.assert_allclose(got.peaks, ref.peaks, rtol=0, atol=tol)
    if case in SENSITIVE:
        assert got.stats["steps"] == pytest.approx(ref.stats["steps"], rel=0.01)
    else:
        assert got.stats["steps"] == ref.stats["steps"]
    assert got.stats["events"] == ref.stats["events"]
    assert [(e[1], e[2], e[3]) for e in got.events] == [(e[1], e[2], e[3]) for e in ref.events]
    np.testing.assert_allclose([e[0] for e in got.events], [e[0] for e in ref.events],
                               rtol=0, atol=t_tol)
    assert [o.element for o in got.overloads] == [o.element for o in ref.overloads]
    for a, b in zip(got.overloads, ref.overloads):
        assert a.first_T == pytest.approx(b.first_T, abs=t_tol)
        assert a.peak_MU == pytest.approx(b.peak_MU, abs=tol)
    assert (got.halted is None) == (ref.halted is None)


@needs_numba
def test_the_compiled_path_takes_nearly_every_step_of_the_thesis_run(monkeypatch):
    """Only the steps with an event or an overload threshold crossing are handed back."""
    model = eai680.compile_patch(COPYING, case="appendix-c")
    ref, got, fast = _both(monkeypatch, model)
    assert fast.steps >= 0.98 * got.stats["steps"]
    assert sum(n for why, n in fast.why.items() if why in compiled.HANDED_BACK) <= 10


HALT = """\
[machine]
until = 5
halt = 1
[elements]
P001 pot in=-1 k=0.3
A001 int in=P001
P002 pot in=A001 k=0.5
A002 sum in=P002
"""


@needs_numba
def test_a_halt_on_overload_stops_both_paths_at_the_same_instant(monkeypatch, tmp_path):
    p = tmp_path / "halt.patch"
    p.write_text(HALT)
    ref, got, fast = _both(monkeypatch, eai680.compile_patch(str(p)))
    assert ref.halted is not None and got.halted[0] == ref.halted[0] == "A001"
    assert got.halted[1] == pytest.approx(ref.halted[1], abs=TIME_TOL)
    assert got.T[-1] == pytest.approx(ref.T[-1], abs=TIME_TOL)
    np.testing.assert_allclose(got.Y, ref.Y, rtol=0, atol=compiled.COMPARE_TOL)


@needs_numba
def test_streamed_rows_are_the_kept_rows_whatever_the_chunks(monkeypatch):
    """A full chunk inside a compiled stretch hands over the chunk, then the step's
    other rows (the overflow): the rows do not depend on where chunks end."""
    monkeypatch.setenv(compiled.JIT_ENV, "1")
    model = eai680.compile_patch(COPYING, case="appendix-c")
    kept = simulate(model)

    class Sink:
        def __init__(self):
            self.T, self.Y = [], []

        def start(self, model):
            pass

        def write(self, T, Y):
            self.T.append(T.copy())
            self.Y.append(Y.copy())

        def close(self):
            pass
    monkeypatch.setattr(solver, "SINK_CHUNK_ROWS", 7)   # (rows of a step span chunks)
    sink = Sink()
    simulate(model, sink)
    assert len(sink.T) > 100
    np.testing.assert_array_equal(np.concatenate(sink.T), kept.T)
    np.testing.assert_array_equal(np.concatenate(sink.Y), kept.Y)


def test_eai680_jit_0_takes_the_numpy_path(monkeypatch):
    monkeypatch.setenv(compiled.JIT_ENV, "0")
    assert not compiled.available()
    made = []
    monkeypatch.setattr(compiled, "Fast", lambda stepper: made.append(1))
    simulate(eai680.compile_patch(COPYING, case="appendix-c", until=0.02))
    assert made == []


@needs_numba
@pytest.mark.parametrize("loaded,wall,want", [(False, 0.0, False), (False, 0.31, True),
                                              (True, 0.0, True)])
def test_auto_loads_the_compiled_path_once_a_run_is_long(monkeypatch, loaded, wall, want):
    """A short run does not pay for loading numba; a long one, or any once loaded, does."""
    monkeypatch.delenv(compiled.JIT_ENV, raising=False)
    monkeypatch.setattr(compiled, "_numba", object() if loaded else None)
    assert compiled.wanted(wall) is want
    monkeypatch.setenv(compiled.JIT_ENV, "1")
    assert compiled.wanted(0.0)
    monkeypatch.setenv(compiled.JIT_ENV, "0")
    assert not compiled.wanted(10.0)


def test_a_malformed_eai680_jit_is_an_error_not_a_default(monkeypatch):
    from eai680.errors import UsageError
    monkeypatch.setenv(compiled.JIT_ENV, "yes")
    with pytest.raises(UsageError, match="EAI680_JIT='yes': expected one of auto, 0, 1"):
        simulate(eai680.compile_patch(COPYING, case="appendix-c", until=0.02))


def test_without_numba_runs_take_the_numpy_path(monkeypatch, tmp_path):
    """The default install (no numba) imports and runs: the same trace as EAI680_JIT=0."""
    code = (
        "import sys\n"
        "sys.modules['numba'] = None\n"
        "import numpy as np, eai680\n"
        "from eai680.emulator import compiled\n"
        "from eai680.emulator.solver import simulate\n"
        "assert not compiled.available()\n"
        f"m = eai680.compile_patch({COPYING!r}, case='appendix-c', until=0.05)\n"
        "np.save(sys.argv[1], simulate(m).Y)\n")
    out = tmp_path / "y.npy"
    done = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True,
                          text=True, env=dict(os.environ, EAI680_JIT="1"), cwd=ROOT)
    assert done.returncode == 0, done.stderr
    monkeypatch.setenv(compiled.JIT_ENV, "0")
    ref = simulate(eai680.compile_patch(COPYING, case="appendix-c", until=0.05)).Y
    np.testing.assert_array_equal(np.load(out), ref)


def test_old_caches_of_other_sources_are_removed_and_the_used_one_kept(tmp_path):
    """The cache in use is marked used; a sibling unused for CACHE_KEEP_DAYS goes, a
    recent sibling and anything not a jit- cache stay."""
    day = 86400.0
    now = 1e9
    used, old, recent, other = (tmp_path / n for n in ("jit-aa", "jit-old", "jit-new", "x"))
    for d in (used, old, recent, other):
        d.mkdir()
        (d / "f.nbi").write_text("")
        os.utime(d, (now - 400 * day, now - 400 * day))
    os.utime(recent, (now - (compiled.CACHE_KEEP_DAYS - 1) * day,) * 2)
    compiled._keep_cache(str(used), now=now)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["jit-aa", "jit-new", "x"]
    assert os.path.getmtime(used) == now
    compiled._keep_cache(str(tmp_path / "jit-fresh"), now=now)   # a new one is made
    assert (tmp_path / "jit-fresh").is_dir() and used.is_dir()
