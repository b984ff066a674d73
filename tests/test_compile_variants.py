"""Every variant a sweep compiles is the model its single run compiles, deeply.

A seeded generator draws variants of every case of every shipped patch (parameters and
pot settings turned, set to 0, made negative or far too large; machine settings such as
clip, hysteresis and pot_resolution changed), so that many of them fail to compile. Each
is compiled by the sweep's compile phase (sweep._compile_all with api.sweep's entry) and
by api.compile_patch, and the two are compared field by field: every element's compiled
fields, every array bit for bit, the levels, surfaces, diagnostics word for word; a
refused variant by its message. The IC the compiler settles (its passes stop once a pass
gives its state back) is held to every pass run in full.
"""
from __future__ import annotations

import csv
import glob
import io
import os
import random

import numpy as np
import pytest

import eai680
from eai680.blocks.kind import LogicIn
from eai680.emulator import api, compile as compile_mod, patchfile
from eai680.emulator.compile import model_text
from eai680.emulator import sweep as sweep_mod
from eai680.emulator.circuit import Circuit
from eai680.emulator.variants import Variants
from eai680.errors import Diagnostic, PatchErrors, UsageError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PATCHES = sorted(glob.glob(os.path.join(ROOT, "patches", "*.patch")))
N_VARIANTS = 12
SEED = 680
MACHINE = ("clip", "hysteresis", "pot_resolution", "until", "sample", "sqrt_negative",
           "time_scale", "overload")


def variants(patch, rng):
    names = [a.name for a in patch.parameters] + \
        [e.id for e in patch.elements if patch.name_kind(e.id) == patchfile.POT]
    for _ in range(N_VARIANTS):
        items = []
        for name in rng.sample(names, min(len(names), rng.choice([1, 2, 3]))):
            r = rng.random()
            v = 0.0 if r < 0.1 else -rng.uniform(0, 1) if r < 0.2 else \
                rng.uniform(0, 2) if r < 0.8 else rng.uniform(0, 1e3)
            items.append((name, repr(v)))
        if rng.random() < 0.3:
            items.append((rng.choice(MACHINE), repr(rng.choice([0.0, 0.01, 0.5, 1.1, 2.0]))))
        yield items


def single(patch, case, items) -> str:
    try:
        return "ok\n" + model_text(api.compile_patch(patch, case, items))
    except PatchErrors as exc:
        return "error\n" + "\n".join(f"{d} [{d.severity}]" for d in exc.diagnostics)
    except UsageError as exc:
        return f"usage\n{exc}"


CONFIGS = [(p, c) for p in PATCHES for c in api.configurations(eai680.load(p))]


@pytest.mark.parametrize("path,case", CONFIGS,
                         ids=[f"{os.path.basename(p)}:{c}" for p, c in CONFIGS])
def test_sweep_compiles_each_variant_as_its_single_run(path, case):
    patch = eai680.load(path)
    rng = random.Random(f"{SEED}:{os.path.basename(path)}:{case}")
    for items in variants(patch, rng):
        names = [n for n, _ in items]
        values = [float(v) for _, v in items]
        try:
            models, errors = sweep_mod._compile_all(
                lambda varied: api.compile_patch(patch, case, varied), [values], names,
                api.API_WORDS)
        except UsageError as exc:       # refused before compiling: so is the single run
            assert single(patch, case, items) == f"usage\n{exc}".replace(sweep_mod.vary_flag(api.API_WORDS), "set")
            continue
        want = single(patch, case, [(n, repr(v)) for n, v in zip(names, values)])
        if models[0] is not None:
            assert want == "ok\n" + model_text(models[0]), items
        else:
            assert not want.startswith("ok"), items
            assert errors[0] in want, items     # the first problem, word for word


def _ic_in_full(model):
    """The IC as every one of the compiler's passes would settle it, none skipped."""
    circ = Circuit(model)
    x = np.zeros(len(model.integrators))
    for _ in range(compile_mod.IC_PASSES):
        y = circ.settle(x)
        x = np.array([el.ic_output(y) for el in model.integrators], dtype=float)
    return x, circ.settle(x)


IC_CHAIN = """\
[elements]
A001 int in=+1 ic=P001
P001 pot in=A002 k=0.5
A002 int in=+1 ic=P002
P002 pot in=A003 k=0.5
A003 int in=+1 ic=P003
P003 pot in=+1 k=0.4
A004 sum in=A001, A002, A003
"""


@pytest.mark.parametrize("path,case", CONFIGS + [("chain", None)],
                         ids=[f"{os.path.basename(p)}:{c}" for p, c in CONFIGS] + ["chain"])
def test_ic_stops_only_when_settled(path, case, write_patch):
    src = write_patch(IC_CHAIN) if path == "chain" else path
    try:
        model = eai680.compile_patch(src, case)
    except PatchErrors:
        pytest.skip("does not compile")
    x, y = _ic_in_full(model)
    assert model.x0.tobytes() == x.tobytes()
    if path == "chain":    # each link takes a pass: the 0.4 reaches A001 at the third
        assert np.all(model.x0 != 0.0), model.x0


# ------------------------------------------------ the sweep's path: from a template
def _template(compile_one):
    """The Variants the sweep's compile entry keeps (one per tuple of varied names)."""
    held = [c.cell_contents for c in compile_one.__closure__
            if isinstance(c.cell_contents, dict) and c.cell_contents
            and all(isinstance(v, Variants) for v in c.cell_contents.values())]
    (by_names,) = held
    (v,) = by_names.values()
    return v


def _through(compile_one, items) -> str:
    try:
        return "ok\n" + model_text(compile_one(items))
    except PatchErrors as exc:
        return "error\n" + "\n".join(f"{d} [{d.severity}]" for d in exc.diagnostics)
    except UsageError as exc:
        return f"usage\n{exc}"


def _value(rng):
    r = rng.random()
    return 0.0 if r < 0.1 else -rng.uniform(0, 1) if r < 0.2 else \
        rng.uniform(0, 2) if r < 0.8 else rng.uniform(0, 1e3)


@pytest.mark.parametrize("path,case", CONFIGS,
                         ids=[f"{os.path.basename(p)}:{c}" for p, c in CONFIGS])
def test_variants_from_a_template_are_each_their_single_run(path, case):
    """The same names varied over many values, as a sweep does (so most variants are
    compiled from the template): each model, or each refusal, is the single run's."""
    patch = eai680.load(path)
    rng = random.Random(f"{SEED}:template:{os.path.basename(path)}:{case}")
    names = [a.name for a in patch.parameters] + \
        [e.id for e in patch.elements if patch.name_kind(e.id) == patchfile.POT]
    for _ in range(3):
        varied = rng.sample(names, min(len(names), rng.choice([1, 2])))
        compile_one = api.variant_compiler(patch, case, None, None)
        for _ in range(N_VARIANTS):
            items = [(n, repr(_value(rng))) for n in varied]
            assert _through(compile_one, items) == single(patch, case, items), items


COPYING = os.path.join(ROOT, "patches", "copying_system.patch")


def test_the_benchmark_sweep_compiles_once_in_full():
    """omega x G_a of appendix-c: one full compile, the rest from the template (the first
    of them also compiled in full, the check), its IC kept (no varied number reaches what
    the IC settle reads)."""
    patch = eai680.load(COPYING)
    compile_one = api.variant_compiler(patch, "appendix-c", None, None)
    for omega in (10.0, 110.0, 300.0):
        for ga in (0.05, 0.12, 0.2):
            items = [("omega", repr(omega)), ("G_a", repr(ga))]
            assert model_text(compile_one(items)) == single(patch, "appendix-c", items)[3:]
    v = _template(compile_one)
    assert v.full == 1 and v.made == 8 and v.checked == 1 and v.template.ic_kept
    assert v.disagreed is None
    assert v.template.dirty == ["P045", "P015", "P041"]


def _spoiled(monkeypatch, spoil):
    """The template's compile made wrong by ``spoil(model)`` (a model or a raise)."""
    from eai680.emulator import variants as variants_mod
    real = variants_mod._Template.compile

    def wrong(self, overrides):
        model = real(self, overrides)
        return model if model is None else spoil(model)
    monkeypatch.setattr(variants_mod._Template, "compile", wrong)


@pytest.mark.parametrize("how", ["number", "refusal"])
def test_a_template_that_gets_a_variant_wrong_is_caught_and_dropped(monkeypatch, how):
    """A checked variant that the template gets wrong (a number of a model, or a refusal
    of a model that compiles): the variant and every later one is the full compile's, the
    template is dropped, a RuntimeWarning says so. The check is every CHECK_EVERY-th
    variant from the template, the first of them first."""
    from eai680.emulator import variants as variants_mod

    def spoil(model):
        if how == "refusal":
            raise PatchErrors([Diagnostic(model.patch.path, 1, 1, "a wrong refusal")])
        model.D = model.D.copy()
        model.D.flat[0] += 1.0
        return model
    _spoiled(monkeypatch, spoil)
    patch = eai680.load(COPYING)
    compile_one = api.variant_compiler(patch, "appendix-c", None, None)
    items = [[("omega", repr(w))] for w in (10.0, 20.0, 30.0, 40.0)]
    assert _through(compile_one, items[0]) == single(patch, "appendix-c", items[0])
    with pytest.warns(RuntimeWarning, match="differs from its full compile"):
        assert _through(compile_one, items[1]) == single(patch, "appendix-c", items[1])
    for it in items[2:]:
        assert _through(compile_one, it) == single(patch, "appendix-c", it)
    v = _template(compile_one)
    assert v.template is None and v.disagreed is not None and v.full == 3 and v.checked == 1
    assert variants_mod.CHECK_EVERY > 1


def test_the_sweep_command_says_the_check_failed_in_its_own_words(monkeypatch, cli, tmp_path):
    """eai680 sweep prints the check's warning as one line of its own, once, and goes
    on: every variant's row is the single run's."""
    def spoil(model):
        model.x0 = model.x0 + 0.5
        return model
    _spoiled(monkeypatch, spoil)
    rc, out, err = cli("sweep", COPYING, "--case", "appendix-c", "--until", "0.02",
                       "--vary", "omega=10,20,30", "--out", tmp_path / "sw")
    assert rc == 0, err
    lines = [ln for ln in err.splitlines() if "differs from its full compile" in ln]
    assert len(lines) == 1 and lines[0].startswith("eai680 sweep: warning: a sweep's variant ")
    assert "RuntimeWarning" not in err and "3 ok" in out
    rows = list(csv.DictReader(io.StringIO((tmp_path / "sw" / "sweep.csv").read_text())))
    for row in rows:     # (the spoiled x0 would move P_L by 0.5 MU, some 1e3 psi)
        single = eai680.run(COPYING, case="appendix-c", until=0.02,
                            set={"omega": float(row["omega"])})
        assert abs(float(row["P_L_final"]) - single.trace("P_L")[-1]) < 1e-6


def test_the_check_recurs_every_check_every_variants(monkeypatch):
    """A template that goes wrong only after its first check is caught at the next."""
    from eai680.emulator import variants as variants_mod
    monkeypatch.setattr(variants_mod, "CHECK_EVERY", 3)
    made = []

    def spoil(model):
        made.append(1)
        if len(made) > 3:
            model.x0 = model.x0 + 1.0
        return model
    _spoiled(monkeypatch, spoil)
    patch = eai680.load(COPYING)
    compile_one = api.variant_compiler(patch, "appendix-c", None, None)
    got = []
    with pytest.warns(RuntimeWarning, match="differs from its full compile"):
        for w in (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0):
            got.append(compile_one([("omega", repr(w))]))
    v = _template(compile_one)
    assert v.template is None and v.disagreed is not None
    # variants 2..4 from the template (2 checked), 5 checked: caught there; 6.. in full
    assert v.made == 4 and v.checked == 2 and v.full == 4
    for w, m in zip((10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0), got):
        assert model_text(m) == single(patch, "appendix-c", [("omega", repr(w))])[3:]


FEEDBACK = """\
[parameters]
k = 0.5
g = 0.25
[elements]
A001 int in=P002 ic=P003 label=[x/1]
P002 pot in=A002 k=g
P003 pot in=+1 k=0.5
A002 sum in=A001 fb=P001 label=[y/1]
P001 pot in=A002 k=k
A003 hg in=A001 fb=P004
P004 pot in=A003 k=k
P005 pot in=A003 k=0.5
"""

HYSTERESIS = """\
[parameters]
h = 0.1
c = 0.5
[elements]
P001 pot in=+1 k=c
P002 pot in=+1 k=0.3
A001 int in=P001 ic=P001
C01 cmp a=A001 b=P002 hyst=h
S01 switch in=+1 ctl=C01
A002 sum in=S01 label=[s/1]
A003 sum in=A001 label=[x/1]
"""


@pytest.mark.parametrize("text,name,values", [
    # a feedback pot at 0: the summer's and the high-gain amplifier's, refused as the
    # single run refuses them (the hg changes its form: compiled in full)
    (FEEDBACK, "k", [0.5, 0.0, 0.25, -0.1, 1.0, 0.0, 2.0]),
    (FEEDBACK, "P001", [0.5, 0.0, 0.8]),
    (FEEDBACK, "P004", [0.5, 0.0, 0.8]),
    # a pot outside 0..1 in an integrator's input: refused with the single run's words
    (FEEDBACK, "g", [0.25, 1.5, 0.0, -1.0, 0.75]),
    # the hysteresis of a comparator (its surface's offsets) and an IC that turns the
    # comparator, and so the switch, at IC
    (HYSTERESIS, "h", [0.1, 0.0, 0.6, -0.2, 2.0]),
    (HYSTERESIS, "c", [0.5, 0.0, -0.5, 0.9, -0.9, 1.1]),
    # a machine setting: every variant compiled in full
    (HYSTERESIS, "clip", [0.0, 0.5, 1.1]),
    (FEEDBACK, "hysteresis", [0.0, 0.3]),
])
def test_variants_whose_structure_or_ic_differs(text, name, values, write_patch):
    patch = eai680.load(write_patch(text))
    compile_one = api.variant_compiler(patch, None, None, None)
    for v in values:
        items = [(name, repr(v))]
        assert _through(compile_one, items) == single(patch, None, items), items


def test_an_ic_that_a_varied_value_reaches_is_settled_again(write_patch):
    """c sets A001's IC, which C01 compares with 0.3: the bits latched at IC differ."""
    patch = eai680.load(write_patch(HYSTERESIS))
    compile_one = api.variant_compiler(patch, None, None, None)
    models = [compile_one([("c", repr(c))]) for c in (0.5, 0.1, 0.25)]
    assert [m.x0.tolist() for m in models] == [[-0.5], [-0.1], [-0.25]]
    bits = [Circuit(m).consistent_bits(m.x0).tolist() for m in models]
    assert bits[0] != bits[1]
    v = _template(compile_one)
    assert v.full == 1 and not v.template.ic_kept


def test_a_variant_whose_values_do_not_evaluate_is_compiled_in_full(write_patch):
    """1/c at c = 0 is the resolver's error, reported as the single run reports it."""
    patch = eai680.load(write_patch(HYSTERESIS.replace("h = 0.1", "h = 0.1/c")))
    compile_one = api.variant_compiler(patch, None, None, None)
    for c in (0.5, 0.0, 0.25):
        items = [("c", repr(c))]
        assert _through(compile_one, items) == single(patch, None, items)
    assert _template(compile_one).full == 2


def _logic_of(model):
    """(element id, field, the comparator object its logic input names)."""
    return [(el.id, k, v.cmp) for el in model.elements.values()
            for k, v in vars(el).items() if isinstance(v, LogicIn)]


@pytest.mark.parametrize("name, values, shared, own", [
    # c reaches P001 (and so the IC, settled again: A001 only reads it, x0 is the
    # model's): C01 and S01 are clean, shared by every variant
    ("c", [0.5, 0.1, 0.25, 0.4], {"A001", "P002", "C01", "S01", "A002", "A003"}, {"P001"}),
    # h reaches C01 (its surface's offsets): S01 is clean, but its ctl names C01, which
    # is each variant's own, so S01 must be each variant's own too
    ("h", [0.1, 0.3, 0.0, 0.2], {"P001", "P002", "A001", "A002", "A003"}, {"C01", "S01"}),
])
def test_clean_elements_are_shared_and_left_as_they_were(write_patch, name, values, shared,
                                                         own):
    """A variant shares the template's object of every element no varied value reaches
    (nothing writes to an element once compiled), and has its own copy of the others;
    a logic input always names its own model's comparator; a sweep's run leaves every
    model as its full compile."""
    path = write_patch(HYSTERESIS)
    patch = eai680.load(path)
    compile_one = api.variant_compiler(patch, None, None, None)
    models = [compile_one([(name, repr(v))]) for v in values]
    first = models[0].elements
    for m in models[1:]:     # (models[1], the first from the template, checked, too)
        assert {e for e in m.elements if m.elements[e] is first[e]} == shared
        assert not any(m.elements[e] is first[e] for e in own)
    for m in models:
        assert all(cmp is m.elements[cmp.id] for _, _, cmp in _logic_of(m))
    sw = eai680.sweep(path, vary={name: values}, traces=True)
    for v, (value, m) in enumerate(zip(values, sw.runs)):
        assert model_text(m.model) == single(patch, None, [(name, repr(value))])[3:]
        assert all(cmp is m.model.elements[cmp.id] for _, _, cmp in _logic_of(m.model))
