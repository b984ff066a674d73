"""A sweep's compiled path (emulator/batchjit.py) against the numpy batch it stands in for.

The kernel takes each variant's quiet steps and hands every other step back to the numpy
batch, which takes it as it would have anyway; so each variant's results are those of
the numpy batch, to rounding (the kernel's sums run in another order). Where rounding
tips one accept/reject decision the step sequences part by a step and the runs differ
by the solver's own error, so the tolerance is the sweep's (TOL_MU, tests/test_sweep.py:
the solver's 1e-6 MU at rtol 1e-8). Measured: these sweeps take the same steps on both
paths and agree within 2e-13 MU, events within 3e-14 s; of the 1000-variant copying
sweep (docs/SWEEPS.md) six variants take one to three steps more or fewer, and its
peaks and labels agree within 2.3e-8 MU, its located instants within 9e-13 s.
"""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

import eai680
from eai680.emulator import batchjit, compiled

from test_sweep import RAMP_TO_K, SQRT_RAMP, TOL_MU

TIME_TOL = 1e-7          # s of computer time: events, faults, halts, first overloads
                         # (measured 9e-13 s at most, above)

needs_numba = pytest.mark.skipif(not compiled.installed(), reason="numba not installed")


def _both(monkeypatch, patch, **kw):
    """(numpy sweep, compiled sweep, the compiled sweep's BatchFast objects)."""
    monkeypatch.setenv(compiled.JIT_ENV, "0")
    ref = eai680.sweep(patch, **kw)
    monkeypatch.setenv(compiled.JIT_ENV, "1")
    made = []
    real = batchjit.BatchFast

    class Spy(real):
        def __init__(self, sp):
            super().__init__(sp)
            made.append(self)

    monkeypatch.setattr(batchjit, "BatchFast", Spy)
    return ref, eai680.sweep(patch, **kw), made


def _assert_alike(ref, got):
    assert list(got.status) == list(ref.status)
    for v in range(len(ref)):
        assert got.message(v).split(" at T=")[0] == ref.message(v).split(" at T=")[0]
        a, b = ref.runs[v], got.runs[v]
        if a is None:
            assert b is None
            continue
        assert [o.element for o in b.overloads] == [o.element for o in a.overloads]
        for ob, oa in zip(b.overloads, a.overloads):
            assert abs(ob.first_T - oa.first_T) < TIME_TOL
        assert [e[1:] for e in b.events] == [e[1:] for e in a.events]
        assert_allclose([e[0] for e in b.events], [e[0] for e in a.events], atol=TIME_TOL)
        for f in (a.fault, a.halted):
            if f is not None:
                g = b.fault if f is a.fault else b.halted
                assert abs((g.T if f is a.fault else g[1]) - (f.T if f is a.fault else f[1])) \
                    < TIME_TOL
        if a.T is not None:
            assert_allclose(b.T, a.T, rtol=0, atol=1e-12)
            assert_allclose(b.Y, a.Y, rtol=0, atol=TOL_MU)
    assert_allclose(got.peak_mu, ref.peak_mu, rtol=0, atol=TOL_MU)
    for lab in ref.labels:
        assert_allclose(got.final(lab), ref.final(lab), rtol=0, atol=TOL_MU)
        assert_allclose(got.peak(lab), ref.peak(lab), rtol=0, atol=TOL_MU)


@needs_numba
@pytest.mark.parametrize("traces", [False, True])
def test_the_copying_sweep_steps_compiled_and_alike(monkeypatch, patches_dir, traces):
    """appendix-c, omega x G_a: nearly every step is the kernel's (the rest: the steps
    with an event, a threshold crossing or the end row), and every row is the numpy
    batch's (measured: the same steps, 2e-13 MU)."""
    ref, got, made = _both(monkeypatch, str(patches_dir / "copying_system.patch"),
                           case="appendix-c", vary={"omega": "10:300:3", "G_a": [0.05, 0.2]},
                           until=0.2, traces=traces)
    steps = sum(r.stats["steps"] for r in got.runs)
    assert len(made) == 1 and made[0].steps > 0.95 * steps
    _assert_alike(ref, got)


@needs_numba
def test_events_faults_halts_and_overloads_alike(monkeypatch, patches_dir, write_patch):
    """The bouncing ball (an event at every landing), a square-root form that faults, the
    overload rule with halt: the kernel hands each of those steps back."""
    ref, got, made = _both(monkeypatch, str(patches_dir / "bouncing_ball.patch"),
                           vary={"h": "0.5:0.9:3", "w_c": [40, 60]}, traces=True)
    assert made and made[0].steps > 0
    assert all(len(r.events) >= 8 for r in got.runs)
    _assert_alike(ref, got)
    ref, got, made = _both(monkeypatch, write_patch(SQRT_RAMP),
                           vary={"c": [0.5, 0.7, 1.5, 0.3]}, traces=True)
    assert list(got.status) == ["fault", "ok", "error", "fault"] and made[0].steps > 0
    _assert_alike(ref, got)
    ref, got, made = _both(monkeypatch, write_patch(RAMP_TO_K, "ramp.patch"),
                           vary={"k": [1 + 1e-9, 1 + 1e-3], "overload_tol": [1e-6, 0],
                                 "halt": [0, 1]})
    assert "halted" in got.status and made[0].steps > 0
    _assert_alike(ref, got)


@needs_numba
def test_a_step_budget_spent_in_the_kernel_faults_as_the_numpy_batch(monkeypatch,
                                                                     patches_dir):
    ref, got, made = _both(monkeypatch, str(patches_dir / "mass_spring.patch"),
                           vary={"max_steps": [40, 1e6]})
    assert got.status[0] == "fault" and got.message(0) == ref.message(0)
    _assert_alike(ref, got)


def test_eai680_jit_0_sweeps_on_the_numpy_batch(monkeypatch, patches_dir):
    monkeypatch.setenv(compiled.JIT_ENV, "0")
    made = []
    monkeypatch.setattr(batchjit, "fast", lambda sp: made.append(1))
    sw = eai680.sweep(str(patches_dir / "bouncing_ball.patch"), vary={"h": [0.5, 0.9]})
    assert list(sw.status) == ["ok", "ok"] and not made


@needs_numba
def test_the_kernels_numbers_gathered_at_once_are_each_variants(patches_dir, write_patch):
    """BatchFast._refresh reads every variant's law parameters and domain rows from the
    batch's stacked groups and ports at once; they are, bit for bit, those read from
    each variant's own groups (``_refresh_each``), for the whole batch and a subset, with
    a square root's domain checked in some variants only (sqrt_negative)."""
    from eai680.emulator.batch import build
    from eai680.emulator.batchstep import BatchStepper
    batchjit.load()
    copying = eai680.load(str(patches_dir / "copying_system.patch"))
    # (a function generator: the numbers of the segment a variant's bits latch are law
    # parameters, which differ between variants of other bits)
    sqrt = eai680.load(write_patch(SQRT_RAMP + "F01  fn in=A001 points=0:0, 0.3:0.3, 0.6:0, "
                                   "1:0.4\n"))
    rng = np.random.default_rng(2)
    for models in ([eai680.compile_patch(copying, case="appendix-c", set={"omega": om, "G_a": ga})
                    for om in (10, 150, 300) for ga in (0.05, 0.2)],
                   [eai680.compile_patch(sqrt, set={"c": c, "sqrt_negative": s})
                    for c in (0.3, 0.5, 0.9) for s in (0, 1)]):
        (_, bc), = build(models)
        f = batchjit.BatchFast(BatchStepper(bc))
        bc.latch(np.arange(bc.n_var), rng.integers(0, 2, (bc.n_var, bc.n_surf)).astype(bool))
        assert f.PAR.any() and (not f.dom_rows or f.MC.any())
        for vs in (range(bc.n_var), [3, 0]):
            f._refresh_each(range(bc.n_var))
            want = [a.copy() for a in (f.PAR, f.MC, f.dom)]
            for a in (f.PAR, f.MC, f.dom):
                a[:, ...] = np.nan
            f._refresh_each(range(bc.n_var))
            f._refresh(vs)
            for a, b in zip(want, (f.PAR, f.MC, f.dom)):
                assert a.tobytes() == b.tobytes()
    assert len(set(map(tuple, f.PAR.T.tolist()))) > 1     # (they differ between variants)
    assert f.dom_rows and set(f.dom[3, 0].tolist()) == {0.0, 1.0}   # (the sqrt batch)
