"""Compile a parsed patch, for one case, into arrays. Every check happens here.

The compiler loops over the elements and asks each kind (blocks/kind.py) to connect
its wires, evaluate its numbers, resolve its feedback path and list its switching
surfaces; it checks what is common to all kinds: unknown ids, outputs that are not
used (warning), gains the machine does not offer, algebraic loops no element
resolves, ICs that are not defined, and square-root and division forms whose input
has the sign that latches the circuit up at IC. Every problem is collected and
reported together as file:line:col: message.

The result, CompiledModel, is plain arrays and the compiled elements; its evaluation
lives in circuit.py.
"""
from __future__ import annotations

import ast
import dataclasses
from dataclasses import dataclass

import numpy as np

from ..blocks import KINDS
from ..blocks.base import REFERENCES, Conn
from ..blocks.kind import ONE, Element, LogicIn
from ..errors import Diagnostic, PatchErrors
from ..expr import ExprError
from .circuit import Circuit
from .patchfile import ElementDecl, Patch
from .resolve import Values, resolve

#: How many times the IC is settled and read back (an IC input fed through other
#: integrators' IC outputs takes a pass per link): the passes stop early once a pass
#: gives back the state it started from, bit for bit (with ICs that read no integrator
#: output, after the second: measured 0.14 of 0.29 ms per copying-system compile saved).
IC_PASSES = 3


@dataclass
class Surface:
    """A switching surface: g = row . ext + (off0 while its bit is clear, off1 while set)."""

    owner: str
    name: str
    row: list
    off0: float
    off1: float


@dataclass
class CompiledModel:
    """A patch compiled for one case: structure and numbers as arrays.

    With n_sig signals (index 0 is the +1 MU reference, then every analog output in
    file order), n_int integrators (state order) and n_surf switching surfaces:

    * ``signals`` (n_sig,) names, ``sig_index`` name -> index;
    * ``elements`` id -> compiled element (a kind instance, file order), each with
      ``sig`` (its signal index or None), ``ins`` [(signal, gain)], ``surf`` {name:
      surface index}, ``level`` and ``state`` (its index in the state vector, or None);
    * ``integrators`` (n_int,) the state elements;
    * ``levels`` per evaluation level: (linear elements, {Group class: elements}); the
      linear ones of a level are solved together, the groups evaluated after them;
    * ``surfaces`` (n_surf,) Surface records; a surface row is over the extended
      vector ext = [y (n_sig), raw nonlinear outputs (n_sig), rawdot (n_int)];
    * ``D`` (n_int, n_sig): raw integrator inputs rawdot = D @ y, MU per computer second;
    * ``x0`` (n_int,): the state at IC, MU;
    * ``amplifiers`` (n_amp,): signal indices checked for overload.

    circuit.Circuit builds from these: S (n_surf, 2 n_sig + n_int) and off0/off1
    (n_surf,) from the surfaces, and per level the linear map K (n_lin, n_sig) for the
    latched bits.
    """

    patch: Patch
    values: Values
    signals: list
    sig_index: dict
    elements: dict
    integrators: list
    levels: list
    surfaces: list
    D: np.ndarray
    x0: np.ndarray
    amplifiers: np.ndarray
    diagnostics: list
    time_scale: float
    until_T: float
    sample_T: float

    @property
    def n_sig(self):
        return len(self.signals)

    def label_columns(self):
        """[(name, signal index, factor)]: problem value = factor * MU, one per name."""
        out, seen = [], set()
        for el in self.elements.values():
            if el.label is not None and el.label.name and el.label_scale is not None \
                    and el.sig is not None and el.label.name not in seen:
                seen.add(el.label.name)
                out.append((el.label.name, el.sig, el.label.sign * el.label_scale))
        return out


def model_text(model) -> str:
    """A compiled model as text that two equal models share and no other does: every
    field but the patch, every element's compiled fields, floats by their bits, arrays by
    dtype, shape and bytes, elements by id, diagnostics word for word (what a sweep's
    variants are held to: variants.py, tests/test_compile_variants.py)."""
    out = []
    for f in dataclasses.fields(model):
        v = getattr(model, f.name)
        if f.name == "patch":
            continue
        if f.name == "elements":
            v = {k: (type(e).__name__, {g.name: getattr(e, g.name)
                                        for g in dataclasses.fields(e) if g.name != "decl"})
                 for k, e in v.items()}
        elif f.name == "diagnostics":
            v = [(str(d), d.severity) for d in v]
        elif f.name == "levels":
            v = [([e.id for e in lin], {g.__name__: [e.id for e in els]
                                        for g, els in groups.items()}) for lin, groups in v]
        elif f.name == "integrators":
            v = [e.id for e in v]
        out.append(f"{f.name}={_canon(v)}")
    return "\n".join(out)


def _canon(v):
    if isinstance(v, float):
        return "f" + v.hex()
    if isinstance(v, (bool, int, str, type(None))):
        return repr(v)
    if isinstance(v, np.ndarray):
        return f"a{v.dtype}{v.shape}" + v.tobytes().hex()
    if isinstance(v, np.generic):
        return f"g{v.item()!r}{v.dtype}"
    if isinstance(v, LogicIn):
        return f"L({v.cmp.id},{v.negate})"
    if isinstance(v, Element):
        return f"E({v.id})"
    if isinstance(v, type):
        return f"T({v.__name__})"
    if isinstance(v, ast.AST):
        return ast.dump(v)
    if isinstance(v, (list, tuple)):
        return type(v).__name__ + "[" + ",".join(_canon(x) for x in v) + "]"
    if isinstance(v, (set, frozenset)):
        return "{" + ",".join(sorted(_canon(x) for x in v)) + "}"
    if isinstance(v, dict):
        return "{" + ",".join(_canon(k) + ":" + _canon(x) for k, x in v.items()) + "}"
    if isinstance(v, ElementDecl):
        return f"decl({v.id})"
    if dataclasses.is_dataclass(v):
        return type(v).__name__ + "(" + ",".join(
            f.name + "=" + _canon(getattr(v, f.name)) for f in dataclasses.fields(v)) + ")"
    raise TypeError(f"no canonical form for {type(v).__name__}")


def state_of(el) -> dict:
    """An element's attributes, its lists and dicts copied (a later phase fills ``surf``)."""
    return {k: v.copy() if isinstance(v, (list, dict)) else v for k, v in vars(el).items()}


def build_model(patch: Patch, case: str | None = None,
                  overrides: dict | None = None) -> CompiledModel:
    """Compile ``patch`` for ``case`` (None: its default_case); raise PatchErrors."""
    c, model = compiled(patch, case, overrides)
    if any(d.severity == "error" for d in c.diags):
        raise PatchErrors(c.diags)
    return model


def compiled(patch, case, overrides, record=None):
    """(the compiler, its model) for ``patch`` and ``case``, errors or not; ``record``, a
    dict, keeps what the variants of a sweep reuse (variants.py)."""
    values, diags = resolve(patch, case, overrides)
    if record is not None:
        record["resolve"] = list(diags)
    c = _Compiler(patch, values, diags, record)
    return c, c.build()


class _Compiler:
    """The build, and the services a kind asks for while it compiles (``ctx``)."""

    def __init__(self, patch, values, diags, record=None):
        self.patch, self.values, self.diags = patch, values, list(patch.warnings) + diags
        self.machine = values.machine
        self.case_tag = f" (case '{values.case}')" if values.case else ""
        self.used: set = set()
        self._consumers = None
        self.record = record      # a dict that keeps what Variants reuses, or None
        self.ic_circuit = None    # the Circuit the IC was settled on

    # ------------------------------------------------------- services to kinds
    def err(self, line, col, msg, sev="error"):
        self.diags.append(Diagnostic(self.patch.path, line, col, msg, sev))

    def ev(self, decl, name, default=None):
        """The value of expression field ``name`` (default when absent or in error)."""
        f = decl.fields.get(name)
        if f is None:
            return default
        if f.expr.names & self.values.bad_params:
            return default  # the parameter's own error is reported already
        try:
            return f.expr.evaluate(self.values.params)
        except ExprError as exc:
            self.err(decl.loc.line, f.col, f"{decl.id} {name}: {exc}{self.case_tag}")
            return default

    def element(self, eid):
        return self.els[eid]

    def consumers(self, src):
        """[(consumer declaration, FieldSpec)] of every wire from element ``src``."""
        if self._consumers is None:
            self._consumers = {}
            for d in self.patch.elements:
                for name, v in d.fields.items():
                    for conn in (v if isinstance(v, tuple) else (v,)):
                        if isinstance(conn, Conn):
                            spec = KINDS[d.kind].spec(name)
                            self._consumers.setdefault(conn.src, []).append((d, spec))
        return self._consumers.get(src, [])

    def source(self, el, conn: Conn, what="input"):
        """(signal index, sign) of a wire's source, or (None, 0.0) after an error."""
        if conn.is_reference:
            return ONE, REFERENCES[conn.src]
        d = self.decls.get(conn.src)
        if d is None:
            self.err(el.decl.loc.line, conn.col, f"{el.id} {what}: unknown element "
                     f"'{conn.src}' (expected an id declared in [elements], or +1 / -1)")
            return None, 0.0
        if not KINDS[d.kind].analog_output:
            self.err(el.decl.loc.line, conn.col, f"{el.id} {what}: {conn.src} is a "
                     "comparator; its logic output drives ctl=, hold= or reset=, not an "
                     "analog input")
            return None, 0.0
        self.used.add(conn.src)
        return self.sig[conn.src], 1.0

    def _gain_ok(self, el, conn):
        if conn.gain not in self.values.gains:
            self.err(el.decl.loc.line, conn.col, f"{el.id}: input gain {conn.gain:g} is not "
                     f"offered (expected one of {', '.join(f'{g:g}' for g in self.values.gains)})")

    def summing_inputs(self, el):
        """[(signal, sign * gain)] of an amplifier's in= list, checked against the
        machine's gains and inputs_per_gain."""
        d, ins, counts = el.decl, [], {}
        for conn in d.fields.get("in", ()):
            self._gain_ok(el, conn)
            counts[conn.gain] = counts.get(conn.gain, 0) + 1
            s, sign = self.source(el, conn)
            if s is not None:
                ins.append((s, sign * conn.gain))
        cap = int(self.machine["inputs_per_gain"])
        for g, n in counts.items():
            if n > cap:
                self.err(d.loc.line, d.field_cols["in"], f"{el.id}: {n} inputs of gain {g:g}, "
                         f"the machine offers {cap} (machine setting inputs_per_gain)")
        return ins

    def feedback_ref(self, el):
        """(id, gain) of the element named by fb=, or (None, 1.0) (absent or reported)."""
        d = el.decl
        fb = d.fields.get("fb")
        if fb is None:
            return None, 1.0
        if fb.is_reference:
            self.err(d.loc.line, fb.col, f"{el.id} fb: a reference ({fb.src}) cannot be a "
                     "feedback element (expected the id of a pot or multiplier)")
        elif fb.src not in self.decls:
            self.err(d.loc.line, fb.col, f"{el.id} fb: unknown element '{fb.src}' "
                     "(expected the id of the pot or multiplier in the feedback path)")
        else:
            self._gain_ok(el, fb)
            self.used.add(fb.src)
            return fb.src, fb.gain
        return None, 1.0

    def logic(self, el, name):
        """The LogicIn of logic field ``name`` (None when absent or reported)."""
        ref = el.decl.fields.get(name)
        if ref is None:
            return None
        cmp = self.els.get(ref.src)
        if cmp is None or not cmp.logic_output:
            self.err(el.decl.loc.line, ref.col, f"{el.id} {name}: expected a comparator id "
                     f"such as C34, found '{ref.src}'")
            return None
        return LogicIn(cmp, ref.negate)

    # ------------------------------------------------------------------ build
    def build(self) -> CompiledModel:
        patch, m = self.patch, self.machine
        self.decls = {e.id: e for e in patch.elements}
        signals = ["+1"] + [e.id for e in patch.elements if KINDS[e.kind].analog_output]
        self.sig = sig = {s: i for i, s in enumerate(signals)}
        self.n_sig = len(signals)
        self.els = els = {d.id: KINDS[d.kind](d.id, d, sig.get(d.id)) for d in patch.elements}
        ints = [el for el in els.values() if el.is_state]
        for i, el in enumerate(ints):
            el.state = i
        rec = self.record
        if rec is not None:
            rec["pre"] = len(self.diags)
        self._each("connect", lambda el: el.connect(self))
        self._each("numbers", lambda el: el.numbers(self))
        self._each("feedback", lambda el: el.feedback(self))
        self._each("label", self._label)
        n = len(self.diags)
        for el in els.values():
            if el.analog_output and el.id not in self.used and el.label is None:
                self.err(el.decl.loc.line, el.decl.loc.col,
                         f"output of {el.id} is not used (not an input anywhere and no label)",
                         "warning")
        levels = self._levels(els)
        if rec is not None:
            rec["unused"] = (n, len(self.diags))
        surfs = []
        self._each("surfaces", lambda el: self._surfaces(el, surfs))
        D = np.zeros((len(ints), len(signals)))
        for el in ints:
            for s, c in el.d_row():
                D[el.state, s] += c
        amps = np.array([el.sig for el in els.values() if el.amplifier], dtype=int)
        ts = m["time_scale"]
        model = CompiledModel(patch, self.values, signals, sig, els, ints, levels, surfs, D,
                              np.zeros(len(ints)), amps, self.diags, ts,
                              m["until"] * ts, m["sample"] * ts)
        if not any(d.severity == "error" for d in self.diags):
            if rec is not None:
                rec["ic"] = len(self.diags)
            self._initial_state(model)
        return model

    def _each(self, phase, step):
        """``step(el)`` for every element in file order; with a record (Variants), each
        element's state after the phase and the messages it gave (their slice)."""
        rec = self.record
        if rec is None:
            for el in self.els.values():
                step(el)
            return
        marks, states = rec.setdefault(phase, {}), rec.setdefault(phase + ":state", {})
        for el in self.els.values():
            n = len(self.diags)
            step(el)
            marks[el.id] = (n, len(self.diags))
            states[el.id] = state_of(el)

    def _label(self, el):
        lab = el.decl.fields.get("label")
        if lab is None:
            return
        el.label = lab
        if lab.name is not None and lab.name in self.decls:
            self.err(el.decl.loc.line, lab.col, f"{el.id} label {lab.text}: '{lab.name}' is "
                     "also an element id; a trace column would be ambiguous")
            return
        if lab.scale is not None:
            try:
                el.label_scale = lab.scale.evaluate(self.values.params)
            except ExprError as exc:
                self.err(el.decl.loc.line, lab.col, f"{el.id} label {lab.text}: {exc}")

    def _surfaces(self, el, surfs):
        """Number the element's switching surfaces on from len(surfs) and add them."""
        for name, row, o0, o1 in el.surfaces(self):
            el.surf[name] = len(surfs)
            surfs.append(Surface(el.id, name, row, o0, o1))

    # ------------------------------------------------------------- ordering
    def _levels(self, els):
        """Order the elements by algebraic dependency and group them into levels."""
        by_sig = {el.sig: el for el in els.values() if el.sig is not None}
        # each element's ordered dependencies, asked once (the walk and the levels both
        # read them)
        deps = {}
        for el in els.values():
            ds = []
            for s in el.deps():
                dep = by_sig.get(s)
                if dep is not None and dep.ordered:
                    ds.append(dep)
            deps[el.id] = ds
        order, state, loops, path = [], {}, [], []

        def visit(el):
            st = state.get(el.id)
            if st == "done":
                return
            if st == "busy":
                loops.append(path[path.index(el.id):] + [el.id])
                return
            state[el.id] = "busy"
            path.append(el.id)
            for dep in deps[el.id]:
                visit(dep)
            path.pop()
            state[el.id] = "done"
            order.append(el)

        for el in els.values():
            if el.analog_output:
                visit(el)
        reported = set()
        for cyc in loops:
            key = frozenset(cyc)
            if key in reported:
                continue
            reported.add(key)
            first = els[cyc[0]]
            hint = ""
            if any(els[c].on_pot_sheet for c in cyc):
                hint = "; a pot in an amplifier's feedback path is declared with fb="
            self.err(first.decl.loc.line, first.decl.loc.col, "algebraic loop that no element "
                     f"resolves: {' -> '.join(cyc)}{hint}")
        if loops:
            return []
        lev = {}
        for el in order:
            if not el.ordered:
                continue
            L = 0
            for dep in deps[el.id]:
                # a nonlinear or tracking output is set after its level's linear map
                L = max(L, lev[dep.id] + (1 if dep.late else 0))
            lev[el.id] = el.level = L
        levels = [([], {}) for _ in range(max(lev.values(), default=0) + 1)]
        for el in order:
            if not el.ordered or el.sig is None:
                continue
            lin, groups = levels[el.level]
            if el.group is None:
                lin.append(el)
            else:
                groups.setdefault(el.group, []).append(el)
        return levels

    # ------------------------------------------------------------ initial state
    def _initial_state(self, model):
        with np.errstate(all="ignore"):   # a zero divisor is reported below, not warned
            self._initial_state_quiet(model)

    def _initial_state_quiet(self, model):
        circ = self.ic_circuit = Circuit(model)
        x = np.zeros(len(model.integrators))
        y2 = None
        for _ in range(IC_PASSES):
            y = circ.settle(x)
            x_new = np.array([el.ic_output(y) for el in model.integrators], dtype=float)
            if x_new.tobytes() == x.tobytes():
                # settle is a function of x alone (its bits start clear each time), so
                # every further pass would give these same bits: y is the settled state
                y2 = y
                break
            x = x_new
        if y2 is None:
            y2 = circ.settle(x)
        for el in model.integrators:
            el.check_ic(self, x[el.state], y2)
        model.x0 = x
        for eid, msg in circ.domain_faults(y2, sqrt=self.machine["sqrt_negative"] == 0):
            el = model.elements[eid]
            self.err(el.decl.loc.line, el.decl.loc.col, f"{eid}: {msg} at IC (the real "
                     f"circuit latches up){self.case_tag}")
