"""Numeric evaluation of a compiled circuit: the right-hand side the stepper calls.

With every regime bit latched (comparator states, limiter and absolute-value sides,
clip corners), each linear element is a row over the signals it reads, and a nonlinear
group (blocks/kind.py Group) is a law applied to linear inputs, its ports. ``set_bits``
condenses the regime (``Regime``): walking the elements in evaluation order, every
signal becomes a short row over the base values b = [+1, the integrator states, the raw
nonlinear outputs in evaluation order]. An evaluation then computes, per level with
nonlinear groups, only the port values those groups read (one product) and their laws;
the derivative is one more product of b, which is all a Dormand-Prince stage needs
(``dx``); the outputs y, the raw nonlinear outputs aux and the raw integrator inputs rd
(``deriv``, ``signals``) are one further product each. The cost grows with the
connections, not with the square of the signal count. Regimes recur (a surface flipping
back and forth), so each is condensed once and kept (REGIME_CACHE).

A sweep's batch (batch.py) evaluates the same condensed maps, each variant's stacked
(``Regime.batch_rows``), and condenses each regime once for all the variants that latch
it (``Stack``: the same walk over their rows stacked). The per-level rows of the linear elements (``Circuit.lin``,
``condense``) are the level-by-level form the condensed one is tested against. The
switching surfaces (S) are rows over [y, aux, rd]; each regime keeps them signed by its
bits for two points at once (``S_pair``), the test of every accepted step (``crosses``).

Arrays use the last axis for signals, so a leading batch axis is possible for the state.
"""
from __future__ import annotations

import copy
from itertools import chain
from operator import is_, itemgetter

import numpy as np

from ..blocks.kind import ONE

# A linear map of at most this many (rows x columns) is kept dense and applied as one
# product: measured (numpy 2.4, one thread), a dense product of 30 to 900 entries takes
# 1-2 us against 3.5-7 us for the sparse path's gather, multiply and bincount; from a
# few thousand entries on the sparse rows win, and their cost grows with the connections
# (the N-oscillator patches reach 1,000 x 1,500). The map to every signal (F) stays
# sparse whatever its size: a non-finite base value must reach only the signals that
# depend on it (the stepper names the first output that ran away), and a dense product
# would spread it (0 * inf is nan).
DENSE_MAX = 4096
REGIME_CACHE = 256   # condensed regimes kept per circuit (the oldest is dropped first)


class Rows:
    """A sparse linear map: out[..., i] = sum_k coef[..., k] * v[..., src[k]], k in row i.

    ``entries`` are (row, source, coefficient) triples, several per row allowed (or the
    three as arrays, ``_arrays``); the sum per row is one bincount over the products.
    ``coef`` may carry a leading variant axis (a sweep), the pattern (``row``, ``src``)
    is shared.
    """

    def __init__(self, n_rows, entries):
        self.n_rows = n_rows
        self.row, self.src, self.coef = _arrays(entries)
        self._flat = {}

    def apply(self, v, coef=None, out=None):
        """The map applied to v (..., n_src); ``coef`` overrides the coefficients; ``out``,
        if given, receives the result (and is returned)."""
        if v.ndim == 1 and coef is None:
            r = np.bincount(self.row, self.coef * v[self.src], self.n_rows)
        else:
            r = sum_rows(self, (self.coef if coef is None else coef) * v[..., self.src])
        if out is None:
            return r
        out[...] = r
        return out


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


class Dense:
    """A small linear map as a dense matrix: out[..., i] = sum_j M[i, j] v[..., j].

    A batch of vectors is applied one vector at a time, with the very product a single
    vector gets, so a state evaluates alike alone and in a batch (a matrix-matrix
    product may sum in another order)."""

    def __init__(self, n_rows, n_cols, entries):
        self.M = np.zeros((n_rows, n_cols))
        row, src, coef = _arrays(entries)
        np.add.at(self.M, (row, src), coef)    # (in entry order, as one += per entry)

    def apply(self, v):
        M = self.M
        if v.ndim == 1:
            return M.dot(v)
        out = np.empty(v.shape[:-1] + (M.shape[0],))
        for o, w in zip(out.reshape(-1, M.shape[0]), v.reshape(-1, M.shape[1])):
            np.dot(M, w, out=o)
        return out


class Gather:
    """A map with exactly one entry per row: out[..., i] = coef[i] * v[..., src[i]] (plus
    0.0, so a product of -0.0 reads 0.0, as the sum of a bincount does)."""

    def __init__(self, entries):
        _, self.src, self.coef = _arrays(entries)

    def apply(self, v, out=None):
        """``out``, if given, receives the result (and is returned): the same products
        written in place, without a temporary of the result's size."""
        if out is None:
            out = self.coef * v[..., self.src]
        else:
            np.take(v, self.src, axis=-1, out=out, mode="clip")   # (raise would buffer)
            out *= self.coef
        out += 0.0
        return out

    def peak(self, v):
        """max |out[r, i]| over the rows r of ``apply(v)`` (v: rows x sources), from v
        alone: |coef| times the peak |v| of its source, exactly (|c v| rounds as |c| |v|
        does, and rounding is monotonic); NaN and 0 * inf come out as in the rows. The
        reduction runs over the sources, not the outputs (at N = 500 oscillators, 1,001
        base values against 3,001 signals)."""
        return np.abs(self.coef) * np.abs(v).max(axis=0)[self.src]


def peak_rows(Y):
    """The largest |y| per column of Y (rows x columns): the larger of |max| and |min|,
    without a |Y| of Y's size (and +0.0, never -0.0, for a column of zeros)."""
    return np.maximum(np.abs(Y.max(axis=0)), np.abs(Y.min(axis=0)))


def _arrays(entries):
    """(row, source, coefficient) arrays of entries given as triples or as the arrays."""
    if isinstance(entries, tuple):
        return entries
    return (np.array([r for r, _, _ in entries], dtype=int),
            np.array([s for _, s, _ in entries], dtype=int),
            np.array([c for _, _, c in entries], dtype=float))


def sparse_map(n_rows, entries):
    """A Gather when every row has exactly one entry (entries in row order), else Rows."""
    entries = _arrays(entries)
    row = entries[0]
    if len(row) == n_rows and np.array_equal(row, np.arange(n_rows)):
        return Gather(entries)
    return Rows(n_rows, entries)


def linear_map(n_rows, n_cols, entries):
    """Dense for a small map (DENSE_MAX), else sparse (sparse_map)."""
    if n_rows * n_cols <= DENSE_MAX:
        return Dense(n_rows, n_cols, entries)
    return sparse_map(n_rows, entries)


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


def _over(row, sub):
    """A row over signals, as {base index: coefficient} (sub: signal -> its base row).
    (A row of one input, the most common, without the accumulation: the same sums.)"""
    if len(row) == 1:
        (s, c), = row
        src = sub[s]
        if len(src) == 1:
            (j, cj), = src.items()
            return {j: 0.0 + c * cj}
        return {j: 0.0 + c * cj for j, cj in src.items()}
    acc = {}
    for s, c in row:
        for j, cj in sub[s].items():
            acc[j] = acc.get(j, 0.0) + c * cj
    return acc


def _entries(rows, n=None):
    """(row, source, coefficient) arrays of rows given as {source: coefficient} dicts.
    (One loop filling three lists: the fewest Python operations per entry, which is what
    a regime's condensation costs.) With ``n``, the coefficients are numbers or arrays
    over n circuits (Stacked) and come out (entries, n)."""
    at, src, coef = [], [], []
    for i, r in enumerate(rows):
        for s, c in r.items():
            at.append(i)
            src.append(s)
            coef.append(c)
    at, src = np.array(at, dtype=int), np.array(src, dtype=int)
    if n is None:
        return at, src, np.array(coef, dtype=float)
    C = np.empty((len(coef), n))
    for k, c in enumerate(coef):
        C[k] = c
    return at, src, C


def _column(entries, j):
    """Circuit j's (row, source, coefficient) arrays of entries with coefficients
    (entries, circuits) (Stacked)."""
    row, src, coef = entries
    return row, src, np.ascontiguousarray(coef[:, j])


def _product(lmap):
    """The map's product for one vector, as a bound function (a dense map's is M.dot)."""
    return lmap.M.dot if isinstance(lmap, Dense) else lmap.apply


class Regime:
    """One latched regime condensed onto the base values (see the module docstring).

    Walking the elements in evaluation order, every signal becomes a row over the base
    (``sub``: signal -> {base index: coefficient}). ``steps``, per level with nonlinear
    groups: (the map from the base values known so far to the groups' port values, that
    count, [(law, its port slices, their picker, whether it has several, its output
    slice)]). ``F`` maps the base to every signal, ``D`` to the raw integrator inputs,
    ``Dop`` to the derivative (D without the rows of integrators that do not integrate);
    ``nl_sig`` are the signals of the raw nonlinear outputs (base positions ``nl_at``),
    ``x_at`` the positions of the states. A clip bit that holds a nonlinear output makes
    it a constant for its readers; its raw value still fills its base position (aux).
    ``S_pair`` and ``off_pair`` are the surfaces over [ext_a, ext_b] of two points,
    each signed so that a value below zero disagrees with its bit (``crosses``).
    ``level_rows`` are the per-level condensed Rows of the level-by-level evaluation,
    made on demand.
    """

    def __init__(self, circ, bits, column=None):
        """``column``: (a Stacked condensed for circ among others under these bits and
        circ's modes, circ's column in it): its walk's numbers are taken, not walked
        again (``Stack.prime``); they are the walk's own, bit for bit."""
        self.bits = bits
        self.compiled = None   # its program for the compiled fast path (compiled.py)
        self._lin = None
        self.column = None     # (the Stacked and circ's column its numbers were taken from)
        if column is None:
            self.opmask, self.ic_active = circ.modes(bits)
            port_rows, f_rows, d_rows = self._condense(circ, bits, float)
            steps = [(len(p), _entries(p), known, calls) for p, known, calls in port_rows]
            self.f_entries, self.d_entries = _entries(f_rows), _entries(d_rows)
        else:
            st, j = column
            self.column = column
            self.opmask, self.ic_active = st.opmask, st.ic_active
            self.n_base, self.F_rows, self.x_at, self.nl_at, self.nl_sig = (
                st.n_base, st.F_rows, st.x_at, st.nl_at, st.nl_sig)
            # (the stacked walk's calls name their group by its place: circ's own law)
            steps = [(n, _column(e, j), known,
                      [(circ.groups[L][2][k].law, parts, pick, several, out)
                       for (L, k), parts, pick, several, out in calls])
                     for (n, e), (_, known, calls) in zip(st.port_entries, st.port_rows)]
            self.f_entries, self.d_entries = _column(st.f_entries, j), _column(st.d_entries, j)
        self.port_entries = [(n, e) for n, e, _, _ in steps]
        self.steps = [(linear_map(n, known, e), known, calls) for n, e, known, calls in steps]
        self.scratch = np.empty(self.n_base)     # the base of a single state (see Circuit.base)
        self.scratch[0] = 1.0
        # the single-state evaluation's plan over views of scratch: per level, the
        # product giving the ports, the known part of b it reads, and per law its picker
        # and the part of b it fills (the views and bound products made once, not per call)
        self.single = [(_product(ports), self.scratch[:known],
                        [(law, pick, several, self.scratch[out])
                         for law, _, pick, several, out in calls])
                       for ports, known, calls in self.steps]
        self.off = np.where(bits, circ.off1, circ.off0)   # the surfaces' offsets
        # the surfaces at two points [ext_a, ext_b], signed so that a value below 0
        # disagrees with its latched bit (-g for a clear bit): negating every product and
        # the offset negates the sums exactly, so the sign test is the one of the values
        # themselves (``crosses``)
        sign = np.where(bits, 1.0, -1.0)
        S = circ.S
        coef = S.coef * sign[S.row]
        self.S_pair = Rows(2 * len(bits), circ.S_pair_at + (np.concatenate((coef, coef)),))
        off = sign * self.off
        self.off_pair = np.concatenate((off, off))
        self.F = sparse_map(circ.n_sig, self.f_entries)
        n_int = len(self.opmask)
        self.D = linear_map(n_int, self.n_base, self.d_entries)
        self.dop_entries = self._operating(self.d_entries)
        self.Dop = linear_map(n_int, self.n_base, self.dop_entries)
        self.dop = _product(self.Dop)
        self.d = _product(self.D)

    def _condense(self, circ, bits, number):
        """The walk (see the class docstring): ([(the port rows of a step, how many base
        values they read, its calls)], the rows of every signal, the rows of the raw
        integrator inputs), each row {base index: coefficient}. ``number`` makes a held
        level a coefficient (``float``; the identity for stacked levels, ``Stacked``)."""
        sub = {ONE: {0: 1.0}}
        for i, s in enumerate(circ.int_sig.tolist()):
            sub[s] = {1 + i: 1.0}
        nb = 1 + len(circ.int_sig)
        steps, nl_sig = [], []
        for lin, _, groups in circ.groups:
            for el in lin:
                sub[el.sig] = _over(el.row(bits), sub)
            ports, calls = [], []
            for g in groups:
                fixed = g.latched_rows(self)
                if fixed is not None:
                    for s, row in fixed.items():
                        sub[s] = _over(row, sub)
                    continue
                n, parts = len(g.els), []
                for port in g.ports():
                    parts.append(slice(len(ports), len(ports) + n))
                    ports += [_over(row, sub) for row in port]
                calls.append((g.law, parts, itemgetter(*parts), len(parts) > 1,
                              slice(nb, nb + n)))
                held = g.held(bits)
                for i, s in enumerate(g.idx.tolist()):
                    hold = held is not None and held[0][i]
                    sub[s] = {0: number(held[1][i])} if hold else {nb + i: 1.0}
                nl_sig += g.idx.tolist()
                nb += n
            if calls:
                steps.append((ports, calls[0][4].start, calls))
        self.n_base = nb
        self.F_rows = circ.n_sig
        self.x_at, self.nl_at = slice(1, 1 + len(circ.int_sig)), slice(1 + len(circ.int_sig), nb)
        self.nl_sig = np.array(nl_sig, dtype=int)
        return (steps, [sub[s] for s in range(circ.n_sig)],
                [_over(el.d_row(), sub) for el in circ.m.integrators])

    def _operating(self, d_entries):
        """D's entries of the integrators that integrate: Dop's."""
        on = self.opmask[d_entries[0]] != 0
        return tuple(a[on] for a in d_entries)

    def batch_rows(self):
        """Its maps as Rows, for a sweep's batch to stack per variant: per step the port
        rows, then F, D and Dop."""
        n_int = len(self.opmask)
        return [Rows(n, e) for n, e in self.port_entries] + [
            Rows(self.F_rows, self.f_entries), Rows(n_int, self.d_entries),
            Rows(n_int, self.dop_entries)]

    def batch_layout(self):
        """Where the evaluation reads and writes the base: per step (how many base values
        its ports read, [(the law's group, its port slices, its output slice)])."""
        return [(known, [(law.__self__, parts, out) for law, parts, _, _, out in calls])
                for _, known, calls in self.steps]

    def level_rows(self, circ):
        """Per level, its linear elements' condensed Rows (None for a level without)."""
        if self._lin is None:
            self._lin = [Rows(len(lin), condense(lin, self.bits)) if lin else None
                         for lin, _, _ in circ.groups]
        return self._lin


class Stacked(Regime):
    """One latched regime condensed for several circuits of one structure at once (a
    sweep's variants that latch the same bits): the walk of ``Regime`` run once, over
    the circuits' rows stacked (``Stack``: the circuits ``cols`` of it), each
    coefficient an array over the circuits. The walk's multiply-adds are elementwise, in
    the same order, so each circuit's coefficients are those its own condensation
    gives, bit for bit. Only the entries are made (``port_entries``, ``f_entries``,
    ``d_entries``, ``dop_entries``: coefficients (entries, circuits)), not the
    single-state maps; ``rows(j)`` are the j-th circuit's maps as ``Regime.batch_rows``
    gives them."""

    def __init__(self, stack, cols, bits, modes):
        self.bits = bits
        self.opmask, self.ic_active = modes
        stack.walk.cols = cols
        port_rows, f_rows, d_rows = self._condense(stack, bits, _same)
        self.port_rows = port_rows
        n = len(cols)
        self.port_entries = [(len(p), _entries(p, n)) for p, _, _ in port_rows]
        self.f_entries = _entries(f_rows, n)
        self.d_entries = _entries(d_rows, n)
        self.dop_entries = self._operating(self.d_entries)

    def maps(self):
        """Its maps in the order of Regime.batch_rows: [(rows, (row, source, coefficients
        (entries, circuits)))]."""
        n_int = len(self.opmask)
        return [(n, e) for n, e in self.port_entries] + [
            (self.F_rows, self.f_entries), (n_int, self.d_entries), (n_int, self.dop_entries)]

    def rows(self, j):
        """The j-th circuit's maps as Rows (Regime.batch_rows)."""
        return [Rows(n, (row, src, coef[:, j])) for n, (row, src, coef) in self.maps()]


def _same(x):
    return x


class Mismatch(Exception):
    """Circuits whose rows read other sources: they cannot share one walk."""


def _stack(rows):
    """One row [(source, coefficients over the circuits)] from the same row of several
    circuits, which must read the same sources in the same order (else Mismatch)."""
    srcs, C = _stacked(rows)
    return list(zip(srcs, C))


def _stacked(rows):
    """``_stack`` as (sources, coefficients (sources, circuits))."""
    n, first = len(rows), rows[0]
    srcs = tuple(s for s, _ in first)
    if len(set(map(len, rows))) > 1:
        raise Mismatch
    if not srcs:
        return [], np.zeros((0, n))
    sources, coefs = zip(*chain.from_iterable(rows))
    # (every row as long as the first and the sources the first's, repeated: the same)
    if sources != srcs * n:
        raise Mismatch
    return list(srcs), np.array(coefs, dtype=float).reshape(n, len(srcs)).T


class _Reads:
    """Regime bits that note which of them are read: a row made from them is the same
    under any bits that agree on those (``_StackedElement``)."""

    __slots__ = ("bits", "seen")

    def __init__(self, bits):
        self.bits, self.seen = bits, []

    def __getitem__(self, k):
        if type(k) is not int:
            raise Mismatch     # (an index that is not one surface: not kept)
        v = self.bits[k]        # (the bit itself: ~ and ^ act on it as on the bits')
        self.seen.append((k, bool(v)))
        return v


class _StackedElement:
    """The same element of every circuit of a Stack, as the walk reads it: its signal,
    its rows stacked over the circuits of the walk under way. A row is made once for all
    the circuits and kept with the bits it read (``_Reads``), so a later regime that
    agrees on those bits takes it without asking the elements again; rows that read
    other bits or sources in some circuit are made for the walk's circuits alone."""

    def __init__(self, walk, els):
        self.walk, self.els, self.sig = walk, els, els[0].sig
        self.kept = {"row": [], "d_row": []}
        # one element object for every circuit (a sweep's variants share the elements no
        # varied value reaches: variants.py): its row, asked once, is every circuit's
        self.one = all(el is els[0] for el in els)

    def row(self, bits):
        return self._rows("row", bits)

    def d_row(self):
        return self._rows("d_row", None)

    def _rows(self, name, bits):
        cols = self.walk.cols
        for reads, srcs, C in self.kept[name]:
            if all(bits[k] == v for k, v in reads):
                return list(zip(srcs, C[:, cols]))
        try:
            if self.one:
                seen = _Reads(bits) if bits is not None else None
                rows = [self.els[0].row(seen) if bits is not None else self.els[0].d_row()]
                reads = seen.seen if bits is not None else []
                srcs, C = _stacked(rows)
                C = np.repeat(C, len(self.els), axis=1)
                self.kept[name].append((reads, srcs, C))
                return list(zip(srcs, C[:, cols]))
            if bits is None:
                rows, reads = [el.d_row() for el in self.els], []
            else:
                seen = _Reads(bits)
                rows, reads = [self.els[0].row(seen)], seen.seen
                for el in self.els[1:]:
                    seen.seen = []
                    rows.append(el.row(seen))
                    if seen.seen != reads:
                        raise Mismatch
            srcs, C = _stacked(rows)
        except Mismatch:
            els = [self.els[i] for i in cols]
            return _stack([el.row(bits) for el in els] if bits is not None
                          else [el.d_row() for el in els])
        self.kept[name].append((reads, srcs, C))
        return list(zip(srcs, C[:, cols]))


class _StackedGroup:
    """The same nonlinear group of every circuit of a Stack, as the walk reads it (for
    the circuits of the walk under way)."""

    def __init__(self, walk, gs, at):
        self.walk, self.all, g = walk, gs, gs[0]
        self.els, self.idx = g.els, g.idx
        self.law = at      # (its place (level, index): each circuit's own group's law)
        self._ports = None

    def _gs(self):
        return [self.all[i] for i in self.walk.cols]

    def latched_rows(self, regime):
        fixed = _agreed([g.latched_rows(regime) for g in self._gs()],
                        lambda f, f0: list(f) == list(f0))
        return None if fixed is None else {s: _stack([f[s] for f in fixed]) for s in fixed[0]}

    def ports(self):
        """The ports' rows stacked over every circuit once (``stacked_ports``), the walk's
        circuits' columns taken at each walk; circuits whose ports read other sources are
        stacked for the walk's circuits alone, as they are asked."""
        stacked = self.stacked_ports()
        if stacked is None:
            each = [g.ports() for g in self._gs()]
            return [[_stack([p[k][i] for p in each]) for i in range(len(port))]
                    for k, port in enumerate(each[0])]
        cols = self.walk.cols
        return [[list(zip(srcs, C[:, cols])) for srcs, C in port] for port in stacked]

    def stacked_ports(self):
        """Per port, per element (sources, coefficients (sources, circuits)) over every
        circuit, made once (a group's ports are fixed when it is made: Group.__init__
        reads them once for ``inputs``); None where the circuits' ports read other
        sources."""
        if self._ports is None:
            each = [g.ports() for g in self.all]
            try:
                self._ports = [[_stacked([p[k][i] for p in each]) for i in range(len(port))]
                               for k, port in enumerate(each[0])]
            except Mismatch:
                self._ports = False
        return self._ports or None

    def held(self, bits):
        held = _agreed([g.held(bits) for g in self._gs()],
                       lambda h, h0: np.array_equal(h[0], h0[0]))
        return None if held is None else (held[0][0],
                                          np.array([h[1] for h in held], dtype=float).T)


def _agreed(each, same):
    """``each`` (one answer per circuit of a walk) when every answer agrees with the
    first (``same(answer, first)``), None when every answer is None; else Mismatch (the
    circuits are stacked apart)."""
    if each[0] is None:
        if any(a is not None for a in each):
            raise Mismatch
        return None
    if any(a is None or not same(a, each[0]) for a in each):
        raise Mismatch
    return each


class Stack:
    """Circuits of one structure (a sweep's variants) as the walk of ``Regime`` reads one
    circuit: their elements' rows stacked (kept between regimes, ``_StackedElement``),
    for the circuits ``cols`` of the walk under way. ``latch`` latches and condenses."""

    def __init__(self, circs):
        self.circs = circs
        c0 = circs[0]
        self.int_sig, self.n_sig = c0.int_sig, c0.n_sig
        # the circuits of the walk under way, which the stacked elements read (a holder
        # of its own, not the Stack: no reference cycle keeps a finished batch alive)
        self.walk = _Walk()
        self.groups = []
        for L, (lin, idx, gs) in enumerate(c0.groups):
            lins = [c.groups[L][0] for c in circs]
            self.groups.append(([_StackedElement(self.walk, [ls[i] for ls in lins])
                                 for i in range(len(lin))], idx,
                                [_StackedGroup(self.walk, [c.groups[L][2][k] for c in circs],
                                               (L, k)) for k in range(len(gs))]))
        ints = [c.m.integrators for c in circs]
        self.m = _Model([_StackedElement(self.walk, [its[i] for its in ints])
                         for i in range(len(c0.m.integrators))])
        # the integrators' modes under some bits, asked once for the circuits whose
        # integrators are the first's very objects (a sweep's, where no varied value
        # reaches them: an integrator's modes are its own and the bits')
        self.first_ints = [_same_objects(its, ints[0]) for its in ints]
        self._modes = {}

    def modes(self, j, bits):
        """circs[j].modes(bits), kept by bits for the circuits of the first's
        integrators (``first_ints``)."""
        if not self.first_ints[j]:
            return self.circs[j].modes(bits)
        key = bits.tobytes()
        got = self._modes.get(key)
        if got is None:
            got = self._modes[key] = self.circs[j].modes(bits)
        return got

    def latch(self, js, bits):
        """Latch bits[i] in circuit js[i] as ``Circuit.set_bits`` does (the groups' bits,
        opmask, ic_active), condensing each regime once for all the circuits that latch
        it with the same modes (``Stacked``). Yields (js[i], its maps as
        Regime.batch_rows); a latched circuit keeps no condensed regime of its own (``reg``
        None until its next set_bits), except where the circuits' rows differ
        (``Mismatch``) and each condenses on its own."""
        for cols, reg in self.latch_groups(js, bits):
            if reg is None:
                yield cols[0], self.circs[cols[0]].reg.batch_rows()
                continue
            for i, j in enumerate(cols):
                yield j, reg.rows(i)

    def latch_groups(self, js, bits):
        """``latch`` by regime: yields (circuits, their Stacked: its maps' coefficients a
        column per circuit, in their order), or ([j], None) for a circuit j that
        condensed on its own (its ``reg``: Mismatch)."""
        by = {}
        for j, b in zip(js, bits):
            c = self.circs[j]
            b = np.array(b, dtype=bool)
            c.latch(b, self.modes(j, b))
            key = (c.bits.tobytes(), c.opmask.tobytes(), c.ic_active.tobytes())
            by.setdefault(key, []).append(j)
        for cols in by.values():
            c0 = self.circs[cols[0]]
            try:
                reg = Stacked(self, np.array(cols), c0.bits, (c0.opmask, c0.ic_active))
            except Mismatch:
                for j in cols:
                    c = self.circs[j]
                    c.set_bits(c.bits)
                    yield [j], None
                continue
            yield cols, reg


    def group_ports(self, L, k):
        """The ports of the k-th group of level L stacked over every circuit: per port,
        per element [(sources, coefficients (sources, circuits))]; None where the
        circuits' ports read other sources."""
        return self.groups[L][2][k].stacked_ports()

    def prime(self, js, bits):
        """Condense bits[i] for circuit js[i] ahead of its own set_bits and keep the
        regime where set_bits keeps its own (``Circuit.keep``), each regime condensed
        once for all the circuits that need it with the same modes: the start of a
        batch, where every variant's ``consistent_bits`` latches ``Circuit.clear_bits``
        first. Circuits whose rows differ (Mismatch) are left to condense on their own."""
        by = {}
        for j, b in zip(js, bits):
            c, b = self.circs[j], np.array(b, dtype=bool)
            if b.tobytes() in c._regimes:
                continue
            modes = self.modes(j, b)
            key = (b.tobytes(), modes[0].tobytes(), modes[1].tobytes())
            by.setdefault(key, (b, modes, []))[2].append(j)
        for b, modes, cols in by.values():
            try:
                st = Stacked(self, np.array(cols), b, modes)
            except Mismatch:
                continue
            for i, j in enumerate(cols):
                c = self.circs[j]
                c.keep(b, Regime(c, b, (st, i)))


def _same_objects(a, b) -> bool:
    """The same objects in the same order."""
    return len(a) == len(b) and all(map(is_, a, b))


class _Walk:
    cols = None


class _Model:
    def __init__(self, integrators):
        self.integrators = integrators


class Circuit:
    """The evaluation of one compiled model (see compile.CompiledModel for its arrays)."""

    def __init__(self, model):
        self.m = model
        n = model.n_sig
        self.n_sig = n
        self.int_sig = np.array([el.sig for el in model.integrators], dtype=int)
        self.n_int = len(self.int_sig)
        self.D = Rows(len(model.integrators), [(el.state, s, c) for el in model.integrators
                                               for s, c in el.d_row()])
        self._surface_rows()
        machine = model.values.machine
        self.groups = []
        for lin, nl in model.levels:
            lin_idx = np.array([el.sig for el in lin], dtype=int)
            self.groups.append((lin, lin_idx, [cls(els, n, machine) for cls, els in nl.items()]))
        self.all_groups = [g for _, _, gs in self.groups for g in gs]
        self.domain_groups = [g for g in self.all_groups if g.FAULT]
        self._unlatched()

    @classmethod
    def alike(cls, model, like):
        """Circuit(model), reusing what ``like`` (a circuit of a model of the same
        structure: a sweep's variant) made from the very element objects ``model`` holds
        too (variants.py shares the elements no varied value reaches): its D rows when
        every integrator is one of its own, its surface rows when every surface is, and
        a shallow copy of each group of its own elements (as ``twin``: set_bits assigns a
        group new arrays, never writes them); everything else made as Circuit(model)
        makes it. The same arrays, bit for bit."""
        m0 = like.m
        if (model.n_sig != m0.n_sig or model.values.machine != m0.values.machine
                or len(model.levels) != len(m0.levels)
                or len(model.integrators) != len(m0.integrators)):
            return cls(model)
        c = cls.__new__(cls)
        c.m, c.n_sig = model, model.n_sig
        if _same_objects(model.integrators, m0.integrators):
            c.int_sig, c.n_int, c.D = like.int_sig, like.n_int, like.D
        else:
            c.int_sig = np.array([el.sig for el in model.integrators], dtype=int)
            c.n_int = len(c.int_sig)
            c.D = Rows(len(model.integrators), [(el.state, s, k) for el in model.integrators
                                                for s, k in el.d_row()])
        if _same_objects(model.surfaces, m0.surfaces):
            c.S, c.S_pair_at, c.off0, c.off1 = like.S, like.S_pair_at, like.off0, like.off1
        else:
            c._surface_rows()
        machine, n = model.values.machine, c.n_sig
        c.groups = []
        for (lin, nl), (lin0, idx0, gs0) in zip(model.levels, like.groups):
            if len(nl) != len(gs0):
                return cls(model)
            made = []
            for (kind, els), g0 in zip(nl.items(), gs0):
                same = type(g0) is kind and _same_objects(els, g0.els)
                made.append(copy.copy(g0) if same else kind(els, n, machine))
            lin_idx = idx0 if _same_objects(lin, lin0) else \
                np.array([el.sig for el in lin], dtype=int)
            c.groups.append((lin, lin_idx, made))
        c.all_groups = [g for _, _, gs in c.groups for g in gs]
        c.domain_groups = [g for g in c.all_groups if g.FAULT]
        c._unlatched()
        return c

    def _surface_rows(self):
        model, n = self.m, self.n_sig
        ns = len(model.surfaces)
        self.S = Rows(ns, [(i, j, c) for i, s in enumerate(model.surfaces) for j, c in s.row])
        n_ext = 2 * n + self.n_int     # (the rows and sources of every regime's S_pair)
        self.S_pair_at = (np.concatenate((self.S.row, self.S.row + ns)),
                          np.concatenate((self.S.src, self.S.src + n_ext)))
        self.off0 = np.array([s.off0 for s in model.surfaces], dtype=float)
        self.off1 = np.array([s.off1 for s in model.surfaces], dtype=float)

    def _unlatched(self):
        """No regime latched yet (set_bits latches one), none condensed."""
        self.ic_active = np.zeros(len(self.m.integrators), dtype=bool)
        self.opmask = np.zeros(len(self.m.integrators))
        self.bits = None
        self.reg = None
        self._regimes = {}

    def twin(self):
        """A new circuit of the same model, not latched: what Circuit(model) gives, for
        about a quarter of its cost (a stepper takes one per regime it visits). The
        model's arrays are shared; each group is a shallow copy that set_bits latches on
        its own (a group's arrays are never written in place: set_bits assigns new ones,
        as the sweep's batch relies on too)."""
        c = copy.copy(self)
        c.groups = [(lin, idx, [copy.copy(g) for g in gs]) for lin, idx, gs in self.groups]
        c.all_groups = [g for _, _, gs in c.groups for g in gs]
        c.domain_groups = [g for g in c.all_groups if g.FAULT]
        c._unlatched()
        return c

    # ---------------------------------------------------------------- regimes
    def set_bits(self, bits):
        """Latch regime bits: let the groups latch theirs, ask each integrator whether
        it integrates (opmask) and whether it is in IC (ic_active), and condense the
        linear maps (Regime; kept per bits, regimes recur)."""
        bits = np.asarray(bits, dtype=bool)
        if self.reg is not None and np.array_equal(bits, self.bits):
            return
        self.bits = bits.copy()
        for g in self.all_groups:
            g.set_bits(bits)
        reg = self._regimes.get(bits.tobytes())
        if reg is None:
            reg = self.keep(self.bits, Regime(self, self.bits))
        self.reg = reg
        self.opmask, self.ic_active = reg.opmask, reg.ic_active

    def keep(self, bits, reg):
        """Keep the regime ``reg`` condensed for ``bits`` (REGIME_CACHE; set_bits takes
        it when they recur); returns it."""
        if len(self._regimes) >= REGIME_CACHE:
            del self._regimes[next(iter(self._regimes))]
        self._regimes[bits.tobytes()] = reg
        return reg

    def clear_bits(self):
        """The bits consistent_bits starts from unless told: every surface clear."""
        return np.zeros(len(self.off0), dtype=bool)

    def latch(self, bits, modes=None):
        """Latch regime bits without condensing them (Stack.latch condenses for several
        circuits at once): the groups' bits, opmask and ic_active (``modes``, if given:
        what ``modes(bits)`` gives); no regime (``reg``)."""
        self.bits = np.array(bits, dtype=bool)
        for g in self.all_groups:
            g.set_bits(self.bits)
        self.opmask, self.ic_active = self.modes(self.bits) if modes is None else modes
        self.reg = None

    def modes(self, bits):
        """(opmask, ic_active) under ``bits``: which integrators integrate (1.0) and which
        are held in IC (Regime)."""
        return (np.array([el.operating(bits) for el in self.m.integrators], dtype=float),
                self.resetting(bits))

    @property
    def lin(self):
        """Per level, the latched linear map of its linear elements (Rows, or None)."""
        return self.reg.level_rows(self)

    def resetting(self, bits=None):
        """Integrators held in IC by logic or by their static mode (bool array), under
        ``bits`` (default: the latched ones)."""
        bits = self.bits if bits is None else bits
        return np.array([el.resetting(bits) for el in self.m.integrators], dtype=bool)

    # ------------------------------------------------------------- evaluation
    def base(self, x):
        """The base values b (..., n_base) at integrator state x (..., n_integrators).
        For one state (x 1-D) b is the regime's scratch array, valid until the next call."""
        reg = self.reg
        if x.ndim == 1:
            b = reg.scratch
            b[reg.x_at] = x
            for product, known, calls in reg.single:
                u = product(known)
                for law, pick, several, out in calls:
                    if several:
                        law(*pick(u), out=out)
                    else:
                        law(pick(u), out=out)
            return b
        b = np.empty(x.shape[:-1] + (reg.n_base,))
        b[..., 0] = 1.0
        b[..., reg.x_at] = x
        for ports, known, calls in reg.steps:
            u = ports.apply(b[..., :known])
            for law, parts, _, _, out in calls:
                b[..., out] = law(*[u[..., p] for p in parts])
        return b

    def dx(self, x):
        """The integrator derivatives alone at state x (a float array, batch axes allowed):
        what a Dormand-Prince stage needs, the cheapest evaluation."""
        if x.ndim == 1:
            return self.reg.dop(self.base(x))
        return self.reg.Dop.apply(self.base(x))

    def _outputs(self, b):
        reg = self.reg
        aux = np.zeros(b.shape[:-1] + (self.n_sig,))
        aux[..., reg.nl_sig] = b[..., reg.nl_at]
        return reg.F.apply(b), aux

    def signals(self, x):
        """All element outputs y and raw nonlinear outputs aux at integrator state x.

        x may carry leading batch axes (..., n_integrators); y is then (..., n_signals).
        """
        return self._outputs(self.base(np.asarray(x, dtype=float)))

    def outputs(self, x, out=None):
        """The element outputs y alone at state x (signals without aux); ``out``, if
        given, receives them (a sample row of the trace, written in place)."""
        return self.reg.F.apply(self.base(np.asarray(x, dtype=float)), out=out)

    def sample_rows(self, x, out):
        """The outputs at the states x (rows x n_integrators) written into out (rows x
        n_signals); returns their peak |y| per signal over the rows."""
        b = self.base(x)
        F = self.reg.F
        F.apply(b, out=out)
        return F.peak(b) if isinstance(F, Gather) else peak_rows(out)

    def deriv(self, x):
        """(integrator derivatives, signals, raw nonlinear outputs, raw integrator inputs)."""
        x = np.asarray(x, dtype=float)
        reg = self.reg
        b = self.base(x)
        if x.ndim == 1:     # (one state, as _outputs and D.apply do it, without their tests)
            aux = np.zeros(self.n_sig)
            aux[reg.nl_sig] = b[reg.nl_at]
            rd = reg.d(b)
            return rd * reg.opmask, reg.F.apply(b), aux, rd
        y, aux = self._outputs(b)
        rd = reg.D.apply(b)
        return rd * self.opmask, y, aux, rd

    def surface_values(self, y, aux, rd):
        if not len(self.off0):
            return np.zeros(y.shape[:-1] + (0,))
        ext = np.concatenate((y, aux, rd), axis=-1)
        return self.S.apply(ext) + self.reg.off

    def crosses(self, out_a, out_b):
        """True when a surface disagrees with its latched bit (a value of the wrong sign;
        zero agrees with either) at either of two points, given as deriv's (f, y, aux,
        rd): the test of every accepted step, both points at once (the values are the
        ones ``surface_values`` gives, signed)."""
        reg = self.reg
        G = reg.S_pair.apply(np.concatenate(out_a[1:] + out_b[1:]))
        G += reg.off_pair
        return bool((G < 0.0).any())

    def consistent_bits(self, x, bits=None, max_iter=20):
        """Bits that agree with the surfaces at state x (the start of a run, or static test).

        Comparators start on their sign without hysteresis; a surface exactly at zero
        starts clear.
        """
        ns = len(self.off0)
        bits = self.clear_bits() if bits is None else np.asarray(bits, bool).copy()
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
        return [m for g in self.domain_groups for m in g.domain_margins(y, sqrt)]

    def domain_faults(self, y, sqrt=True):
        """The elements of domain_margins that are at fault: [(id, message)]."""
        return [(eid, msg.format(v)) for eid, msg, v, margin in self.domain_margins(y, sqrt)
                if margin >= 0]
