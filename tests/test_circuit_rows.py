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
