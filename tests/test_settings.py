"""The machine settings: one table (eai680/emulator/settings.py), its ranges, the docs
generated from it, and the names a parameter may not take."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

import eai680
from eai680.emulator import settings
from eai680.emulator.patchfile import MACHINE, PARAMETER, POT, parse_text
from eai680.errors import PatchErrors, UsageError

ROOT = Path(__file__).resolve().parent.parent
DECAY = ROOT / "patches" / "first_order_decay.patch"
SMALL = ("[machine]\n{machine}\n[parameters]\na = 0.5\n[elements]\n"
         "P001 pot in=+1 k=a\nA001 int in=P001 label=[x/1]\n")


@pytest.mark.parametrize("rel, status", settings.DOC_TABLES)
def test_docs_machine_tables_are_generated_from_the_one_table(rel, status):
    text = (ROOT / rel).read_text(encoding="utf-8")
    assert settings.doc_table(text) == settings.markdown_table(status), (
        f"{rel} is stale: run python -m eai680.emulator.settings")


def test_every_setting_has_a_range_and_a_doc():
    for s in settings.SETTINGS:
        assert s.doc and s.status in ("known", "assumed", "emulator"), s.name
        if s.form == settings.NUMBER:
            assert s.problem(s.default) is None, s.name       # the default is allowed
            assert s.problem(float("inf")) is not None, s.name


@pytest.mark.parametrize("s", [s for s in settings.SETTINGS if s.form == settings.NUMBER],
                         ids=lambda s: s.name)
@pytest.mark.parametrize("v", [1e-320, 1e-300, -1e-300, 1e308, -1e308, 1e-12, 1e12])
def test_an_extreme_value_is_refused_or_compiles(cli, tmp_path, s, v):
    """Every numeric setting, at extremes of the float range, in the patch (check) and by
    --set (run): either its range refuses it (exit 2, one line naming it) or the patch
    compiles. (Allowed values are not run: how long a run at max_step = 1e-12 may take
    is the solver's budget, not a range.)"""
    p = tmp_path / "x.patch"
    p.write_text(SMALL.format(machine=f"until = 0.01\nsample = 0.001\n{s.name} = {v!r}"))
    rc, out, err = cli("check", p)
    assert "Traceback" not in err
    why = s.problem(v)
    if why is not None:
        assert rc == 2 and f"machine setting '{s.name}' {why}" in err, err
        p.write_text(SMALL.format(machine="until = 0.01\nsample = 0.001"))
        rc, out, err = cli("run", p, "--set", f"{s.name}={v!r}", "--out", tmp_path / "o")
        assert rc == 2 and err.startswith(f"error: machine setting '{s.name}' {why}"), err
    else:
        assert rc == 0 or "trace rows" in err, err      # the row cap may still refuse it


def test_time_scale_extremes_give_a_reason_not_a_traceback(cli, tmp_path):
    """The issue's two commands: ZeroDivisionError and OverflowError before the fix."""
    rc, _, err = cli("run", DECAY, "--set", "time_scale=1e-320", "--out", tmp_path)
    assert (rc, err) == (2, "error: machine setting 'time_scale' must be at least 1e-06, got "
                            "9.99989e-321 (from --set time_scale)\n")
    rc, _, err = cli("run", DECAY, "--set", "time_scale=1e308", "--until", "10", "--out",
                     tmp_path)
    assert (rc, err) == (2, "error: machine setting 'time_scale' must be at most 1e+06, got "
                            "1e+308 (from --set time_scale)\n")


@pytest.mark.parametrize("command", ["check", "run", "set"])
def test_tiny_pot_resolution_is_an_error_at_its_line(cli, tmp_path, command):
    """pot_resolution = 1e-320 overflowed in the rounding of every pot (OverflowError)."""
    p = tmp_path / "r.patch"
    p.write_text(SMALL.format(machine="pot_resolution = 1e-320"))
    argv = {"check": ["check", p], "run": ["run", p, "--out", tmp_path / "o"],
            "set": ["set", p, "pot_resolution=1e-320"]}[command]
    before = p.read_bytes()
    rc, _, err = cli(*argv)
    assert rc in (0, 2) and "Traceback" not in err
    if command != "set":          # set: the value is unchanged, so there is nothing to do
        assert rc == 2
        assert f"{p}:2:18: machine setting 'pot_resolution' must be at least 1e-09 (0 = " \
               "exact), got 9.99989e-321" in err
    assert p.read_bytes() == before
    p.write_text(SMALL.format(machine="pot_resolution = 0.0001"))
    rc, _, err = cli("set", p, "pot_resolution=1e-320")
    assert rc == 2 and "must be at least 1e-09" in err and "file left unchanged" in err


@pytest.mark.parametrize("line, message", [
    ("gains = 1", "parameter 'gains' has the name of a machine setting: write it under "
                  "[machine], or rename the parameter"),
    ("default_case = x", "parameter 'default_case' has the name of a machine setting: write "
                         "it under [machine], or rename the parameter"),
    ("until = 7", "parameter 'until' has the name of a machine setting: write it under "
                  "[machine], or rename the parameter"),
    ("pi = 3", "parameter 'pi' would hide the constant pi = 3.14159: rename the parameter"),
    ("P001 = 0.5", "parameter 'P001' has the name of element P001: rename the parameter"),
])
def test_a_parameter_cannot_shadow_a_setting_a_constant_or_an_element(line, message):
    """AttributeError in the resolver for gains/default_case; until = 7 made --until and
    --set until have no effect; pi = 3 was ignored while pots kept 3.14159."""
    text = f"[parameters]\n{line}\n[elements]\nP001 pot in=+1 k=0.5\nA001 sum in=P001 " \
           "label=[y/1]\n"
    with pytest.raises(PatchErrors) as exc:
        parse_text(text, "t.patch")
    assert [(d.line, d.col, d.message) for d in exc.value.errors] == [(2, 1, message)]


def test_machine_keys_under_a_second_parameters_header():
    """Hypothesis's falsifying example (AttributeError at expr.py:214 before the fix):
    machine keys written under a second [parameters] header."""
    text = ("[parameters]\na = 1\n[machine]\nuntil = 1\n[parameters]\ndefault_case = c\n"
            "gains = 1, 10\n[case c]\na = 2\n[elements]\nP001 pot in=+1 k=0.5\n"
            "A001 sum in=P001 label=[y/1]\n")
    with pytest.raises(PatchErrors) as exc:
        parse_text(text, "t.patch")
    assert [(d.line, d.col) for d in exc.value.errors] == [(6, 1), (7, 1)]


def test_name_kind_is_the_one_answer():
    patch = parse_text(SMALL.format(machine="until = 1"), "t.patch")
    assert [patch.name_kind(n) for n in ("a", "P001", "A001", "until", "zz")] == \
        [PARAMETER, POT, "element", MACHINE, None]


def test_a_base_value_every_case_overrides_is_still_checked(cli, tmp_path):
    """`set until=-1` on the copying patch was accepted: every case sets until, so the
    base value was never checked."""
    src = (ROOT / "patches" / "copying_system.patch").read_bytes()
    p = tmp_path / "c.patch"
    p.write_bytes(src)
    rc, _, err = cli("set", p, "until=-1")
    line = 1 + src.decode().splitlines().index(
        next(x for x in src.decode().splitlines() if x.startswith("until ")))
    assert rc == 2
    assert err.splitlines()[0] == f"{p}:{line}:14: machine setting 'until' must be > 0, got -1"
    assert p.read_bytes() == src
    text = ("[machine]\nuntil = -1\n[case a]\nuntil = 1\n[machine]\ndefault_case = a\n"
            "[elements]\nP001 pot in=+1 k=0.5\nA001 int in=P001 label=[x/1]\n")
    with pytest.raises(PatchErrors) as exc:
        eai680.compile_patch(parse_text(text, "t.patch"))
    assert [str(d) for d in exc.value.errors] == [
        "t.patch:2:9: machine setting 'until' must be > 0, got -1"]


def test_a_bad_setting_does_not_reach_the_later_stages():
    """A value out of range is reported and replaced by the default, so that the compiler
    never rounds pots to 1e-320 or divides by a zero time scale."""
    text = SMALL.format(machine="pot_resolution = 1e-320\ntime_scale = 0")
    with pytest.raises(PatchErrors) as exc:
        eai680.compile_patch(parse_text(text, "t.patch"))
    assert [d.line for d in exc.value.errors] == [2, 3]


def test_api_messages_name_the_api_arguments_not_the_flags(write_patch):
    path = write_patch(SMALL.format(machine="until = 1"))
    with pytest.raises(UsageError, match=r"^set zz: not a parameter, pot or machine setting"):
        eai680.run(path, set={"zz": 1})
    with pytest.raises(UsageError, match=r"^until= -1: expected a positive number"):
        eai680.run(path, until=-1)
    with pytest.raises(UsageError) as exc:
        eai680.run(path, set={"time_scale": 0})
    assert str(exc.value) == "machine setting 'time_scale' must be > 0, got 0 (from set " \
                             "time_scale)"
    with pytest.raises(UsageError, match="choose the case with case=NAME"):
        eai680.run(path, set={"default_case": "x"})
    assert not math.isnan(eai680.run(path, set="a=0.25", until=0.1).trace("x")[-1])


def test_a_huge_pot_setting_with_a_resolution_is_an_error_not_an_overflow():
    """k=1e306 at pot_resolution 0.0001 overflowed in the rounding (k / resolution)."""
    text = "[machine]\npot_resolution = 0.0001\n[elements]\nP001 pot in=+1 k=1e306\n" \
           "A001 sum in=P001 label=[y/1]\n"
    with pytest.raises(PatchErrors) as exc:
        eai680.compile_patch(parse_text(text, "t.patch"))
    assert [str(d) for d in exc.value.errors] == [
        "t.patch:4:18: pot P001 setting 1e+306 is outside 0..1: divide the grouping by 10 and "
        "use a gain-10 input"]
