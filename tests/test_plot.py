"""The strip chart of any run: channels in problem units, overload intervals shaded."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

import eai680
from eai680.drawing import chart
from eai680.drawing.rundir import read_run_dir
from tests.conftest import PATCHES

pytest.importorskip("matplotlib")

# A001 = 0.5 T (time_scale 1, so t = T) passes the 1 MU lamp at t = 2 and ends at 1.5 MU
OVER = """
[machine]
until = 3
sample = 0.01
[elements]
P001  pot  in=-1  k=0.5
A001  int  in=P001  label=[x/2]
A002  sum  in=A001  label=[-y/4]
P002  pot  in=A001  k=0.1  label=[z/1]
"""


@pytest.fixture
def over(tmp_path, cli):
    src = tmp_path / "over.patch"
    src.write_text(OVER)
    assert cli("run", src, "--out", tmp_path / "run")[0] == 0
    return eai680.run(str(src)), tmp_path / "run"


def test_intervals_of_a_known_crossing(over):
    r, d = over
    t, chans = chart.from_dir(read_run_dir(str(d)))
    by = {c.name: c for c in chans}
    assert list(by) == ["x", "y", "z"]
    # x = 2 * MU = t: the values are the problem units
    np.testing.assert_allclose(by["x"].values, t, rtol=0, atol=1e-9)
    (element, spans), = by["x"].overloads
    assert element == "A001" and len(spans) == 1
    a, b = spans[0]
    assert 2.0 < a <= 2.0 + 0.01 + 1e-9 and b == pytest.approx(3.0)   # one sample of 2 s
    assert [e for e, _ in by["y"].overloads] == ["A002"]
    assert by["z"].overloads == []                                      # a pot: no lamp


def test_the_folder_shades_past_the_threshold_the_run_used(tmp_path, cli):
    """run.csv records the machine settings in force: with --set overload=1.2 the folder's
    chart shades x (x = 2 * A001) from t = 2.4 s, where A001 = 0.5 t passes 1.2 MU,
    as the API's chart does; a folder without run.csv falls back to the default 1 MU."""
    src = tmp_path / "over.patch"
    src.write_text(OVER)
    d = tmp_path / "run12"
    assert cli("run", src, "--set", "overload=1.2", "--out", d)[0] == 0
    rd = read_run_dir(str(d))
    assert rd.machine("overload", None) == 1.2 and rd.sets == ["overload=1.2"]
    (_, spans), = {c.name: c for c in chart.from_dir(rd)[1]}["x"].overloads
    assert 2.4 < spans[0][0] <= 2.4 + 0.01 + 1e-9
    api_spans = {c.name: c for c in chart.from_run(eai680.run(str(src), set=["overload=1.2"]))[1]}
    np.testing.assert_allclose(api_spans["x"].overloads[0][1], spans, rtol=1e-9)
    (d / "run.csv").unlink()
    (_, spans), = {c.name: c for c in chart.from_dir(read_run_dir(str(d)))[1]}["x"].overloads
    assert 2.0 < spans[0][0] <= 2.0 + 0.01 + 1e-9


def test_a_malformed_run_csv_is_an_error_at_its_line(over):
    _, d = over
    text = (d / "run.csv").read_text()
    assert text.startswith("name,value,what\neai680,")
    (d / "run.csv").write_text(text.replace("machine.overload,1,", "machine.overload,one,"))
    line = 1 + text.splitlines().index(next(l for l in text.splitlines()
                                             if l.startswith("machine.overload,")))
    with pytest.raises(eai680.errors.UsageError,
                       match=rf"run.csv:{line}: machine.overload: expected a finite number, found 'one'"):
        read_run_dir(str(d))
    (d / "run.csv").write_text("setting,value\n")
    with pytest.raises(eai680.errors.UsageError, match="run.csv:1: expected the columns name,value,what"):
        read_run_dir(str(d))


def test_the_api_and_the_folder_give_the_same_channels(over):
    r, d = over
    t1, c1 = chart.from_run(r)
    t2, c2 = chart.from_dir(read_run_dir(str(d)))
    np.testing.assert_allclose(t1, t2, rtol=1e-9)
    assert [c.name for c in c1] == [c.name for c in c2] == r.labels
    for a, b in zip(c1, c2):
        np.testing.assert_allclose(a.values, b.values, rtol=1e-8, atol=1e-12)   # CSV's 10 digits
        assert [e for e, _ in a.overloads] == [e for e, _ in b.overloads]
        for (_, sa), (_, sb) in zip(a.overloads, b.overloads):
            np.testing.assert_allclose(sa, sb, rtol=1e-9)


def test_run_plot_returns_a_figure_with_one_channel_a_variable_shaded_where_over(over):
    r, _ = over
    fig = r.plot()
    axes = fig.axes
    assert len(axes) == 3
    assert [ax.get_ylabel() for ax in axes] == ["x", "y", "z"]
    shaded = [len(ax.patches) for ax in axes]
    assert shaded[0] == 1 and shaded[1] == 1 and shaded[2] == 0
    assert axes[-1].get_xlabel().startswith("t, problem time")


def test_labels_of_a_shipped_patch_are_found_in_its_folder(tmp_path, cli):
    p = PATCHES / "bouncing_ball.patch"
    assert cli("run", p, "--until", "0.5", "--out", tmp_path)[0] == 0
    r = eai680.run(str(p), until=0.5)
    _, chans = chart.from_dir(read_run_dir(str(tmp_path)))
    assert [c.name for c in chans] == r.labels


def test_units_recorded_with_the_run_label_the_axes(over, tmp_path):
    _, d = over
    (d / "trace.units.csv").write_text(
        "column,unit,what\nT,s,computer time\nt,s,problem time\n"
        "x,in,problem variable [x/2] on A001\ny,psi,problem variable [-y/4] on A002\n"
        "z,,problem variable [z/1] on P002\nA001,MU,output of A001\nA002,MU,output of A002\n"
        "P001,MU,output of P001\nP002,MU,output of P002\n")
    rd = read_run_dir(str(d))
    assert rd.labels == ["x", "y", "z"]
    fig = chart.plot(*chart.from_dir(rd), tmp_path / "u.png")
    assert [ax.get_ylabel() for ax in fig.axes] == ["x (in)", "y (psi)", "z"]
    (d / "trace.units.csv").write_text("column,unit,what\nnope,in,problem variable\n")
    with pytest.raises(eai680.errors.UsageError, match="trace.units.csv:2: column 'nope'"):
        read_run_dir(str(d))


def test_a_shipped_patch_plots_with_the_units_of_its_trace(tmp_path, cli):
    p = PATCHES / "bouncing_ball.patch"       # [y/1] m, [-v/5] m/s, [a_c/500] m/s^2
    assert cli("run", p, "--until", "0.5", "--out", tmp_path)[0] == 0
    want = ["v (m/s)", "y (m)", "a_c (m/s^2)"]   # in the trace's order
    fig = chart.plot(*chart.from_dir(read_run_dir(str(tmp_path))))
    assert [ax.get_ylabel() for ax in fig.axes] == want
    assert [ax.get_ylabel() for ax in eai680.run(str(p), until=0.5).plot().axes] == want


def test_plot_command_png_and_svg(cli, over, tmp_path):
    _, d = over
    rc, out, err = cli("plot", d, "--vars", "x,z", "--out", tmp_path / "p.png")
    assert rc == 0, err
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rc, _, err = cli("plot", d, "--out", tmp_path / "p.svg")
    assert rc == 0, err
    ET.parse(tmp_path / "p.svg")


def test_plot_command_bad_input_exit_2(cli, over, tmp_path):
    _, d = over
    rc, _, err = cli("plot", d, "--vars", "x,nope", "--out", tmp_path / "p.png")
    assert rc == 2 and "nope" in err and "x, y, z" in err
    rc, _, err = cli("plot", tmp_path / "missing", "--out", tmp_path / "p.png")
    assert rc == 2 and "missing" in err
    rc, _, err = cli("plot", d, "--out", tmp_path / "p.jpg")
    assert rc == 2 and ".png or .svg" in err
    lines = (d / "trace.csv").read_text().splitlines()
    lines[3] = lines[3].replace(",", ",abc,", 1)
    (d / "trace.csv").write_text("\n".join(lines) + "\n")
    rc, _, err = cli("plot", d, "--out", tmp_path / "p.png")
    assert rc == 2 and "trace.csv:4:" in err
    assert not (tmp_path / "p.png").exists()


def test_without_matplotlib_the_plot_is_refused(cli, over, tmp_path, monkeypatch):
    from eai680.thesis import plot as style
    monkeypatch.setattr(style, "available", lambda: False)
    _, d = over
    rc, _, err = cli("plot", d, "--out", tmp_path / "p.png")
    assert rc == 2 and "matplotlib" in err and "plot" in err
