"""eai680 rescale on the Fig. A3-1 patch: the overloads go, the answers stay.

For each case the thesis patch overloads in (appendix-c: [e/.020] at 1.157 MU;
C-extension: [Theta1/300]; D-sawtooth: [Q_L/4]) rescale --write changes only scale
values in that case (the rest of the file byte-identical), the rerun has no overload,
and the labelled traces agree with the original run in problem units within 1e-6 of
full scale: the circuit computes the same equations with other pots, so only the
solver's error (rtol 1e-8) separates the two runs.
"""
from __future__ import annotations

import difflib
import shutil

import numpy as np
import pytest

import eai680
from eai680.emulator import edit
from eai680.scaling import rescale as rs

AGREE = 1e-6


@pytest.fixture
def copy(tmp_path, patches_dir):
    dst = tmp_path / "copying_system.patch"
    shutil.copy(patches_dir / "copying_system.patch", dst)
    return dst


@pytest.mark.parametrize("case, scale, old, until", [
    ("appendix-c", "s_e", 0.020, None),
    ("C-extension", "s_T1", 300, None),
    # the first two sawtooth teeth (Q_L overloads on the first): the full run is slow
    ("D-sawtooth", "s_Q", 4, "0.1"),
    pytest.param("D-sawtooth", "s_Q", 4, None, marks=pytest.mark.slow),
])
def test_rescale_write_removes_the_overloads(copy, case, scale, old, until):
    if until:
        edit.set_values(str(copy), [("until", until)], case)
    before_text = copy.read_text()
    res = rs.propose(str(copy), case)
    original = res.before
    assert original.overloads
    assert any(p.scale == scale and p.old == old for p in res.proposals)
    rs.write(res)
    after_text = copy.read_text()
    changed = [ln for ln in difflib.ndiff(before_text.splitlines(), after_text.splitlines())
               if ln[:1] in "+-"]
    assert changed and all(ln[2:].split("=")[0].strip().startswith("s_") for ln in changed), \
        changed
    rerun = eai680.run(str(copy), case=case)
    assert rerun.overloads == []
    cols = {n: f for n, _, f in rerun.model.label_columns()}
    for name in original.labels:
        diff = np.max(np.abs(original.trace(name) - rerun.trace(name))) / abs(cols[name])
        assert diff < AGREE, (name, diff)


def test_rescale_command_writes_and_reports(cli, copy):
    rc, out, err = cli("rescale", copy, "--case", "C-extension", "--write")
    assert rc == 0, out + err
    assert "overloaded: A004 [Theta1/s_T1] peak 1.262 MU" in out
    assert "  s_T1: 300 -> 500   (Theta1: peak 378.7, 1.262 MU -> 0.757 MU; overloaded)" in out
    assert "[case C-extension])" in out or "(added to [case C-extension])" in out
    assert "after: 0 overloads" in out
    assert "agreement with the original run in problem units" in out


def test_appendix_c_proposal_reads_the_overload(copy):
    res = rs.propose(str(copy), "appendix-c")
    over = {o.label: o.peak_MU for o in res.overloads_before}
    assert over["[e/s_e]"] == pytest.approx(1.157, abs=5e-4)
    p = next(p for p in res.proposals if p.scale == "s_e")
    assert p.why == "overloaded" and p.new > p.unit_peak / 0.8 * (1 - 1e-9)
    assert res.overloads_after == []
    assert any(pid == "P012" for pid, *_ in res.pots)          # s_e*G_m/s_X changes
    assert any(line.startswith("A012: [e/") for line in res.lines)


def test_without_write_the_file_is_untouched(cli, copy):
    text = copy.read_bytes()
    rc, out, _ = cli("rescale", copy, "--case", "appendix-c")
    assert rc == 0 and "--write applies them" in out
    assert copy.read_bytes() == text


def test_headroom_must_be_a_fraction(cli, copy):
    rc, _, err = cli("rescale", copy, "--headroom", "1.5")
    assert rc == 2 and "--headroom" in err


def test_nothing_to_rescale(cli, write_patch):
    path = write_patch("""
        [parameters]
        s_x = 1
        [elements]
        P001 pot in=-1 k=0.5
        A001 int in=P001 label=[x/s_x]
        [machine]
        until = 1
        time_scale = 1
    """)
    rc, out, _ = cli("rescale", path)
    assert rc == 0 and "nothing overloaded" in out and "no scale to change" in out


def test_an_overload_without_a_free_scale_is_reported_and_exits_1(cli, write_patch):
    """[x/s_x] with s_x = 2*s_y (a derived scale) overloads: nothing can be proposed."""
    path = write_patch("""
        [machine]
        until = 2
        time_scale = 1
        [parameters]
        s_y = 0.25
        s_x = 2*s_y
        [elements]
        P001 pot in=-1 k=0.9
        A001 int in=P001 label=[x/s_x]
    """)
    rc, out, _ = cli("rescale", path)
    assert rc == 1
    assert "overloaded: A001 [x/s_x]" in out and "no scale to change" in out
