"""Numeric evaluation of a compiled circuit: the right-hand side the stepper calls.

With every regime bit latched (comparator states, limiter and absolute-value sides),
the linear elements of one level form a linear map of the signals set before them.
``set_bits`` condenses it: walking the level's linear elements in evaluation order, each
element's row has the rows of the same-level elements it reads substituted in, so every
output becomes a short row over integrator outputs, the reference and earlier levels'
outputs. Evaluating a level is then one gather, one multiply and one bincount over the
condensed entries (``Rows``): its cost grows with the connections, not with the
square of the signal count. The integrator inputs (D) and the switching surfaces (S)
are kept as Rows too. Between levels, the nonlinear elements (multipliers, square-root
and division forms, function generators) are evaluated as one numpy operation per kind.

Arrays use the last axis for signals, so a leading batch axis is possible for the
state; a sweep's batch (batch.py) also stacks the coefficients per variant.
"""
from __future__ import annotations

import numpy as np

from ..blocks.kind import ONE


class Rows:
    """A sparse linear map: out[..., i] = sum_k coef[..., k] * v[..., src[k]], k in row i.

    ``entries`` are (row, source, coefficient) triples, several per row allowed; the sum
    per row is one bincount over the products. ``coef`` may carry a leading variant axis
    (a sweep), the pattern (``row``, ``src``) is shared.
    """

    def __init__(self, n_rows, entries):
        self.n_rows = n_rows
        self.row = np.array([r for r, _, _ in entries], dtype=int)
        self.src = np.array([s for _, s, _ in entries], dtype=int)
        self.coef = np.array([c for _, _, c in entries], dtype=float)
        self._flat = {}

    def apply(self, v, coef=None):
        """The map applied to v (..., n_src); ``coef`` overrides the coefficients."""
        return sum_rows(self, (self.coef if coef is None else coef) * v[..., self.src])


def sum_rows(rows, prod):
    """out[..., i] = the sum of prod[..., k] over the entries k of row i (rows.row), with
    prod (n_entries,) or (b, n_entries): one bincount (over a flattened index for b rows)."""
    n = rows.n_rows
    if prod.ndim == 1:
        return np.bincount(rows.row, weights=prod, minlength=n)
    b = prod.shape[0]
    flat = rows._flat.get(b)
    if flat is None:
        flat = rows._flat[b] = (rows.row[None, :] + n * np.arange(b)[:, None]).ravel()
    return np.bincount(flat, weights=prod.ravel(), minlength=b * n).reshape(b, n)


def condense(lin, bits):
    """(row, source, coefficient) entries of one level's linear elements (in evaluation
    order) under latched ``bits``: each row over signals outside the level."""
    local, entries = {}, []
    for i, el in enumerate(lin):
        acc = {}
        for s, c in el.row(bits):
            sub = local.get(s)
            if sub is None:
                acc[s] = acc.get(s, 0.0) + c
            else:
                for s2, c2 in sub.items():
                    acc[s2] = acc.get(s2, 0.0) + c * c2
        local[el.sig] = acc
        entries.extend((i, s, c) for s, c in acc.items())
    return entries


class Circuit:
    """The evaluation of one compiled model (see compile.CompiledModel for its arrays)."""

    def __init__(self, model):
        self.m = model
        n = model.n_sig
        self.n_sig = n
        self.int_sig = np.array([el.sig for el in model.integrators], dtype=int)
        self.D = Rows(len(model.integrators), [(el.state, s, c) for el in model.integrators
                                               for s, c in el.d_row()])
        ns = len(model.surfaces)
        self.S = Rows(ns, [(i, j, c) for i, s in enumerate(model.surfaces) for j, c in s.row])
        self.off0 = np.array([s.off0 for s in model.surfaces], dtype=float)
        self.off1 = np.array([s.off1 for s in model.surfaces], dtype=float)
        machine = model.values.machine
        self.groups = []
        for lin, nl in model.levels:
            lin_idx = np.array([el.sig for el in lin], dtype=int)
            self.groups.append((lin, lin_idx, [cls(els, n, machine) for cls, els in nl.items()]))
        self.all_groups = [g for _, _, gs in self.groups for g in gs]
        self.ic_active = np.zeros(len(model.integrators), dtype=bool)
        self.bits = None
        self.lin = None

    # ---------------------------------------------------------------- regimes
    def set_bits(self, bits):
        """Latch regime bits: condense the per-level linear maps from every linear
        element's row, let the groups latch theirs, and ask each integrator whether it
        integrates (opmask) and whether it is in IC (ic_active)."""
        bits = np.asarray(bits, dtype=bool)
        if self.bits is not None and np.array_equal(bits, self.bits):
            return
        self.bits = bits.copy()
        self.lin = [Rows(len(lin), condense(lin, bits)) if lin else None
                    for lin, _, _ in self.groups]
        for g in self.all_groups:
            g.set_bits(bits)
        self.opmask = np.array([el.operating(bits) for el in self.m.integrators], dtype=float)
        self.ic_active = self.resetting()

    def resetting(self):
        """Integrators held in IC by logic or by their static mode (bool array)."""
        return np.array([el.resetting(self.bits) for el in self.m.integrators], dtype=bool)

    # ------------------------------------------------------------- evaluation
    def signals(self, x):
        """All element outputs y and raw nonlinear outputs aux at integrator state x.

        x may carry leading batch axes (..., n_integrators); y is then (..., n_signals).
        Matrices are kept transposed (y @ M.T) so one code path serves both shapes.
        """
        x = np.asarray(x, dtype=float)
        batched = x.ndim > 1
        shape = x.shape[:-1] + (self.n_sig,)
        y = np.zeros(shape)
        aux = np.zeros(shape)
        if batched:
            y[..., ONE] = 1.0
            y[..., self.int_sig] = x
        else:
            y[ONE] = 1.0
            y[self.int_sig] = x
        for (lin, lin_idx, groups), rows in zip(self.groups, self.lin):
            if rows is not None:
                y[(Ellipsis, lin_idx) if batched else lin_idx] = rows.apply(y)
            for g in groups:
                g.evaluate(y, aux, self, batched)
        return y, aux

    def deriv(self, x):
        """(integrator derivatives, signals, raw nonlinear outputs, raw integrator inputs)."""
        y, aux = self.signals(x)
        rd = self.D.apply(y)
        return rd * self.opmask, y, aux, rd

    def surface_values(self, y, aux, rd):
        if not len(self.off0):
            return np.zeros(y.shape[:-1] + (0,))
        ext = np.concatenate((y, aux, rd), axis=-1)
        return self.S.apply(ext) + np.where(self.bits, self.off1, self.off0)

    def consistent_bits(self, x, bits=None, max_iter=20):
        """Bits that agree with the surfaces at state x (the start of a run, or static test).

        Comparators start on their sign without hysteresis; a surface exactly at zero
        starts clear.
        """
        ns = len(self.off0)
        bits = np.zeros(ns, dtype=bool) if bits is None else np.asarray(bits, bool).copy()
        for _ in range(max_iter):
            self.set_bits(bits)
            _, y, aux, rd = self.deriv(x)
            ext = np.concatenate((y, aux, rd))
            mid = self.off0 / 2 + self.off1 / 2   # (no overflow for levels near 1e308)
            new = (self.S.apply(ext) + mid) > 0 if ns else bits
            if np.array_equal(new, bits):
                return bits
            bits = new
        return bits

    def settle(self, x):
        self.set_bits(self.consistent_bits(x))
        return self.signals(x)[0]

    def domain_margins(self, y, sqrt=True):
        """[(element id, message, value, margin)] of every element with a domain (the
        square-root and division forms); margin >= 0 is a fault. ``sqrt`` False leaves
        out the square-root inputs (machine setting sqrt_negative = 1)."""
        return [m for g in self.all_groups for m in g.domain_margins(y, sqrt)]

    def domain_faults(self, y, sqrt=True):
        """The elements of domain_margins that are at fault: [(id, message)]."""
        return [(eid, msg.format(v)) for eid, msg, v, margin in self.domain_margins(y, sqrt)
                if margin >= 0]
