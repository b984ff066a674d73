"""Numeric evaluation of a compiled circuit: the right-hand side the stepper calls.

With every regime bit latched (comparator states, limiter and absolute-value sides),
the linear elements of one level form a linear map: their outputs are K_p @ y, one
matrix product per level, rebuilt only when a bit changes (a located event). Between
levels, the nonlinear elements (multipliers, square-root and division forms, function
generators) are evaluated as one vectorised numpy operation per kind.

Arrays use the last axis for signals, so a leading batch axis is possible for the
state; the matrices are per-case here (a sweep of pot settings would stack them).
"""
from __future__ import annotations

import numpy as np

from ..blocks.kind import ONE


class Circuit:
    """The evaluation of one compiled model (see compile.CompiledModel for its arrays)."""

    def __init__(self, model):
        self.m = model
        n = model.n_sig
        self.n_sig = n
        self.int_sig = np.array([el.sig for el in model.integrators], dtype=int)
        self.D = model.D
        ns = len(model.surfaces)
        n_ext = 2 * n + len(model.integrators)
        self.S = np.zeros((ns, n_ext))
        self.off0 = np.zeros(ns)
        self.off1 = np.zeros(ns)
        for i, s in enumerate(model.surfaces):
            for j, c in s.row:
                self.S[i, j] += c
            self.off0[i], self.off1[i] = s.off0, s.off1
        machine = model.values.machine
        self.groups = []
        for lin, nl in model.levels:
            lin_idx = np.array([el.sig for el in lin], dtype=int)
            self.groups.append((lin, lin_idx, [cls(els, n, machine) for cls, els in nl.items()]))
        self.all_groups = [g for _, _, gs in self.groups for g in gs]
        self.ic_active = np.zeros(len(model.integrators), dtype=bool)
        self.bits = None
        self.KT = None
        self.DT = np.ascontiguousarray(self.D.T)
        self.ST = np.ascontiguousarray(self.S.T)

    # ---------------------------------------------------------------- regimes
    def set_bits(self, bits):
        """Latch regime bits: rebuild the per-level linear maps from every linear
        element's row, let the groups latch theirs, and ask each integrator whether it
        integrates (opmask) and whether it is in IC (ic_active)."""
        bits = np.asarray(bits, dtype=bool)
        if self.bits is not None and np.array_equal(bits, self.bits):
            return
        self.bits = bits.copy()
        n = self.n_sig
        Ks = []
        for lin, lin_idx, _ in self.groups:
            if not lin:
                Ks.append(None)
                continue
            pos = {el.sig: i for i, el in enumerate(lin)}
            A = np.zeros((len(lin), len(lin)))
            C = np.zeros((len(lin), n))
            for i, el in enumerate(lin):
                for s, c in el.row(bits):
                    if s in pos:
                        A[i, pos[s]] += c
                    else:
                        C[i, s] += c
            Ks.append(np.ascontiguousarray(np.linalg.solve(np.eye(len(lin)) - A, C).T))
        self.KT = Ks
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
        for (lin, lin_idx, groups), KT in zip(self.groups, self.KT):
            if KT is not None:
                y[(Ellipsis, lin_idx) if batched else lin_idx] = y @ KT
            for g in groups:
                g.evaluate(y, aux, self, batched)
        return y, aux

    def deriv(self, x):
        """(integrator derivatives, signals, raw nonlinear outputs, raw integrator inputs)."""
        y, aux = self.signals(x)
        rd = y @ self.DT
        return rd * self.opmask, y, aux, rd

    def surface_values(self, y, aux, rd):
        if not len(self.off0):
            return np.zeros(y.shape[:-1] + (0,))
        ext = np.concatenate((y, aux, rd), axis=-1)
        return ext @ self.ST + np.where(self.bits, self.off1, self.off0)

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
            new = (ext @ self.ST + mid) > 0 if ns else bits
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
