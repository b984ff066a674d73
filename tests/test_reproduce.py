"""eai680 reproduce: the figure data, the comparison table, the plots (fast: a few runs)."""
from __future__ import annotations

import csv
import importlib.util
import math
import re
from pathlib import Path

import numpy as np
import pytest

import eai680
from eai680.thesis import figures, measure, plot, table
from eai680.thesis.figures import ALL_FIGURES, FIGURES, PARAMETERS, QUANTITIES

PATCH = "patches/copying_system.patch"


@pytest.fixture(scope="module")
def patch(patches_dir):
    return eai680.load(str(patches_dir / "copying_system.patch"))


def _keys(m):
    """Run keys a measure tuple refers to."""
    op = m[0]
    if op == "const":
        return set()
    if op in ("ratio", "pct", "reduction", "share", "minus", "spread"):
        return set().union(*(_keys(x) for x in m[1:]))
    if op in ("maxdiff", "ripple"):
        return {m[1], m[2]}
    return {m[1]}


def test_figures_cover_4_2_to_4_22_once():
    numbers = [f.number for f in FIGURES]
    assert numbers == [f"4-{i}" for i in range(2, 23)]
    assert len({f.number for f in ALL_FIGURES}) == len(ALL_FIGURES)
    for f in ALL_FIGURES:
        keys = [f.key(v) for v in f.variants]
        assert len(set(keys)) == len(keys), f.number
        assert f.caption and f.shown and f.traces


def test_every_override_is_a_parameter_and_every_case_and_trace_exists(patch):
    params = {a.name for a in patch.parameters}
    for f in ALL_FIGURES:
        assert f.case in patch.cases, f.number
        for v in f.variants:
            unknown = set(f.common) | set(v.set)
            assert unknown - params == set(), (f.number, v.panel, unknown - params)
    model = eai680.compile_patch(patch, "B-extension")
    labels = {name for name, _, _ in model.label_columns()} | {"E"}
    for f in ALL_FIGURES:
        assert set(f.traces) | set(f.ref.values()) <= labels, f.number


def test_inferred_readings_say_why():
    for f in ALL_FIGURES:
        if any(v.inferred for v in f.variants):
            assert f.inferred, f"Fig {f.number} marks a value inferred but gives no reason"


def test_every_measure_refers_to_runs_the_figures_make():
    made = {f.key(v) for f in ALL_FIGURES for v in f.variants}
    for q in QUANTITIES + PARAMETERS:
        needed = _keys(q.measure).union(*(_keys(m) for _, m in q.also))
        assert needed <= made, (q.quantity, needed - made)
        assert q.kind in ("number", "derived", "claim", "parameter")
        assert (q.thesis is None) == (q.kind == "claim"), q.quantity
        if q.kind == "claim":
            assert q.expect and q.expect[0] in "<>", q.quantity


def test_first_crossing_is_interpolated_and_extrema_found():
    t = np.linspace(0, 1, 11)
    y = t.copy()
    assert measure._first(t, y, 0.25) == pytest.approx(0.25)
    assert math.isnan(measure._first(t, y, 2.0))
    y = np.sin(2 * np.pi * np.linspace(0, 1, 401))
    maxima, minima = measure._extrema(None, y)
    assert maxima == [100] and minima == [300]


def test_reproduce_writes_a_computed_table(cli, tmp_path):
    out, md = tmp_path / "rep", tmp_path / "T.md"
    rc, stdout, stderr = cli("reproduce", PATCH, "--figures", "4-6,4-12", "--no-plots",
                             "--out", out, "--table", md)
    assert rc == 0, stderr
    assert "[1/7] Fig 4-6(a) e_o=0 ... " in stderr and "[7/7] Fig 4-12(e)" in stderr
    with open(out / "comparison.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == table.CSV_COLUMNS
    assert rows and all(math.isfinite(float(r["emulated"])) for r in rows)
    by_name = {r["quantity"]: r for r in rows}
    assert set(r["figure"].split("(")[0].split()[0] for r in rows) <= {"4-6", "4-12"}
    # the 4-12(d) final error is what a direct run of the patch gives
    row = by_name["final average displacement error, 1500 psi"]
    r = eai680.run(PATCH, case="step-A", set={"A_h": 0})
    tail = r.t >= r.t[-1] - measure.TAIL - 1e-12
    direct = float(np.mean((r.trace("X_c") - r.trace("Y_c"))[tail]))
    assert float(row["emulated"]) == pytest.approx(direct, rel=1e-5)
    assert float(row["thesis"]) == 0.008
    assert float(row["difference"]) == pytest.approx(direct - 0.008, rel=1e-4)
    text = md.read_text()
    assert text.startswith("# Thesis comparison") and "| 4-12d |" in text
    assert not (out / "THESIS_COMPARISON.md").exists()


def test_unknown_figure_is_bad_input(cli, tmp_path):
    rc, _, err = cli("reproduce", PATCH, "--figures", "4-99", "--out", tmp_path)
    assert rc == 2 and "4-99" in err and "4-22" in err


def test_without_matplotlib(cli, tmp_path, monkeypatch):
    monkeypatch.setattr(plot, "available", lambda: False)
    rc, _, err = cli("reproduce", PATCH, "--figures", "4-6", "--plots", "--out", tmp_path)
    assert rc == 2 and "matplotlib" in err and not (tmp_path / "comparison.csv").exists()
    rc, _, err = cli("reproduce", PATCH, "--figures", "4-6", "--out", tmp_path)
    assert rc == 0 and "matplotlib is not installed" in err
    assert (tmp_path / "comparison.csv").exists()
    assert (tmp_path / "THESIS_COMPARISON.md").exists()


@pytest.mark.skipif(importlib.util.find_spec("matplotlib") is None,
                    reason="matplotlib (the 'plot' extra) is not installed")
def test_one_figure_is_drawn_as_png(cli, tmp_path):
    rc, _, err = cli("reproduce", PATCH, "--figures", "4-6", "--out", tmp_path)
    assert rc == 0, err
    png = tmp_path / plot.filename(figures.figure("4-6"))
    assert png.name == "fig-4-06.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_headline_counts_only_the_thesis_s_own_results():
    """The count included the rows that only echo inputs ("V_o 7 vs 7" always agrees)."""
    table_mod, rows = table, [{"kind": k, "agrees": a} for k, a in [
        ("number", "yes"), ("derived", "close"), ("claim", "no"), ("claim", "yes"),
        ("parameter", "yes"), ("parameter", "yes"), ("number", "")]]
    assert table_mod.headline(rows) == ("2 of the thesis's 4 own results agree, 1 are close, 1 do not "
                               "(2 numbers, 2 statements); the 2 inputs it prints are listed "
                               "apart and not counted")
    doc = (Path(__file__).resolve().parent.parent / "docs" / "THESIS_COMPARISON.md").read_text()
    assert re.search(r"\*\*\d+ of the thesis's \d+ own results agree", doc)
