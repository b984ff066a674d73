"""What an element kind answers: the interface the compiler, circuit and stepper ask.

A kind is one class, a subclass of Element. Its class attributes declare the patch
syntax (keyword, id prefix, syntax line, FieldSpecs: base.py parses them); an
instance is one compiled element, a typed record of the numbers the kind needs. The
stages ask the instance, in this order:

1. ``connect(ctx)``   resolve its wires through the compiler (``ctx``, below);
2. ``numbers(ctx)``   evaluate and check its numbers (settings, levels, widths);
3. ``feedback(ctx)``  resolve the element in its feedback path, if it has one;
4. ``deps()``, ``ordered``, ``late``: its place in the evaluation order;
5. ``surfaces(ctx)``  its switching surfaces (name, row, offset clear, offset set);
6. at run time: ``row(bits)`` if it is linear once its regime bits are latched, else
   its ``group`` (a Group subclass) evaluates every element of the kind in a level as
   one numpy operation; state kinds (``is_state``) add ``d_row()``, ``operating(bits)``,
   ``resetting(bits)``, ``ic_output(y)`` (and ``ic_reads()``, the signals it reads) and
   ``check_ic(ctx, x, y)``;
7. the reports ask ``amplifier`` (overload check, amplifier-sheet row), ``state`` (an
   integrator-input row of the static check and the amplifier sheet) and, for the pot
   sheet, ``on_pot_sheet`` with the kind's ``setting(decl, values)`` and ``flag(k)``;
8. the other stages ask, of the kind alone (class attributes, no compiled element):
   ``setting_field`` (the field a case, --set and ``eai680 set`` set by the element's
   id, e.g. a pot's k), ``feedback_element`` (it may sit in an amplifier's fb= path),
   ``equation`` (the scaled equation ``eai680 rescale`` writes for it) and its drawing
   (``symbol``, ``mark``, ``icon``, ``icon_dot``: drawing/symbols.py draws them).

A row is a list of (signal index, coefficient): out = sum coeff * signal, signal 0 being
the +1 MU reference. A surface row is over the extended vector [signals, raw nonlinear
outputs, raw integrator inputs] (see compile.CompiledModel); its latched bit is "g > 0"
with g = row . ext + (offset while clear | offset while set).

The compiler context ``ctx`` offers: ``err(line, col, msg, sev)``, ``ev(decl, name,
default)`` (evaluate a field, reporting errors), ``source(el, conn, what)`` ->
(signal, sign) or (None, 0), ``summing_inputs(el)`` (an input list with the machine's
gains), ``feedback_ref(el)``, ``logic(el, name)`` -> LogicIn or None, ``element(id)``,
``consumers(id)`` -> [(declaration, FieldSpec)] of the wires from an element,
``values``, ``machine``, ``n_sig`` and ``case_tag``. Kinds import nothing above blocks/.

What a step reads, which a sweep's variants rely on (emulator/variants.py compiles
only the elements a varied value reaches): each step changes only the element it is
called on; ``connect`` reads the wires and the machine's gains; ``numbers`` and
``surfaces`` read the element's own fields (their expressions' names:
base.field_names), the setting its id is given (``values.set_pots``), the machine
settings and the wires (``consumers``); ``feedback`` reads its own numbers and those
of the elements its ``ref`` fields name (and theirs).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .base import Label

ONE = 0  # signal index of the +1 MU reference
#: The operations a Group's TAPE may use: each the numpy function of its name.
TAPE_OPS = {"mul": np.multiply, "add": np.add, "sub": np.subtract, "div": np.divide,
            "max": np.maximum, "neg": np.negative, "sqrt": np.sqrt}


@dataclass(eq=False)
class LogicIn:
    """A logic input (ctl=, hold=, reset=): a comparator's bit, optionally negated."""

    cmp: object          # the comparator Element
    negate: bool

    def on(self, bits) -> bool:
        return bool(bits[self.cmp.surf["logic"]]) != self.negate


@dataclass(eq=False)
class Element:
    """One compiled element; subclasses are the kinds (see the module docstring)."""

    keyword: ClassVar[str] = ""
    prefix: ClassVar[str] = ""
    syntax: ClassVar[str] = ""
    doc: ClassVar[str] = ""
    fields: ClassVar[tuple] = ()
    analog_output: ClassVar[bool] = True   # False for comparators: their output is logic
    logic_output: ClassVar[bool] = False   # drives ctl=, hold=, reset= (its "logic" surface)
    amplifier: ClassVar[bool] = False      # an amplifier output: checked for overload
    on_pot_sheet: ClassVar[bool] = False   # a row of the pot assignment sheet
    is_state: ClassVar[bool] = False       # holds integrator state (an input row in static)
    setting_field: ClassVar[str | None] = None  # its setting, set by the element's id (pot: k)
    feedback_element: ClassVar[bool] = False    # may sit in an amplifier's fb= path
    #: The scaled equation ``eai680 rescale`` writes for it: "sum" (out = -{inputs}, the
    #: derivative for a state kind), "product" (out = -{x x y}), or "" (none).
    equation: ClassVar[str] = ""
    #: Its symbol on a diagram: "circle" (pot), "triangle" (amplifier), "integrator" (a
    #: triangle behind the integrator bar) or "box". A triangle may carry a ``mark`` (text
    #: beside the number); a box carries its ``icon``, an SVG path whose M points are offsets
    #: from the box's centre, and ``icon_dot``, the offset of a filled dot, or None.
    symbol: ClassVar[str] = "box"
    mark: ClassVar[str] = ""
    icon: ClassVar[str] = ""
    icon_dot: ClassVar[tuple | None] = None

    id: str
    decl: object                       # the parsed ElementDecl
    sig: int | None                    # its output's signal index (None: no analog output)
    ins: list = field(default_factory=list)    # [(signal, gain)] of its analog inputs
    surf: dict = field(default_factory=dict)   # surface name -> index in model.surfaces
    level: int = 0                     # evaluation level
    label: Label | None = None
    label_scale: float | None = None   # the label's scale, evaluated
    linear: bool = True                # linear in its inputs once its bits are latched
    state: int | None = None           # index in the state vector (state kinds)

    @classmethod
    def spec(cls, name):
        for f in cls.fields:
            if f.name == name:
                return f
        return None

    @property
    def kind(self):
        return type(self)

    # --------------------------------------------------------------- compile
    def err(self, ctx, col, msg, sev="error"):
        ctx.err(self.decl.loc.line, col, msg, sev)

    def connect(self, ctx):
        """Resolve the wires into self.ins (and the kind's other ports)."""

    def wire(self, ctx, name, what="input"):
        """Append the source of single-source field ``name`` to self.ins (if it resolves)."""
        s, sign = ctx.source(self, self.decl.fields[name], what)
        if s is not None:
            self.ins.append((s, sign))

    def numbers(self, ctx):
        """Evaluate and check the kind's numbers."""

    def feedback(self, ctx):
        """Resolve the element in the feedback path (kinds with fb=)."""

    def deps(self):
        """Signals its output depends on algebraically, at the same instant."""
        return [s for s, _ in self.ins if s != ONE]

    @property
    def ordered(self) -> bool:
        """Placed in the evaluation order (an analog output computed from others)."""
        return self.analog_output

    @property
    def late(self) -> bool:
        """Its output is set after its level's linear map: its readers sit a level later."""
        return not self.linear

    @property
    def group(self):
        """The Group class evaluating it (nonlinear kinds), or None for a linear row."""
        return None

    def surfaces(self, ctx):
        """[(name, row, offset while clear, offset while set)]."""
        return []

    def clip_surfaces(self, ctx):
        """Saturation of a nonlinear output at the machine's clip level (on its raw value)."""
        clip = ctx.machine["clip"]
        if clip <= 0:
            return []
        row = [(ctx.n_sig + self.sig, 1.0)]
        return [("hi", row, -clip, -clip), ("lo", row, clip, clip)]

    # ------------------------------------------------------------------- run
    def row(self, bits):
        """Its output as a row over the signals, given the latched regime bits."""
        raise NotImplementedError(f"{self.keyword} is not linear")


class Group:
    """Every element of one nonlinear kind in one level, evaluated as one numpy operation.

    A kind's group declares its ``ports()``: the inputs its law reads, each a linear
    function of the signals (one row per element), and its ``law(*u, out=None)``: the
    unlimited (raw) outputs from the port values u, each (..., n_elements). ``inputs(y)``
    reads the ports from the signals y (a pick where a port is one signal, a product
    with the port matrix otherwise); ``evaluate`` applies the law to them, level by
    level, the reference the circuit's condensed evaluation (circuit.py) is tested
    against: that one reads the ports from its own condensed rows and calls the same
    law. With the machine's clip on, the output is held at +-clip while the element's
    hi/lo surface bits say so.
    """

    FAULT = ""   # message of a domain fault ("... {:.6g} ..."), for kinds with a domain
    #: The float arrays (one entry per element) that hold numbers or a latched state and
    #: so may differ between the variants of a sweep; every other array is structure.
    #: A sweep's batch stacks these on a leading variant axis (emulator/batch.py); the
    #: evaluation below then broadcasts over that axis unchanged.
    VARIANT: ClassVar[tuple] = ()
    #: The law once more as straight-line arithmetic, for the compiled fast path
    #: (emulator/compiled.py), which knows these operations and no kind: steps
    #: (op, result, a, b) over the ports "u0", "u1", ..., arrays of the group named by
    #: their attribute (one value per element), float constants and temporaries "t0",
    #: "t1", ...; the last step's result is the output. Each op (TAPE_OPS) is the numpy
    #: function of its name applied elementwise, so the steps give the law's numbers bit
    #: for bit (tests/test_compiled.py holds every kind to it).
    TAPE: ClassVar[tuple] = ()
    #: The domain check of kinds with one (FAULT): (port, scale, sign, offset): the
    #: checked value is scale * the port's value and its margin sign * value + offset
    #: (>= 0 is a fault); scale and offset are numbers or names of arrays of the group.
    #: ``margins`` applies it, and so does the compiled fast path.
    DOMAIN: ClassVar[tuple | None] = None
    #: The domain is a square-root input's: machine setting sqrt_negative = 1 drops it.
    DOMAIN_IS_SQRT: ClassVar[bool] = False

    def __init__(self, els, n_sig, machine):
        self.els = els
        self.idx = np.array([e.sig for e in els], dtype=int)
        self.clip = machine["clip"]
        self.hi = np.array([e.surf.get("hi", -1) for e in els], dtype=int)
        self.lo = np.array([e.surf.get("lo", -1) for e in els], dtype=int)
        self._readers = [self._reader(rows, n_sig) for rows in self.ports()]

    @staticmethod
    def _reader(rows, n_sig):
        """A port's index array (every row one signal with coefficient 1) or its
        transposed matrix (n_sig, n_elements)."""
        if all(len(r) == 1 and r[0][1] == 1.0 for r in rows):
            return np.array([r[0][0] for r in rows], dtype=int)
        WT = np.zeros((n_sig, len(rows)))
        for i, r in enumerate(rows):
            for s, c in r:
                WT[s, i] += c
        return WT

    def ports(self):
        """Per input port, one row [(signal, coefficient)] per element."""
        return []

    def law(self, *u, out=None):
        """The raw outputs from the port values (each (..., n_elements)); ``out``, if
        given, receives them (and is returned): the circuit's single-state evaluation
        writes them straight into its base values, without a temporary and a copy."""
        raise NotImplementedError

    def set_bits(self, bits):
        """Latch regime bits (kinds whose evaluation depends on them), by assigning the
        latched arrays anew, never writing into them: circuits share a group's arrays
        through shallow copies (Circuit.twin, a sweep's batch)."""

    def latched_rows(self, regime):
        """{signal: row} of outputs that are linear once the bits are latched (the law is
        then not needed for them), or None for a nonlinear group. ``regime`` holds the
        latched ``bits``, ``opmask`` and ``ic_active``."""
        return None

    def held(self, bits):
        """(mask, level) of the elements the latched clip bits hold at +-clip, or None."""
        if self.clip <= 0:
            return None
        hi, lo = bits[self.hi], ~bits[self.lo]
        if not (hi.any() or lo.any()):
            return None
        return hi | lo, np.where(hi, self.clip, -self.clip)

    def picks(self) -> bool:
        """Every port read as a pick of one signal each, none as a product over all the
        signals (where a value of another signal counts, as 0 * inf is nan)."""
        return all(r.dtype.kind == "i" for r in self._readers)

    def inputs(self, y):
        """The port values at signals y (..., n_signals)."""
        return [y[..., r] if r.dtype.kind == "i" else y @ r for r in self._readers]

    def evaluate(self, y, aux, circ):
        """Write the outputs into y and the raw (unclipped) outputs into aux, at one state:
        the level-by-level evaluation, the reference the condensed one (circuit.Regime)
        is tested against."""
        raw = self.law(*self.inputs(y))
        aux[self.idx] = raw
        if self.clip > 0:
            bits = circ.bits
            raw = np.where(bits[self.hi], self.clip, np.where(~bits[self.lo], -self.clip, raw))
        y[self.idx] = raw

    def margins(self, y, sqrt=True):
        """(values, margins) of the domain checks at signals y, each (..., n_elements),
        or None for kinds without a domain (DOMAIN); margin >= 0 is a fault."""
        if self.DOMAIN is None or (self.DOMAIN_IS_SQRT and not sqrt):
            return None
        port, scale, sign, offset = self.DOMAIN
        value = self.number(scale) * self.inputs(y)[port]
        return value, sign * value + self.number(offset)

    def tape_law(self, *u):
        """The law as its TAPE gives it (what the compiled path computes), in numpy."""
        regs = {f"u{k}": v for k, v in enumerate(u)}
        out = None
        with np.errstate(all="ignore"):
            for op, res, a, b in self.TAPE:
                args = [regs[o] if isinstance(o, str) and o in regs else self.number(o)
                        for o in (a, b) if o is not None]
                out = regs[res] = TAPE_OPS[op](*args)
        return out

    def number(self, operand):
        """A TAPE or DOMAIN operand that is a number or the name of an array of the group."""
        return getattr(self, operand) if isinstance(operand, str) else operand

    def domain_margins(self, y, sqrt=True):
        """[(element id, FAULT, value, margin)] at one state y; margin >= 0 is a fault."""
        m = self.margins(y, sqrt)
        if m is None:
            return []
        return [(el.id, self.FAULT, v, g) for el, v, g in zip(self.els, *m)]
