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

Every evaluation takes a ``Part``: the arrays of the variants of each row of the state
(all of them, or a subset in any order with repeats, for the event, overload and sample
searches of the variants that need them), gathered once and reused until a variant's
bits change (``version``).
"""
from __future__ import annotations

import copy

import numpy as np

from ..blocks.kind import ONE
from .circuit import Circuit, sum_rows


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
        self._layout([], np.zeros((n_var, 0)))

    def _layout(self, keys, coef):
        self.keys, self.coef = keys, np.ascontiguousarray(coef)
        self.slot = {k: i for i, k in enumerate(keys)}
        self.row = np.array([k[0] for k in keys], dtype=int)
        self.src = np.array([k[1] for k in keys], dtype=int)
        self._flat = {}

    def put(self, v, rows):
        """Variant v's rows become ``rows`` (a circuit.Rows)."""
        keys = list(zip(rows.row.tolist(), rows.src.tolist()))
        new = [k for k in dict.fromkeys(keys) if k not in self.slot]
        if new:
            self._layout(self.keys + new,
                         np.concatenate((self.coef, np.zeros((self.n_var, len(new)))), axis=1))
        self.coef[v] = 0.0
        np.add.at(self.coef[v], [self.slot[k] for k in keys], rows.coef)

    def apply(self, vals, coef):
        return sum_rows(self, coef * vals[..., self.src])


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


class Part:
    """The batch's arrays for the variants ``idx`` (None: all, not copied): coefficients,
    offsets, latched bits, integrator modes and the groups' VARIANT arrays."""

    def __init__(self, bc, idx):
        def sel(a):
            return a if idx is None else a[idx]
        self.idx, self.version = idx, bc.version
        self.lin = [None if u is None else sel(u.coef) for u in bc.lin]
        self.D, self.S = sel(bc.D.coef), sel(bc.S.coef)
        self.off0, self.off1, self.bits = sel(bc.off0), sel(bc.off1), sel(bc.bits)
        self.opmask, self.ic_active = sel(bc.opmask), sel(bc.ic_active)
        self.groups = [[g if idx is None else _take(g, idx) for g in gs] for gs in bc.groups]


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
        self.version = 0          # counts set_bits: a Part of an older version is stale

    def set_bits(self, v, bits):
        """Latch variant v's regime bits (its own Circuit condenses; the batch copies)."""
        c = self.circs[v]
        c.set_bits(bits)
        self.version += 1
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

    def part(self, idx=None):
        return Part(self, idx)

    # ------------------------------------------------------------- evaluation
    def signals(self, x, part):
        """Outputs y and raw nonlinear outputs aux (rows, n_sig) at states x (rows, n_int)."""
        y = np.zeros((x.shape[0], self.n_sig))
        aux = np.zeros_like(y)
        y[:, ONE] = 1.0
        y[:, self.int_sig] = x
        for L, u in enumerate(self.lin):
            if u is not None:
                y[:, self.lin_idx[L]] = u.apply(y, part.lin[L])
            for g in part.groups[L]:
                g.evaluate(y, aux, part, True)
        return y, aux

    def deriv(self, x, part):
        y, aux = self.signals(x, part)
        rd = self.D.apply(y, part.D)
        return rd * part.opmask, y, aux, rd

    def surface_values(self, y, aux, rd, part):
        ext = np.concatenate((y, aux, rd), axis=-1)
        return self.S.apply(ext, part.S) + np.where(part.bits, part.off1, part.off0)

    def margins(self, y, part, check_sqrt):
        """(values, margins, [(element id, FAULT)]) of every domain check, (rows, n_dom);
        the square-root checks of variants with sqrt_negative = 1 never fault."""
        vals, margs, who = [], [], []
        for gs in part.groups:
            for g in gs:
                m = g.margins(y, True)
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
