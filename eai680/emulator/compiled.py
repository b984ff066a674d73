"""The compiled fast path of a single run: quiet steps in one numba loop (optional).

Most steps of a run are quiet: no surface comes near zero, no amplifier near its
overload threshold, no sample needs more than writing. The stepper (solver.py) hands
such a stretch to ``Fast.advance``: whole Dormand-Prince steps, their error control,
the middle-and-end checks, the peaks and the sample rows, compiled by numba from this
module (``_advance``), over the latched regime's condensed maps (``Program``). Before
any step it cannot finish alone it stops, nothing of that step done, and the stepper
takes that step itself, as it would have anyway. That is a step where:

- a surface disagrees with its bit at the step's middle or end (``Circuit.crosses``);
- an amplifier crosses the overload threshold there, an overloaded one peaks inside
  the step (the golden search), or its excursion would start counting while halt is set;
- an output is past RUNAWAY_MU or not finite, or a domain margin at a fault;
- the stiffness test would flag the step, or a rejected step's retry would underflow;
- the sample chunk has no room for the step's rows, or the end row is due;

and at every PROGRESS_STEPS steps (the budget, the wall time and the progress call) and
the end of the run. The stepper's own code then decides that step again. The rules it shares with the stepper are
the stepper's own functions, compiled: the step-size controller and the stiffness test
(dopri.py) and the sample schedule (solver.due_rows); the tableau is dopri's.

The arithmetic is the stepper's, in loops: sums in entry order (as bincount sums), the
nonlinear laws as their kinds' TAPE (blocks/kind.py), so the two paths differ only by
the rounding of the sums the numpy path hands to BLAS (a dense map's product, a stage's
weighted sum). tests/test_compiled.py holds every case of every shipped patch to the
numpy path's traces within COMPARE_TOL.

Which path runs (``wanted``): without numba (``pip install -e '.[jit]'``) the numpy one.
With it, by the environment's EAI680_JIT: 0 the numpy path, 1 the compiled one, auto
(unset) the compiled one once it is loaded in the process, else from the moment a run
has taken JIT_AFTER of wall time (loading costs about that, so a short run never pays
it). The first load in a fresh environment compiles the loop (some seconds) and keeps
it in numba's cache (``_cache_dir``, keyed by this module's and its rules' source).
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import time
from pathlib import Path

import numpy as np

from ..blocks.kind import TAPE_OPS
from ..errors import UsageError
from . import dopri, solver

JIT_ENV = "EAI680_JIT"     # which path: one of JIT_MODES
JIT_MODES = ("auto", "0", "1")   # auto (unset): see ``wanted``; 0 the numpy path; 1 the
                                 # compiled one from the first step
JIT_AFTER = 0.3            # s: a run that takes this much wall time on the numpy path loads
                           # the compiled one (auto): about what loading costs (measured:
                           # importing numba 0.2 s, reading the cached loop 0.4 s, and 140 MB),
                           # so a short run never pays it and a long one pays it once
COMPARE_TOL = 1e-9         # MU: the two paths' traces agree this well (tests/test_compiled.py):
                           # far inside the solver's own error (rtol 1e-6 of the state)
CACHE_KEEP_DAYS = 30       # a cache of other sources unused this long is removed when a cache
                           # is made (each version of the sources makes its own, 1-2 MB; a
                           # checkout that pulls often piled up 115 MB in a week)
OPS = {name: i for i, name in enumerate(TAPE_OPS)}   # the TAPE operations' codes
# why the loop stopped (``_advance``'s return): the end, the budget's turn, a full chunk,
# or a step handed back to the stepper, by its cause (the counts are Fast.why's)
END, BUDGET, CHUNK = 0, 2, 3
SURFACE, OVERLOAD, END_ROW, STIFF, TOO_SMALL = 10, 11, 12, 13, 14
HANDED_BACK = {SURFACE: "a surface, a fault or a domain", OVERLOAD: "an overload threshold or peak",
               END_ROW: "the end row", STIFF: "the stiffness test", TOO_SMALL: "a retry too small"}
_SOURCES = (__file__, dopri.__file__, solver.__file__)


def _cache_dir(sources=_SOURCES):
    """numba's cache, one per version of the sources the loop compiles (numba itself
    looks only at the file a function is in, not at the files of what it calls)."""
    digest = hashlib.sha256(b"".join(Path(f).read_bytes() for f in sources)).hexdigest()[:16]
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(root, "eai680", f"jit-{digest}")


def _keep_cache(path, now=None):
    """Mark the cache ``path`` used now (its directory's mtime) and remove its siblings,
    the caches of other versions of the sources, unused for CACHE_KEEP_DAYS. Best effort:
    a cache that cannot be marked or removed stays (numba then works as before)."""
    now = time.time() if now is None else now
    try:
        os.makedirs(path, exist_ok=True)
        os.utime(path, (now, now))
        parent = os.path.dirname(path)
        for name in os.listdir(parent):
            other = os.path.join(parent, name)
            if (name.startswith("jit-") and other != path and os.path.isdir(other)
                    and now - os.path.getmtime(other) > CACHE_KEEP_DAYS * 86400):
                shutil.rmtree(other, ignore_errors=True)
    except OSError:
        pass


_numba = None               # the numba module, once ``load`` has compiled the loop


def available() -> bool:
    """Whether the compiled path may be taken: numba installed, EAI680_JIT not 0."""
    return _mode() != "0" and installed()


def installed() -> bool:
    """Whether numba is there to be loaded (the jit extra), whatever EAI680_JIT says."""
    if _numba is not None:
        return True
    try:
        return importlib.util.find_spec("numba") is not None
    except (ImportError, ValueError):      # (a stand-in module without a spec)
        return False


def _mode():
    mode = os.environ.get(JIT_ENV, "auto")
    if mode not in JIT_MODES:
        raise UsageError(f"environment variable {JIT_ENV}={mode!r}: expected one of "
                         f"{', '.join(JIT_MODES)}")
    return mode


def loaded() -> bool:
    return _numba is not None


def wanted(wall) -> bool:
    """Whether a run that has spent ``wall`` seconds so far takes the compiled path from
    now on (JIT_MODES; auto: once loaded in this process, or after JIT_AFTER)."""
    mode = _mode()
    return mode != "0" and available() and (mode == "1" or loaded() or wall >= JIT_AFTER)


def load():
    """Import numba and compile the loop (or read it from numba's cache, CACHE_DIR)."""
    global _numba
    if _numba is not None:
        return
    _numba = jit_names(globals(), _COMPILED, _SOURCES, _INLINE)


def jit_names(g, names, sources, inline=()):
    """Compile the functions ``names`` of the module globals ``g`` (in place: each name
    becomes its numba dispatcher), cached by the ``sources`` they are compiled from;
    those in ``inline`` are inlined where they are called. Returns numba. (This loop's
    and a sweep's, batchjit.py.)"""
    import numba
    before, numba.config.CACHE_DIR = numba.config.CACHE_DIR, _cache_dir(sources)
    _keep_cache(numba.config.CACHE_DIR)
    try:    # (a dispatcher takes its cache's place when it is made: then put back)
        for name in names:
            how = {"inline": "always"} if name in inline else {}
            g[name] = numba.njit(cache=True, error_model="numpy", nogil=True, **how)(g[name])
    finally:
        numba.config.CACHE_DIR = before
    return numba


# ------------------------------------------------------------------ programs
def _csr(n_rows, entries):
    """(row pointers, sources, coefficients) of (row, source, coefficient) arrays, the
    entries of each row in their given order (the order bincount sums them in)."""
    row, src, coef = (np.asarray(a) for a in entries)
    ptr = np.zeros(n_rows + 1, dtype=np.int64)
    np.cumsum(np.bincount(row, minlength=n_rows), out=ptr[1:])
    if row.size and (row[1:] < row[:-1]).any():     # (most come in row order already)
        order = np.argsort(row, kind="stable")
        src, coef = src[order], coef[order]
    return ptr, src.astype(np.int64), coef.astype(float)


def _concat(parts):
    """One CSR of several, their rows one after another."""
    ptrs, srcs, coefs = zip(*parts)
    ptr, off = [np.zeros(1, dtype=np.int64)], 0
    for p in ptrs:
        ptr.append(p[1:] + off)
        off += p[-1]
    return (np.concatenate(ptr), np.concatenate(srcs).astype(np.int64),
            np.concatenate(coefs).astype(float))


def _tape(group, n, n_ports):
    """(steps (op, result, a, b) over registers, its parameter columns, its output
    register) of a group's TAPE: registers are its ports, then its parameters (arrays
    of the group and constants, one column of n values each), then temporaries."""
    regs = {f"u{k}": k for k in range(n_ports)}
    params, steps = [], []
    for op, res, a, b in group.TAPE:
        operands = []
        for o in (a, b):
            if o is None:
                operands.append(-1)
                continue
            key = o if isinstance(o, str) else ("const", float(o))
            if key not in regs:
                if isinstance(o, str) and o.startswith("t") and not hasattr(group, o):
                    raise ValueError(f"{type(group).__name__}.TAPE reads {o} before setting it")
                regs[key] = None          # (numbered below, after every parameter)
                col = np.empty(n)
                col[...] = group.number(o)
                params.append((key, col))
            operands.append(key)
        steps.append((OPS[op], res, *operands))
        regs.setdefault(res, None)
    # number the registers: ports, parameters, temporaries
    order = [f"u{k}" for k in range(n_ports)] + [k for k, _ in params]
    order += [r for r in regs if r not in order]
    at = {r: i for i, r in enumerate(order)}
    code = [(op, at[res], -1 if a == -1 else at[a], -1 if b == -1 else at[b])
            for op, res, a, b in steps]
    return code, [v for _, v in params], at[group.TAPE[-1][1]], len(order)


# a Program's arrays, in this order (the loop reads them by these positions)
LAYOUT = ("levels", "p_ptr", "p_src", "p_coef", "calls", "parts", "tape", "params",
          "f_ptr", "f_src", "f_coef", "d_ptr", "d_src", "d_coef", "o_ptr", "o_src", "o_coef",
          "opmask", "nl_sig", "s_ptr", "s_src", "s_coef", "s_off",
          "m_ptr", "m_src", "m_coef", "m_scale", "m_sign", "m_off", "sizes")
(_LEVELS, _P_PTR, _P_SRC, _P_COEF, _CALLS, _PARTS, _TAPE, _PARAMS,
 _F_PTR, _F_SRC, _F_COEF, _D_PTR, _D_SRC, _D_COEF, _O_PTR, _O_SRC, _O_COEF,
 _OPMASK, _NL_SIG, _S_PTR, _S_SRC, _S_COEF, _S_OFF,
 _M_PTR, _M_SRC, _M_COEF, _M_SCALE, _M_SIGN, _M_OFF, _SIZES) = range(len(LAYOUT))


class Program:
    """One latched regime's evaluation as flat arrays for ``_advance`` (``arrays``, in
    the order LAYOUT names them).

    Levels (row0, rows, call0, calls): the port rows of the level (CSR over the base),
    then its calls, each a group's TAPE over its elements (n, output base position,
    first and count of tape steps, output register, first parameter value, first and
    count of port offsets, parameters: registers are the ports, the parameters, then the
    temporaries). F, D and Dop are CSR over the base, S the
    surfaces over [y, aux, rd] signed by the bits (below zero disagrees), M the domain
    margins over y (value = scale * row . y, margin = sign * value + offset)."""

    def __init__(self, circ, check_sqrt):
        reg = circ.reg
        n_sig, n_int = circ.n_sig, circ.n_int
        levels, port_csr, calls, parts, tape, params = [], [], [], [], [], []
        row0 = n_regs = 0
        for (ports, known, group_calls), (n_ports, entries) in zip(reg.steps, reg.port_entries):
            levels.append((row0, n_ports, len(calls), len(group_calls)))
            port_csr.append(_csr(n_ports, entries))
            for law, slices, _, _, out in group_calls:
                g = law.__self__
                n = out.stop - out.start
                code, cols, out_reg, regs = _tape(g, n, len(slices))
                calls.append((n, out.start, len(tape), len(code), out_reg,
                              sum(len(c) for c in params), len(parts), len(slices), len(cols)))
                parts += [row0 + s.start for s in slices]
                tape += code
                params += cols
                n_regs = max(n_regs, regs)
            row0 += n_ports
        empty = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))
        P = _concat(port_csr) if port_csr else empty
        F = _csr(n_sig, reg.f_entries)
        D = _csr(n_int, reg.d_entries)
        Dop = _csr(n_int, reg.dop_entries)
        sign = np.where(reg.bits, 1.0, -1.0)
        S = circ.S
        S_csr = _csr(len(reg.bits), (S.row, S.src, S.coef * sign[S.row]))
        rows, scale, msign, moff = [], [], [], []
        for g in circ.domain_groups:
            if g.DOMAIN is None or (g.DOMAIN_IS_SQRT and not check_sqrt):
                continue
            port, sc, sg, off = g.DOMAIN
            rows += g.ports()[port]
            n = len(g.els)
            scale.append(np.broadcast_to(np.asarray(g.number(sc), dtype=float), (n,)))
            msign.append(np.full(n, float(sg)))
            moff.append(np.broadcast_to(np.asarray(g.number(off), dtype=float), (n,)))
        M = _csr(len(rows), (np.repeat(np.arange(len(rows)), [len(r) for r in rows]),
                             np.array([s for r in rows for s, _ in r], dtype=np.int64),
                             np.array([c for r in rows for _, c in r], dtype=float)))
        cat = (lambda a: np.concatenate(a).astype(float) if a else np.zeros(0))
        arrays = (
            np.array(levels, dtype=np.int64).reshape(-1, 4), *P,
            np.array(calls, dtype=np.int64).reshape(-1, 9), np.array(parts, dtype=np.int64),
            np.array(tape, dtype=np.int64).reshape(-1, 4), cat(params),
            *F, *D, *Dop, np.asarray(reg.opmask, dtype=float),
            np.asarray(reg.nl_sig, dtype=np.int64),
            *S_csr, (sign * reg.off).astype(float),
            *M, cat(scale), cat(msign), cat(moff),
            np.array([n_sig, n_int, reg.n_base, max(row0, 1), max(n_regs, 1),
                      reg.nl_at.start], dtype=np.int64))
        assert len(arrays) == len(LAYOUT)
        self.arrays = arrays


def program(circ, check_sqrt):
    """The latched regime's Program (made once per regime, kept on it)."""
    reg = circ.reg
    prog = reg.compiled
    if prog is None or prog[0] != check_sqrt:
        prog = reg.compiled = (check_sqrt, Program(circ, check_sqrt).arrays)
    return prog[1]


# ------------------------------------------------------------------ the loop
# the rules it shares with the stepper; ``load`` compiles these and every function below
_grown, _shrunk, _too_small = dopri.grown, dopri.shrunk, dopri.too_small
_stiff_count, _due_rows = dopri.stiff_count, solver.due_rows
_COMPILED = ("_grown", "_shrunk", "_too_small", "_stiff_count", "_due_rows", "_weights",
             "_interpolate", "_rows", "_base",
             "_signals", "_dx", "_clear", "_advance")
# inlined where they are called: a call passes the Program's arrays, and numba counts a
# reference to each array a function reads on the way in and out, which took most of a
# run's loop time (appendix-c: _advance 5.5 ms a run called, 2.2 ms inlined)
_INLINE = ("_weights", "_interpolate", "_rows", "_base", "_signals", "_dx", "_clear")


def _weights(PD, theta, w):
    """w = the dense output's weights at fraction theta of the step (dopri.dense's P @
    [theta, theta^2, theta^3, theta^4]); the sweep's loop (batchjit.py) uses it too."""
    for q in range(PD.shape[0]):
        w[q] = PD[q, 0] * theta + PD[q, 1] * theta ** 2 + PD[q, 2] * theta ** 3 \
            + PD[q, 3] * theta ** 4


def _interpolate(x, h, K, w, out):
    """out = x + h * (K.T @ w): the interpolant with weights w (dopri.dense, dense_mid)."""
    for j in range(x.shape[0]):
        acc = 0.0
        for q in range(K.shape[0]):
            acc += K[q, j] * w[q]
        out[j] = x[j] + h * acc


def _rows(ptr, src, coef, v, out, at):
    """out[at + i] = the sum over row i's entries of coef * v[src], in entry order."""
    for i in range(ptr.shape[0] - 1):
        acc = 0.0
        for k in range(ptr[i], ptr[i + 1]):
            acc += coef[k] * v[src[k]]
        out[at + i] = acc


_MUL, _ADD, _SUB, _DIV, _MAX, _NEG, _SQRT = (OPS[k] for k in
                                             ("mul", "add", "sub", "div", "max", "neg", "sqrt"))


def _base(p, x, b, u, regs):
    """The base values b at state x (Circuit.base): each level's ports, then its laws."""
    lv, p_ptr, p_src, p_coef = p[_LEVELS], p[_P_PTR], p[_P_SRC], p[_P_COEF]
    calls, parts, tape, params = p[_CALLS], p[_PARTS], p[_TAPE], p[_PARAMS]
    b[0] = 1.0
    for i in range(x.shape[0]):
        b[1 + i] = x[i]
    for lvl in range(lv.shape[0]):
        r0, nr, c0, nc = lv[lvl, 0], lv[lvl, 1], lv[lvl, 2], lv[lvl, 3]
        for r in range(r0, r0 + nr):
            acc = 0.0
            for k in range(p_ptr[r], p_ptr[r + 1]):
                acc += p_coef[k] * b[p_src[k]]
            u[r] = acc
        for c in range(c0, c0 + nc):
            # (element by element: unpacking the row calls[c] makes an array of it, which
            # doubled the evaluation's time, measured on appendix-c)
            n, out0, t0, nt, out_reg = calls[c, 0], calls[c, 1], calls[c, 2], calls[c, 3], calls[c, 4]
            q0, pp0, npp, nq = calls[c, 5], calls[c, 6], calls[c, 7], calls[c, 8]
            for i in range(n):
                for k in range(npp):
                    regs[k] = u[parts[pp0 + k] + i]
                for j in range(nq):
                    regs[npp + j] = params[q0 + j * n + i]
                for t in range(t0, t0 + nt):
                    op, d, a, bb = tape[t, 0], tape[t, 1], tape[t, 2], tape[t, 3]
                    va = regs[a]
                    vb = regs[bb] if bb >= 0 else 0.0
                    if op == _MUL:
                        r = va * vb
                    elif op == _ADD:
                        r = va + vb
                    elif op == _SUB:
                        r = va - vb
                    elif op == _DIV:
                        r = va / vb
                    elif op == _MAX:     # (numpy's maximum: a NaN on either side wins)
                        r = va if (va >= vb or va != va) else vb
                    elif op == _NEG:
                        r = -va
                    else:
                        r = np.sqrt(va)
                    regs[d] = r
                b[out0 + i] = regs[out_reg]


def _signals(p, b, ext, f):
    """ext = [y, aux, rd] from the base b (Circuit.deriv), and f = rd * opmask."""
    F_ptr, F_src, F_coef = p[_F_PTR], p[_F_SRC], p[_F_COEF]
    D_ptr, D_src, D_coef = p[_D_PTR], p[_D_SRC], p[_D_COEF]
    opmask, nl_sig, sizes = p[_OPMASK], p[_NL_SIG], p[_SIZES]
    n_sig, nl0 = sizes[0], sizes[5]
    _rows(F_ptr, F_src, F_coef, b, ext, 0)
    for i in range(nl_sig.shape[0]):
        ext[n_sig + nl_sig[i]] = b[nl0 + i]
    _rows(D_ptr, D_src, D_coef, b, ext, 2 * n_sig)
    for i in range(f.shape[0]):
        f[i] = ext[2 * n_sig + i] * opmask[i]


def _dx(p, x, b, u, regs, out):
    """The derivatives alone at state x (Circuit.dx): the base, then Dop."""
    _base(p, x, b, u, regs)
    _rows(p[_O_PTR], p[_O_SRC], p[_O_COEF], b, out, 0)


def _clear(p, ext, runaway):
    """True when nothing at the point ext = [y, aux, rd] is the stepper's to decide: every
    surface agrees with its bit (zero agrees with either), every output is finite and
    below runaway, every domain margin is below zero (the stepper's tests, the same
    comparisons)."""
    S_ptr, S_src, S_coef, S_off = p[_S_PTR], p[_S_SRC], p[_S_COEF], p[_S_OFF]
    M_ptr, M_src, M_coef = p[_M_PTR], p[_M_SRC], p[_M_COEF]
    M_scale, M_sign, M_off = p[_M_SCALE], p[_M_SIGN], p[_M_OFF]
    n_sig = p[_SIZES][0]
    for s in range(S_ptr.shape[0] - 1):
        acc = 0.0
        for k in range(S_ptr[s], S_ptr[s + 1]):
            acc += S_coef[k] * ext[S_src[k]]
        if not acc + S_off[s] >= 0.0:
            return False
    for i in range(n_sig):
        if not abs(ext[i]) <= runaway:
            return False
    for m in range(M_ptr.shape[0] - 1):
        acc = 0.0
        for k in range(M_ptr[m], M_ptr[m + 1]):
            acc += M_coef[k] * ext[M_src[k]]
        if not M_sign[m] * (M_scale[m] * acc) + M_off[m] < 0.0:
            return False
    return True


def _advance(p, st, it, x, f0, y_prev, peaks, over, lpeak, thr_c, amps, bT, bY, oT, oY, tabs):
    """Quiet steps from (st[0] = T, x, f0 = dx/dT, y_prev = y) until one is not quiet
    (see the module docstring), in place: T, h (st[0], st[1]); steps, rejected, nfev,
    stiffness counts, sample row and chunk fill (it[0..6]); x, f0, y_prev, peaks, the
    open excursions' peaks (lpeak), the chunk (bT, bY) and, for the rows of the step that
    filled it, the overflow (oT, oY: it[7] rows). Returns why it stopped: END, BUDGET
    (every PROGRESS_STEPS steps: the stepper's checks), CHUNK (the chunk
    is full; 10 and up, a step for the stepper (HANDED_BACK)."""
    SR, E, PM, PD = tabs
    T, h, T_end, max_step, rtol, atol, thr, dT, runaway, end_rtol, sample_rtol = st[:11]
    steps, rejected, nfev, stiff, nonstiff, k, fill = it[:7]
    events, max_steps, every, halt, n_grid, rows, stiff_steps = it[8:15]
    sizes = p[_SIZES]
    n_sig, n = sizes[0], sizes[1]
    b, u, regs = np.empty(sizes[2]), np.empty(sizes[3]), np.empty(sizes[4])
    K = np.empty((7, n))
    xi, x1, xm, xr = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    n_ext = 2 * n_sig + n
    ext_m, ext_1 = np.zeros(n_ext), np.zeros(n_ext)
    f1, w = np.empty(n), np.empty(7)
    room = bT.shape[0] - fill
    n_amp = amps.shape[0]
    why, first = END, True
    while T < T_end * (1 - end_rtol):
        spent = steps + rejected + events
        if not first and (spent > max_steps or spent % every == 0):
            why = BUDGET
            break
        first = False
        h = min(h, max_step, T_end - T)
        # ---- the Dormand-Prince step (dopri.dp_step)
        for j in range(n):
            K[0, j] = f0[j]
        for i in range(1, 6):
            for j in range(n):
                acc = 0.0
                for q in range(i):
                    acc += (h * SR[i, q]) * K[q, j]
                xi[j] = x[j] + acc
            _dx(p, xi, b, u, regs, K[i])
        for j in range(n):
            acc = 0.0
            for q in range(6):
                acc += (h * SR[6, q]) * K[q, j]
            x1[j] = x[j] + acc
        _base(p, x1, b, u, regs)
        _signals(p, b, ext_1, f1)
        for j in range(n):
            K[6, j] = f1[j]
        # ---- its error (dopri.StepControl.error)
        ss = 0.0
        for j in range(n):
            acc = 0.0
            for q in range(7):
                acc += E[q] * K[q, j]
            e = h * acc / (atol + rtol * max(abs(x[j]), abs(x1[j])))
            ss += e * e
        err = np.sqrt(ss / n)
        if not err <= 1.0:
            h_retry = _shrunk(h, err)
            if _too_small(h_retry, T):
                why = TOO_SMALL
                break
            rejected += 1
            nfev += 6
            h = h_retry
            continue
        # ---- the stiffness test (dopri.StiffnessTest)
        dd = ff = 0.0
        for j in range(n):
            dd += (x1[j] - xi[j]) ** 2
            ff += (K[6, j] - K[5, j]) ** 2
        s2, ns2 = _stiff_count(stiff, nonstiff, h, ff, dd)
        if s2 >= stiff_steps:
            why = STIFF
            break
        # ---- the middle (dopri.dense_mid) and the checks at both points
        _interpolate(x, h, K, PM, xm)
        _base(p, xm, b, u, regs)
        _signals(p, b, ext_m, w[:0])
        if not (_clear(p, ext_m, runaway) and _clear(p, ext_1, runaway)):
            why = SURFACE
            break
        quiet = True
        for a in range(n_amp):
            s = amps[a]
            bm, c = abs(ext_m[s]), abs(ext_1[s])
            if over[a]:
                if bm <= thr or c <= thr or (bm > abs(y_prev[s]) and bm >= c):
                    quiet = False
                elif halt and max(lpeak[a], bm, c) > thr_c[a]:
                    quiet = False
            elif bm > thr or c > thr:
                quiet = False
        if not quiet:
            why = OVERLOAD
            break
        # ---- the sample rows due (solver._Samples.due, ._samples)
        T1 = T + h
        j_end, end_row = _due_rows(k, rows, n_grid, dT, T_end, T1)
        cnt = j_end - k
        if end_row or cnt - room > oT.shape[0]:
            why = END_ROW
            break
        # ---- nothing to hand back: the step is taken
        nfev += 7
        for a in range(n_amp):
            if over[a]:
                s = amps[a]
                lpeak[a] = max(lpeak[a], abs(ext_m[s]), abs(ext_1[s]))
        for i in range(n_sig):
            peaks[i] = max(peaks[i], abs(ext_m[i]), abs(ext_1[i]))
        if cnt:
            inner = cnt - (1 if abs((j_end - 1) * dT - T1) <= sample_rtol * max(1.0, T1) else 0)
            n_over = max(0, cnt - room)
            for r in range(cnt):
                if r < cnt - n_over:
                    row, Tr, Yr = fill + r, bT, bY
                else:
                    row, Tr, Yr = r - (cnt - n_over), oT, oY
                Tr[row] = (k + r) * dT
                if r < inner:
                    _weights(PD, ((k + r) * dT - T) / h, w)
                    _interpolate(x, h, K, w, xr)
                    _base(p, xr, b, u, regs)
                    _rows(p[_F_PTR], p[_F_SRC], p[_F_COEF], b, Yr[row], 0)
                else:
                    for i in range(n_sig):
                        Yr[row, i] = ext_1[i]
                for i in range(n_sig):
                    peaks[i] = max(peaks[i], abs(Yr[row, i]))
            fill += cnt - n_over
            k += cnt - n_over
            room -= cnt - n_over
            if room == 0:           # (the stepper hands the chunk over, then the overflow)
                it[7] = n_over
                why = CHUNK
        h = _grown(h, err)
        T = T1
        for j in range(n):
            x[j] = x1[j]
            f0[j] = K[6, j]
        for i in range(n_sig):
            y_prev[i] = ext_1[i]
        steps += 1
        stiff, nonstiff = s2, ns2
        if why == CHUNK:
            break
    st[0], st[1] = T, h
    it[0], it[1], it[2], it[3], it[4], it[5], it[6] = steps, rejected, nfev, stiff, nonstiff, k, fill
    return why


class Fast:
    """The compiled path of one run: ``advance`` takes a _Stepper's quiet steps."""

    def __init__(self, stepper):
        load()
        self.tabs = tuple(np.ascontiguousarray(a, dtype=float) for a in
                          (dopri._STAGE_ROWS, dopri.E, dopri._P_MID, dopri.P))
        self.thr_c = np.ascontiguousarray(stepper.lamps.thr_c, dtype=float)
        self.amps = np.ascontiguousarray(stepper.amps, dtype=np.int64)
        self.none_T, self.none_Y = np.zeros(0), np.zeros((0, stepper.model.n_sig))
        # a step's rows beyond a full chunk (a step spans at most max_step of them)
        n_over = int(stepper.max_step / stepper.model.sample_T) + 2
        self.oT, self.oY = np.empty(n_over), np.empty((n_over, stepper.model.n_sig))
        self.calls = self.steps = 0     # (how often it was asked, how many steps it took)
        self.why = {}                   # why it stopped: how often

    def advance(self, sp, h, T_end):
        """Take the stepper sp's quiet steps from its state on, trying h first; returns
        (the step to try next, whether the stepper takes that step itself)."""
        s, L, stats, ctl = sp.samples, sp.lamps, sp.stats, sp.ctl
        room = s.room()
        bT, bY = (s.bT, s.bY) if room else (self.none_T, self.none_Y)
        st = np.array([sp.T, h, T_end, sp.max_step, ctl.rtol, ctl.atol, L.thr, s.dT, solver.RUNAWAY_MU, solver.END_RTOL, solver.SAMPLE_RTOL])
        it = np.array([stats["steps"], stats["rejected"], sp.nfev, sp.stiff.stiff,
                       sp.stiff.nonstiff, s.k, s.fill, 0, stats["events"], sp.max_steps,
                       solver.PROGRESS_STEPS, int(sp.halt), s.n, s.rows, dopri.STIFF_STEPS],
                      dtype=np.int64)
        x, f0, y = sp.x.copy(), sp.f0.copy(), sp.y_prev.copy()
        why = _advance(program(sp.circ, sp.check_sqrt), st, it, x, f0, y, sp.peaks, L.over,
                       L.peak, self.thr_c, self.amps, bT, bY, self.oT, self.oY, self.tabs)
        self.calls += 1
        self.why[why] = self.why.get(why, 0) + 1
        self.steps += int(it[0]) - stats["steps"]
        stats["steps"], stats["rejected"], sp.nfev = int(it[0]), int(it[1]), int(it[2])
        sp.stiff.stiff, sp.stiff.nonstiff, s.k, s.fill = (int(v) for v in it[3:7])
        sp.T, sp.x, sp.f0, sp.y_prev = float(st[0]), x, f0, y
        if why == CHUNK:    # the chunk is full: hand it over, then the step's other rows
            s.flush()
            s.put(self.oT[:it[7]], self.oY[:it[7]])
        return float(st[1]), why in HANDED_BACK
