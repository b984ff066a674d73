"""The variants of a sweep compiled from one of them: again only what a varied value reaches.

A sweep compiles one patch and case many times, each time with other numbers for the
same names. The first variant that compiles through to its IC is compiled in full (the
compiler's own build) and kept with every element's state after each phase and the
messages each phase gave (the template, ``_Template``). Every other variant then

1. takes its values from the template's (resolve.Revalue: only the parameters that read
   a varied name are evaluated again);
2. asks the *dirty* elements again for their numbers, feedback, label and surfaces,
   each in a copy of its own: those whose fields read a changed parameter or whose
   setting is varied, and those whose feedback path names a dirty one (kind.py says
   what each step reads); every other element is the template's own object (nothing
   writes to an element once compiled: ``_Template.__init__`` says why that is safe),
   which lets a batch take each row and group made of it once (circuit.Stack,
   Circuit.alike);
3. keeps the template's evaluation order and surfaces when every dirty element holds
   the template's place in them (``_place``: its signal, order, group, dependencies and
   surface names), and is compiled in full otherwise (a feedback pot set to 0, say);
4. keeps the template's IC when no dirty number can reach it (``_ic_kept``), and settles
   its own by the compiler's rule otherwise;
5. has the full compile's messages in its order: the template's, element by element
   and phase by phase, with the dirty elements' own in their places.

Every CHECK_EVERY-th variant made so (the first of them first) is also compiled in full
and held to it (``model_text``); where they differ, a RuntimeWarning says so and every
later variant is compiled in full: a check that a kind keeps kind.py's contract of what
each step reads, which this module relies on.

A variant whose values do not evaluate, or a sweep that varies a machine setting, is
compiled in full. Every model is the full compile's, field for field and bit for bit
(tests/test_compile_variants.py).
"""
from __future__ import annotations

import warnings

import numpy as np

from ..blocks.base import field_names
from ..blocks.kind import Element, LogicIn
from ..errors import PatchErrors
from .compile import (CompiledModel, Surface, _Compiler, build_model, compiled, model_text,
                      state_of)
from .resolve import Revalue

#: The phases a dirty element is asked again, in the compiler's order (connect is
#: never: its wires and the machine's gains are every variant's).
PHASES = ("numbers", "feedback", "label", "surfaces")
CHECK_EVERY = 500   # the 1st, 501st, ... variant made from the template is also compiled in
                    # full and the two compared (model_text): a kind that reads more than
                    # kind.py says would otherwise give wrong variants silently. A check
                    # costs a full compile and two texts, about 4 ms on the copying patch
                    # (measured: 10 checks over the benchmark's 1000 variants 41 ms): 2
                    # checks there, under 1 % of that sweep


class Variants:
    """Compile the variants of ``patch`` and ``case`` whose overrides differ only in the
    values of the names ``varied`` (parameters and pots: anything else is compiled in
    full). ``full`` counts the variants compiled in full."""

    def __init__(self, patch, case, varied):
        self.patch, self.case, self.varied = patch, case, tuple(varied)
        self.template = None
        self.searching = True     # no template yet, and one may still be found
        self.full = 0
        self.made = 0             # variants made from the template (checked ones too)
        self.checked = 0          # of them, also compiled in full and compared (CHECK_EVERY)
        self.disagreed = None     # the overrides of a checked variant the template got wrong

    def compile(self, overrides) -> CompiledModel:
        """The model build_model(patch, case, overrides) gives; raises as it does."""
        if self.template is not None:
            if self.made % CHECK_EVERY == 0:
                return self._checked(overrides)
            model = self.template.compile(overrides)
            if model is not None:
                self.made += 1
                return model
        elif self.searching:
            return self._first(overrides)
        self.full += 1
        return build_model(self.patch, self.case, overrides)

    def _checked(self, overrides):
        """The template's model held to the full compile's (or their errors): the same,
        the template's is returned (its clean elements shared, as every other variant's);
        where the two differ, the full compile's, the template is dropped (every later
        variant compiled in full) and a RuntimeWarning says so: a defect of this module
        or of a kind's contract."""
        def outcome(make):
            try:
                model = make()
            except PatchErrors as exc:
                return None, exc
            return model, None
        mine, my_exc = outcome(lambda: self.template.compile(overrides))
        model, exc = outcome(lambda: build_model(self.patch, self.case, overrides))
        if mine is None and my_exc is None:      # the template declined: a full compile
            self.full += 1
        else:
            self.made += 1
            self.checked += 1
            if mine is not None and model is not None:
                same = model_text(mine) == model_text(model)
            elif my_exc is not None and exc is not None:
                same = [str(d) for d in my_exc.diagnostics] == [str(d) for d in exc.diagnostics]
            else:
                same = False
            if not same:
                self.template, self.disagreed = None, overrides
                warnings.warn("a sweep's variant compiled from its first variant differs from "
                              "its full compile; every later variant is compiled in full "
                              "(a defect of the emulator: please report it with the patch "
                              "and the --vary values)", RuntimeWarning, stacklevel=2)
            elif mine is not None:
                return mine     # (the same model, whose clean elements are the template's)
        if exc is not None:
            raise exc
        return model

    def _first(self, overrides):
        """A full compile that keeps its record; the template when it reached its IC."""
        self.full += 1
        rec = {}
        c, model = compiled(self.patch, self.case, overrides, rec)
        if "ic" in rec:
            self.template = _Template.make(c, model, overrides, self.varied)
            self.searching = False
        if any(d.severity == "error" for d in c.diags):
            raise PatchErrors(c.diags)
        return model


class _Snap:
    """An element's state to start a variant's copy from (its lists and dicts copied)."""

    __slots__ = ("cls", "state", "mutable")

    def __init__(self, cls, state):
        self.cls, self.state = cls, state
        self.mutable = [k for k, v in state.items() if isinstance(v, (list, dict))]

    def new(self):
        el = self.cls.__new__(self.cls)
        d = el.__dict__
        d.update(self.state)
        for k in self.mutable:
            d[k] = d[k].copy()
        return el

    def onto(self, el):
        d = el.__dict__
        d.update(self.state)
        for k in self.mutable:
            d[k] = d[k].copy()


def _same(a, b) -> bool:
    """Equal as a step leaves them: the same object, or the same plain value bit for bit."""
    if a is b:
        return True
    plain = (int, float, str, tuple, list, dict, type(None))
    return type(a) is type(b) and isinstance(a, plain) and repr(a) == repr(b)


def _place(el):
    """What the evaluation order and the levels read of an element (compile._levels)."""
    return (el.sig, el.ordered, el.late, el.group, tuple(el.deps()))


class _Template:
    """One variant compiled in full, and what every other variant reuses of it."""

    @classmethod
    def make(cls, c, model, overrides, varied):
        """The template of compiler ``c``'s model, or None where none can serve."""
        rec = c.record
        rv = Revalue(c.patch, model.values.case, overrides, model.values, rec["resolve"],
                     varied)
        if not rv.ok:
            return None
        connected = rec["connect:state"]
        logic = []
        for eid, st in connected.items():
            for k, v in st.items():
                if isinstance(v, LogicIn):
                    logic.append((eid, k))
                elif isinstance(v, Element):
                    return None     # a reference to another element this copy cannot follow
        return cls(c, model, rv, logic)

    def __init__(self, c, model, rv, logic):
        rec = c.record
        self.c, self.model, self.rv, self.logic = c, model, rv, logic
        c.consumers("")            # (computed once, read by every variant's pots)
        els = model.elements
        self.order = list(els)
        changed = set(rv.changed)
        pots = set(rv.pots) | set(rv.pot_exprs)
        dirty = {eid for eid, el in els.items()
                 if eid in pots or field_names(el.decl.fields) & changed}
        grew = True
        while grew:         # feedback reads the elements its ref fields name (kind.py)
            grew = False
            for eid, el in els.items():
                if eid not in dirty and any(
                        spec.type == "ref" and getattr(el.decl.fields.get(spec.name), "src",
                                                       None) in dirty
                        for spec in el.fields):
                    dirty.add(eid)
                    grew = True
        self.dirty = [eid for eid in self.order if eid in dirty]
        final = {eid: _Snap(type(el), state_of(el)) for eid, el in els.items()}
        connected, numbered, fed = (rec["connect:state"], rec["numbers:state"],
                                    rec["feedback:state"])
        # a clean element whose feedback changed it starts as it was before its feedback,
        # which it gets at its place in the pass (a dirty one before it may read it)
        self.fb_delta = {}
        for eid in self.order:
            if eid in dirty:
                continue
            delta = {k: v for k, v in fed[eid].items()
                     if k not in numbered[eid] or not _same(v, numbered[eid][k])}
            if delta:
                self.fb_delta[eid] = _Snap(type(els[eid]), delta)
        self.start = {eid: _Snap(type(els[eid]), connected[eid]) if eid in dirty else
                      _Snap(type(els[eid]), numbered[eid]) if eid in self.fb_delta else
                      final[eid] for eid in self.order}
        self.final = final
        self.fb_order = [eid for eid in self.order if eid in dirty or eid in self.fb_delta]
        # a clean element ends every variant's compile as the template has it (one that
        # feedback changes is given the template's feedback, below), and no stage after
        # the compile writes to an element (a run's state lives in its circuit's groups,
        # which copy what they read); so the template's own object serves every variant:
        # a clean element untouched by feedback from the start, one that feedback changes
        # once the feedback pass is over (a dirty element before it may read its state
        # before feedback: a copy till then, which no element keeps a reference to when
        # no compiled state holds an element). The one exception: a logic input names a
        # comparator, which must be the variant's own object.
        holds = any(isinstance(v, Element) or (isinstance(v, (list, tuple)) and any(
            isinstance(x, Element) for x in v)) for el in els.values()
            for v in vars(el).values())
        shared = {eid for eid in self.order if eid not in dirty and not (
            holds and eid in self.fb_delta)}
        cut = True
        while cut:
            cut = False
            for eid, k in logic:
                lg = connected[eid][k]
                if eid in shared and lg is not None and lg.cmp.id not in shared:
                    shared.discard(eid)
                    cut = True
        self.make = [(eid, els[eid] if eid in shared and eid not in self.fb_delta else None,
                      self.start[eid]) for eid in self.order]
        self.fb_final = [(eid, els[eid] if eid in shared else None, final[eid])
                         for eid in self.fb_delta]
        self.logic_own = [(eid, k) for eid, k in logic if eid not in shared]
        self.places = {eid: _place(els[eid]) for eid in self.dirty}
        self.surf_names = {eid: list(els[eid].surf) for eid in self.dirty}
        self.levels = [([el.id for el in lin], {g: [el.id for el in gels]
                                                 for g, gels in groups.items()})
                       for lin, groups in model.levels]
        self.dirty_states = [eid for eid in self.dirty if els[eid].is_state]
        self.int_ids = [el.id for el in model.integrators]
        self.plan = self._plan(rec, model.diagnostics, dirty)
        ic0 = rec["ic"]
        self.ic_diags = model.diagnostics[ic0:]
        self.ic_kept = _ic_kept(model, c.ic_circuit, dirty)

    @staticmethod
    def _plan(rec, diags, dirty):
        """The messages of a variant, in the compiler's order: runs of the template's
        (lists) and the places of the dirty elements' own ((phase, id))."""
        order = list(rec["connect"])
        parts = [diags[:rec["pre"]]]
        for phase in ("connect", "numbers", "feedback", "label"):
            for eid in order:
                if eid in dirty and phase != "connect":
                    parts.append((phase, eid))
                else:
                    a, b = rec[phase][eid]
                    parts.append(diags[a:b])
        a, b = rec["unused"]
        parts.append(diags[a:b])
        for eid in order:
            a, b = rec["surfaces"][eid]
            parts.append(("surfaces", eid) if eid in dirty else diags[a:b])
        plan = []
        for p in parts:
            if isinstance(p, list):
                if not p:
                    continue
                if plan and isinstance(plan[-1], list):
                    plan[-1] = plan[-1] + p
                    continue
            plan.append(p)
        return plan

    def compile(self, overrides):
        """The variant's model; None when it must be compiled in full."""
        values = self.rv.values(overrides)
        if values is None:
            return None
        base, model = self.c, self.model
        c = _Compiler(base.patch, values, [])
        c.decls, c.sig, c.n_sig, c.used = base.decls, base.sig, base.n_sig, base.used
        c._consumers = base._consumers
        c.els = els = {eid: el if el is not None else snap.new() for eid, el, snap in self.make}
        got = {}

        def ask(phase, eid, step):
            n = len(c.diags)
            step(els[eid])
            got[phase, eid] = c.diags[n:]

        for eid in self.dirty:
            ask("numbers", eid, lambda el: el.numbers(c))
        for eid in self.fb_order:
            if eid in self.fb_delta:
                self.fb_delta[eid].onto(els[eid])
            else:
                ask("feedback", eid, lambda el: el.feedback(c))
        for eid, el, snap in self.fb_final:
            if el is not None:
                els[eid] = el
            else:
                snap.onto(els[eid])
        for eid in self.dirty:
            ask("label", eid, c._label)
            if _place(els[eid]) != self.places[eid]:
                return None
        surfs = list(model.surfaces)
        for eid in self.dirty:
            el, at = els[eid], model.elements[eid].surf
            n = len(c.diags)
            made = el.surfaces(c)
            got["surfaces", eid] = c.diags[n:]
            if [name for name, _, _, _ in made] != self.surf_names[eid]:
                return None
            for name, row, o0, o1 in made:
                el.surf[name] = at[name]
                surfs[at[name]] = Surface(eid, name, row, o0, o1)
            el.level = model.elements[eid].level
        for eid, k in self.logic_own:
            lg = getattr(els[eid], k)
            if lg is not None:
                setattr(els[eid], k, LogicIn(els[lg.cmp.id], lg.negate))
        D = model.D.copy()
        for eid in self.dirty_states:
            el = els[eid]
            D[el.state] = 0.0
            for s, cc in el.d_row():
                D[el.state, s] += cc
        diags = []
        for p in self.plan:
            diags += p if isinstance(p, list) else got[p]
        c.diags = diags
        levels = [([els[i] for i in lin], {g: [els[i] for i in ids] for g, ids in groups.items()})
                  for lin, groups in self.levels]
        out = CompiledModel(base.patch, values, list(model.signals), dict(model.sig_index), els,
                            [els[i] for i in self.int_ids], levels, surfs, D,
                            np.zeros(len(self.int_ids)), model.amplifiers.copy(), diags, model.time_scale,
                            model.until_T, model.sample_T)
        if not any(d.severity == "error" for d in diags):
            if self.ic_kept:
                out.x0 = model.x0.copy()
                diags += self.ic_diags
            else:
                c._initial_state(out)
        if any(d.severity == "error" for d in diags):
            raise PatchErrors(diags)
        return out


def _ic_kept(model, circ, dirty) -> bool:
    """Whether every variant settles the template's IC, bit for bit, and says what it
    said of it: no dirty number reaches what the IC settle reads (the integrators' IC
    inputs and limits, the switching surfaces, the domains), nor can reach it through a
    product of the condensed maps over all their inputs (a raw nonlinear output is read
    by the dense port maps of every later level, and a value of any signal by a domain's
    product over the signals, with a zero coefficient where it is no input: 0 * inf is
    nan and 0 * -1 is -0)."""
    els = model.elements
    readers = {}
    for el in els.values():
        for s in el.deps():
            readers.setdefault(s, []).append(el.id)
    hit = set()

    def spread(seeds):
        todo = [e for e in seeds if e not in hit]
        hit.update(todo)
        while todo:
            s = els[todo.pop()].sig
            for r in readers.get(s, ()) if s is not None else ():
                if r not in hit:
                    hit.add(r)
                    todo.append(r)

    spread(dirty)
    while True:
        first = min((els[e].level for e in hit if els[e].group is not None), default=None)
        if first is None:
            break
        later = [el.id for _, groups in model.levels for gels in groups.values()
                 for el in gels if el.level > first and el.id not in hit]
        if not later:
            break
        spread(later)
    if not hit:
        return True
    if any(els[e].is_state for e in hit):
        return False
    sigs = {els[e].sig for e in hit if els[e].sig is not None}
    if any(s in sigs for el in model.integrators for s in el.ic_reads()):
        return False
    n = model.n_sig
    for surf in model.surfaces:
        if surf.owner in hit:
            return False
        for j, _ in surf.row:
            if j >= 2 * n or (j if j < n else j - n) in sigs:
                return False      # (an integrator input: a dense map of every base value)
    return all(g.picks() and not any(e.id in hit for e in g.els) for g in circ.domain_groups)
