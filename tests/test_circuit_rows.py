"""The condensed sparse linear maps of circuit.py: the same map as the dense solve, at a
cost that grows with the connections.

A level's linear elements satisfy y_lin = A y_lin + C y_other under latched bits; the
dense answer is K = (I - A)^-1 C. ``condense`` substitutes rows in evaluation order
instead; both must give the same K (to rounding: 1e-12 relative, a few products of pot
settings), and the number of stored entries must grow like the number of wires.
"""
from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

import eai680
from eai680.emulator.circuit import Circuit
from eai680.emulator.patchfile import parse_text


def oscillators(n):
    """N independent damped oscillators (3 amplifiers, 3 pots each)."""
    lines = ["[machine]", "until = 1", "sample = 0.1", "[elements]"]
    for k in range(n):
        w = 0.5 + 0.5 * k / max(n - 1, 1)
        a, b, c = (f"A{3 * k + i:04d}" for i in (1, 2, 3))
        pa, pb, pc = (f"P{3 * k + i:04d}" for i in (1, 2, 3))
        lines += [f"{a} int in={pa}, {pb}", f"{b} int in={a} ic={pc}",
                  f"{c} sum in={b} label=[x{k}/1]", f"{pa} pot in={c} k={w * w!r}",
                  f"{pb} pot in={a} k={0.02 * w!r}", f"{pc} pot in=+1 k=0.5"]
    return "\n".join(lines) + "\n"


def dense_map(lin, bits, n_sig):
    pos = {el.sig: i for i, el in enumerate(lin)}
    A, C = np.zeros((len(lin), len(lin))), np.zeros((len(lin), n_sig))
    for i, el in enumerate(lin):
        for s, c in el.row(bits):
            if s in pos:
                A[i, pos[s]] += c
            else:
                C[i, s] += c
    return np.linalg.solve(np.eye(len(lin)) - A, C)


def test_condensed_rows_equal_the_dense_solve(patches_dir):
    for case in ("appendix-c", "B-retraction", "D-sawtooth"):
        model = eai680.compile_patch(str(patches_dir / "copying_system.patch"), case=case)
        circ = Circuit(model)
        circ.set_bits(circ.consistent_bits(model.x0))
        for (lin, _, _), rows in zip(circ.groups, circ.lin):
            if not lin:
                continue
            K = np.zeros((len(lin), model.n_sig))
            np.add.at(K, (rows.row, rows.src), rows.coef)
            assert_allclose(K, dense_map(lin, circ.bits, model.n_sig), rtol=1e-12, atol=1e-15)


def test_stored_entries_grow_with_the_wires():
    counts = {}
    for n in (10, 40):
        model = eai680.compile_patch(parse_text(oscillators(n), "osc.patch"))
        circ = Circuit(model)
        circ.set_bits(circ.consistent_bits(model.x0))
        counts[n] = (sum(len(r.src) for r in circ.lin if r is not None), len(circ.D.src))
    # 4x the oscillators: exactly 4x the entries (a dense map would hold 16x)
    assert counts[40] == (4 * counts[10][0], 4 * counts[10][1])
    assert counts[10][0] <= 4 * 10          # a few entries per oscillator


def _special_rows(rng, rows, cols):
    """Rows of values with the awkward ones mixed in: -0.0, 0.0, +-inf, NaN, tiny, huge."""
    v = rng.standard_normal((rows, cols)) * 10.0 ** rng.integers(-300, 300, (rows, cols))
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -1.7e308])
    mask = rng.random((rows, cols)) < 0.3
    v[mask] = rng.choice(special, mask.sum())
    return v


def test_a_gather_writes_into_out_the_values_it_returns():
    from eai680.emulator.circuit import Gather
    rng = np.random.default_rng(1)
    src = rng.integers(0, 40, 120)
    coef = np.concatenate([[0.0, -0.0, 1.0, -1.0], rng.standard_normal(116)])
    g = Gather((np.arange(120), src, coef))
    v = _special_rows(rng, 7, 40)
    out = np.full((7, 120), 99.0)
    with np.errstate(all="ignore"):
        assert g.apply(v, out=out) is out
        ref = g.apply(v)
    np.testing.assert_array_equal(out, ref)
    assert np.array_equal(np.signbit(out), np.signbit(ref))


def test_a_gathers_peak_from_its_sources_is_the_peak_of_its_rows():
    """|coef| x the sources' peak |v| is exactly max |out| over the rows (rounding is
    monotonic and symmetric), NaN and 0 * inf included, and never -0.0."""
    from eai680.emulator.circuit import Gather, peak_rows
    rng = np.random.default_rng(2)
    for trial in range(20):
        src = rng.integers(0, 30, 90)
        coef = rng.standard_normal(90) * 10.0 ** rng.integers(-5, 5, 90)
        coef[rng.random(90) < 0.2] = rng.choice([0.0, -0.0, 1.0, -1.0])
        g = Gather((np.arange(90), src, coef))
        v = _special_rows(rng, 1 + trial, 30)
        with np.errstate(all="ignore"):     # (inf * 0 and overflow are the point)
            direct = np.abs(g.apply(v)).max(axis=0)
            peaks = (g.peak(v), peak_rows(g.apply(v)))
        for peak in peaks:
            np.testing.assert_array_equal(peak, direct)
            assert not np.signbit(peak[~np.isnan(peak)]).any()


def test_sample_rows_are_the_outputs_of_each_state_and_their_peak(patches_dir):
    """Circuit.sample_rows writes the very rows outputs gives, for a Gather F (the
    oscillators) and a summing one (the copying system)."""
    rng = np.random.default_rng(3)
    for model in (eai680.compile_patch(parse_text(oscillators(5), "osc.patch")),
                  eai680.compile_patch(str(patches_dir / "copying_system.patch"))):
        circ = Circuit(model)
        circ.set_bits(circ.consistent_bits(model.x0))
        X = model.x0 + rng.standard_normal((6, len(model.x0)))
        out = np.empty((6, model.n_sig))
        peak = circ.sample_rows(X, out)
        ref = np.array([circ.signals(x)[0] for x in X])
        np.testing.assert_array_equal(out, ref)
        np.testing.assert_array_equal(peak, np.abs(ref).max(axis=0))
