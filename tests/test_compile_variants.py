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

import ast
import dataclasses
import glob
import os
import random

import numpy as np
import pytest

import eai680
from eai680.blocks.kind import Element, LogicIn
from eai680.emulator import api, compile as compile_mod, patchfile
from eai680.emulator import sweep as sweep_mod
from eai680.emulator.circuit import Circuit
from eai680.errors import PatchErrors, UsageError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PATCHES = sorted(glob.glob(os.path.join(ROOT, "patches", "*.patch")))
N_VARIANTS = 12
SEED = 680
MACHINE = ("clip", "hysteresis", "pot_resolution", "until", "sample", "sqrt_negative",
           "time_scale", "overload")


def canon(v):
    """A value as text that two equal compiled models share and nothing else does:
    floats by their bits, arrays by dtype, shape and bytes, elements by id."""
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
        return type(v).__name__ + "[" + ",".join(canon(x) for x in v) + "]"
    if isinstance(v, (set, frozenset)):
        return "{" + ",".join(sorted(canon(x) for x in v)) + "}"
    if isinstance(v, dict):
        return "{" + ",".join(canon(k) + ":" + canon(x) for k, x in v.items()) + "}"
    if isinstance(v, patchfile.ElementDecl):
        return f"decl({v.id})"
    if dataclasses.is_dataclass(v):
        return type(v).__name__ + "(" + ",".join(
            f.name + "=" + canon(getattr(v, f.name)) for f in dataclasses.fields(v)) + ")"
    raise TypeError(f"no canonical form for {type(v).__name__}")


def model_text(m) -> str:
    out = []
    for f in dataclasses.fields(m):
        v = getattr(m, f.name)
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
        out.append(f"{f.name}={canon(v)}")
    return "\n".join(out)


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
