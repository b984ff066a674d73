"""The stepper and the compiled evaluation: order, dense output, located events, batches."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

import eai680
from eai680.emulator import dopri
from eai680.emulator.circuit import Circuit

OSC = """
[machine]
until = {until}
sample = 0.05
[parameters]
w = 0.5
[elements]
P001 pot in=A002 k=w
A001 int in=P001 ic=-1 label=[c/1]
P002 pot in=A003 k=w
A002 int in=P002 label=[s/1]
A003 sum in=A001
"""  # A001 = cos(wT), A002 = sin(wT): A001' = -w A002, A002' = -w A003 = w A001


def _write(tmp_path, text, name="p.patch"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_tableau_consistency():
    """Dormand-Prince: weights sum to 1, error weights sum to 0, dense output ends at b."""
    assert dopri.B.sum() == pytest.approx(1.0, abs=1e-15)
    assert dopri.E.sum() == pytest.approx(0.0, abs=1e-15)
    assert np.allclose(dopri.P.sum(axis=1), dopri.B, atol=1e-12)  # theta = 1 reproduces x1
    assert dopri.C[-1] == 1.0


def test_oscillator_error_follows_tolerance(tmp_path):
    """cos/sin pair over 10 periods: the error shrinks with rtol at roughly 5th order.

    Error vs the analytic solution must fall by at least 30x when rtol falls 1000x
    (a first-order method, e.g. a smeared discontinuity, would give ~1000x fewer digits
    per step count; an adaptive 5th-order method lands between 1e2 and 1e3.5 here).
    """
    path = _write(tmp_path, OSC.format(until=2 * np.pi / 0.5 * 10))
    errs = []
    for rtol in (1e-6, 1e-9):
        r = eai680.run(path, set={"rtol": rtol, "atol": rtol * 1e-3})
        T = r.T
        errs.append(max(np.max(np.abs(r.trace("c") - np.cos(0.5 * T))),
                        np.max(np.abs(r.trace("s") - np.sin(0.5 * T)))))
    assert errs[1] < 2e-8
    assert errs[0] / errs[1] > 30


def test_dense_output_between_steps(tmp_path):
    """Samples fall between steps; the 4th-order interpolant keeps them within 1e-7."""
    path = _write(tmp_path, OSC.format(until=20.0).replace("sample = 0.05", "sample = 0.0137"))
    r = eai680.run(path)
    assert r.result.stats["steps"] < len(r.T) / 3   # most samples are interpolated
    np.testing.assert_allclose(r.trace("c"), np.cos(0.5 * r.T), atol=1e-7)


def test_dense_interpolant_endpoints():
    x0 = np.array([1.0, 2.0])
    K = np.random.default_rng(0).normal(size=(7, 2))
    assert np.allclose(dopri.dense(x0, 0.1, K, 0.0), x0)
    assert np.allclose(dopri.dense(x0, 0.1, K, 1.0), x0 + 0.1 * (dopri.B @ K))


def test_ramp_stop_is_located_exactly():
    """Comparator 34 ends the template ramp at X_total/|Xdot_c| * B_s, to 1e-9 s."""
    r = eai680.run("patches/copying_system.patch", case="B-extension")
    stops = [e for e in r.events if e[1] == "C34"]
    assert len(stops) == 1
    assert stops[0][0] == pytest.approx(0.5 / 1.5 * 100, abs=1e-9)
    xc = r.trace("X_c")
    assert np.max(xc) == pytest.approx(0.5, abs=1e-12)
    assert xc[-1] == pytest.approx(0.5, abs=1e-12)   # stays stopped: no re-trigger


def test_sawtooth_reverses_at_both_ends():
    r = eai680.run("patches/copying_system.patch", case="D-sawtooth-rescaled")
    corners = [e[0] / 100 for e in r.events if e[1] == "C34"]
    period = 0.15 / 6
    expect = period * np.arange(1, len(corners) + 1)
    assert len(corners) >= 10
    np.testing.assert_allclose(corners, expect, atol=1e-11)
    xc = r.trace("X_c")
    assert xc.max() <= 0.15 + 1e-12 and xc.min() >= -1e-12


def test_batched_states_match_single_evaluations():
    model = eai680.compile_patch("patches/copying_system.patch", case="appendix-c")
    circ = Circuit(model)
    X = np.random.default_rng(1).normal(size=(6, len(model.x0))) * 0.3
    circ.set_bits(circ.consistent_bits(X[0]))
    fb, yb, _, _ = circ.deriv(X)
    for i, x in enumerate(X):
        f1, y1, _, _ = circ.deriv(x)
        np.testing.assert_allclose(yb[i], y1, rtol=0, atol=1e-15)
        np.testing.assert_allclose(fb[i], f1, rtol=0, atol=1e-15)


def test_compiled_form_is_a_few_array_operations():
    """The copying circuit compiles to a handful of levels, not one step per element."""
    model = eai680.compile_patch("patches/copying_system.patch")
    n_ops = sum((1 if lin else 0) + len(nl) for lin, nl in model.levels)
    assert len(model.elements) > 60
    assert n_ops <= 12


def test_halt_stops_at_first_overload(tmp_path):
    text = """
[machine]
until = 3
halt = 1
[elements]
A001 int in=-1 label=[x/1]
"""
    r = eai680.run(_write(tmp_path, text))
    assert r.halted[0] == "A001"
    assert r.halted[1] == pytest.approx(1.0, abs=1e-12)
    assert r.T[-1] == pytest.approx(1.0, abs=1e-12)
    assert r.trace("x")[-1] == pytest.approx(1.0, abs=1e-12)


def test_clip_holds_an_integrator_and_it_recovers(tmp_path):
    """With clip = 1.1 an integrator driven down stays at -1.1 (its input still pushing),
    then leaves the clip at once when comparator C01 reverses its input at T = 2."""
    text = """
[machine]
until = 4
sample = 0.01
clip = 1.1
[elements]
P011 pot in=-1 k=0.25
A010 int in=P011 label=[clock/1]
P010 pot in=-1 k=0.5
C01  cmp a=A010 b=P010
S01  switch in=+1 alt=-1 ctl=!C01
A001 int in=S01 label=[x/1]
"""
    r = eai680.run(_write(tmp_path, text))
    x, T = r.trace("x"), r.T
    at = lambda tt: x[np.argmin(np.abs(T - tt))]  # noqa: E731
    assert at(1.0) == pytest.approx(-1.0, abs=1e-9)
    assert at(1.5) == pytest.approx(-1.1, abs=1e-9)    # held at the clip level
    assert at(2.0) == pytest.approx(-1.1, abs=1e-9)
    assert at(3.0) == pytest.approx(-0.1, abs=1e-9)    # recovered at T = 2 exactly
    assert at(4.0) == pytest.approx(0.9, abs=1e-9)
    o = {o.element: o for o in r.overloads}["A001"]
    assert o.first_T == pytest.approx(1.0, abs=1e-9)
    assert o.peak_MU == pytest.approx(1.1, abs=1e-9)
    assert o.time_over == pytest.approx(2.1 - 1.0, abs=1e-9)


def test_integrator_in_ic_tracks_a_varying_ic_input_and_leaves_from_it(tmp_path):
    """In IC the output is minus the IC input at every instant (a static mode=IC
    integrator follows a ramp); when reset logic releases it, it integrates on from the
    value it held (A002 tracks -T until C01 turns true at T = 0.33, then rises at 1/s)."""
    text = """
[machine]
until = 1
sample = 0.01
[elements]
A090 int in=-1 label=[ramp/1]
A001 int in=+1 ic=A090 mode=IC label=[held/1]
P001 pot in=-1 k=0.33
C01  cmp a=A090 b=P001
A002 int in=-1 ic=A090 reset=!C01 label=[released/1]
"""
    r = eai680.run(_write(tmp_path, text))
    T = r.T
    np.testing.assert_allclose(r.trace("held"), -T, rtol=0, atol=1e-12)
    expect = np.where(T < 0.33, -T, -0.33 + (T - 0.33))
    np.testing.assert_allclose(r.trace("released"), expect, rtol=0, atol=1e-12)


# ------------------------------------------------------- chattering (sliding)
CHATTER = """
[machine]
until = 3
sample = 0.01
[elements]
A001 int in=S01 ic=-0.5 label=[x/1]
C01 cmp a=A001
P001 pot in=+1 k=0.5
P002 pot in=-1 k=0.5
S01 switch in=P001 alt=P002 ctl=C01
"""  # x = 0.5 - 0.5 T until it reaches 0 at T = 1; then both sides push back onto x = 0


def _cli_subprocess(args, timeout):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-c", "import sys; from eai680.tools.cli import main; "
                           "sys.exit(main(sys.argv[1:]))", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_chattering_comparator_run_ends_and_says_so(tmp_path):
    """The issue's reproducer: `eai680 run` ends at once (it hung for hours) and reports
    the chattering comparator, where and how often. 60 s is ~50x an ordinary run here."""
    path = _write(tmp_path, CHATTER)
    done = _cli_subprocess(["run", path, "--out", str(tmp_path / "out")], timeout=60)
    assert done.returncode == 0, done.stderr
    line = next(ln for ln in done.stdout.splitlines() if ln.startswith("CHATTER"))
    assert "C01 chattered from T=1 s (t=1 s) to T=3 s" in line
    assert "about 1,000,000 times (switch_time 1e-06 s)" in line


def test_chattering_trace_is_the_analytic_sliding_solution(tmp_path):
    """Filippov: on x = 0 the switch output averages 0, so x stays at 0 (1e-9: the
    solver's tolerance; a chattering trace would wander by its step). The estimate of a
    real comparator's switching: period 4 tau for equal rates of 0.5 MU/s each side,
    so 2 s / 2 us = 1e6 flips and a ripple of tau * (0.5 + 0.5) MU."""
    r = eai680.run(_write(tmp_path, CHATTER))
    T = r.T
    np.testing.assert_allclose(r.trace("x"), np.maximum(0.5 - 0.5 * T, 0.0), rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.mu("S01")[T > 1.01], 0.0, atol=1e-9)
    (c,) = r.result.chatter
    assert (c.element, c.surface) == ("C01", "logic")
    assert c.T_start == pytest.approx(1.0, abs=1e-9) and c.T_end == 3.0
    assert c.flips == pytest.approx(1e6, rel=1e-6)
    assert c.ripple_MU == pytest.approx(1e-6, rel=1e-6)
    assert r.result.stats["steps"] < 200


def test_sliding_ends_where_one_side_stops_pushing(tmp_path):
    """Under bit 0 the switch passes A003 = -0.5 + 0.25 T, so dx/dT = 0.5 - 0.25 T pushes
    x back up only until T = 2: x slides on 0 for 1 < T < 2, then leaves below it as
    x = -0.125 (T - 2)^2 (exact piecewise solution; 1e-9 = the solver's tolerance)."""
    text = CHATTER.replace("alt=P002", "alt=A003") + (
        "P003 pot in=+1 k=0.25\nA002 int in=P003\n"      # -0.25 T
        "P004 pot in=+1 k=0.5\nA003 sum in=P004, A002\n")  # -(0.5 - 0.25 T)
    r = eai680.run(_write(tmp_path, text))
    T = r.T
    expect = np.where(T < 1, 0.5 - 0.5 * T, np.where(T < 2, 0.0, -0.125 * (T - 2) ** 2))
    np.testing.assert_allclose(r.trace("x"), expect, rtol=0, atol=1e-9)
    (c,) = r.result.chatter
    assert c.T_start == pytest.approx(1.0, abs=1e-9)
    assert c.T_end == pytest.approx(2.0, abs=1e-7)   # where dx/dT under bit 0 reaches 0
    assert r.events[-1][1:] == ("C01", "logic", False)


def test_only_a_surface_pushed_onto_from_the_side_taken_is_tried_for_sliding(monkeypatch,
                                                                             tmp_path):
    """A crossing that carries on away from its surface cannot slide there (sliding
    needs both sides to push onto it), so the sliding test, which latches the circuit of
    the other side, is not asked: the no-load case crosses P_L = 0 26 times, its events
    flipping two surfaces at once (each flip's other side a regime the run never
    takes), and asks it never. The chattering comparator is still asked and slides."""
    from eai680.emulator import solver

    asked = []
    slides = solver.slides
    monkeypatch.setattr(solver, "slides", lambda *a: asked.append(a[2]) or slides(*a))
    r = eai680.run("patches/copying_system.patch", case="noload-ramp")
    assert r.result.stats["events"] == 26 and not r.result.chatter
    assert asked == []
    r = eai680.run(_write(tmp_path, CHATTER))
    assert len(asked) == 1 and len(r.result.chatter) == 1


def test_comparator_with_hysteresis_still_oscillates(tmp_path):
    """Hysteresis is a real relaxation oscillation, not sliding: x runs between -h/2 and
    +h/2 (h = 0.2) at 0.5 MU/s: the first flip at x = -0.1 (T = 1.2), then one every 0.4 s."""
    r = eai680.run(_write(tmp_path, CHATTER.replace("C01 cmp a=A001", "C01 cmp a=A001 hyst=0.2")))
    assert r.result.chatter == []
    flips = [e[0] for e in r.events if e[1] == "C01"]
    np.testing.assert_allclose(flips, 1.2 + 0.4 * np.arange(len(flips)), atol=1e-9)
    assert len(flips) == 5


# ------------------------------------------------------------- stiffness, budget
STIFF = """
[machine]
until = {until}
sample = 0.001
[elements]
A001 int in=-1 rate=0.1 label=[slow/1]
A002 int in=A002, A001 rate=1e6 label=[fast/1]
"""  # slow = 0.1 T; fast' = -1e6 (fast + slow): a mode of time constant 1e-6 s


def test_stiff_circuit_runs_on_implicit_steps_naming_the_fast_element(tmp_path):
    """Finishing 10 s explicitly would take ~3e6 steps on the stability boundary (the run
    used to be refused): once stability holds the step, the run takes RODAS4 steps,
    which only accuracy and max_step (0.01 s here: 1,000 steps) limit. The answer stays
    within the default atol of the exact one, and the note names the fast element and
    the switch."""
    r = eai680.run(_write(tmp_path, STIFF.format(until=10)))
    st = r.result.stats
    assert st["implicit_steps"] > 900 and st["steps"] + st["rejected"] < 1200
    T = r.T
    np.testing.assert_allclose(r.trace("fast"), -0.1 * T + 1e-7 * (1 - np.exp(-1e6 * T)),
                               rtol=0, atol=1e-10)
    (note,) = r.result.notes
    assert note.startswith("stiff circuit: A002 leads a mode with a time constant of 1e-06 s")
    assert "linearly implicit (RODAS4) steps" in note


STIFF_UNTIL_1 = """
[machine]
until = {until}
sample = 0.001
[elements]
A001 int in=-1 rate=0.2 label=[ramp/1]
P001 pot in=-1 k=0.2
C01 cmp a=A001 b=P001
P002 pot in=A002 k=0.001
S01 switch in=A002 alt=P002 ctl=!C01
P003 pot in=A003 k=1e-5
A002 int in=S01, P003 rate=1e4 label=[fast/1]
A003 int in=+1 rate=0.1 label=[drive/1]
"""  # A002's loop has a time constant of 1e-4 s until C01 switches it to 0.1 s at T = 1


def test_implicit_steps_end_with_the_stiffness(tmp_path):
    """The 1e-4 s mode is stiff against max_step (0.01 s) until T = 1, then gone: the
    run steps implicitly before, and explicitly again a few steps after (the 3 s more
    of a run to 4 s add NONSTIFF_STEPS or so implicit steps, against ~300 steps)."""
    runs = [eai680.run(_write(tmp_path, STIFF_UNTIL_1.format(until=u))).result.stats
            for u in (1, 4)]
    short, long_ = runs
    assert short["implicit_steps"] >= 50
    assert long_["steps"] - short["steps"] >= 250
    assert long_["implicit_steps"] - short["implicit_steps"] <= 2 * dopri.NONSTIFF_STEPS


def test_stiff_run_within_budget_is_right_and_noted(tmp_path):
    """fast = -0.1 T + 1e-7 (1 - exp(-1e6 T)) (exact) within the default atol (1e-10 MU;
    measured 2e-15: the ~10 us of fast transient on explicit steps, the rest on implicit
    ones once the stiffness is detected); the run says it was stiff."""
    r = eai680.run(_write(tmp_path, STIFF.format(until=0.002)))
    T = r.T
    np.testing.assert_allclose(r.trace("fast"), -0.1 * T + 1e-7 * (1 - np.exp(-1e6 * T)),
                               rtol=0, atol=1e-10)
    (note,) = r.result.notes
    assert note.startswith("stiff circuit: A002 leads a mode with a time constant of 1e-06 s")


def test_run_budget_of_steps_and_of_wall_time(tmp_path):
    path = _write(tmp_path, OSC.format(until=200.0))
    with pytest.raises(eai680.RunFault, match=r"more than max_steps = 450 steps and events \(it reached"):
        eai680.run(path, set={"max_steps": 450})      # (max_step 0.5 s: at least 400 steps)
    with pytest.raises(eai680.RunFault, match=r"max_step = 0.5 s: the run needs at least 400 steps"):
        eai680.run(path, set={"max_steps": 399})
    with pytest.raises(eai680.RunFault, match=r"more than max_wall = 1e-06 s of wall time"):
        eai680.run(path, set={"max_wall": 1e-6, "sample": 0.0005})


def test_progress_is_reported_to_a_callback(tmp_path):
    seen = []
    eai680.run(_write(tmp_path, OSC.format(until=30.0)), set={"max_step": 0.02},
               progress=lambda *a: seen.append(a))      # >= 1,500 steps: 3 calls or more
    Ts = [s[0] for s in seen]
    assert len(seen) >= 3 and Ts == sorted(Ts) and all(s[1] == 30.0 for s in seen)


def test_progress_line_only_on_stderr_and_only_when_long():
    import io

    from eai680.tools.progress import RunProgress

    class Tty(io.StringIO):
        def isatty(self):
            return True
    plain = io.StringIO()
    p = RunProgress(plain)
    p(1.0, 10.0, 100, 2.0)                   # a short run writes nothing
    assert plain.getvalue() == ""
    p(5.0, 10.0, 500, 6.0)
    p(6.0, 10.0, 600, 7.0)                   # at most one line per PLAIN_EVERY seconds
    assert plain.getvalue() == "progress: T = 5 of 10 s (50 %), 500 steps, 6 s\n"
    tty = Tty()
    p = RunProgress(tty)
    p(2.0, 10.0, 200, 1.5)
    p.done()
    assert tty.getvalue() == ("\rprogress: T = 2 of 10 s (20 %), 200 steps, 2 s\x1b[K"
                              "\r\x1b[K")


# ------------------------------------------------ runaway outputs, no numpy warnings
def test_unstable_circuit_reports_the_runaway_and_its_overload(cli, tmp_path):
    """dx/dT = +x from 1e-3 MU: overloaded from T = ln(1000) = 6.9078 s; the run stops
    where x passes 1e100 MU (T = ln(1e103)), named, with no numpy warning on stderr
    (it used to leak three and then say "step size underflow")."""
    text = """
[machine]
until = 1000
sample = 1
[elements]
A001 int in=A002 ic=-0.001 label=[x/1]
A002 sum in=A001
"""
    rc, out, err = cli("run", _write(tmp_path, text), "--out", tmp_path / "o")
    err = "".join(ln for ln in err.splitlines(True) if not ln.startswith("progress: "))
    assert rc == 2
    assert err.startswith("run fault: A001 at T=23")
    assert "ran away past 1e+100 MU" in err
    assert "overloaded since T=6.90776 s" in err
    assert "Warning" not in err and err.count("\n") == 1


@pytest.mark.parametrize("extra, machine", [
    ("A002 dz in=A001 width=1e308\n", ""), ("", "clip = 1000\n")])
def test_extreme_levels_run_without_numpy_warnings(tmp_path, extra, machine, recwarn):
    """A dead zone 1e308 wide outputs 0; the largest clip level (1000 MU; 1e308 is now
    refused by its range) never clips here."""
    import warnings
    text = f"[machine]\nuntil = 3\n{machine}[elements]\nA001 int in=-1 label=[x/1]\n" + extra
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = eai680.run(_write(tmp_path, text))
    np.testing.assert_allclose(r.trace("x"), r.T, atol=1e-12)
    if extra:
        assert np.all(r.mu("A002") == 0.0)


def test_overflowing_scale_is_a_fault_at_the_element_not_a_warning():
    """s_Q = 1e-308 makes M03's feedback pot ~1e-309: its output overflows at T = 0."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(eai680.RunFault, match=r"^M03 at T=0 s .*not a finite number"):
            eai680.run("patches/copying_system.patch", set={"s_Q": 1e-308}, until=0.01)


# --------------------------------------------------------- overload tolerance
RAMP_TO_FULL_SCALE = """
[machine]
until = (1 + 1e-12)/0.3
sample = 0.01
{machine}
[elements]
P001 pot in=-1 k=0.3
A001 int in=P001 label=[x/1]
"""  # 0.3 T reaches 1 + 1e-12 MU at the end: past full scale by far more than rounding
#      (1/0.3 alone ends at 1.0000000000000004 on one CPU, 0.9999999999999998 on another),
#      well inside the default overload tolerance


def test_full_scale_is_not_an_overload(cli, tmp_path):
    path = _write(tmp_path, RAMP_TO_FULL_SCALE.format(machine=""))
    r = eai680.run(path)
    assert r.peak("A001") > 1.0 and r.overloads == []
    rc, out, _ = cli("run", path, "--strict", "--out", tmp_path / "o")
    assert rc == 0 and "no overloads" in out


def test_overload_tolerance_is_relative_and_settable(tmp_path):
    """Past 1 + overload_tol the excursion counts, timed from the threshold crossing."""
    r = eai680.run(_write(tmp_path, RAMP_TO_FULL_SCALE.format(machine="until = 3.4")))
    (o,) = r.overloads
    assert o.first_T == pytest.approx(1 / 0.3, abs=1e-12)
    assert o.time_over == pytest.approx(3.4 - 1 / 0.3, abs=1e-12)
    strict = eai680.run(_write(tmp_path, RAMP_TO_FULL_SCALE.format(machine="overload_tol = 0")))
    assert [o.element for o in strict.overloads] == ["A001"]


def test_copies_crossing_the_threshold_together_make_one_search(tmp_path, monkeypatch):
    """A002 and A003 copy A001 (|y| alike): the three cross the overload threshold at
    one instant, and the step's points are evaluated once for all of them (it used to be
    one search each, about 40 evaluations apiece)."""
    calls = [0]
    outputs = Circuit.outputs

    def counted(self, x, out=None):
        calls[0] += 1
        return outputs(self, x, out)

    monkeypatch.setattr(Circuit, "outputs", counted)
    base = RAMP_TO_FULL_SCALE.format(machine="until = 3.4")
    runs = []
    for text in (base, base + "A002 sum in=A001\nA003 sum in=A002\n"):
        calls[0] = 0
        runs.append((eai680.run(_write(tmp_path, text)), calls[0]))
    (one, n1), (three, n3) = runs
    assert [o.element for o in three.overloads] == ["A001", "A002", "A003"]
    assert {o.first_T for o in three.overloads} == {one.overloads[0].first_T}
    assert n3 == n1


def test_a_search_from_an_exact_zero_takes_its_halvings_at_once():
    """From an old-side end exactly on zero regula falsi makes no progress: the search
    bisects to EVENT_XTOL, and tells ``ahead`` those points first, once; it visits
    exactly them and ends where it ends without ``ahead``."""
    from eai680.emulator.solver import _bracket

    def g(u):
        return 3e-12 * u            # on zero at the step's start, then across (bit clear)

    seen, told = [], []

    def fun(u):
        seen.append(u)
        return g(u)

    plain = _bracket(g, False)
    assert _bracket(fun, False, ahead=told.append) == plain == (0.0, 2.0 ** -44)
    assert len(told) == 1 and told[0] == seen[2:] and len(seen) == 46


ZERO_START = """
[machine]
until = 1
sample = 0.1
[elements]
A001 int in=-1 label=[ramp/1]
C01 cmp a=A001
A002 int in=-1 reset=C01 label=[r/1]
"""  # C01's input is on zero at T = 0 and leaves it at once: an event a step's 1e-13 in


def test_points_evaluated_ahead_give_the_numbers_each_gets_alone(tmp_path, monkeypatch):
    """The search of ZERO_START's first event evaluates its ~45 points as one batch:
    the run is the same, bit for bit, as with every point evaluated alone (the search
    told nothing ahead), with some 40 fewer single evaluations."""
    from eai680.emulator import solver

    calls = {"one": 0, "batch": 0}
    deriv = Circuit.deriv

    def counted(self, x):
        calls["one" if np.ndim(x) == 1 else "batch"] += 1
        return deriv(self, x)

    monkeypatch.setattr(Circuit, "deriv", counted)
    path = _write(tmp_path, ZERO_START)
    runs = []
    for halvings in (solver._halvings, lambda a, b: []):
        monkeypatch.setattr(solver, "_halvings", halvings)
        calls.update(one=0, batch=0)
        runs.append((eai680.run(path).result, dict(calls)))
    (ahead, n_ahead), (alone, n_alone) = runs
    assert [e[1] for e in ahead.events] == ["C01"] and ahead.events == alone.events
    assert np.array_equal(ahead.Y, alone.Y) and np.array_equal(ahead.peaks, alone.peaks)
    assert ahead.stats == alone.stats
    assert n_ahead["batch"] == n_alone["batch"] + 1 and n_alone["one"] - n_ahead["one"] >= 40


# ----------------------------------------------------------------- streaming
class _Chunks:
    def __init__(self):
        self.calls = []

    def start(self, model):
        self.calls.append(("start", model.n_sig))

    def write(self, T, Y):
        self.calls.append(("write", T.copy(), Y.copy()))

    def close(self):
        self.calls.append(("close",))


def test_sink_gets_every_row_once_in_order_in_bounded_chunks(tmp_path):
    from eai680.emulator.solver import SINK_CHUNK_ROWS, simulate
    model = eai680.compile_patch(_write(tmp_path, OSC.format(until=20.0)),
                                 set={"sample": 0.002})
    sink = _Chunks()
    streamed = simulate(model, sink)
    kept = simulate(model)
    assert streamed.T is None and streamed.Y is None
    assert sink.calls[0] == ("start", model.n_sig) and sink.calls[-1] == ("close",)
    writes = sink.calls[1:-1]
    assert len(writes) >= 3 and all(0 < len(w[1]) <= SINK_CHUNK_ROWS for w in writes)
    T = np.concatenate([w[1] for w in writes])
    np.testing.assert_array_equal(T, kept.T)
    np.testing.assert_array_equal(np.concatenate([w[2] for w in writes]), kept.Y)
    np.testing.assert_array_equal(streamed.peaks, kept.peaks)


WIDE = OSC + "".join(f"P{i} pot in=A001 k=0.5\n" for i in range(100, 300))  # 206 signals


def _peak_bytes(fn):
    """(fn(), the most memory numpy held at once during it, bytes above the start)."""
    import tracemalloc
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        out = fn()
        return out, tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()


def test_an_in_memory_trace_is_written_in_place_once(tmp_path, monkeypatch):
    """A run without a sink writes its rows straight into the one array it returns: one
    hand-over, no chunk buffer beside it and no concatenated copy (which held the trace
    two to three times over: 4,096-row chunks, then their concatenation)."""
    from eai680.emulator import solver
    model = eai680.compile_patch(_write(tmp_path, WIDE.format(until=250.0)))
    rows = solver.trace_rows(model)
    assert rows > solver.SINK_CHUNK_ROWS      # (more rows than a sink's chunk)
    writes = []
    write = solver.MemorySink.write
    monkeypatch.setattr(solver.MemorySink, "write",
                        lambda self, T, Y: writes.append(len(T)) or write(self, T, Y))
    res, peak = _peak_bytes(lambda: solver.simulate(model))
    assert writes == [rows] and res.Y.shape == (rows, model.n_sig)
    trace = res.Y.nbytes + res.T.nbytes
    assert peak < 1.25 * trace, (peak, trace)


@pytest.mark.parametrize("text", [OSC.format(until=20.0), CHATTER], ids=["plain", "sliding"])
def test_a_finished_runs_trace_is_freed_with_its_result(tmp_path, text):
    """No reference cycle holds a run: dropping the result frees the trace at once,
    without waiting for the garbage collector (a stepper keeping a closure over itself
    held every finished trace until the next collection; at 48 MB a trace, the next
    run then paid for fresh memory, 22 ms runs taking 75)."""
    import gc
    import weakref
    from eai680.emulator.solver import simulate
    model = eai680.compile_patch(_write(tmp_path, text))
    gc.collect()
    gc.disable()
    try:
        res = simulate(model)
        assert text != CHATTER or res.chatter      # (the sliding flow was taken)
        trace = weakref.ref(res.Y)
        del res
        assert trace() is None
    finally:
        gc.enable()


def test_a_short_run_to_a_sink_holds_no_more_rows_than_it_has(tmp_path):
    """A sink's chunk is SINK_CHUNK_ROWS rows at most, and never more than the run."""
    from eai680.emulator import solver
    model = eai680.compile_patch(_write(tmp_path, WIDE.format(until=2.0)))
    sink = _Chunks()
    _, peak = _peak_bytes(lambda: solver.simulate(model, sink))
    (w,) = [c for c in sink.calls if c[0] == "write"]
    assert len(w[1]) == solver.trace_rows(model) == 41
    assert peak < 0.25 * solver.SINK_CHUNK_ROWS * model.n_sig * 8, peak


def test_sink_is_closed_with_the_rows_so_far_on_a_fault(tmp_path):
    from eai680.emulator.solver import simulate
    model = eai680.compile_patch(_write(tmp_path, OSC.format(until=200.0)),
                                 set={"max_steps": 450})
    sink = _Chunks()
    with pytest.raises(eai680.RunFault):
        simulate(model, sink)
    assert sink.calls[-1] == ("close",)
    T = np.concatenate([c[1] for c in sink.calls if c[0] == "write"])
    assert len(T) > 100 and np.all(np.diff(T) > 0)


def test_a_trace_too_big_for_memory_is_refused_before_the_run(cli, tmp_path, monkeypatch):
    """The issue's wide patch: until = 5, sample = 1e-6 and 1,200 labelled pots would be
    5,000,001 rows x 1,203 columns (T and the 1,202 signals, "+1" included) = 44.8 GiB
    (it died in numpy's allocation)."""
    pots = "".join(f"P{i:03d} pot in=A001 k=0.5 label=[p{i}/1]\n" for i in range(1, 1000))
    pots += "".join(f"P{i} pot in=A001 k=0.5 label=[p{i}/1]\n" for i in range(1000, 1201))
    text = ("[machine]\nuntil = 5\nsample = 0.000001\n[elements]\n"
            "A001 int in=-1 label=[x/1]\n" + pots)
    path = _write(tmp_path, text)
    with pytest.raises(eai680.UsageError, match=r"5,000,001 rows x 1,203 columns = 44\.8 GiB"):
        eai680.run(path)
    # the CLI streams the trace to disk instead: refused before the run when trace.csv
    # would not fit (T, t, the 1,201 labels and the 1,201 signals: 2,404 columns)
    free = 100e9
    monkeypatch.setattr(shutil, "disk_usage", lambda d: shutil._ntuple_diskusage(free, 0, free))
    rc, out, err = cli("run", path, "--out", tmp_path / "o")
    assert rc == 2 and out == "", err
    assert err.startswith("error: trace.csv would take about 144 GB (5,000,001 rows x 2,404 "
                          "columns), more than the 100 GB free"), err
    assert not (tmp_path / "o" / "trace.csv").exists()


SQRT_LEAK = """
[machine]
until = 0.1
sample = 0.001
[parameters]
c = 1e-5
t0 = 0.05
k = 0.1
[elements]
P005 pot in=-1 k=c
P006 pot in=+1 k=c*t0
A005 int in=P005 ic=P006 label=[u/1]
A006 sum in=A005
A001 int in=A006, P002 label=[x/1]
A002 abs in=A001
A003 hg in=A002 fb=M01
M01 mul x=A003 y=A003
A004 sum in=A003
C01 cmp a=A001
S01 switch in=A004 alt=A003 ctl=C01
P002 pot in=S01 k=k label=[q/1]
"""  # dx/dT = u - k sgn(x) sqrt|x|, u = c (T - t0): the copying system's hole flow at P_L = 0


def test_a_stiff_pull_onto_a_surface_is_not_a_storm_of_events(tmp_path):
    """x follows x* = sgn(u) (u/k)^2 (below 2.5e-11 here) under a pull whose slope is
    infinite at 0: an explicit step overshoots it, so the interpolant keeps dipping across
    x = 0 while the field there pushes x back. Such dips are the step's error, not
    crossings: the run keeps the bits (it used to flip them twice per dip: ~290 events
    and ~700 rejected steps). What remains is the one real crossing, where u and so x*
    change sign (shortly after t0: x lags x* by its relaxation time), and x within
    1e-9 of x* (10 x atol: the stiff pull holds the state within a few atol of x*)."""
    r = eai680.run(_write(tmp_path, SQRT_LEAK))
    st = r.result.stats
    assert [e[1:] for e in r.events] == [("A002", "sign", True), ("C01", "logic", True)]
    assert r.events[0][0] == pytest.approx(0.05, abs=1e-3)
    assert st["rejected"] <= 5 and st["dips"] > 100
    u = r.trace("u")
    np.testing.assert_allclose(r.trace("x"), np.sign(u) * (u / 0.1) ** 2, rtol=0, atol=1e-9)


def test_two_elements_watching_one_condition_are_located_once(tmp_path, monkeypatch):
    """C02 watches -s, C01 s: every crossing of one is a crossing of the other. The
    second watcher adds no search of its own, only the sliding test of its flip (three
    evaluations); it used to be searched again (about 18 evaluations a crossing)."""
    calls = [0]
    deriv = Circuit.deriv

    def counted(self, x):
        calls[0] += 1
        return deriv(self, x)

    monkeypatch.setattr(Circuit, "deriv", counted)
    base = OSC.format(until=20) + "C01 cmp a=A002\n"
    runs = []
    for text in (base, base + "A004 sum in=A002\nC02 cmp a=A004\n"):
        calls[0] = 0
        runs.append((eai680.run(_write(tmp_path, text)), calls[0]))
    (one, n1), (two, n2) = runs
    crossings = sum(e[1] == "C02" for e in two.events)
    assert crossings >= 3 and [e[0] for e in two.events if e[1] == "C01"] == \
        [e[0] for e in one.events]
    assert n2 - n1 <= 3 * crossings


def test_regime_circuits_are_reused_and_bounded():
    """A regime seen lately keeps its latched circuit (flipping back costs no
    re-latching); at most REGIME_CACHE are kept, and the run's own is never re-latched."""
    from eai680.emulator.api import compile_patch
    from eai680.emulator.solver import REGIME_CACHE, _Stepper

    model = compile_patch(eai680.load("patches/copying_system.patch"), case="noload-ramp")
    st = _Stepper(model, model.until_T, None, None)
    own, own_bits = st.circ, st.bits.copy()
    patterns = [np.array([(k >> i) & 1 for i in range(len(own_bits))], dtype=bool)
                for k in range(3 * REGIME_CACHE)]
    for bits in patterns + patterns[:2]:
        c = st._latched(bits)
        assert np.array_equal(c.bits, bits)
        assert len(st.regimes) <= REGIME_CACHE
    assert st._latched(patterns[1]) is c is st._latched(patterns[1])
    assert st.circ is own and np.array_equal(own.bits, own_bits)


def test_the_mid_point_interpolant_is_dense_at_one_half():
    """dense_mid (every accepted step's middle) gives dense's numbers at 0.5, bit for bit."""
    rng = np.random.default_rng(2)
    for n in (1, 3, 7):
        x, K = rng.normal(size=n), rng.normal(size=(7, n))
        for h in (1e-3, 0.37, 2.0):
            assert np.array_equal(dopri.dense_mid(x, h, K), dopri.dense(x, h, K, 0.5))
