"""eai680 set (in-place edits that keep layout, refuse invalid values, serialise) and diff."""
from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import eai680
from eai680.emulator import edit
from eai680.emulator.patchfile import parse_text
from eai680.errors import PatchErrors, UsageError

ROOT = Path(__file__).resolve().parent.parent
SMALL = """\
# a small patch for edit tests
[machine]
time_scale = 1          # T = t
until      = 2.0        # problem seconds

[parameters]
a     = 0.5             # decay rate
x0    = 0.8             # start, MU
slow  = a/2             # derived

[case fast]
# a faster decay
a = 0.9

[case empty]
# nothing set yet

[elements]
P001  pot  in=-1    k=x0                # IC input
A001  int  in=P002  ic=P001  label=[x/1]
P002  pot  in=A001  k=a                 # rate (inferred)
P003  pot  in=A001  k=slow  label=[y/1]
"""


@pytest.fixture
def small(tmp_path):
    p = tmp_path / "small.patch"
    p.write_bytes(SMALL.encode())
    return p


def _changed_lines(before: str, after: str):
    a, b = before.splitlines(), after.splitlines()
    assert len(a) == len(b)
    return [(x, y) for x, y in zip(a, b) if x != y]


def test_set_parameter_keeps_layout(small):
    edit.set_values(str(small), [("a", "0.25")])
    after = small.read_text()
    assert _changed_lines(SMALL, after) == [
        ("a     = 0.5             # decay rate", "a     = 0.25            # decay rate")]


def test_set_pot_keeps_the_comment_column_and_other_fields(small):
    edit.set_values(str(small), [("P002", "0.125"), ("P003", "a/4")])
    after = small.read_text()
    assert _changed_lines(SMALL, after) == [
        ("P002  pot  in=A001  k=a                 # rate (inferred)",
         "P002  pot  in=A001  k=0.125             # rate (inferred)"),
        ("P003  pot  in=A001  k=slow  label=[y/1]", "P003  pot  in=A001  k=a/4   label=[y/1]")]
    # a value longer than the gap pushes the comment out by one space, never into the value
    edit.set_values(str(small), [("P002", "x0*a/(1 + a)/2")])
    line = next(ln for ln in small.read_text().splitlines() if ln.startswith("P002"))
    assert line == "P002  pot  in=A001  k=x0*a/(1 + a)/2    # rate (inferred)"
    edit.set_values(str(small), [("P002", "0.5*x0*a/(1 + a) + 0*a + 0*x0")])
    line = next(ln for ln in small.read_text().splitlines() if ln.startswith("P002"))
    assert line == "P002  pot  in=A001  k=0.5*x0*a/(1 + a) + 0*a + 0*x0 # rate (inferred)"
    assert eai680.load(str(small)).element("P002").comment == "rate (inferred)"


def test_set_machine_and_cases(small):
    edit.set_values(str(small), [("until", "3")])
    edit.set_values(str(small), [("clip", "1.1")])                 # not there yet: added
    edit.set_values(str(small), [("a", "0.95"), ("P001", "0.7")], case="fast")
    edit.set_values(str(small), [("x0", "0.6")], case="empty")
    text = small.read_text()
    assert "until      = 3          # problem seconds\n" in text
    assert "until      = 3          # problem seconds\nclip       = 1.1\n" in text
    assert "[case fast]\n# a faster decay\na = 0.95\nP001 = 0.7\n" in text
    assert "[case empty]\n# nothing set yet\nx0 = 0.6\n" in text
    p = eai680.load(str(small))
    assert p.cases["fast"].get("P001").text == "0.7"
    m = eai680.compile_patch(p, "fast")
    assert m.elements["P001"].k == 0.7 and m.values.params["a"] == 0.95
    assert eai680.compile_patch(p, "empty").values.params["x0"] == 0.6


def test_a_new_machine_section_when_there_is_none(tmp_path):
    p = tmp_path / "nomachine.patch"
    p.write_text("[parameters]\nk = 0.5\n[elements]\nP001 pot in=-1 k=k\nA001 sum in=P001\n")
    edit.set_values(str(p), [("until", "4")])
    assert p.read_text().startswith("[machine]\nuntil = 4\n\n[parameters]\n")
    assert eai680.compile_patch(str(p)).values.machine["until"] == 4


@pytest.mark.parametrize("items, case", [
    ([("a", "0.3")], None), ([("P002", "0.3")], None), ([("until", "7")], None),
    ([("a", "0.7")], "fast"), ([("a", "0.2"), ("P003", "0.1"), ("x0", "0.5")], None),
])
def test_edits_round_trip_to_the_same_bytes(small, items, case):
    before = small.read_bytes()
    old = {n: _current(before.decode(), n, case) for n, _ in items}
    edit.set_values(str(small), items, case)
    assert small.read_bytes() != before
    edit.set_values(str(small), [(n, old[n]) for n, _ in items], case)
    assert small.read_bytes() == before


def _current(text, name, case):
    p = parse_text(text)
    if case is not None:
        return p.cases[case].get(name).text
    if p.parameter(name) is not None:
        return p.parameter(name).text
    if p.element(name) is not None:
        return p.element(name).fields["k"].expr.text
    return p.machine_setting(name).text


def test_copying_system_round_trip_and_diff(tmp_path, cli):
    src = ROOT / "patches" / "copying_system.patch"
    p = tmp_path / "cs.patch"
    p.write_bytes(src.read_bytes())
    rc, out, _ = cli("set", p, "m=0.14", "P023=0.5", "--case", "B-extension")
    assert rc == 0 and "m: 0.13" not in out                # the case's own m line was added
    rc, out, _ = cli("set", p, "B=0.25", "P050=0.15")
    assert rc == 0
    rc, out, err = cli("diff", src, p)
    assert rc == 1
    assert sorted(ln.rsplit(" [", 1)[0] for ln in out.splitlines()) == sorted([
        "parameter B: 0.20 -> 0.25",
        "case B-extension: m: added (0.14)",
        "case B-extension: P023: added (0.5)",
        "element P050 k: setting sqrt(2)*C_d*A_h*sqrt(s_PL)/(s_Qh*sqrt(rho)) -> 0.15"])
    rc, out, _ = cli("diff", src, p, "--settings")
    assert "case B-extension: pot P023 setting 0.3115 -> 0.5000" in out
    # undo: the case lines are removed by hand, the rest by set
    text = p.read_text().replace("m = 0.14\nP023 = 0.5\n", "")
    p.write_text(text)
    rc, _, _ = cli("set", p, "B=0.20", "P050=sqrt(2)*C_d*A_h*sqrt(s_PL)/(s_Qh*sqrt(rho))")
    assert rc == 0 and p.read_bytes() == src.read_bytes()


@pytest.mark.parametrize("item, why", [
    ("P002=1.5", "outside 0..1"),             # an impossible pot setting
    ("x0=1.2", "outside 0..1"),               # a parameter that pushes pot P001 out of range
    ("a=b+1", "unknown name 'b'"),
    ("until=-1", "must be > 0"),
    ("default_case=nope", "not a case"),
])
def test_invalid_edit_is_refused_and_the_file_untouched(small, cli, item, why):
    before = small.read_bytes()
    rc, out, err = cli("set", small, item)
    assert rc == 2
    assert why in err and "file left unchanged" in err
    assert small.read_bytes() == before
    assert not list(small.parent.glob(".tmp-*")) and not list(small.parent.glob(".*.lock"))


@pytest.mark.parametrize("argv, why", [
    (["A001=1"], "an int, not a pot"),
    (["nope=1"], "not a parameter, pot or machine setting"),
    (["a=1+"], "could not read"),
    (["a"], "expected NAME=VALUE"),
    (["a=1", "a=2"], "given twice"),
    (["a=1 # sneaky"], "cannot contain '#'"),
    (["--case", "nope", "a=1"], "no case 'nope'"),
])
def test_bad_names_and_values_exit_2_in_one_line(small, cli, argv, why):
    before = small.read_bytes()
    rc, out, err = cli("set", small, *argv)
    assert rc == 2 and why in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert small.read_bytes() == before


def test_an_edit_that_fixes_an_invalid_patch_is_allowed(tmp_path, cli):
    p = tmp_path / "bad.patch"
    p.write_text("[elements]\nP001 pot in=-1 k=1.5   # too big\nA001 sum in=P001\n")
    rc, _, _ = cli("check", p)
    assert rc == 2
    rc, out, err = cli("set", p, "P001=0.15")
    assert rc == 0, err
    assert p.read_text() == "[elements]\nP001 pot in=-1 k=0.15  # too big\nA001 sum in=P001\n"


def test_crlf_and_no_final_newline_are_kept(tmp_path):
    p = tmp_path / "crlf.patch"
    text = "[parameters]\r\nk = 0.5   # c\r\n[case x]\r\nk = 0.2\r\n[elements]\r\nP001 pot in=-1 k=k\r\nA001 sum in=P001"
    p.write_bytes(text.encode())
    edit.set_values(str(p), [("k", "0.25")])
    assert p.read_bytes() == text.replace("k = 0.5   # c", "k = 0.25  # c").encode()
    edit.set_values(str(p), [("k", "0.3")], case="x")
    assert b"k = 0.3\r\n" in p.read_bytes()


def test_dry_run_and_mode_are_kept(small, cli):
    os.chmod(small, 0o640)
    before = small.read_bytes()
    rc, out, _ = cli("set", small, "a=0.3", "--dry-run")
    assert rc == 0 and "would change 1 value" in out and small.read_bytes() == before
    rc, out, _ = cli("set", small, "a=0.3")
    assert rc == 0 and "small.patch:7: a: 0.5 -> 0.3 ([parameters])" in out
    assert "note: a is set in case(s) fast" in out
    assert os.stat(small).st_mode & 0o777 == 0o640


def _hammer(path, name, values):
    for v in values:
        edit.set_values(path, [(name, v)])


def test_concurrent_edits_serialise_and_none_is_lost(small):
    ctx = multiprocessing.get_context("fork")
    n = 12
    a_vals = [f"0.{i + 10}" for i in range(n)]
    x_vals = [f"0.{i + 40}" for i in range(n)]
    procs = [ctx.Process(target=_hammer, args=(str(small), "a", a_vals)),
             ctx.Process(target=_hammer, args=(str(small), "x0", x_vals)),
             ctx.Process(target=_hammer, args=(str(small), "P003", a_vals[::-1]))]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    p = eai680.load(str(small))
    assert p.parameter("a").text == a_vals[-1]
    assert p.parameter("x0").text == x_vals[-1]
    assert p.element("P003").fields["k"].expr.text == a_vals[0]
    assert len(small.read_text().splitlines()) == len(SMALL.splitlines())
    assert not list(small.parent.glob(".tmp-*")) and not list(small.parent.glob(".*.lock"))


def test_set_waits_for_the_lock(small):
    with edit.patch_lock(str(small)):
        proc = subprocess.Popen([sys.executable, "-m", "eai680.tools.cli", "set", str(small),
                                 "a=0.33"], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        time.sleep(1.0)
        assert proc.poll() is None                      # blocked on the lock
        assert small.read_text() == SMALL
    assert proc.wait(30) == 0
    assert eai680.load(str(small)).parameter("a").text == "0.33"


def _room(text, name):
    """Characters the value of ``name`` may take before it pushes the next token right."""
    line = next(ln for ln in text.splitlines() if ln.split()[:1] == [name])
    old = _current(text, name, None)
    i = line.index(old, line.index("=") if "k=" not in line else line.index("k=")) + len(old)
    gap = len(line[i:]) - len(line[i:].lstrip())
    return len(old) + gap - 1 if line[i:].strip() else 10 ** 6


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(["a", "x0", "P002", "P003", "until"]),
       value=st.floats(min_value=0.0, max_value=1.0, allow_nan=False).map(lambda v: f"{v:.6g}"))
def test_any_valid_value_round_trips(tmp_path, name, value):
    """Set then restore: the same meaning always; the same bytes when the value fits its gap."""
    p = tmp_path / "h.patch"
    p.write_bytes(SMALL.encode())
    try:
        edit.set_values(str(p), [(name, value)])
    except PatchErrors:                                 # e.g. until = 0 is invalid
        assert p.read_bytes() == SMALL.encode()
        return
    assert _current(p.read_text(), name, None) == value
    assert len(edit.semantic_diff(parse_text(SMALL), eai680.load(str(p)))) <= 1
    edit.set_values(str(p), [(name, _current(SMALL, name, None))])
    assert edit.semantic_diff(parse_text(SMALL), eai680.load(str(p))) == []
    if len(value) <= _room(SMALL, name):
        assert p.read_bytes() == SMALL.encode()
    else:                                               # pushed right once, not restored
        assert len(p.read_text()) > len(SMALL)


# ------------------------------------------------------------------ diff
REFORMATTED = """\
[parameters]
x0=0.80
slow = a / 2
a = .5
[elements]
P003 pot in=A001 k=slow label=[ y/1 ]
A001 int  in=P002 ic=P001 label=[x/1]
P002 pot in=A001 k=(a)
P001 pot in=-1 k=+x0
[case empty]
[case fast]
a = 0.90
[machine]
until = 2
time_scale = 1.0
"""


def test_diff_ignores_comments_whitespace_and_order(small, tmp_path, cli):
    other = tmp_path / "other.patch"
    other.write_text(REFORMATTED)
    rc, out, err = cli("diff", small, other)
    assert rc == 0, out
    assert "the same in meaning" in out


def test_diff_input_order_is_no_difference(tmp_path, cli):
    a = tmp_path / "a.patch"
    b = tmp_path / "b.patch"
    a.write_text("[elements]\nP001 pot in=-1 k=0.5\nA001 sum in=P001, +1:10\n")
    b.write_text("[elements]\nP001 pot in=-1 k=0.5\nA001 sum in=+1:10, P001\n")
    assert cli("diff", a, b)[0] == 0
    b.write_text("[elements]\nP001 pot in=-1 k=0.5\nA001 sum in=+1, P001:10\n")
    rc, out, _ = cli("diff", a, b)
    assert rc == 1 and "element A001 in: connection P001, +1:10 -> +1, P001:10" in out


@pytest.mark.parametrize("old, new, expect", [
    ("P023:10", "P023", "element A020 in: connection P021:10, P022, P023:10 -> "
                        "P021:10, P022, P023"),
    ("P032  pot    in=S032", "P032  pot    in=A030", "element P032 in: connection S032 -> A030"),
    ("F2      = 47 ", "F2      = 48 ", "parameter F2: 47 -> 48"),
    ("until      = 0.5 ", "until      = 0.6 ", "machine until: 0.5 -> 0.6"),
    ("A031  sum    in=A030  label=[P_L/s_PL]", "A031  sum    in=A030",
     "element A031 label: field removed (was [P_L/s_PL])"),
    ("d(Y_c)/dt    = Ydot_c", "d(Y_c)/dt    = -Ydot_c", "equation d(Y_c)/dt: Ydot_c -> -Ydot_c"),
    ("S34B  switch in=P035  alt=P034  ctl=!C34", "S34B  switch in=P035  alt=P034  ctl=C34",
     "element S34B ctl: connection !C34 -> C34"),
])
def test_diff_names_each_change(tmp_path, cli, old, new, expect):
    src = (ROOT / "patches" / "copying_system.patch").read_text()
    assert src.count(old) == 1
    b = tmp_path / "b.patch"
    b.write_text(src.replace(old, new))
    rc, out, _ = cli("diff", ROOT / "patches" / "copying_system.patch", b)
    assert rc == 1
    assert [ln.rsplit(" [", 1)[0] for ln in out.splitlines()] == [expect]


def test_diff_added_removed_and_bad_input(tmp_path, cli):
    a = tmp_path / "a.patch"
    b = tmp_path / "b.patch"
    a.write_text("[parameters]\nk = 1\n[case c1]\nk = 0.5\n[elements]\nP001 pot in=-1 k=k\n"
                 "A001 sum in=P001\n")
    b.write_text("[parameters]\nk = 1\nj = 2\n[elements]\nP001 pot in=-1 k=k\nP002 pot in=-1 "
                 "k=0.1\nA001 int in=P001, P002\n")
    rc, out, _ = cli("diff", a, b)
    assert rc == 1
    lines = [ln.rsplit(" [", 1)[0] for ln in out.splitlines()]
    assert lines == ["parameter j: added (2)", "case c1: removed",
                     "element A001: kind sum -> int",
                     "element A001 in: connection P001 -> P001, P002",
                     "element P002: added (P002 pot in=-1 k=0.1)"]
    bad = tmp_path / "bad.patch"
    bad.write_text("[elements]\nP001 pot in=\n")
    rc, _, err = cli("diff", a, bad)
    assert rc == 2 and "bad.patch:2" in err
    rc, _, err = cli("diff", a, tmp_path / "missing.patch")
    assert rc == 2 and "no such file" in err


def test_semantic_diff_api_is_empty_for_the_same_patch():
    p = eai680.load(str(ROOT / "patches" / "copying_system.patch"))
    assert edit.semantic_diff(p, p) == []
    with pytest.raises(UsageError):
        edit.parse_items(["9x=1"])


# ------------------------------------------------ files a rewrite must respect (issue 12.7)
def test_set_removes_stale_temporaries_of_its_own_file(small, cli):
    """A killed `eai680 set` left .tmp-*-NAME.patch beside the patch; the next set removes
    its own (and no other file's)."""
    mine = small.parent / ".tmp-k1ll3d_x-small.patch"
    other = small.parent / ".tmp-k1ll3d_x-other.patch"
    mine.write_text("half")
    other.write_text("not ours")
    rc, _, err = cli("set", small, "a=0.25")
    assert rc == 0, err
    assert not mine.exists() and other.exists()


def test_set_with_a_stale_lock_in_a_folder_it_cannot_write(small, cli, monkeypatch):
    """A read-only folder holding a lock left by a killed set gave two tracebacks (the
    clean-up caught only FileNotFoundError). Simulated: as root, folder modes do not bind."""
    lock = small.parent / f".{small.name}.lock"
    lock.write_text("")
    real_unlink = os.unlink

    def unlink(path, *a, **k):
        if str(path) == str(lock):
            raise PermissionError(13, "Permission denied")
        return real_unlink(path, *a, **k)

    def mkstemp(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(os, "unlink", unlink)
    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    before = small.read_bytes()
    rc, out, err = cli("set", small, "a=0.25")
    assert rc == 2
    assert err == f"error: {small}: cannot write in {small.parent}: Permission denied\n"
    assert small.read_bytes() == before


def test_set_refuses_a_read_only_patch(small, cli):
    small.chmod(0o444)
    before = small.read_bytes()
    rc, _, err = cli("set", small, "a=0.25")
    assert rc == 2 and err == (f"error: {small}: read-only; make it writable to edit it "
                               "(file left unchanged)\n")
    assert small.read_bytes() == before and (small.stat().st_mode & 0o777) == 0o444


def test_set_keeps_mode_and_owner(small, cli):
    small.chmod(0o640)
    if os.geteuid() == 0:
        os.chown(small, 65534, 65534)        # as root: a file of another user
    st = small.stat()
    rc, _, err = cli("set", small, "a=0.25")
    assert rc == 0, err
    after = small.stat()
    assert (after.st_mode & 0o7777, after.st_uid, after.st_gid) == \
        (0o640, st.st_uid, st.st_gid)
    assert "a     = 0.25" in small.read_text()


def test_set_refuses_a_hard_linked_patch(small, cli):
    """The rename would leave the other link with the old text."""
    twin = small.parent / "twin.patch"
    os.link(small, twin)
    before = small.read_bytes()
    rc, _, err = cli("set", small, "a=0.25")
    assert rc == 2 and "has 2 hard links" in err and "file left unchanged" in err
    assert small.read_bytes() == before == twin.read_bytes()


def _pipe_holding(data: bytes) -> tuple:
    r, w = os.pipe()
    os.write(w, data)
    os.close(w)
    return r, f"/dev/fd/{r}"


def test_set_on_a_pipe_is_refused_without_reading_it(cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r, path = _pipe_holding(SMALL.encode())
    try:
        rc, _, err = cli("set", path, "a=0.25")
    finally:
        os.close(r)
    assert rc == 2 and err == f"error: {path}: not a regular file; an edit in place needs a " \
                              "file\n"
    assert list(tmp_path.iterdir()) == []        # no lock file for 'pipe:[...]' in the cwd


def test_set_checks_the_no_case_configuration(cli, tmp_path):
    """Issue 12.2: on a patch with cases and no default_case, `set R=-5` said "changed 1
    value" and `check` then failed."""
    p = tmp_path / "f.patch"
    p.write_bytes((ROOT / "patches" / "first_order_decay.patch").read_bytes())
    before = p.read_bytes()
    rc, _, err = cli("set", p, "R=-5")
    assert rc == 2 and "machine setting 'until' must be > 0" in err
    assert "file left unchanged" in err and p.read_bytes() == before
    rc, _, _ = cli("check", p)
    assert rc == 0
