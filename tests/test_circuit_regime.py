"""The condensed evaluation of a latched regime (circuit.Regime) against the level-by-level
evaluation it replaces in a single run (the one a sweep's batch still uses).

Level by level: y holds +1 and the states, each level's linear outputs are its condensed
rows applied to y, each nonlinear group writes its outputs (Group.evaluate), rd = D y.
The condensed form substitutes the rows across the levels onto the base values, so the
two differ by rounding only: a few products of pot settings and gains on values of a few
MU, hence the tolerance of 1e-12 MU. Every kind with a group or a regime bit is in the
test circuit, with and without the machine's clip, under consistent and random bits.
"""
from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

import eai680
from eai680.blocks.kind import ONE
from eai680.emulator import circuit as circuit_mod
from eai680.emulator.circuit import Circuit, Mismatch, Regime, Stack, _stack
from eai680.emulator.dopri import dp_step
from eai680.emulator.patchfile import parse_text

TOL = 1e-12  # MU: rounding of condensed products (see the module docstring)

ALL_KINDS = """\
[machine]
until = 1
sample = 0.1
{machine}
[elements]
A090 int in=-1 label=[ramp/1]
A081 int in=A083 label=[s/1]
A082 int in=A081 ic=-1 label=[c/1]
A083 sum in=A082
P001 pot in=-1 k=0.33
C01 cmp a=A090 b=P001
A001 int in=-1 ic=A081 reset=C01 label=[track/1]
M01 mul x=A081 y=A082
F01 fn in=A081 points=-1:0.5, 0:0, 0.5:0.25, 1:1
A010 abs in=A081
A011 sum in=A010, M01, F01 max=0.5 min=-0.5 label=[lim/1]
P020 pot in=A082 k=0.25
A020 hg in=P020 fb=M20 label=[root/1]
M20 mul x=A020 y=A020
A031 sum in=+1, A010
A030 hg in=A081 fb=M30 label=[quot/1]
M30 mul x=A030 y=A031
A040 sum in=A030, A020, M01, A001 label=[out/1]
"""


def level_by_level(circ, x):
    """(dx, y, aux, rd) the way the circuit evaluated before the condensed form."""
    y, aux = np.zeros(circ.n_sig), np.zeros(circ.n_sig)
    y[ONE] = 1.0
    y[circ.int_sig] = x
    for (_, lin_idx, groups), rows in zip(circ.groups, circ.lin):
        if rows is not None:
            y[lin_idx] = rows.apply(y)
        for g in groups:
            g.evaluate(y, aux, circ)
    rd = circ.D.apply(y)
    return rd * circ.opmask, y, aux, rd


def models():
    for machine in ("", "clip = 1.1"):
        yield eai680.compile_patch(parse_text(ALL_KINDS.format(machine=machine), "all.patch"))
    p = eai680.load("patches/copying_system.patch")
    for case in ("appendix-c", "D-sawtooth", "noload-ramp", "B-retraction"):
        yield eai680.compile_patch(p, case=case)


def test_condensed_regime_equals_level_by_level():
    rng = np.random.default_rng(7)
    for model in models():
        circ = Circuit(model)
        n_surf = len(model.surfaces)
        for k in range(12):
            x = model.x0 + rng.normal(size=len(model.x0)) * 0.4
            bits = circ.consistent_bits(x) if k % 2 else rng.random(n_surf) < 0.5
            circ.set_bits(bits)
            want = level_by_level(circ, x)
            got = circ.deriv(x)
            for a, b in zip(got, want):
                assert_allclose(a, b, rtol=0, atol=TOL)
            assert_allclose(circ.dx(x), want[0], rtol=0, atol=TOL)
            y, aux = circ.signals(x)
            assert_allclose(y, want[1], rtol=0, atol=TOL)
            assert_allclose(aux, want[2], rtol=0, atol=TOL)


def test_batched_condensed_evaluation_is_the_single_one():
    """A batch of states evaluates row for row as each state alone (bit for bit)."""
    model = eai680.compile_patch(parse_text(ALL_KINDS.format(machine="clip = 1.1"), "a.patch"))
    circ = Circuit(model)
    X = model.x0 + np.random.default_rng(3).normal(size=(5, len(model.x0))) * 0.4
    circ.set_bits(circ.consistent_bits(X[0]))
    batch = circ.deriv(X)
    dxb = circ.dx(X)
    for i, x in enumerate(X):
        for a, b in zip(batch, circ.deriv(x)):
            assert np.array_equal(a[i], b)
        assert np.array_equal(dxb[i], circ.dx(x))


def test_a_step_evaluates_in_full_only_its_last_stage():
    """The five inner stages need dx alone; deriv (y, aux, rd too) only at x1."""
    model = eai680.compile_patch("patches/copying_system.patch", case="appendix-c")
    circ = Circuit(model)
    circ.set_bits(circ.consistent_bits(model.x0))
    calls = {"deriv": 0, "dx": 0}

    def deriv(x):
        calls["deriv"] += 1
        return circ.deriv(x)

    def dx(x):
        calls["dx"] += 1
        return circ.dx(x)

    x = model.x0
    f0 = circ.dx(x)
    x1, K, out1, _ = dp_step(deriv, x, f0, 1e-3, dx)
    assert calls == {"deriv": 1, "dx": 5}
    x1_full, K_full, _, _ = dp_step(circ.deriv, x, f0, 1e-3)
    assert_allclose(x1, x1_full, rtol=0, atol=TOL)
    assert_allclose(K, K_full, rtol=0, atol=TOL)
    assert np.array_equal(out1[1], circ.signals(x1)[0])


def test_a_regime_is_condensed_once():
    """Regimes recur (a surface flipping back and forth): each bit pattern is condensed
    once and kept."""
    model = eai680.compile_patch(parse_text(ALL_KINDS.format(machine=""), "all.patch"))
    circ = Circuit(model)
    a = np.zeros(len(model.surfaces), dtype=bool)
    b = a.copy()
    b[0] = True
    circ.set_bits(a)
    first = circ.reg
    circ.set_bits(b)
    assert circ.reg is not first
    circ.set_bits(a)
    assert circ.reg is first


def test_a_law_writes_into_out():
    """A group's law given ``out`` fills it and returns it, with the numbers it returns
    without (the single-state evaluation writes the raw outputs into its base so)."""
    rng = np.random.default_rng(5)
    seen = set()
    for model in models():
        circ = Circuit(model)
        x = model.x0 + rng.normal(size=len(model.x0)) * 0.4
        circ.set_bits(circ.consistent_bits(x))
        y = circ.signals(x)[0]
        for g in circ.all_groups:
            if g.latched_rows(circ.reg) is not None:
                continue
            u = g.inputs(y)
            want = g.law(*u)
            out = np.full(len(g.els), np.nan)
            assert g.law(*u, out=out) is out
            assert np.array_equal(out, want, equal_nan=True)
            seen.add(type(g).__name__)
    assert {"MultiplierGroup", "SqrtGroup", "DivGroup", "FnGroup"} <= seen, seen


def test_the_crossing_test_is_the_surfaces_sign_test():
    """Circuit.crosses (every accepted step's test, both points at once, on the signed
    surfaces) says what the surface values and their latched bits say: some value of the
    wrong sign (zero agrees with either bit) at either point."""
    rng = np.random.default_rng(11)
    outcomes = set()
    for model in models():
        circ = Circuit(model)
        if not len(model.surfaces):
            continue
        for k in range(20):
            xa = model.x0 + rng.normal(size=len(model.x0)) * 0.4
            xb = xa + rng.normal(size=len(model.x0)) * 0.01
            bits = circ.consistent_bits(xa) if k % 2 else rng.random(len(model.surfaces)) < 0.5
            circ.set_bits(bits)
            oa, ob = circ.deriv(xa), circ.deriv(xb)
            want = any(np.where(circ.bits, g < 0, g > 0).any()
                       for g in (circ.surface_values(*oa[1:]), circ.surface_values(*ob[1:])))
            assert circ.crosses(oa, ob) == want
            outcomes.add(want)
    assert outcomes == {True, False}


def test_a_twin_evaluates_as_a_new_circuit_and_latches_on_its_own():
    """Circuit.twin (a stepper's circuit for each new regime) gives, in every regime, the
    numbers a new Circuit(model) gives, bit for bit; latching the twin leaves its source's
    latched groups alone (the function generator's segments are latched state)."""
    rng = np.random.default_rng(13)
    for model in models():
        src = Circuit(model)
        x0 = model.x0 + rng.normal(size=len(model.x0)) * 0.4
        src.set_bits(src.consistent_bits(x0))
        before = src.deriv(x0)
        twin = src.twin()
        assert twin.bits is None and twin.reg is None
        for k in range(6):
            x = model.x0 + rng.normal(size=len(model.x0)) * 0.4
            bits = rng.random(len(model.surfaces)) < 0.5
            twin.set_bits(bits)
            fresh = Circuit(model)
            fresh.set_bits(bits)
            for a, b in zip(twin.deriv(x), fresh.deriv(x)):
                assert np.array_equal(a, b)
            assert np.array_equal(twin.dx(x), fresh.dx(x))
        for a, b in zip(src.deriv(x0), before):
            assert np.array_equal(a, b)


def _variants(n, rng):
    """n models of one structure with other numbers: the test circuit's pot settings,
    gains and limiter levels moved, or the copying system's omega and G_a; and those
    of _shared_variants (sharing their clean elements)."""
    text = (ALL_KINDS.replace("k=0.33", "k={k1}").replace("k=0.25", "k={k2}")
            .replace("max=0.5 min=-0.5", "max={hi} min=-{lo}"))
    for machine in ("", "clip = 1.1"):
        yield [eai680.compile_patch(parse_text(text.format(
            machine=machine, k1=rng.uniform(0.1, 0.9), k2=rng.uniform(0.1, 0.9),
            hi=rng.uniform(0.3, 0.9), lo=rng.uniform(0.3, 0.9)), "all.patch"))
            for _ in range(n)]
    p = eai680.load("patches/copying_system.patch")
    for case in ("appendix-c", "noload-ramp"):
        yield [eai680.compile_patch(p, case=case, set={"omega": rng.uniform(10, 300),
                                                        "G_a": rng.uniform(0.05, 0.2)})
               for _ in range(n)]
    for first, others in _shared_variants(rng, n):    # (as a sweep compiles them)
        yield [first] + others


def test_a_regime_condensed_for_many_circuits_is_each_ones_own():
    """Stack.latch condenses a regime once for every circuit that latches it (one walk
    over stacked coefficients, Stacked) and gives each circuit the very maps its own
    condensation gives (Regime.batch_rows), bit for bit, and latches it as set_bits
    does (bits, opmask, ic_active, the groups' latched arrays); circuits latching other
    bits are condensed per pattern, and rows kept from earlier regimes (the Stack's) or
    latched for a subset of the circuits are the same."""
    rng = np.random.default_rng(17)
    for models_ in _variants(6, rng):
        n_surf = len(models_[0].surfaces)
        circs = [Circuit(m) for m in models_]
        stack = Stack(circs)
        for k in range(6):
            x = models_[0].x0 + rng.normal(size=len(models_[0].x0)) * 0.4
            shared = (Circuit(models_[0]).consistent_bits(x) if k % 2
                      else rng.random(n_surf) < 0.5)
            bits = [shared] * 4 + [rng.random(n_surf) < 0.5 for _ in range(2)]
            js = list(range(6)) if k < 3 else [5, 1, 3, 0]
            bits = [bits[j] for j in js]
            made = []
            stacked_init = circuit_mod.Stacked.__init__

            def counting(self, stack, cols, *a):
                made.append(len(cols))
                stacked_init(self, stack, cols, *a)

            circuit_mod.Stacked.__init__ = counting
            try:
                got = dict(stack.latch(js, bits))
            finally:
                circuit_mod.Stacked.__init__ = stacked_init
            assert len(made) == len({b.tobytes() for b in bits}) and sum(made) == len(js)
            assert sorted(got) == sorted(js)
            for j, b in zip(js, bits):
                own = Circuit(models_[j])
                own.set_bits(b)
                for a, r in zip(got[j], own.reg.batch_rows()):
                    assert a.n_rows == r.n_rows
                    for u, w in ((a.row, r.row), (a.src, r.src), (a.coef, r.coef)):
                        assert u.shape == w.shape and u.tobytes() == w.tobytes()
                c = circs[j]
                assert np.array_equal(c.bits, b) and c.reg is None
                assert c.opmask.tobytes() == own.opmask.tobytes()
                assert np.array_equal(c.ic_active, own.ic_active)
                for g, h in zip(c.all_groups, own.all_groups):
                    for name in g.VARIANT:
                        assert np.asarray(getattr(g, name)).tobytes() == \
                            np.asarray(getattr(h, name)).tobytes()
        c = circs[0]
        c.set_bits(c.bits)      # (no regime of its own: set_bits condenses one)
        assert c.reg is not None
        own = Circuit(c.m)
        own.set_bits(c.bits)
        for a, r in zip(c.deriv(x), own.deriv(x)):
            assert np.array_equal(a, r, equal_nan=True)
    kept = [e for lin, _, _ in stack.groups for e in lin]
    assert any(len(e.kept["row"]) > 1 for e in kept)       # (rows kept per the bits read)


def test_rows_that_read_other_sources_are_not_stacked():
    """Circuits whose rows read other sources cannot share one walk (Mismatch); Stack.latch
    then condenses each on its own."""
    row = _stack([[(1, 0.5), (3, 2.0)], [(1, 0.25), (3, -1.0)]])
    assert [s for s, _ in row] == [1, 3]
    assert row[0][1].tolist() == [0.5, 0.25] and row[1][1].tolist() == [2.0, -1.0]
    for rows in ([[(1, 0.5)], [(2, 0.5)]], [[(1, 0.5)], [(1, 0.5), (1, 1.0)]],
                 [[(1, 0.5), (2, 1.0)], [], [(1, 0.5), (2, 1.0), (1, 0.5), (2, 1.0)]]):
        try:
            _stack(rows)
        except Mismatch:
            continue
        raise AssertionError(f"stacked {rows}")
    # two circuits of one structure, one element's row reading another source in one
    p = eai680.load("patches/copying_system.patch")
    models_ = [eai680.compile_patch(p, case="appendix-c", set={"omega": w}) for w in (50, 90)]
    circs = [Circuit(m) for m in models_]
    bits = circs[0].consistent_bits(models_[0].x0)
    el = next(e for lin, _, _ in circs[1].groups for e in lin if len(e.row(bits)) == 1)
    el.row = lambda bits: [(ONE, 0.5), (ONE, 0.25)]
    got = dict(Stack(circs).latch(range(2), [bits, bits]))
    assert all(c.reg is not None for c in circs)     # (each condensed on its own)
    for j, c in enumerate(circs):
        own = Regime(c, bits).batch_rows()
        for a, r in zip(got[j], own):
            assert a.row.tobytes() == r.row.tobytes() and a.src.tobytes() == r.src.tobytes()
            assert a.coef.tobytes() == r.coef.tobytes()


def test_a_regime_primed_for_many_circuits_is_each_ones_own():
    """Stack.prime condenses a regime once for the circuits that will latch it and keeps
    each one's Regime where set_bits finds it (a batch's start): each evaluates as the
    regime the circuit condenses itself, bit for bit, and set_bits walks no more."""
    rng = np.random.default_rng(19)
    for models_ in _variants(5, rng):
        circs = [Circuit(m) for m in models_]
        n_surf = len(models_[0].surfaces)
        bits = [circs[0].clear_bits()] * 3 + [rng.random(n_surf) < 0.5 for _ in range(2)]
        Stack(circs).prime(range(5), bits)
        walks = []
        condense = Regime._condense

        def counting(self, *a):
            walks.append(1)
            return condense(self, *a)

        Regime._condense = counting
        try:
            for c, b in zip(circs, bits):
                c.set_bits(b)
        finally:
            Regime._condense = condense
        assert not walks
        for c, m, b in zip(circs, models_, bits):
            own = Circuit(m)
            own.set_bits(b)
            got, want = c.reg, own.reg
            for name in ("opmask", "ic_active", "off", "off_pair", "nl_sig"):
                assert getattr(got, name).tobytes() == getattr(want, name).tobytes()
            for (n, e), (n2, e2) in zip(got.port_entries + [(0, got.f_entries), (0, got.d_entries),
                                                          (0, got.dop_entries)],
                                        want.port_entries + [(0, want.f_entries),
                                                             (0, want.d_entries),
                                                             (0, want.dop_entries)]):
                assert n == n2 and all(a.tobytes() == a2.tobytes() for a, a2 in zip(e, e2))
            for _ in range(3):
                x = m.x0 + rng.normal(size=len(m.x0)) * 0.4
                for a, r in zip(c.deriv(x), own.deriv(x)):
                    assert np.array_equal(a, r, equal_nan=True)
                assert np.array_equal(c.dx(x), own.dx(x), equal_nan=True)
                X = m.x0 + rng.normal(size=(4, len(m.x0))) * 0.4
                assert np.array_equal(c.dx(X), own.dx(X), equal_nan=True)
                assert np.array_equal(c.signals(X)[0], own.signals(X)[0], equal_nan=True)


def _shared_variants(rng, n=4):
    """(first model, the others): variants as a sweep compiles them (variants.py: the
    elements no varied value reaches are the first's very objects), of the test
    circuit with a comparator level and a function generator's point moved, and of the copying
    system's omega and G_a."""
    from eai680.emulator import api
    text = ("[parameters]\nk1 = 0.33\nq = 0.25\n" + ALL_KINDS.replace("k=0.33", "k=k1")
            .replace("0.5:0.25", "0.5:q")).format(machine="")
    p = eai680.emulator.patchfile.parse_text(text, "all.patch")
    for patch, case, names, draw in (
            (p, None, ("k1", "q"), lambda: (rng.uniform(0.1, 0.9), rng.uniform(0.1, 0.9))),
            (eai680.load("patches/copying_system.patch"), "appendix-c", ("omega", "G_a"),
             lambda: (rng.uniform(10, 300), rng.uniform(0.05, 0.2)))):
        compile_one = api.variant_compiler(patch, case, None, None)
        ms = [compile_one([(k, repr(v)) for k, v in zip(names, draw())]) for _ in range(n)]
        yield ms[0], ms[1:]


def test_a_circuit_alike_another_is_its_own_circuit():
    """Circuit.alike(model, like) holds what Circuit(model) holds, bit for bit (the rows,
    offsets, each group's arrays), evaluates as it does in every regime, and takes from
    ``like`` only what is made of the very elements model shares with it: the function
    generator whose point is varied is a group of its own, and the variant latches on
    its own."""
    rng = np.random.default_rng(23)
    varied = 0
    for first, others in _shared_variants(rng):
        like = Circuit(first)
        for m in others:
            c, fresh = Circuit.alike(m, like), Circuit(m)
            for name in ("int_sig", "off0", "off1"):
                assert getattr(c, name).tobytes() == getattr(fresh, name).tobytes()
            for a, b in ((c.D, fresh.D), (c.S, fresh.S)):
                assert all(getattr(a, k).tobytes() == getattr(b, k).tobytes()
                           for k in ("row", "src", "coef"))
            assert [p.tobytes() for p in c.S_pair_at] == [p.tobytes() for p in fresh.S_pair_at]
            shared = 0
            for (lin, idx, gs), (lin2, idx2, gs2), (_, _, gs0) in zip(c.groups, fresh.groups,
                                                                       like.groups):
                assert lin == lin2 and idx.tobytes() == idx2.tobytes()
                for g, g2, g0 in zip(gs, gs2, gs0):
                    assert type(g) is type(g2) and g is not g0
                    own = any(a is not b for a, b in zip(g.els, g0.els))
                    if any(e.id == "F01" for e in g.els):
                        assert own
                        varied += 1
                    shared += not own
                    for k, v in vars(g2).items():
                        if isinstance(v, np.ndarray):
                            assert getattr(g, k).tobytes() == v.tobytes(), k
            assert shared
            for _ in range(4):
                bits = rng.random(len(m.surfaces)) < 0.5
                x = m.x0 + rng.normal(size=len(m.x0)) * 0.4
                c.set_bits(bits)
                fresh.set_bits(bits)
                for a, b in zip(c.deriv(x), fresh.deriv(x)):
                    assert np.array_equal(a, b, equal_nan=True)
        assert like.bits is None      # (the variants latched on their own)
    assert varied == 3                # (the generator's group, in each test-circuit variant)
