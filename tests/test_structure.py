"""The house rules, read from the source: imports run one way, the tools reach the
engine through the API, and no stage tests an element kind's keyword (it asks the kind).
"""
from __future__ import annotations

import ast
from pathlib import Path

import eai680
from eai680.blocks import KINDS

ROOT = Path(eai680.__file__).parent
STAGES = ("emulator", "drawing", "tools", "scaling", "thesis")
#: The engine the front ends reach only through emulator/api.py.
ENGINE = ("compile", "resolve", "circuit", "solver", "dopri", "sliding", "batch",
          "batchstep")
#: The equation planner of ``eai680 scale`` has words of its own that are spelled like
#: some kind keywords (an equation's abs(); a plan block "sum", "int" or "mul" that
#: mechanizes one variable) and writes patch text; it never holds a parsed patch, so it
#: has no element kind to compare (test_the_planner_never_holds_a_parsed_patch).
PLANNER = ("scaling/algebra.py", "scaling/mechanize.py", "scaling/derive.py",
           "scaling/emit.py")


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = "." * node.level + (node.module or "")
            yield mod, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []


def _kind_comparisons(tree) -> list:
    """[(line, source)] of each comparison with a kind keyword: a string constant, a
    tuple / list / set holding one, or a module-level name bound to such a tuple."""
    keywords = set(KINDS)

    def holds(node, named):
        if isinstance(node, ast.Constant):
            return node.value in keywords
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            return any(holds(e, named) for e in node.elts)
        if isinstance(node, ast.BinOp):
            return holds(node.left, named) or holds(node.right, named)
        return isinstance(node, ast.Name) and node.id in named

    named = {t.id for n in tree.body if isinstance(n, ast.Assign)
             and isinstance(n.value, (ast.Tuple, ast.List, ast.Set)) and holds(n.value, set())
             for t in n.targets if isinstance(t, ast.Name)}
    return [(n.lineno, ast.unparse(n)) for n in ast.walk(tree) if isinstance(n, ast.Compare)
            and any(holds(o, named) for o in [n.left, *n.comparators])]


def _stage_modules():
    for room in STAGES:
        for path in sorted((ROOT / room).rglob("*.py")):
            yield path.relative_to(ROOT).as_posix(), ast.parse(path.read_text())


def test_the_keyword_scan_sees_each_form_it_forbids():
    """The scan below is not vacuous: each way a stage used to test a keyword is caught."""
    src = ('TRI = ("sum", "int")\n'
           'a = d.kind == "pot"\nb = src.kind not in ("pot", "mul")\nc = k in TRI\n'
           'e = k in TRI + ("abs",)\nf = d.kind == PARAMETER\ng = s.kind == "var"\n')
    assert [line for line, _ in _kind_comparisons(ast.parse(src))] == [2, 3, 4, 5]


def test_no_stage_tests_a_kind_keyword():
    """The stages ask the kind (its class attributes and methods, blocks/kind.py) what it
    is; none of them compares an element's kind with a keyword string."""
    found = {name: hits for name, tree in _stage_modules()
             if name not in PLANNER and (hits := _kind_comparisons(tree))}
    assert found == {}


def test_the_planner_never_holds_a_parsed_patch():
    """The planner modules exempted above import no stage that parses, compiles or runs a
    patch and read no element of one: their words cannot be element kinds."""
    trees = dict(_stage_modules())
    for name in PLANNER:
        tree = trees[name]
        for mod, names in _imports(tree):
            if mod.startswith("..emulator"):
                assert (mod, names) == ("..emulator.sheets", ["substitute_scales"]), name
            assert mod != ".rescale", name
        attrs = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
        assert not attrs & {"elements", "element", "decl", "wires"}, name


def test_front_ends_reach_the_engine_through_the_api():
    """tools/, scaling/ and thesis/ import no engine module (the compiler, the resolver,
    the circuit, the solver, the batch): they call emulator/api.py."""
    found = {}
    for name, tree in _stage_modules():
        if name.split("/")[0] not in ("tools", "scaling", "thesis"):
            continue
        for mod, names in _imports(tree):
            engine = [mod] if mod.rsplit(".", 1)[-1] in ENGINE else []
            if mod in ("..emulator", "eai680.emulator"):
                engine = [n for n in names if n in ENGINE]
            if engine:
                found.setdefault(name, []).extend(engine)
    assert found == {}


def test_blocks_depend_on_nothing_above_them():
    """blocks/ imports only itself, expr.py and errors.py (and numpy / the stdlib), so
    a kind can be read, tested and added without the stages that ask it."""
    found = {}
    for path in (ROOT / "blocks").glob("*.py"):
        for mod, _ in _imports(ast.parse(path.read_text())):
            if mod.startswith("..") and mod not in ("..expr", "..errors") \
                    or mod.startswith("eai680"):
                found.setdefault(path.name, []).append(mod)
    assert found == {}
