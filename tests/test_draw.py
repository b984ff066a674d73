"""The circuit drawing: every element once, every wire drawn, nothing overlapping.

The geometric checks read the layout's own coordinates (the same numbers the SVG is
written from): element boxes pairwise disjoint, texts pairwise disjoint and off the
elements, every wire an orthogonal polyline from its source port to its input port
that enters no element's interior.
"""
from __future__ import annotations

import itertools
import xml.etree.ElementTree as ET
from functools import lru_cache

import pytest

import eai680
from eai680.drawing.diagram import diagram
from eai680.drawing.layout import sections
from eai680.emulator.patchfile import Wire, parse_text
from tests.conftest import PATCHES

SVG = "{http://www.w3.org/2000/svg}"
SHIPPED = sorted(p.name for p in PATCHES.glob("*.patch"))
# every kind of the registry once, with logic inputs, a negation, limiters, an IC source
EVERY_KIND = """
[machine]
until = 1
[elements]
P001 pot in=-1 k=0.5
A001 int in=P001 ic=P002 reset=C01 hold=!C02 label=[x/1]
P002 pot in=+1 k=0.1
A002 sum in=A001, P001:10 max=0.5 min=-0.5 label=[y/1]
P003 pot in=-1 k=0.2
A007 sum in=P003
A003 hg in=A007 fb=M01 label=[-sqrt(y)]
M01 mul x=A003 y=A003
A004 abs in=A003
A005 dz in=A004 width=0.1
F01 fn in=A005 points=-1:0, 0:0.5, 1:1 label=[f/1]
C01 cmp a=A001 b=-1
C02 cmp a=F01
S01 switch in=F01 alt=A002 ctl=C01
A006 sum in=S01 label=[g/1]
"""
ALL = SHIPPED + ["every kind"]


@lru_cache(maxsize=None)
def drawn(name):
    if name == "every kind":
        patch = parse_text(EVERY_KIND, "every_kind.patch")
    else:
        patch = eai680.load(str(PATCHES / name))
    lay, svg = diagram(patch)
    return patch, lay, svg


@pytest.mark.parametrize("name", ALL)
def test_groups_read_in_file_order_down_then_across(name):
    _, lay, _ = drawn(name)
    boxes = [g.box for g in lay.groups]
    for a, b in zip(boxes, boxes[1:]):
        assert (b.x == a.x and b.y >= a.y + a.h) or b.x >= a.x + a.w, (a, b)
    for a, b in itertools.combinations(boxes, 2):
        assert not a.overlaps(b)
    assert all(b.x + b.w <= lay.width and b.y + b.h <= lay.height for b in boxes)


def test_the_copying_system_is_two_columns():
    _, lay, _ = drawn("copying_system.patch")
    xs = sorted({g.box.x for g in lay.groups})
    assert len(xs) == 2
    assert lay.width < lay.height * 2 and lay.height < lay.width * 2   # not a strip


def test_every_kind_of_the_registry_is_drawn_here():
    from eai680.blocks import KINDS
    patch, _, _ = drawn("every kind")
    assert {d.kind for d in patch.elements} == set(KINDS)


def test_every_shipped_patch_is_tested():
    assert "copying_system.patch" in SHIPPED and len(SHIPPED) >= 5


@pytest.mark.parametrize("name", ALL)
def test_svg_parses_and_has_every_element_once_and_every_wire(name):
    patch, lay, svg = drawn(name)
    root = ET.fromstring(svg)
    groups = [g.get("id") for g in root.iter(SVG + "g") if "element" in g.get("class", "")]
    assert sorted(groups) == sorted(d.id for d in patch.elements)
    drawn_wires = sorted((p.get("data-src"), p.get("data-dst"), p.get("data-port"),
                          int(p.get("data-index")))
                         for p in root.iter(SVG + "path") if "wire" in p.get("class", ""))
    want = sorted((w.src, w.dst, w.port, w.index) for w in patch.wires())
    assert drawn_wires == want
    ids = [e.get("id") for e in root.iter() if e.get("id")]
    assert len(ids) == len(set(ids))


@pytest.mark.parametrize("name", ALL)
def test_no_two_element_boxes_overlap(name):
    _, lay, _ = drawn(name)
    for a, b in itertools.combinations(lay.nodes.values(), 2):
        assert not a.box.overlaps(b.box), (a.id, b.id)


@pytest.mark.parametrize("name", ALL)
def test_no_two_texts_overlap_and_none_covers_an_element(name):
    _, lay, _ = drawn(name)
    texts = lay.texts()
    assert any(t.cls == "label" for t in texts) or name == "integrator_chain.patch"
    for a, b in itertools.combinations(texts, 2):
        assert not a.box.overlaps(b.box), (a.text, b.text)
    for t in texts:
        for n in lay.nodes.values():
            assert not t.box.overlaps(n.box), (t.text, n.id)


def _crosses_interior(p, q, box):
    """Does the axis-parallel segment p-q pass through the open interior of box?"""
    x0, x1 = sorted((p[0], q[0]))
    y0, y1 = sorted((p[1], q[1]))
    return x0 < box.x + box.w and box.x < x1 if y0 == y1 and box.y < y0 < box.y + box.h \
        else (y0 < box.y + box.h and box.y < y1 and box.x < x0 < box.x + box.w)


@pytest.mark.parametrize("name", ALL)
def test_every_wire_runs_from_its_source_to_its_port_round_the_elements(name):
    _, lay, _ = drawn(name)
    assert len(lay.routes) == len(lay.wires)
    for r in lay.routes:
        pts = r.points
        src = lay.nodes[r.src].port("out")[:2]
        dst = lay.nodes[r.wire.dst].port((r.wire.port, r.wire.index))[:2]
        assert pts[0] == src and pts[-1] == dst, r.wire
        for p, q in zip(pts, pts[1:]):
            assert p[0] == q[0] or p[1] == q[1], (r.wire, p, q)
            for n in lay.nodes.values():
                assert not _crosses_interior(p, q, n.box), (r.wire, n.id, p, q)


def _overlap(p, q, r, s):
    """Do two axis-parallel segments share a piece of line longer than a point?"""
    if p[1] == q[1] == r[1] == s[1]:
        a, b = sorted((p[0], q[0])), sorted((r[0], s[0]))
    elif p[0] == q[0] == r[0] == s[0]:
        a, b = sorted((p[1], q[1])), sorted((r[1], s[1]))
    else:
        return False
    return min(a[1], b[1]) > max(a[0], b[0])


@pytest.mark.parametrize("name", ALL)
def test_wires_of_different_sources_never_run_along_each_other_or_over_a_text(name):
    _, lay, _ = drawn(name)
    segs = [(r.src, p, q) for r in lay.routes for p, q in zip(r.points, r.points[1:])]
    for (n1, p, q), (n2, r, s) in itertools.combinations(segs, 2):
        if n1 != n2:
            assert not _overlap(p, q, r, s), (n1, n2, p, q)
    for _, p, q in segs:
        for t in lay.texts():
            assert not _crosses_interior(p, q, t.box), (t.text, p, q)


def test_overlap_check_can_fail():
    assert _overlap((0, 0), (10, 0), (5, 0), (20, 0))
    assert not _overlap((0, 0), (10, 0), (10, 0), (20, 0))
    assert not _overlap((0, 0), (10, 0), (5, -5), (5, 5))


def test_crossing_check_can_fail():
    from eai680.drawing.layout import Box
    box = Box(10, 10, 20, 20)
    assert _crosses_interior((0, 20), (40, 20), box)
    assert _crosses_interior((20, 0), (20, 15), box)
    assert not _crosses_interior((0, 10), (40, 10), box)     # along the edge
    assert not _crosses_interior((0, 20), (10, 20), box)     # up to a port on the edge


def test_copying_system_is_grouped_by_the_thesis_equations():
    patch, lay, _ = drawn("copying_system.patch")
    titles = [g.title for g in lay.groups]
    marks = ["template input", "eq. 3.14", "eq. 3.18", "eq. 3.15", "eq. 3.12", "eq. 3.9",
             "eq. 3.13", "criterion"]
    at = [next(i for i, t in enumerate(titles) if m in t) for m in marks]
    assert at == sorted(at)
    # every element in exactly one group, the group of its section in the file
    ids = [i for g in lay.groups for i in g.ids if i in {d.id for d in patch.elements}]
    assert sorted(ids) == sorted(d.id for d in patch.elements)
    spool = next(g for g in lay.groups if "eq. 3.14" in g.title)
    assert {"A012", "P012", "A024", "P024"} <= set(spool.ids)


def test_the_wire_list_reads_every_port_of_the_kinds():
    patch = parse_text("""
        [elements]
        P001  pot  in=-1  k=0.5
        A001  int  in=P001:10, A002  ic=P002  hold=!C01  label=[-x/1]
        P002  pot  in=+1  k=0.2
        A002  sum  in=A001  fb=P003
        P003  pot  in=A002  k=0.5
        C01   cmp  a=A001  b=P001
        S01   switch in=A001 alt=A002 ctl=C01
        M01   mul  x=A001  y=S01
        """.replace("\n        ", "\n"), "t.patch")
    got = [(w.src, w.dst, w.port, w.index, w.gain, w.logic) for w in patch.wires()]
    assert got == [
        ("-1", "P001", "in", 0, 1, False),
        ("P001", "A001", "in", 0, 10, False), ("A002", "A001", "in", 1, 1, False),
        ("P002", "A001", "ic", 0, 1, False), ("C01", "A001", "hold", 0, 1, True),
        ("+1", "P002", "in", 0, 1, False),
        ("A001", "A002", "in", 0, 1, False), ("P003", "A002", "fb", 0, 1, False),
        ("A002", "P003", "in", 0, 1, False),
        ("A001", "C01", "a", 0, 1, False), ("P001", "C01", "b", 0, 1, False),
        ("A001", "S01", "in", 0, 1, False), ("A002", "S01", "alt", 0, 1, False),
        ("C01", "S01", "ctl", 0, 1, True),
        ("A001", "M01", "x", 0, 1, False), ("S01", "M01", "y", 0, 1, False)]
    assert all(isinstance(w, Wire) for w in patch.wires())


def test_sections_without_headings_are_one_group(patches_dir):
    patch = parse_text("[elements]\nP001 pot in=-1 k=0.5\nA001 sum in=P001\n", "t.patch")
    assert sections(patch) == [("", ["P001", "A001"])]


def test_pot_settings_and_scaled_labels_follow_the_case():
    _, _, svg = drawn("copying_system.patch")
    assert "[-Ydot_c/10]" in svg and "[e/0.02]" in svg
    patch = eai680.load(str(PATCHES / "mass_spring.patch"))

    def setting(case):
        root = ET.fromstring(diagram(patch, case)[1])
        p001 = next(g for g in root.iter(SVG + "g") if g.get("id") == "P001")
        return [t.text for t in p001.iter(SVG + "text") if t.get("class") == "setting"]

    # c/(10 m B_s): 8/200 and 160/200
    assert setting("light") == ["0.0400"] and setting("heavy") == ["0.8000"]


OVER = """
[machine]
until = 3
[elements]
P001  pot  in=-1  k=0.5
A001  int  in=P001  label=[x/1]
A002  sum  in=A001
"""


def test_draw_with_a_run_marks_the_overloaded_amplifier_and_writes_peaks(cli, tmp_path):
    src = tmp_path / "over.patch"
    src.write_text(OVER)
    rc, _, _ = cli("run", src, "--out", tmp_path / "run")
    assert rc == 0
    rc, out, err = cli("draw", src, "--run", tmp_path / "run", "--out", tmp_path / "d.svg")
    assert rc == 0, err
    root = ET.parse(tmp_path / "d.svg").getroot()
    els = {g.get("id"): g for g in root.iter(SVG + "g") if "element" in g.get("class", "")}
    # A001 = 0.5 T rises to 1.5 MU at T = 3 (exact: the integral of a constant)
    for a in ("A001", "A002"):
        assert "overloaded" in els[a].get("class")
        peak = [t.text for t in els[a].iter(SVG + "text") if t.get("class", "").startswith("peak")]
        assert peak == ["peak 1.500 MU OVER"]
    assert "overloaded" not in els["P001"].get("class")


def test_draw_with_a_run_takes_its_case_and_set_from_the_folder(cli, tmp_path):
    """run.csv says what the folder ran: with kk = 0.6 and overload = 2, A001 peaks at
    1.8 MU, not an overload; drawn without --set, the pot shows 0.6000 and no OVER (the
    patch's own kk = 0.5 and the default 1 MU would show 0.5000 and OVER). Naming another
    configuration draws that one and says the folder ran something else."""
    src = tmp_path / "over.patch"
    src.write_text(OVER.replace("[elements]", "[parameters]\nkk = 0.5\n[elements]")
                   .replace("k=0.5", "k=kk"))
    run_dir = tmp_path / "run"
    assert cli("run", src, "--set", "kk=0.6", "--set", "overload=2", "--out", run_dir)[0] == 0
    rc, _, err = cli("draw", src, "--run", run_dir, "--out", tmp_path / "d.svg")
    assert rc == 0 and "note:" not in err, err
    root = ET.parse(tmp_path / "d.svg").getroot()
    texts = {t.get("class"): t.text for t in root.iter(SVG + "text") if t.get("class")
             in ("setting",)}
    assert texts == {"setting": "0.6000"}
    els = {g.get("id"): g for g in root.iter(SVG + "g") if "element" in g.get("class", "")}
    assert "overloaded" not in els["A001"].get("class")
    peak = [t.text for t in els["A001"].iter(SVG + "text") if t.get("class", "").startswith("peak")]
    assert peak == ["peak 1.800 MU"]
    rc, _, err = cli("draw", src, "--run", run_dir, "--set", "kk=0.5", "--out", tmp_path / "e.svg")
    assert rc == 0
    assert f"note: {run_dir} was run with case (none) and --set kk=0.6 --set overload=2" in err


def test_a_run_of_another_patch_is_refused(cli, tmp_path):
    src = tmp_path / "over.patch"
    src.write_text(OVER)
    assert cli("run", src, "--out", tmp_path / "run")[0] == 0
    rc, _, err = cli("draw", PATCHES / "mass_spring.patch", "--run", tmp_path / "run",
                     "--out", tmp_path / "d.svg")
    assert rc == 2 and "no column for A003" in err and not (tmp_path / "d.svg").exists()


def test_a_patch_with_an_error_is_refused_with_the_errors(cli, tmp_path):
    bad = tmp_path / "bad.patch"
    bad.write_text("[elements]\nP001 pot in=-1 k=1.5\nA001 sum in=P001, A009\n")
    rc, out, err = cli("draw", bad, "--out", tmp_path / "d.svg")
    assert rc == 2
    assert "bad.patch:2:" in err and "bad.patch:3:" in err
    assert not (tmp_path / "d.svg").exists()


def test_bad_output_name_and_unknown_run_folder_exit_2(cli, tmp_path):
    empty = tmp_path / "empty.patch"
    empty.write_text("[parameters]\na = 1\n")
    rc, _, err = cli("draw", empty, "--out", tmp_path / "d.svg")
    assert rc == 2 and "no [elements]" in err
    p = PATCHES / "mass_spring.patch"
    rc, _, err = cli("draw", p, "--out", tmp_path / "d.pdf")
    assert rc == 2 and ".svg or .png" in err
    rc, _, err = cli("draw", p, "--run", tmp_path / "nowhere", "--out", tmp_path / "d.svg")
    assert rc == 2 and "nowhere" in err


def test_png_through_the_draw_extra(cli, tmp_path):
    try:
        import cairosvg  # noqa: F401
    except (ImportError, OSError):      # not installed, or no cairo library to load
        pytest.skip("cairosvg (the 'draw' extra) cannot be loaded here")
    rc, _, err = cli("draw", PATCHES / "mass_spring.patch", "--out", tmp_path / "d.png")
    assert rc == 0, err
    assert (tmp_path / "d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_committed_drawing_is_current():
    """docs/copying_system.svg is what `eai680 draw` makes today (docs/DRAWING.md)."""
    from tests.conftest import ROOT
    _, _, svg = drawn("copying_system.patch")
    assert (ROOT / "docs" / "copying_system.svg").read_text() == svg


def _check_layout(lay, patch):
    """The geometric promises of the drawing, for any patch."""
    assert sorted(n for n in lay.nodes if not n.startswith("REF")) == \
        sorted(d.id for d in patch.elements)
    assert len(lay.routes) == len(patch.wires())
    for a, b in itertools.combinations(lay.nodes.values(), 2):
        assert not a.box.overlaps(b.box), (a.id, b.id)
    for a, b in itertools.combinations(lay.texts(), 2):
        assert not a.box.overlaps(b.box), (a.text, b.text)
    for r in lay.routes:
        assert r.points[0] == lay.nodes[r.src].port("out")[:2]
        assert r.points[-1] == lay.nodes[r.wire.dst].port((r.wire.port, r.wire.index))[:2]
        for p, q in zip(r.points, r.points[1:]):
            assert p[0] == q[0] or p[1] == q[1]
            for n in lay.nodes.values():
                assert not _crosses_interior(p, q, n.box), (r.wire, n.id)


def test_random_circuits_are_drawn_keeping_every_promise():
    """Random circuits (the fuzz tests' generator) that compile are drawn, and hold."""
    from hypothesis import given
    from eai680.errors import PatchErrors
    from tests.test_fuzz import circuit, fuzz

    @fuzz(30, shrink=False)
    @given(circuit())
    def check(text):
        patch = parse_text(text, "random.patch")
        try:
            lay, svg = diagram(patch)
        except PatchErrors:
            return                      # refused with its errors, as a bad patch should be
        ET.fromstring(svg)
        _check_layout(lay, patch)

    check()
