"""eai680 sweep and eai680.sweep: the variants of a batch against single runs.

Each variant of a sweep must be the single run with the same settings. The batch takes
the same steps by the same rules, so the traces normally agree to rounding (~1e-13 MU);
where rounding tips one accept/reject decision the step sequences part and the runs
differ by the solver's own error. The tolerance is therefore the solver's: 1e-6 MU at
the default rtol 1e-8 (docs/ACCURACY.md measures the global error below 1e-7 of full
scale), while a batching mistake (a coefficient of another variant, a missed event, a
wrong bit) moves a trace by far more than 1e-3 MU.
"""
from __future__ import annotations

import csv
import io

import numpy as np
import pytest
from numpy.testing import assert_allclose

import eai680
from eai680.emulator import report
from eai680.tools.sweep_cmd import ProgressBar

TOL_MU = 1e-6        # see the module docstring

SQRT_RAMP = """\
# a square-root form of c - t: faults (latch-up) at t = c when c < until
[machine]
until = 0.6
sample = 0.01
[parameters]
c = 0.5
[elements]
A001 int in=-1 label=[x/1]
A003 sum in=A001
P001 pot in=+1 k=c
A002 hg in=P001, A003 fb=M01 label=[r/1]
M01 mul x=A002 y=A002
"""


def assert_same_as_single_runs(sw, patch, case=None, until=None):
    for v in range(len(sw)):
        settings = dict(zip(sw.names, sw.values[v]))
        single = eai680.run(patch, case=case, set=settings, until=until)
        batch = sw.runs[v]
        assert batch.fault is None and batch.halted is None
        assert_allclose(batch.T, single.T, rtol=0, atol=1e-12)
        assert_allclose(batch.Y, single.result.Y, rtol=0, atol=TOL_MU)
        assert_allclose(batch.peaks, single.result.peaks, rtol=0, atol=TOL_MU)
        assert [(o.element) for o in batch.overloads] == [o.element for o in single.overloads]
        for ob, os_ in zip(batch.overloads, single.overloads):
            assert abs(ob.first_T - os_.first_T) < 1e-6
            assert abs(ob.time_over - os_.time_over) < 1e-6
        assert [(e[1], e[2], e[3]) for e in batch.events] == \
            [(e[1], e[2], e[3]) for e in single.events]
        assert_allclose([e[0] for e in batch.events], [e[0] for e in single.events],
                        rtol=0, atol=1e-9)
        for lab, sig, f in single.model.label_columns():
            assert abs(sw.final(lab)[v] - f * single.result.Y[-1, sig]) <= TOL_MU * abs(f)
            assert abs(sw.peak(lab)[v] - abs(f) * single.result.peaks[sig]) <= TOL_MU * abs(f)


def test_bouncing_ball_variants_equal_single_runs(patches_dir):
    """A textbook patch with events (every landing and lift-off is located)."""
    patch = str(patches_dir / "bouncing_ball.patch")
    sw = eai680.sweep(patch, vary={"h": "0.5:0.9:3", "w_c": [40, 60]}, traces=True)
    assert len(sw) == 6 and sw.names == ["h", "w_c"]
    assert_allclose(sw.value("h"), [0.5, 0.5, 0.7, 0.7, 0.9, 0.9])
    assert_allclose(sw.value("w_c"), [40, 60] * 3)
    assert list(sw.status) == ["ok"] * 6
    assert all(len(r.events) >= 8 for r in sw.runs)
    assert_same_as_single_runs(sw, patch)
    # the drop height is the peak of y in every variant
    assert_allclose(sw.peak("y"), sw.value("h"), rtol=1e-9)


def test_copying_patch_variants_equal_single_runs(patches_dir):
    """The Fig. A3-1 patch, case appendix-c, three spool-valve area gradients."""
    patch = str(patches_dir / "copying_system.patch")
    sw = eai680.sweep(patch, case="appendix-c", vary=["G_a=0.05,0.12,0.2"], until=0.2,
                      traces=True)
    assert_same_as_single_runs(sw, patch, case="appendix-c", until=0.2)
    # G_a = 0.05 overloads [e/.020] (the appendix's finding), G_a = 0.2 does not
    e = sw.amplifiers.index("A012")
    assert sw.overloaded[0, e] and not sw.overloaded[2, e]
    assert sw.status[0] == "overload" and sw.status[2] == "ok"


# The no-load case's square-root chains: |P_L| (A051) -> -sqrt (A052) -> its sign (A053,
# S053) -> the hole flow Q_h (P050, A050) -> its pot into P_L's integrator (P026); and the
# valve's gamma2 (A033, switched at P_L's sign) -> sqrt (A034, M02) -> gamma1 (P041, A041)
SQRT_CHAIN = ("A052", "A053", "S053", "P050", "A050", "P026",
              "A033", "A034", "M02", "P041", "A041")
SQRT_TOL_MU = 1e-4   # the chains' rounding sensitivity: P_L sits within ~1e-9 MU of 0,
                     # where sqrt moves ~3e-5 MU for a 1e-9 change; a single run with P_s
                     # moved by 1e-11 of itself moves the first chain 2.7e-5 MU (P_L 4e-8 MU),
                     # and gamma2 peaks at a sign switch of P_L, whose instant moves with it
EXTRA_EVENTS = 20    # located crossings of P_L's sign a parted step sequence adds, most
                     # flipped back at once: measured 4 and 10 (the level-by-level batch),
                     # 5 and 16 (the condensed one); the dips taken for events added 234 and 505


def test_no_load_variants_keep_the_single_runs_dips(patches_dir):
    """noload-ramp: P_L is pulled onto 0 by the sqrt|P_L| hole flow, and the interpolant
    keeps dipping across P_L = 0 while the field pushes it back. A variant that stays in
    the batch must treat those dips as the single run does (the step's error, bits
    kept): it used to locate each as two events (254 and 525 events against the single
    runs' 20). Its signals outside the square-root chain (P_L, Y_c, ...) agree within
    TOL_MU; the chain, whose step sequences part by rounding, within SQRT_TOL_MU; its
    events are the single run's, except where a parted step sequence adds a flip and its
    flip back (a few: EXTRA_EVENTS). A variant whose crossing lands where both sides pull
    onto P_L = 0 is handed to the single stepper (the batch has no sliding flow and no
    implicit steps), so its row is the single run's, exactly."""
    patch = str(patches_dir / "copying_system.patch")
    sw = eai680.sweep(patch, case="noload-ramp", vary={"P_s": [900, 1000], "G_a": [0.05, 0.1]},
                      traces=True)
    assert [r.alone for r in sw.runs] == [False, True, False, True]
    for v in range(len(sw)):
        settings = dict(zip(sw.names, sw.values[v]))
        single = eai680.run(patch, case="noload-ramp", set=settings)
        batch, model = sw.runs[v], single.model
        if batch.alone:
            assert batch.stats == single.result.stats and batch.events == single.events
            assert np.array_equal(batch.Y, single.result.Y)
            continue
        assert batch.stats["events"] <= single.result.stats["events"] + EXTRA_EVENTS
        chain = np.isin(model.signals, SQRT_CHAIN)
        assert_allclose(batch.T, single.T, rtol=0, atol=1e-12)
        for cols, tol in ((~chain, TOL_MU), (chain, SQRT_TOL_MU)):
            assert_allclose(batch.Y[:, cols], single.result.Y[:, cols], rtol=0, atol=tol)
            assert_allclose(batch.peaks[cols], single.result.peaks[cols], rtol=0, atol=tol)
        for lab, sig, f in model.label_columns():
            tol = (SQRT_TOL_MU if chain[sig] else TOL_MU) * abs(f)
            assert abs(sw.final(lab)[v] - f * single.result.Y[-1, sig]) <= tol
            assert abs(sw.peak(lab)[v] - abs(f) * single.result.peaks[sig]) <= tol


def test_a_sliding_variant_is_its_single_run(write_patch):
    """A comparator whose both sides pull onto its surface: a single run follows the
    sliding (Filippov) flow and reports the chatter; the batch, which has none, flipped
    the comparator at every tiny step and never ended (over 60 s for 3 s of computer
    time). Such a variant is now run alone by the single stepper: its row is the single
    run's, chatter message included; the variant that never reaches the surface stays
    in the batch."""
    text = """\
[machine]
until = 3
sample = 0.01
[parameters]
r = 0.5
[elements]
A001 int in=S01 ic=-0.5 label=[x/1]
C01 cmp a=A001
P001 pot in=+1 k=r
P002 pot in=-1 k=0.5
S01 switch in=P001 alt=P002 ctl=C01
"""  # x rises from -0.5 at 0.5 MU/s, reaches 0 at T = 1 and, for r = 0.5, slides there
    path = write_patch(text)
    sw = eai680.sweep(path, vary={"r": [0.5, 0.1]}, traces=True)
    assert [r.alone for r in sw.runs] == [True, False]
    single = eai680.run(path)
    assert np.array_equal(sw.runs[0].Y, single.result.Y)
    assert sw.message(0) == single.result.chatter[0].describe()
    assert "C01 chattered from T=1 s" in sw.message(0)
    other = eai680.run(path, set={"r": 0.1})
    assert not other.result.chatter and sw.message(1) == ""
    assert abs(sw.final("x")[1] - other.trace("x")[-1]) < 1e-9


def test_a_faulting_variant_does_not_stop_the_others(write_patch):
    path = write_patch(SQRT_RAMP)
    sw = eai680.sweep(path, vary={"c": [0.5, 0.7, 1.5, 0.3]}, traces=True)
    assert list(sw.status) == ["fault", "ok", "error", "fault"]
    # the square-root input c - t crosses 0 at t = c: located there
    for v, c in ((0, 0.5), (3, 0.3)):
        f = sw.runs[v].fault
        assert f.element == "A002" and "square-root" in str(f)
        assert abs(f.T - c) < 1e-6
        assert sw.message(v) == str(f)
    assert "P001" in sw.message(2) and "outside 0..1" in sw.message(2)
    single = eai680.run(path, set={"c": 0.7})
    assert_allclose(sw.runs[1].Y, single.result.Y, rtol=0, atol=TOL_MU)
    assert np.isnan(sw.final("x")[2]) and abs(sw.final("x")[1] - 0.6) < 1e-9
    assert abs(sw.final("r")[1] + np.sqrt(0.1)) < TOL_MU


RAMP_TO_K = """\
[machine]
until = 2
sample = 0.01
[parameters]
k = 1
[elements]
P001 pot in=-1 k=k/2
A001 int in=P001 label=[x/1]
"""  # x reaches k at the end


def test_the_overload_rule_is_the_single_runs(write_patch):
    """An excursion counts only once its peak passes overload * (1 + overload_tol), in a
    sweep as in a single run (one rule: solver.Lamps). A ramp ending 1e-9 past full scale
    is no overload (the batch called it one, with halt = 1 it even stopped there), 1e-3
    past is one, and with overload_tol = 0 both are; first T, time over and the halt as
    the single run's."""
    path = write_patch(RAMP_TO_K)
    sw = eai680.sweep(path, vary={"k": [1 + 1e-9, 1 + 1e-3], "overload_tol": [1e-6, 0],
                                  "halt": [0, 1]})
    assert list(sw.status) == ["ok", "ok", "overload", "halted",
                               "overload", "halted", "overload", "halted"]
    for v in range(len(sw)):
        single = eai680.run(path, set=dict(zip(sw.names, sw.values[v])))
        batch = sw.runs[v]
        assert [o.element for o in batch.overloads] == [o.element for o in single.overloads]
        for ob, os_ in zip(batch.overloads, single.overloads):
            assert abs(ob.first_T - os_.first_T) < 1e-9
            assert abs(ob.time_over - os_.time_over) < 1e-9
        assert (batch.halted is None) == (single.halted is None)
        if single.halted:
            assert batch.halted[0] == single.halted[0]
            assert abs(batch.halted[1] - single.halted[1]) < 1e-9


def test_a_variant_that_runs_away_faults_as_its_single_run(write_patch):
    """x' = 10 k x: with k = 1 the output passes 1e100 MU at T = 23.3 s, and the single
    run stops with a fault naming A001; the sweep let that variant run on to 1e173 MU and
    reported it as a mere overload. Now its row has the single run's fault, word for
    word, and the k = 0.5 variant (1e100 only at T = 46 s) runs to the end."""
    path = write_patch("[machine]\nuntil = 40\nsample = 0.1\noverload = 1000\n"
                       "[parameters]\nk = 1\n[elements]\nA001 int in=P001:10 ic=P002\n"
                       "P001 pot in=A002 k=k\nP002 pot in=+1 k=0.1\nA002 sum in=A001\n")
    sw = eai680.sweep(path, vary={"k": [1.0, 0.5]})
    assert list(sw.status) == ["fault", "overload"]
    with pytest.raises(eai680.RunFault) as single:
        eai680.run(path)
    assert sw.message(0) == str(single.value)
    assert "ran away past 1e+100 MU" in sw.message(0) and sw.message(1) == ""


def test_a_variant_over_its_step_budget_faults_as_its_single_run(patches_dir):
    """max_steps counts steps, rejected steps and located events, in a sweep as in a
    single run, and the fault says the same (solver.over_steps)."""
    patch = str(patches_dir / "mass_spring.patch")
    sw = eai680.sweep(patch, vary={"max_steps": [40, 1e6]})
    assert list(sw.status)[0] == "fault" and sw.status[1] != "fault"
    with pytest.raises(eai680.RunFault) as single:
        eai680.run(patch, set={"max_steps": 40})
    assert sw.message(0) == str(single.value)


def test_halt_stops_one_variant(write_patch):
    """halt = 1 drops one variant to HOLD at its first overload; the other runs on."""
    path = write_patch("[machine]\nuntil = 1.5\nsample = 0.01\n[elements]\n"
                       "A001 int in=-1 label=[x/1]\n")
    sw = eai680.sweep(path, vary={"halt": [0, 1]}, traces=True)
    assert list(sw.status) == ["overload", "halted"]
    assert sw.runs[1].halted[0] == "A001" and abs(sw.runs[1].halted[1] - 1.0) < 1e-9
    assert abs(sw.runs[1].T[-1] - 1.0) < 1e-9 and abs(sw.runs[0].T[-1] - 1.5) < 1e-12
    assert abs(sw.final("x")[0] - 1.5) < 1e-9 and abs(sw.final("x")[1] - 1.0) < 1e-9
    single = eai680.run(path, set={"halt": 1})
    assert_allclose(sw.runs[1].T, single.T, atol=1e-12)
    assert_allclose(sw.runs[1].Y, single.result.Y, atol=TOL_MU)


def test_sweep_csv_rows(cli, patches_dir, tmp_path):
    out = tmp_path / "sw"
    rc, stdout, err = cli("sweep", patches_dir / "bouncing_ball.patch", "--vary", "h=0.5,0.8",
                          "--vary", "g=9.81", "--out", out)
    assert rc == 0, err
    assert "2 variants (h x g)" in stdout and "2 ok" in stdout
    rows = list(csv.DictReader(io.StringIO((out / "sweep.csv").read_text())))
    assert [r["h"] for r in rows] == ["0.5", "0.8"]
    assert list(rows[0]) == ["variant", "h", "g", "status", "message", "overloads",
                             "peak_MU_A001", "peak_MU_A002", "peak_MU_A003",
                             "v_final", "v_peak", "y_final", "y_peak", "a_c_final", "a_c_peak"]
    single = eai680.run(str(patches_dir / "bouncing_ball.patch"), set={"h": 0.8})
    assert abs(float(rows[1]["y_final"]) - single.trace("y")[-1]) < 1e-6
    assert abs(float(rows[1]["peak_MU_A001"]) - single.peak("A001")) < 1e-6
    assert not (out / "variant_0").exists()


def test_sweep_traces_are_run_folders(cli, write_patch, tmp_path):
    out = tmp_path / "sw"
    rc, _, err = cli("sweep", write_patch(SQRT_RAMP), "--vary", "c=0.5,0.9", "--out", out,
                     "--traces")
    assert rc == 0, err
    rows = list(csv.DictReader(io.StringIO((out / "sweep.csv").read_text())))
    assert rows[0]["status"] == "fault" and "A002 at T=0.5" in rows[0]["message"]
    assert rows[1]["status"] == "ok" and rows[1]["message"] == ""
    header = (out / "variant_1" / "trace.csv").read_text().splitlines()[0]
    assert header.startswith("T,t,x,r,")
    assert (out / "variant_1" / "overloads.csv").exists()


@pytest.mark.parametrize("vary, message", [
    ("nosuch=1,2", "--vary nosuch: not a parameter, pot or machine setting of"),
    ("h", "--vary h: expected NAME=START:STOP:N or NAME=v1,v2,..."),
    ("h=1:2", "--vary h=1:2: expected START:STOP:N, found 2 parts"),
    ("h=1:2:0", "--vary h=1:2:0: N must be a whole number >= 1, found '0'"),
    ("h=1:2:2.5", "--vary h=1:2:2.5: N must be a whole number >= 1, found '2.5'"),
    ("h=0.5,x", "--vary h=0.5,x: 'x' is not a finite number"),
    ("h=", "--vary h=: no values"),
    ("h=nan", "--vary h=nan: 'nan' is not a finite number"),
])
def test_bad_vary_is_exit_2_with_one_line(cli, patches_dir, vary, message):
    rc, stdout, err = cli("sweep", patches_dir / "bouncing_ball.patch", "--vary", vary)
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err
    assert lines[0].startswith("error: " + message), lines[0]


def test_vary_twice_and_missing_vary(cli, patches_dir):
    rc, _, err = cli("sweep", patches_dir / "bouncing_ball.patch", "--vary", "h=1",
                     "--vary", "h=2")
    assert rc == 2 and "--vary h: given twice" in err
    rc, _, err = cli("sweep", patches_dir / "bouncing_ball.patch")
    assert rc == 2 and "--vary" in err


def test_progress_bar_only_on_a_terminal_after_a_moment():
    class Tty(io.StringIO):
        def isatty(self):
            return True
    t = Tty()
    bar = ProgressBar(t)
    bar(0.1, 0, 10, 0.2)
    assert t.getvalue() == ""            # quick: nothing yet
    bar(0.5, 4, 10, 3.0)
    bar.close()
    assert "50.0%" in t.getvalue() and "4/10 variants done" in t.getvalue()
    assert t.getvalue().endswith("\n")
    plain = io.StringIO()
    bar = ProgressBar(plain)
    bar(0.5, 4, 10, 3.0)
    bar.close()
    assert plain.getvalue() == ""


def test_sweep_columns_name_every_label_and_amplifier(patches_dir):
    sw = eai680.sweep(str(patches_dir / "first_order_decay.patch"),
                      vary={"until": [0.1]})
    cols = report.sweep_columns(sw)
    assert cols[:2] == ["variant", "until"]
    assert all(f"peak_MU_{a}" in cols for a in sw.amplifiers)
    assert all(f"{lab}_final" in cols and f"{lab}_peak" in cols for lab in sw.labels)


def test_variants_of_different_structure_run_as_separate_batches(write_patch):
    """clip = 0 has no saturation surfaces, clip = 1.2 has them: two batches, each
    variant still its single run (the clipped ramp holds at 1.2 MU)."""
    path = write_patch("[machine]\nuntil = 1.5\nsample = 0.01\n[elements]\n"
                       "A001 int in=-1 label=[x/1]\n")
    sw = eai680.sweep(path, vary={"clip": [0, 1.2, 0]}, traces=True)
    assert list(sw.status) == ["overload", "overload", "overload"]
    assert abs(sw.final("x")[1] - 1.2) < 1e-9 and abs(sw.final("x")[0] - 1.5) < 1e-9
    for v, clip in enumerate((0, 1.2, 0)):
        single = eai680.run(path, set={"clip": clip})
        assert_allclose(sw.runs[v].Y, single.result.Y, rtol=0, atol=TOL_MU)


MODES = """\
[machine]
until = 1
sample = 0.01
[parameters]
release = 0.33
[elements]
A090 int in=-1 label=[ramp/1]
A001 int in=+1 ic=A090 mode=IC label=[held/1]
P001 pot in=-1 k=release
C01  cmp a=A090 b=P001
A002 int in=-1 ic=A090 reset=!C01 label=[released/1]
F01  fn in=A090 points=0:0, 0.3:0.3, 0.6:0, 1:0.4 label=[shape/1]
"""


def test_integrator_modes_and_function_generator_per_variant(write_patch):
    """Tracking IC, reset logic releasing an integrator at a variant's own instant, and a
    function generator's latched segment: each variant its single run, and the released
    integrator follows its closed form (-T until the release, then rising at 1/s)."""
    path = write_patch(MODES)
    sw = eai680.sweep(path, vary={"release": [0.2, 0.33, 0.5]}, traces=True)
    assert list(sw.status) == ["ok"] * 3
    assert_same_as_single_runs(sw, path)
    for v, rel in enumerate((0.2, 0.33, 0.5)):
        r = sw.runs[v]
        col = r.model.sig_index["A002"]
        expect = np.where(r.T < rel, -r.T, -rel + (r.T - rel))
        assert_allclose(r.Y[:, col], expect, rtol=0, atol=1e-9)


def test_python_api_messages_name_its_arguments(patches_dir):
    """From Python the messages say vary / set, as the API's other messages do."""
    path = str(patches_dir / "bouncing_ball.patch")
    with pytest.raises(eai680.UsageError, match=r"^vary nosuch: not a parameter, pot or "
                                                r"machine setting of"):
        eai680.sweep(path, vary={"nosuch": [1, 2]})
    with pytest.raises(eai680.UsageError, match=r"^vary h=1:2: expected START:STOP:N"):
        eai680.sweep(path, vary=["h=1:2"])
    with pytest.raises(eai680.UsageError, match=r"^machine setting 'rtol' must be between 0 "
                                                r"and 1, got 2 \(from vary rtol\)$"):
        eai680.sweep(path, vary={"rtol": "2"})


def test_batch_evaluation_is_each_variants_circuit(patches_dir):
    """The batch's packed, signal-major evaluation (union rows in layers, gathered Parts,
    scratch arrays) computes for every row what that variant's own Circuit computes, for
    the whole batch and for a subset with repeats, also after bits change (new union
    entries, a re-layout). Only the order of a row's sum may differ: 1e-12 relative."""
    from eai680.emulator.batch import build
    patch = eai680.load(str(patches_dir / "copying_system.patch"))
    models = [eai680.compile_patch(patch, case="appendix-c",
                                   set={"omega": om, "G_a": ga})
              for om, ga in ((10, 0.05), (150, 0.1), (300, 0.2), (75, 0.15))]
    [(_, bc)] = build(models)
    rng = np.random.default_rng(3)
    for trial in range(4):
        x = rng.uniform(-0.6, 0.6, (len(models), bc.n_int))
        for v, c in enumerate(bc.circs):
            bits = c.consistent_bits(x[v]) if trial % 2 == 0 else \
                rng.integers(0, 2, bc.n_surf).astype(bool)
            bc.set_bits(v, bits)
        for idx in (None, np.array([2, 0, 2, 3])):
            rows = np.arange(len(models)) if idx is None else idx
            part = bc.part(idx)
            dx, y, aux, rd = bc.deriv(x[rows], part)
            sv = bc.surface_values(y, aux, rd, part)
            assert_allclose(bc.rates(x[rows], part), dx, rtol=0, atol=0)
            assert_allclose(bc.surfaces_at(x[rows], part), sv, rtol=0, atol=0)
            for j, v in enumerate(rows):
                c = bc.circs[v]
                want = c.deriv(x[v])
                # the batch's aux holds the raw outputs of bc.nl_sig, the circuit's aux
                # every signal, zero where there is no raw output
                assert not np.delete(want[2], bc.nl_sig).any()
                for got, exp in zip((dx[j], y[j], aux[j], rd[j]),
                                    (want[0], want[1], want[2][bc.nl_sig], want[3])):
                    assert_allclose(got, exp, rtol=1e-12, atol=1e-12)
                assert_allclose(sv[j], c.surface_values(*want[1:]), rtol=1e-12, atol=1e-12)


def test_regime_batch_rows_are_its_own_maps(patches_dir):
    """The rows a batch stacks per variant (Regime.batch_rows) are the regime's own
    condensed maps: its port rows reproduce the ports its laws read, F every signal,
    D the raw integrator inputs and Dop the derivatives, at random states and bits."""
    patch = eai680.load(str(patches_dir / "copying_system.patch"))
    from eai680.emulator.circuit import Circuit
    c = Circuit(eai680.compile_patch(patch, case="appendix-c", set={"omega": 150}))
    rng = np.random.default_rng(5)
    for trial in range(4):
        c.set_bits(rng.integers(0, 2, len(c.off0)).astype(bool))
        x = rng.uniform(-0.6, 0.6, c.n_int)
        b = c.base(x).copy()
        *ports, F, D, Dop = c.reg.batch_rows()
        assert len(ports) == len(c.reg.steps) > 0
        for rows, (known, calls) in zip(ports, c.reg.batch_layout()):
            u = rows.apply(b[:known])
            for g, parts, out in calls:
                assert_allclose(g.law(*[u[p] for p in parts]), b[out], rtol=1e-12, atol=1e-12)
        dx, y, aux, rd = c.deriv(x)
        for rows, want in ((F, y), (D, rd), (Dop, dx)):
            assert_allclose(rows.apply(b), want, rtol=1e-12, atol=1e-12)


def test_sweep_leaves_the_garbage_collector_as_it_was(patches_dir):
    """The sweep holds the collector off while compiling and freezes what it compiled
    while the batch runs; afterwards (also after bad input) it is as it was."""
    import gc
    patch = str(patches_dir / "bouncing_ball.patch")
    assert gc.isenabled() and gc.get_freeze_count() == 0
    eai680.sweep(patch, vary={"h": [0.5, 0.7]}, until=0.5)
    assert gc.isenabled() and gc.get_freeze_count() == 0
    with pytest.raises(eai680.UsageError):
        eai680.sweep(patch, vary={"rtol": [2.0, 3.0]})
    assert gc.isenabled() and gc.get_freeze_count() == 0
    gc.disable()
    try:
        eai680.sweep(patch, vary={"h": [0.5]}, until=0.5)
        assert not gc.isenabled()
    finally:
        gc.enable()


def _layout(u):
    return (list(u.keys), u.perm.tolist(), [(sl.start, sl.stop, n) for sl, n in u.layers])


def test_a_regimes_variants_put_at_once_are_put_one_after_another():
    """Union.put_groups, which puts the variants of one pattern at once, gives the
    coefficients and the layouts (which keys are kept, in what order) that put() for each
    variant in turn gives: also where patterns bring new keys part way through, and a
    re-layout drops the keys that the variants put before it no longer use (so a put of
    every variant first and one re-layout after would not do)."""
    from eai680.emulator.batch import Union
    from eai680.emulator.circuit import Rows
    rng = np.random.default_rng(11)
    n_rows, B = 5, 9
    for trial in range(40):
        pats = []
        for _ in range(4):
            entries = sorted({(int(r), int(s)) for r, s in rng.integers(0, n_rows, (6, 2))})
            entries += entries[:1] if trial % 3 == 0 else []       # a repeated entry
            pats.append((np.array([r for r, _ in entries]), np.array([s for _, s in entries])))
        seq, grp = Union(n_rows, B), Union(n_rows, B)
        for u in (seq, grp):                                    # a layout to start from
            for v in range(B):
                row, src = pats[v % 2]
                u.put(v, Rows(n_rows, (row, src, rng.normal(size=len(row)) * 0 + v + 1.0)))
        vs = rng.permutation(B)[:int(rng.integers(1, B + 1))]
        which = rng.integers(0, len(pats), len(vs))
        coef = [rng.normal(size=(len(pats[w][0]), len(vs))) for w in range(len(pats))]
        coef[0][0] = -0.0                                       # (0.0 + -0.0 is 0.0)
        for i, v in enumerate(vs):
            row, src = pats[which[i]]
            seq.put(v, Rows(n_rows, (row, src, coef[which[i]][:, i])))
        groups = []
        for w in range(len(pats)):
            pos = np.flatnonzero(which == w)
            if len(pos):
                groups.append((pos, *pats[w], coef[w][:, pos]))
        grp.put_groups(vs, groups)
        assert _layout(grp) == _layout(seq)
        assert grp.coef.tobytes() == seq.coef.tobytes()


def test_latching_many_variants_at_once_is_latching_each(patches_dir):
    """BatchCircuit.latch (each regime condensed once and copied into all its
    variants' columns at once) leaves the batch as set_bits with the maps of
    Stack.latch, variant after variant, does: coefficients, layouts, bits, modes,
    the groups' arrays, bit for bit."""
    from eai680.emulator.batch import build
    patch = eai680.load(str(patches_dir / "copying_system.patch"))
    models = [eai680.compile_patch(patch, case="appendix-c", set={"omega": om, "G_a": ga})
              for om in (10, 150, 300) for ga in (0.05, 0.2)]
    (_, one), = build(models)
    (_, many), = build(models)
    rng = np.random.default_rng(7)
    for trial in range(6):
        vs = rng.permutation(len(models))[:int(rng.integers(1, len(models) + 1))]
        bits = rng.integers(0, 2, (len(vs), one.n_surf)).astype(bool)
        bits[::2] = bits[0]                                     # shared regimes
        rows = one.condense(vs, bits)
        for v in vs:
            one.set_bits(v, None, rows[v])
        many.latch(vs, bits)
        for a, b in zip(one.maps + [one.S], many.maps + [many.S]):
            assert _layout(a) == _layout(b)
        assert one.coef_block.tobytes() == many.coef_block.tobytes()
        assert one.flag_block.tobytes() == many.flag_block.tobytes()
        assert one.float_block.tobytes() == many.float_block.tobytes()
        assert one.group_block.tobytes() == many.group_block.tobytes()
