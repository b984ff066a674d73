"""A sweep's circuit: the variants of one patch evaluated together, one numpy operation
per level for all of them.

The variants of a batch share their structure (signals, levels, groups, surfaces,
integrators; ``structure`` is the key) and differ in their numbers and in their latched
regime bits. Each variant keeps its own Circuit (circuit.py): when its bits change, that
Circuit condenses its linear maps and latches its groups exactly as in a single run, and
the batch copies the result into its row of the stacked arrays:

* per level, the condensed linear rows over the union of the variants' patterns
  (``Union``: coefficients (variants, entries), a zero where a variant has no entry);
* the integrator inputs D and the surface rows S the same way, offsets (variants, n_surf);
* per nonlinear group, the arrays its kind declares in ``Group.VARIANT``, stacked on a
  leading variant axis; the kind's own evaluation broadcasts over it.

Every evaluation takes an optional ``idx``: the variant of each row of the state (a
subset, in any order, repeats allowed), for the event, overload and sample searches of
the variants that need them.
"""
from __future__ import annotations

import copy

import numpy as np

from ..blocks.kind import ONE
from .circuit import Circuit


def structure(model, circ):
    """What variants must share to run in one batch: a hashable key."""
    groups = []
    for lin, _, gs in circ.groups:
        row = [tuple(el.id for el in lin)]
        for g in gs:
            fixed = tuple((k, v.tobytes()) for k, v in sorted(vars(g).items())
                          if isinstance(v, np.ndarray) and k not in g.VARIANT)
            row.append((type(g).__name__, tuple(e.id for e in g.els), fixed))
        groups.append(tuple(row))
    return (tuple(model.signals), tuple((s.owner, s.name) for s in model.surfaces),
            tuple(el.id for el in model.integrators), model.amplifiers.tobytes(),
            model.values.machine["clip"], tuple(groups))


class Union:
    """Sparse rows whose pattern is the union over the variants, coefficients per variant."""

    def __init__(self, n_rows, n_var):
        self.n_rows, self.n_var = n_rows, n_var
        self._layout([(r, ONE) for r in range(n_rows)], np.zeros((n_var, n_rows)))

    def _layout(self, keys, coef):
        order = sorted(range(len(keys)), key=lambda i: keys[i][0])
        self.keys = [keys[i] for i in order]
        self.coef = np.ascontiguousarray(coef[:, order])
        self.slot = {k: i for i, k in enumerate(self.keys)}
        row = np.array([k[0] for k in self.keys], dtype=int)
        self.src = np.array([k[1] for k in self.keys], dtype=int)
        self.starts = np.flatnonzero(np.r_[True, row[1:] != row[:-1]]) if len(row) else row

    def put(self, v, rows):
        """Variant v's rows become ``rows`` (a circuit.Rows)."""
        keys = list(zip(rows.row.tolist(), rows.src.tolist()))
        new = [k for k in dict.fromkeys(keys) if k not in self.slot]
        if new:
            self._layout(self.keys + new,
                         np.concatenate((self.coef, np.zeros((self.n_var, len(new)))), axis=1))
        self.coef[v] = 0.0
        np.add.at(self.coef[v], [self.slot[k] for k in keys], rows.coef)

    def apply(self, vals, idx=None):
        if not self.n_rows:
            return np.zeros(vals.shape[:-1] + (0,))
        c = self.coef if idx is None else self.coef[idx]
        return np.add.reduceat(c * vals[..., self.src], self.starts, axis=-1)


def _stack(groups):
    g = copy.copy(groups[0])
    for a in g.VARIANT:
        setattr(g, a, np.stack([np.asarray(getattr(h, a), dtype=float) for h in groups]))
    return g


def _take(g, idx):
    h = copy.copy(g)
    for a in g.VARIANT:
        setattr(h, a, getattr(g, a)[idx])
    return h


class _Latched:
    """The latched state a group's evaluation reads, for a subset of the variants."""

    def __init__(self, bits, ic_active):
        self.bits, self.ic_active = bits, ic_active


class BatchCircuit:
    """The evaluation of the variants of one structure (see the module docstring)."""

    def __init__(self, models, circs):
        self.models, self.circs = models, circs
        B = self.n_var = len(models)
        c0 = circs[0]
        self.n_sig, self.int_sig = c0.n_sig, c0.int_sig
        self.n_int, self.n_surf = len(c0.int_sig), len(c0.off0)
        self.lin_idx = [idx for _, idx, _ in c0.groups]
        self.lin = [Union(len(lin), B) if lin else None for lin, _, _ in c0.groups]
        self.D, self.S = Union(self.n_int, B), Union(self.n_surf, B)
        for v, c in enumerate(circs):
            self.D.put(v, c.D)
            self.S.put(v, c.S)
        self.off0 = np.array([c.off0 for c in circs]).reshape(B, self.n_surf)
        self.off1 = np.array([c.off1 for c in circs]).reshape(B, self.n_surf)
        self.groups = [[_stack([c.groups[L][2][k] for c in circs]) for k in range(len(gs))]
                       for L, (_, _, gs) in enumerate(c0.groups)]
        self.bits = np.zeros((B, self.n_surf), dtype=bool)
        self.opmask = np.zeros((B, self.n_int))
        self.ic_active = np.zeros((B, self.n_int), dtype=bool)
        self.sqrt_cols = None

    def set_bits(self, v, bits):
        """Latch variant v's regime bits (its own Circuit condenses; the batch copies)."""
        c = self.circs[v]
        c.set_bits(bits)
        self.bits[v] = c.bits
        for L, u in enumerate(self.lin):
            if u is not None:
                u.put(v, c.lin[L])
        for gb, gv in zip((g for gs in self.groups for g in gs), c.all_groups):
            for a in gb.VARIANT:
                getattr(gb, a)[v] = getattr(gv, a)
        self.opmask[v] = c.opmask
        self.ic_active[v] = c.ic_active

    def resetting(self, v):
        return self.circs[v].resetting()

    # ------------------------------------------------------------- evaluation
    def signals(self, x, idx=None):
        """Outputs y and raw nonlinear outputs aux (rows, n_sig) at states x (rows, n_int)."""
        y = np.zeros((x.shape[0], self.n_sig))
        aux = np.zeros_like(y)
        y[:, ONE] = 1.0
        y[:, self.int_sig] = x
        latched = self if idx is None else _Latched(self.bits[idx], self.ic_active[idx])
        for L, u in enumerate(self.lin):
            if u is not None:
                y[:, self.lin_idx[L]] = u.apply(y, idx)
            for g in self.groups[L]:
                (g if idx is None else _take(g, idx)).evaluate(y, aux, latched, True)
        return y, aux

    def deriv(self, x, idx=None):
        y, aux = self.signals(x, idx)
        rd = self.D.apply(y, idx)
        return rd * (self.opmask if idx is None else self.opmask[idx]), y, aux, rd

    def surface_values(self, y, aux, rd, idx=None):
        ext = np.concatenate((y, aux, rd), axis=-1)
        bits = self.bits if idx is None else self.bits[idx]
        o0 = self.off0 if idx is None else self.off0[idx]
        o1 = self.off1 if idx is None else self.off1[idx]
        return self.S.apply(ext, idx) + np.where(bits, o1, o0)

    def margins(self, y, idx, check_sqrt):
        """(values, margins, [(element id, FAULT)]) of every domain check, (rows, n_dom);
        the square-root checks of variants with sqrt_negative = 1 never fault."""
        vals, margs, who = [], [], []
        for gs in self.groups:
            for g in gs:
                m = (g if idx is None else _take(g, idx)).margins(y, True)
                if m is None:
                    continue
                v, mg = m
                if g.margins(y[:1], False) is None:      # a square-root form
                    mg = np.where(check_sqrt[:, None], mg, -np.inf)
                vals.append(v)
                margs.append(mg)
                who += [(el.id, g.FAULT) for el in g.els]
        if not who:
            return None
        return np.concatenate(vals, axis=1), np.concatenate(margs, axis=1), who


def build(models):
    """[(variant indices, BatchCircuit)]: the models grouped by structure."""
    circs = [Circuit(m) for m in models]
    by_key = {}
    for v, (m, c) in enumerate(zip(models, circs)):
        by_key.setdefault(structure(m, c), []).append(v)
    return [(vs, BatchCircuit([models[v] for v in vs], [circs[v] for v in vs]))
            for vs in by_key.values()]
