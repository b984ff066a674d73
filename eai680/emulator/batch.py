"""A sweep's circuit: the variants of one patch evaluated together, a few numpy
operations per map for all of them.

The variants of a batch share their structure (signals, levels, groups, surfaces,
integrators; ``structure`` is the key) and differ in their numbers and in their latched
regime bits. Each variant keeps its own Circuit (circuit.py), which latches its groups
when its bits change; its regime is condensed as in a single run (circuit.Regime: every
signal a row over the base values [+1, the states, the raw nonlinear outputs]), once for
all the variants that latch the same bits (circuit.Stack: the same walk over their rows
stacked, each variant's numbers bit for bit its own), and the batch copies the result
into its column of the stacked arrays:

* the regime's maps (``Regime.batch_rows``): per level with nonlinear groups the rows
  of the ports those groups read, then F (every signal), D (the raw integrator inputs)
  and Dop (the derivatives), each a ``Union`` over the variants' patterns
  (coefficients (entries, variants), a zero where a variant has no entry); the base
  and the signals are held signal-major, (values, variants), so a gather copies whole
  rows. A stage of a step is the ports, the laws and Dop; the signals (F) are computed
  only where y is needed (the end and middle of a step, samples, searches);
* the surface rows S the same way, over [y, the raw nonlinear outputs, rd], offsets
  (variants, n_surf);
* per nonlinear group, the arrays its kind declares in ``Group.VARIANT``, stacked on a
  leading variant axis; the kind's own law broadcasts over it.

Every evaluation takes a ``Part``: the arrays of the variants of each row of the state
(all of them, or a subset in any order with repeats, for the event, overload and sample
searches of the variants that need them), gathered once and reused until a variant's
bits change (``version``).
"""
from __future__ import annotations

import copy

import numpy as np

from ..blocks.kind import ONE
from .circuit import Circuit, Regime, Rows, Stack


def structure(model, circ, seen=None):
    """What variants must share to run in one batch: a hashable key. ``seen``: a dict
    kept over calls, {id: (array, its bytes)}, so that an array circuits share (those
    Circuit.alike reuses) is read once (the array held there, so its id stays its own)."""
    seen = {} if seen is None else seen

    def data(v):
        at = seen.get(id(v))
        if at is None:
            at = seen[id(v)] = (v, v.tobytes())
        return at[1]

    groups = []
    for lin, _, gs in circ.groups:
        row = [tuple(el.id for el in lin)]
        for g in gs:
            fixed = tuple((k, data(v)) for k, v in sorted(vars(g).items())
                          if isinstance(v, np.ndarray) and k not in g.VARIANT)
            row.append((type(g).__name__, tuple(e.id for e in g.els), fixed))
        groups.append(tuple(row))
    return (tuple(model.signals), tuple((s.owner, s.name) for s in model.surfaces),
            tuple(el.id for el in model.integrators), model.amplifiers.tobytes(),
            model.values.machine["clip"], tuple(groups))

SCRATCH_BYTES = 256 << 20  # scratch arrays kept (by owner and shape) before starting afresh
EXT_TAG, BASE_TAG = "ext", "base"   # owners of the evaluation's scratch arrays


class Union:
    """Sparse rows whose pattern is the union over the variants, coefficients per variant.

    Signal-major: ``coef`` is (entries, variants) and the values an apply reads are
    (sources, rows), so a gather takes whole contiguous rows of the batch. The entries
    are kept in layers: layer 0 holds one entry of every row (a zero coefficient on the
    +1 reference for a row no variant has an entry in); layer k the k-th entry of the
    rows that have one. A row sum is then a few whole-array adds (bincount and reduceat
    are slow across the variant axis). The rows are held in the order of their number of
    entries, most first (``perm``: held position -> row), so layer k adds onto the first
    rows, a slice: an indexed add costs about three times as much (measured on the
    copying system's first level). A key no variant uses any longer is dropped at the
    next re-layout.
    """

    def __init__(self, n_rows, n_var):
        self.n_rows, self.n_var = n_rows, n_var
        self._layout([], np.zeros((0, n_var)))

    def _layout(self, keys, coef, keep=()):
        used = coef.any(axis=1) if len(keys) else np.zeros(0, dtype=bool)
        live = {k: i for i, k in enumerate(keys) if used[i] or k in keep}
        have = {k[0] for k in live}
        order = sorted(live) + [(i, ONE) for i in range(self.n_rows) if i not in have]
        rank, last = {}, None
        for k in sorted(order):
            rank[k] = rank[last] + 1 if last is not None and k[0] == last[0] else 0
            last = k
        count = {}
        for k in order:
            count[k[0]] = max(count.get(k[0], 0), rank[k] + 1)
        perm = sorted(range(self.n_rows), key=lambda i: -count[i])
        pos = {r: j for j, r in enumerate(perm)}
        self.perm = np.array(perm, dtype=int)
        self.pos = np.argsort(self.perm)       # row -> its held position
        self.sorted = perm == list(range(self.n_rows))
        order.sort(key=lambda k: (rank[k], pos[k[0]]))
        self.keys = order
        self.coef = np.zeros((len(order), self.n_var))
        at = [j for j, k in enumerate(order) if k in live]
        self.coef[at] = coef[[live[order[j]] for j in at]]
        self.slot = {k: i for i, k in enumerate(order)}
        self._slots = {}          # a Rows pattern -> the slots of its entries (this layout)
        self.src = np.array([k[1] for k in order], dtype=int)
        self.layers = []          # (entry slice, how many of the first held rows), k >= 1
        start = self.n_rows
        for n in range(1, max(rank.values(), default=0) + 1):
            stop = start + sum(1 for k in order[start:] if rank[k] == n)
            self.layers.append((slice(start, stop), stop - start))
            start = stop
        self.packed = False       # BatchCircuit._pack re-points coef into its block

    def put(self, v, rows):
        """Variant v's rows become ``rows`` (a circuit.Rows). The variants of a regime
        share its pattern, so its slots are looked up once per layout."""
        pattern = rows.row.tobytes() + rows.src.tobytes()
        slots = self._slots.get(pattern)
        if slots is None:
            keys = list(zip(rows.row.tolist(), rows.src.tolist()))
            new = [k for k in dict.fromkeys(keys) if k not in self.slot]
            if new:
                self.coef[:, v] = 0.0     # v's old entries leave: a key only v had may go
                self._layout(self.keys + new, np.concatenate(
                    (self.coef, np.zeros((len(new), self.n_var)))), set(keys))
            slots = self._slots[pattern] = np.array([self.slot[k] for k in keys], dtype=int)
        # (a row's repeated entries summed in their order, as np.add.at would)
        self.coef[:, v] = np.bincount(slots, rows.coef, len(self.keys))

    def put_groups(self, vs, groups):
        """The variants vs[i] take their rows, as ``put(vs[i], ...)`` for i = 0, 1, ... in
        turn gives them (the same coefficients, the same layouts), the variants of one
        pattern at once: ``groups`` [(positions in vs, ascending; row; source;
        coefficients (entries, positions))]. A put re-lays the entries where its pattern
        has a key the layout lacks, and which keys it drops depends on the rows put
        before it: so the positions are put in segments, each ending where such a put
        falls."""
        vs = np.asarray(vs)
        start = 0
        while True:
            cut, head = len(vs), None
            for pos, row, src, _ in groups:
                k = np.searchsorted(pos, start)
                if k < len(pos) and pos[k] < cut and self._slots_of(row, src) is None:
                    cut, head = int(pos[k]), (row, src)
            for pos, row, src, coef in groups:
                a, b = np.searchsorted(pos, (start, cut))
                if a < b:
                    self._put_columns(vs[pos[a:b]], self._slots_of(row, src), coef[:, a:b])
            if head is None:
                return
            keys = list(zip(head[0].tolist(), head[1].tolist()))
            new = [k for k in dict.fromkeys(keys) if k not in self.slot]
            self.coef[:, vs[cut]] = 0.0
            self._layout(self.keys + new, np.concatenate(
                (self.coef, np.zeros((len(new), self.n_var)))), set(keys))
            start = cut

    def _slots_of(self, row, src):
        """(slots, whether they are distinct) of a pattern's entries in this layout, or
        None where the layout lacks one of its keys."""
        pattern = row.tobytes() + src.tobytes()
        got = self._slots.get(pattern)
        if got is None:
            keys = list(zip(row.tolist(), src.tolist()))
            if any(k not in self.slot for k in keys):
                return None
            slots = np.array([self.slot[k] for k in keys], dtype=int)
            got = self._slots[pattern] = slots
        return got

    def _put_columns(self, cols, slots, coef):
        """Columns cols take the entries coef (entries, cols) at slots, each column as
        put's bincount sums them (0.0 first, a slot's entries in their order)."""
        M = np.zeros((len(self.keys), len(cols)))
        np.add.at(M, slots, coef)
        self.coef[:, cols] = M

    def apply(self, vals, coef, work=None, held=False):
        """The rows at ``vals`` (sources, b) with ``coef`` (entries, b): (n_rows, b), in
        row order (``held``: in the held order, row ``perm[j]`` at j). With ``work``
        (BatchCircuit.scratch) a held or sorted result is a view of a scratch array,
        valid until the next call."""
        if work is None:
            prod = coef * vals[self.src]
        else:
            prod = vals.take(self.src, 0, work(self, (len(self.src), vals.shape[1])))
            np.multiply(coef, prod, out=prod)
        out = prod[:self.n_rows]
        for sl, n in self.layers:
            out[:n] += prod[sl]
        return out if held or self.sorted else out[self.pos]


class Part:
    """The batch's arrays for the variants ``idx`` (None: all, not copied): coefficients,
    offsets, latched bits, integrator modes and the groups' VARIANT arrays, taken from
    the batch's three packed blocks by three gathers."""

    def __init__(self, bc, idx):
        self.idx, self.version = idx, bc.version
        coef = bc.coef_block if idx is None else bc.coef_block[:, idx]
        flt = bc.float_block if idx is None else bc.float_block[idx]
        flags = bc.flag_block if idx is None else bc.flag_block[idx]
        self.maps = [coef[sl] for sl in bc.map_slices]   # as BatchCircuit.maps
        self.ports, (self.F, self.D, self.Dop) = self.maps[:-3], self.maps[-3:]
        self.S = coef[bc.S_slice]
        ns = bc.n_surf
        self.off0, self.off1, self.opmask = flt[:, :ns], flt[:, ns:2 * ns], flt[:, 2 * ns:]
        self.bits, self.ic_active = flags[:, :ns], flags[:, ns:]
        if idx is None:
            self.groups = bc.groups
        else:
            vals = bc.group_block[idx]
            self.groups = [[bc.group_view(g, vals) for g in gs] for gs in bc.groups]


class BatchCircuit:
    """The evaluation of the variants of one structure (see the module docstring)."""

    def __init__(self, models, circs):
        self.models, self.circs = models, circs
        self.stack = Stack(circs)     # (their rows, kept for every regime: condense)
        B = self.n_var = len(models)
        c0 = circs[0]
        self.n_sig, self.int_sig = c0.n_sig, c0.int_sig
        self.n_int, self.n_surf = len(c0.int_sig), len(c0.off0)
        ns, ni = self.n_surf, self.n_int
        # each variant's condensed maps (Regime.batch_rows): where they read and write in
        # the base is the same in every regime (the groups with a law fill it in order)
        at = {id(g): (L, k) for L, (_, _, gs) in enumerate(c0.groups) for k, g in enumerate(gs)}
        probe = Regime(c0, np.zeros(self.n_surf, dtype=bool))
        self.layout = [(known, [(at[id(g)], parts, out) for g, parts, out in calls])
                       for known, calls in probe.batch_layout()]
        self.port_counts = [n for n, _ in probe.port_entries]
        self.n_base, self.x_at = probe.n_base, probe.x_at
        self.nl_sig, self.nl_at = probe.nl_sig, probe.nl_at
        self.maps = [Union(r.n_rows, B) for r in probe.batch_rows()]  # ports..., F, D, Dop
        self.ports, (self.F, self.D, self.Dop) = self.maps[:-3], self.maps[-3:]
        # the surfaces read [y, aux, rd]; the batch's aux holds only the raw nonlinear
        # outputs (the rest of a circuit's aux is zero), so their rows are moved onto it
        self.n_nl = len(self.nl_sig)
        self.S = Union(self.n_surf, B)
        for v, c in enumerate(circs):
            self.S.put(v, self._compact(c.S))
        self._pack()
        # offsets and integrator modes as floats, bits and IC flags as bools: one block each
        self.float_block = np.zeros((B, 2 * ns + ni))
        self.float_block[:, :ns] = np.array([c.off0 for c in circs]).reshape(B, ns)
        self.float_block[:, ns:2 * ns] = np.array([c.off1 for c in circs]).reshape(B, ns)
        self.flag_block = np.zeros((B, ns + ni), dtype=bool)
        self.bits, self.ic_active = self.flag_block[:, :ns], self.flag_block[:, ns:]
        self.opmask = self.float_block[:, 2 * ns:]
        # the groups' VARIANT arrays: views into one (variants, values) block
        layout, width = [], 0
        for L, (_, _, gs) in enumerate(c0.groups):
            for k, g in enumerate(gs):
                for a in g.VARIANT:
                    shape = np.shape(getattr(g, a))
                    n = int(np.prod(shape))
                    layout.append((L, k, a, slice(width, width + n), shape))
                    width += n
        self.group_block = np.zeros((B, width))
        self.groups = [[copy.copy(g) for g in gs] for _, _, gs in c0.groups]
        self._group_layout = {}
        for L, k, a, sl, shape in layout:
            for v, c in enumerate(circs):
                self.group_block[v, sl] = np.ravel(getattr(c.groups[L][2][k], a))
            self._group_layout.setdefault(id(self.groups[L][k]), []).append((a, sl, shape))
        for gs in self.groups:
            for g in gs:
                self._point(g, self.group_block, self._group_layout.get(id(g), ()))
        self.version = 0          # counts set_bits: a Part of an older version is stale
        self._work = {}           # scratch arrays by (owner, shape)
        self._work_bytes = 0

    @staticmethod
    def _point(g, block, layout):
        for a, sl, shape in layout:
            setattr(g, a, block[:, sl].reshape((block.shape[0],) + shape))

    def group_view(self, g, vals):
        """A copy of the stacked group g whose VARIANT arrays are views of ``vals`` (rows
        of the group block)."""
        h = copy.copy(g)
        self._point(h, vals, self._group_layout.get(id(g), ()))
        return h

    def _pack(self):
        """Every Union's coefficients as row slices of one (entries, variants) block."""
        us = self.maps + [self.S]
        self.coef_block = np.concatenate([u.coef for u in us])
        at = 0
        for u in us:
            n = len(u.keys)
            u.coef, u.block_slice, u.packed = self.coef_block[at:at + n], slice(at, at + n), True
            at += n
        self.map_slices = [u.block_slice for u in self.maps]
        self.S_slice = self.S.block_slice

    def _compact(self, rows):
        """Surface Rows over [y, aux (n_sig), rd] as Rows over [y, aux (n_nl), rd]: an
        entry on the aux of a signal with no raw output reads a zero and is dropped."""
        n, at = self.n_sig, {int(s): j for j, s in enumerate(self.nl_sig)}
        entries = []
        for r, src, c in zip(rows.row.tolist(), rows.src.tolist(), rows.coef.tolist()):
            if src < n:
                entries.append((r, src, c))
            elif src < 2 * n:
                if src - n in at:
                    entries.append((r, n + at[src - n], c))
            else:
                entries.append((r, src - n + self.n_nl, c))
        return Rows(rows.n_rows, entries)

    def condense(self, vs, bits):
        """Latch the regime bits[j] in the circuit of each variant vs[j], each regime
        condensed once for all the variants that latch it (circuit.Stack.latch): {variant:
        its maps}, for ``set_bits`` to copy into the batch."""
        return dict(self.stack.latch(vs, bits))

    def latch(self, vs, bits):
        """Latch the regime bits[i] in variant vs[i], each regime condensed once for all
        the variants that latch it (circuit.Stack.latch_groups) and copied into their
        columns at once: what ``set_bits(vs[i], None, maps)`` for each i in turn gives."""
        self._adopt(vs, [(cols, reg, None) for cols, reg in self.stack.latch_groups(vs, bits)])

    def settle(self, vs, bits):
        """Latch bits[i] in variant vs[i] by its own Circuit.set_bits (its regime kept
        there, primed or its own) and copy them into the batch, the variants whose
        regimes were primed from one Stacked at once: as ``set_bits(vs[i], bits[i])``
        for each i in turn."""
        by, groups = {}, []
        for v, b in zip(vs, bits):
            c = self.circs[v]
            c.set_bits(b)
            if c.reg.column is None:
                groups.append(([v], None, None))
                continue
            st, j = c.reg.column
            if id(st) not in by:
                by[id(st)] = ([], st, [])
                groups.append(by[id(st)])
            by[id(st)][0].append(v)
            by[id(st)][2].append(j)
        self._adopt(vs, groups)

    def _adopt(self, vs, groups):
        """Copy the latched regimes of the variants vs (in the order their puts are
        made) into the batch: ``groups`` [(variants, their Stacked or None, their columns
        in it (None: one each, in order))]; None for a variant whose circuit holds its
        own regime (``reg``)."""
        vs = np.asarray(vs, dtype=int)
        where = {int(v): i for i, v in enumerate(vs.tolist())}
        per_map = [[] for _ in self.maps]
        for cols, reg, take in groups:
            pos = np.array([where[int(v)] for v in cols], dtype=int)
            if reg is None:
                maps = [(r.n_rows, (r.row, r.src, r.coef[:, None]))
                        for r in self.circs[cols[0]].reg.batch_rows()]
            else:
                maps = reg.maps()
                if take is not None:
                    maps = [(n, (row, src, coef[:, take])) for n, (row, src, coef) in maps]
            if [n for n, _ in maps[:-3]] != self.port_counts:
                raise RuntimeError("a regime whose groups read other ports than the batch's")
            order = np.argsort(pos, kind="stable")
            for m, (n, (row, src, coef)) in enumerate(maps):
                per_map[m].append((pos[order], row, src, coef[:, order]))
        self.version += 1
        for u, groups_m in zip(self.maps, per_map):
            u.put_groups(vs, groups_m)
        if not all(u.packed for u in self.maps):
            self._pack()
        circs = [self.circs[v] for v in vs.tolist()]
        for k, gb in enumerate(g for gs in self.groups for g in gs):
            for a in gb.VARIANT:
                getattr(gb, a)[vs] = [getattr(c.all_groups[k], a) for c in circs]
        self.bits[vs] = [c.bits for c in circs]
        self.opmask[vs] = [c.opmask for c in circs]
        self.ic_active[vs] = [c.ic_active for c in circs]

    def set_bits(self, v, bits, rows=None):
        """Latch variant v's regime bits (its own Circuit condenses; the batch copies),
        or copy the maps ``condense`` made for it (``rows``; its circuit has latched)."""
        c = self.circs[v]
        if rows is None:
            c.set_bits(bits)
            rows = c.reg.batch_rows()
        self.version += 1
        self.bits[v] = c.bits
        if [r.n_rows for r in rows[:-3]] != self.port_counts:
            raise RuntimeError("a regime whose groups read other ports than the batch's")
        for u, r in zip(self.maps, rows):
            u.put(v, r)
        if not all(u.packed for u in self.maps):
            self._pack()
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
    def scratch(self, owner, shape):
        """A reusable array for a temporary that does not outlive one call. The batch's
        arrays are hundreds of kB; allocated afresh, each would be page-faulted in again
        (the allocator hands such blocks back to the system), which costs more than the
        arithmetic on them."""
        key = (id(owner), shape)
        a = self._work.get(key)
        if a is None:
            a = np.empty(shape)
            if self._work_bytes + a.nbytes > SCRATCH_BYTES:
                self._work.clear()
                self._work_bytes = 0
            self._work[key] = a
            self._work_bytes += a.nbytes
        return a

    def _base(self, x, part):
        """The base values (n_base, rows) at states x (rows, n_int): +1, the states, and
        each level's raw nonlinear outputs, the laws of the stacked groups applied to
        their ports (Circuit.base, each variant on its own maps). A scratch array."""
        base = self.scratch(BASE_TAG, (self.n_base, x.shape[0]))
        base[0] = 1.0
        base[self.x_at] = x.T
        for (known, calls), u, coef in zip(self.layout, self.ports, part.ports):
            ports = u.apply(base[:known], coef, self.scratch)
            for (L, k), parts, out in calls:
                base[out] = part.groups[L][k].law(*[ports[p].T for p in parts]).T
        return base

    def _signals(self, x, part, scratch=False):
        """Base (a scratch array) and outputs Y, signal-major (n_sig, rows), at states x
        (rows, n_int). ``scratch``: Y is a scratch array too (the caller keeps nothing)."""
        base = self._base(x, part)
        return base, self.F.apply(base, part.F, self.scratch if scratch else None)

    def signals(self, x, part):
        """Outputs y (rows, n_sig) and raw nonlinear outputs aux (rows, n_nl: those of the
        signals ``nl_sig``, the only ones a circuit's aux holds) at states x (rows, n_int)."""
        base, Y = self._signals(x, part)
        return Y.T, base[self.nl_at].T.copy()

    def deriv(self, x, part):
        """(derivatives, y, aux, raw integrator inputs), as Circuit.deriv, per row (aux as
        in ``signals``)."""
        base, Y = self._signals(x, part)
        RD = self.D.apply(base, part.D)
        return RD.T * part.opmask, Y.T, base[self.nl_at].T.copy(), RD.T

    def rates(self, x, part):
        """The derivatives alone (a stage of a step), (rows, n_int), as Circuit.dx: Dop
        of the base, no signal computed. A view of a scratch array, valid until the
        next call."""
        return self.Dop.apply(self._base(x, part), part.Dop, self.scratch).T

    def surface_values(self, y, aux, rd, part):
        """The surface values (rows, n_surf) from signals, raw nonlinear outputs (as
        ``signals`` gives them) and raw integrator inputs."""
        n, m, b = self.n_sig, self.n_sig + self.n_nl, y.shape[0]
        ext = self.scratch(EXT_TAG, (m + self.n_int, b))
        ext[:n], ext[n:m], ext[m:] = y.T, aux.T, rd.T
        return self.S.apply(ext, part.S, self.scratch).T + np.where(part.bits, part.off1,
                                                                     part.off0)

    def surfaces_at(self, x, part):
        """The surface values at states x (rows, n_int), nothing else kept."""
        base, Y = self._signals(x, part, scratch=True)
        RD = self.D.apply(base, part.D, self.scratch)
        return self.surface_values(Y.T, base[self.nl_at].T, RD.T, part)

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
    # (a sweep's variants share most element objects: each circuit takes what it can of
    # the first's)
    circs = [Circuit(m) for m in models[:1]]
    circs += [Circuit.alike(m, circs[0]) for m in models[1:]]
    by_key, seen = {}, {}
    for v, (m, c) in enumerate(zip(models, circs)):
        by_key.setdefault(structure(m, c, seen), []).append(v)
    return [(vs, BatchCircuit([models[v] for v in vs], [circs[v] for v in vs]))
            for vs in by_key.values()]
