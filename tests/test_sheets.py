"""The pot assignment sheet, the amplifier sheet, and verifying a prepared sheet."""
from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import pytest

import eai680
from eai680.emulator import sheets
from eai680.emulator.compile import build_model
from eai680.emulator.resolve import parse_overrides
from eai680.errors import UsageError

GOLDEN = Path(__file__).resolve().parent / "golden" / "appendix_c_pots.csv"

# Appendix C's parameter list (the thesis's values, typed in here, not read from the patch)
APPX = dict(A=1, A_h=3.25e-5, B=0.20, C_d=0.61, F1=17, F2=155.5, G_a=0.05, G_m=4,
            L_t=5e-3, m=0.065, P_s=1500, V_o=7, beta_e=1e5, eps=0.05, rho=0.78e-4,
            omega=10, B_s=100)


def _golden_rows():
    with open(GOLDEN, newline="") as fh:
        return {r["pot"]: r for r in csv.DictReader(fh)}


def _appendix_c_by_hand():
    """Appendix C's groupings with the thesis's scale numbers, computed independently."""
    p = APPX
    return {
        "P021": 600 * p["A"] / (10 * p["m"] * p["B_s"] * 10),              # .9231
        "P022": p["B"] / (p["m"] * p["B_s"]),                              # .0308
        "P023": 405 / (10 * p["m"] * p["B_s"] * 10),                       # .6231
        "P012": (0.020 / 0.6) * p["G_m"],                                  # .1333
        "P027": 4 * 2 * p["beta_e"] / (600 * p["B_s"] * 10 * p["V_o"]),    # .1905
        "P028": 10 * 2 * p["beta_e"] * p["A"] / (600 * p["B_s"] * 10 * p["V_o"]),
        "P029": 2 * p["beta_e"] * p["L_t"] / (p["B_s"] * 10 * p["V_o"]),   # .1429
        "P026": 2 * p["beta_e"] * 0.5 / (600 * p["B_s"] * p["V_o"]),       # .2381
        "P041": p["C_d"] * p["G_a"] * 50 / (800 * math.sqrt(p["rho"])),    # .2158
        "P003": p["F1"] / 300,                                             # .0567
        "P005": 10 * p["F2"] / (300 * 10),
        "P050": math.sqrt(2) * p["C_d"] * p["A_h"] * math.sqrt(600) / (0.5 * math.sqrt(p["rho"])),
        "P001": 1 / 1.35,
        "P002": p["eps"] / 1.35,
        "P045": p["omega"] / (10 * p["B_s"]),
        "P033": p["P_s"] / 2500,
        "P032": 600 / 2500,
        "P043": 1 / 4,
    }


def test_golden_appendix_c_sheet_matches_the_thesis_by_hand():
    gold = _golden_rows()
    for pot, value in _appendix_c_by_hand().items():
        assert gold[pot]["setting"] == f"{value:.4f}", pot
    # the values the thesis's groupings give, as Appendix C's reader would write them
    expect = {"P021": "0.9231", "P022": "0.0308", "P023": "0.6231", "P012": "0.1333",
              "P027": "0.1905", "P029": "0.1429", "P026": "0.2381", "P041": "0.2158",
              "P003": "0.0567", "P050": "0.1555"}
    assert {k: gold[k]["setting"] for k in expect} == expect
    assert gold["P027"]["scaled"] == "4*2*beta_e/(600*B_s*10*V_o)"
    assert gold["P023"]["scaled"] == "405/(10*m*B_s*10)"


def test_golden_sheet_verifies_clean(cli, patches_dir):
    rc, out, err = cli("pots", patches_dir / "copying_system.patch", "--case", "appendix-c",
                       "--verify", GOLDEN)
    assert rc == 0, out + err
    assert "clean" in out


@pytest.mark.parametrize("case", ["appendix-c", "B-extension", "E-extension", "step-A"])
def test_printed_csv_verifies_clean(cli, patches_dir, tmp_path, case):
    patch = patches_dir / "copying_system.patch"
    rc, out, _ = cli("pots", patch, "--case", case, "--format", "csv")
    assert rc == 0
    sheet = tmp_path / "sheet.csv"
    sheet.write_text(out)
    rc, out2, err = cli("pots", patch, "--case", case, "--verify", sheet)
    assert rc == 0, out2 + err
    # ... and against another case it does not (B-extension's m is twice Appendix C's)
    other = "appendix-c" if case != "appendix-c" else "B-extension"
    rc, out3, _ = cli("pots", patch, "--case", other, "--verify", sheet)
    assert rc == 1 and "P021" in out3


def test_sheet_rows_describe_each_pot(patches_dir):
    patch = eai680.load(str(patches_dir / "copying_system.patch"))
    rows, values = sheets.pot_sheet(patch, "appendix-c")
    by = {r.id: r for r in rows}
    assert [r.id for r in rows] == sorted(r.id for r in rows)
    assert by["P021"].stands_for == "s_PL*A/(10*m*B_s*s_Yd)"
    assert by["P021"].scaled == "600*A/(10*m*B_s*10)"
    assert by["P021"].gains == ["10"] and by["P021"].outputs == ["A020.in"]
    assert by["P021"].input == "A031"
    assert by["P021"].value == pytest.approx(600 / 650, rel=1e-12)
    assert by["P012"].gains == ["fb"] and "feedback" in by["P012"].outputs[0]
    assert by["P043"].outputs == ["M03.fb (feedback)"]
    assert by["P040"].gains == ["ic"]
    assert "inferred" in by["P024"].flags and "inferred" not in by["P021"].flags
    assert by["P021"].flags == []


def test_flags_impossible_poor_unused(write_patch, cli):
    path = write_patch("""
        [parameters]
        a = 0.5
        [elements]
        P001 pot in=-1 k=a
        P002 pot in=-1 k=a/100       # inferred value
        P003 pot in=-1 k=2*a
        P004 pot in=-1 k=0.3
        A001 int in=P001, P002, P003:10 label=[x/1]
        """)
    ov = parse_overrides(["a=0.6"])
    rows, _ = sheets.pot_sheet(eai680.load(path), overrides=ov)
    by = {r.id: r for r in rows}
    assert by["P001"].flags == []
    assert by["P002"].flags == ["poor accuracy", "inferred"]
    assert by["P003"].flags == ["impossible"]          # 1.2: compile would refuse the patch
    assert by["P004"].flags == ["unused"] and by["P004"].outputs == []
    with pytest.raises(eai680.PatchErrors):
        build_model(eai680.load(path), None, ov)
    rc, out, err = cli("pots", path, "--set", "a=0.6")
    assert rc == 1                                     # printed, with the impossible row
    assert "P003" in out and "impossible" in out and "1.2000" in out
    assert "P003" in err and "outside 0..1" in err
    rc, out, err = cli("pots", path)
    p003 = next(ln for ln in out.splitlines() if ln.startswith("P003"))
    assert rc == 0 and p003.split()[-1] == "A001.in"         # a = 0.5: P003 = 1.0, no flag


def test_set_pot_shows_where_it_comes_from(patches_dir):
    patch = eai680.load(str(patches_dir / "copying_system.patch"))
    ov = parse_overrides(["P021=0.5"])
    rows, _ = sheets.pot_sheet(patch, "appendix-c", ov)
    r = next(r for r in rows if r.id == "P021")
    assert r.value == 0.5 and "--set" in r.stands_for and "s_PL*A" in r.stands_for


def _write_sheet(tmp_path, text):
    p = tmp_path / "hand.csv"
    p.write_text(text)
    return p


def test_verify_lists_mismatches_by_pot(cli, patches_dir, tmp_path):
    rows = GOLDEN.read_text().splitlines()
    out_rows = [rows[0]]
    for line in rows[1:]:
        pot = line.split(",")[0]
        if pot == "P024":
            continue                                   # missing from the sheet
        if pot == "P021":
            line = line.replace("0.9231", "0.9233")    # two dial steps off
        if pot == "P022":
            line = line.replace(",0.0308,", ",0.03072,")  # within a dial step of 0.0307692
        if pot == "P003":
            line = line.replace("0.0567", "1.2")       # out of range and wrong
        out_rows.append(line)
    out_rows.append("P099,,,,0.5")                     # not a pot of the patch
    sheet = _write_sheet(tmp_path, "\n".join(out_rows) + "\n")
    rc, out, err = cli("pots", patches_dir / "copying_system.patch", "--case", "appendix-c",
                       "--verify", sheet)
    assert rc == 1
    lines = out.strip().splitlines()
    ids = [ln.split(": ")[1].split(":")[0].split()[0] for ln in lines]
    assert ids == sorted(ids)
    text = out
    assert "P021: sheet 0.9233, patch 0.9231" in text
    assert "P022" not in text
    assert "P003: setting 1.2 is outside 0..1" in text
    assert "P024 is in the patch" in text and "missing from the sheet" in text
    assert "P099 is on the sheet" in text
    assert f"{sheet}:9:" in text                       # P021 is the 9th line of the sheet
    assert "5 mismatches" in err                       # P003 is both out of range and wrong


def test_verify_accepts_id_and_k_columns_and_extra_columns(cli, write_patch, tmp_path):
    path = write_patch("""
        [elements]
        P001 pot in=-1 k=0.25
        P002 pot in=-1 k=0.5
        A001 sum in=P001, P002
        """)
    sheet = _write_sheet(tmp_path, "# prepared by hand\nnote,ID,K\nfirst,P002,0.5\n\n"
                                   "second,P001,0.2500\n")
    rc, out, _ = cli("pots", path, "--verify", sheet)
    assert rc == 0, out
    sheet = _write_sheet(tmp_path, "pot,setting\nP001,\nP002,0.5\n")
    rc, out, _ = cli("pots", path, "--verify", sheet)
    assert rc == 1 and "hand.csv:2: P001: no setting given" in out


@pytest.mark.parametrize("text, line, what", [
    ("pot,setting\nP001,0.25\nP002,half\n", 3, "expected a setting"),
    ("pot,value\nP001,0.25\n", 1, "'setting'"),
    ("", 1, "empty sheet"),
    ("setting,pot\n0.25\n", 2, "columns"),
    ("pot,setting\n,0.5\n", 2, "empty pot id"),
    ("pot,setting\nP001,nan\n", 2, "expected a setting such as 0.9231, found 'nan'"),
])
def test_unreadable_sheet_exits_2_with_line(cli, write_patch, tmp_path, text, line, what):
    path = write_patch("""
        [elements]
        P001 pot in=-1 k=0.25
        A001 sum in=P001
        """)
    sheet = _write_sheet(tmp_path, text)
    rc, out, err = cli("pots", path, "--verify", sheet)
    assert rc == 2
    assert f"hand.csv:{line}:" in err and what in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_missing_sheet_and_bad_options_exit_2(cli, patches_dir, tmp_path):
    patch = patches_dir / "copying_system.patch"
    rc, _, err = cli("pots", patch, "--verify", tmp_path / "nope.csv")
    assert rc == 2 and "no such file" in err
    rc, _, err = cli("pots", patch, "--case", "nope")
    assert rc == 2 and "no case 'nope'" in err
    rc, _, err = cli("pots", patch, "--amplifiers", "--verify", GOLDEN)
    assert rc == 2
    with pytest.raises(UsageError):
        sheets.read_sheet(str(tmp_path))


def test_formats(cli, patches_dir):
    patch = patches_dir / "copying_system.patch"
    rc, out, _ = cli("pots", patch, "--case", "appendix-c", "--format", "md")
    assert rc == 0
    lines = out.splitlines()
    assert lines[0].startswith("| pot | stands_for") and lines[1].startswith("|---|")
    assert any(ln.startswith("| P021 |") and "| 0.9231 |" in ln for ln in lines)
    rc, out, _ = cli("pots", patch, "--case", "appendix-c")
    assert rc == 0 and "Pot assignment sheet" in out and "0.9231" in out


def test_amplifier_sheet(patches_dir, cli):
    patch = eai680.load(str(patches_dir / "copying_system.patch"))
    model = build_model(patch, "appendix-c")
    r = eai680.run(model)
    peaks = {e.id: r.peak(e.id) for e in model.elements.values() if e.kind.amplifier}
    rows = {a.id: a for a in sheets.amplifier_sheet(model, peaks)}
    assert set(rows) == {e.id for e in model.elements.values() if e.kind.amplifier}
    a20 = rows["A020"]
    assert a20.kind == "int" and a20.scaled == "[-Ydot_c/10]"
    assert a20.inputs == "P021:10, P022, P023:10"
    # at IC only the cutting force drives the velocity integrator: F1/(m B_s 10)
    assert a20.static_input == pytest.approx(17 / (0.065 * 100 * 10), rel=1e-12)
    assert rows["A044"].static == pytest.approx(1.0)          # cos(0), its IC
    assert rows["A012"].expected_max == pytest.approx(r.peak("A012"))
    assert any("overload" in f for f in rows["A012"].flags)   # Appendix C's [e/.020] overloads
    assert rows["A034"].static == pytest.approx(-math.sqrt(0.6))  # -sqrt(P_s/2500)
    rc, out, _ = cli("pots", patches_dir / "copying_system.patch", "--case", "appendix-c",
                     "--amplifiers", "--format", "csv")
    assert rc == 0 and out.startswith(",".join(sheets.AMP_COLUMNS))
    rc, out, _ = cli("pots", patches_dir / "copying_system.patch", "--amplifiers", "--no-run")
    assert rc == 0 and "not run" in out


def test_amplifier_inputs_are_the_patch_wires(write_patch, monkeypatch):
    """The "inputs" column reads the one wire list (Patch.wires()), in the order of the
    patch line, with IC and limiter values where they stand and no logic wires."""
    path = write_patch("[machine]\nuntil = 1\n[elements]\n"
                       "C01 cmp a=A001 b=-1\n"
                       "A001 int ic=0.5 hold=C01 in=+1:10, -1 max=0.8 label=[x/1]\n"
                       "P001 pot in=A002 k=0.5\nA002 sum fb=P001 in=A001 label=[y/1]\n")
    model = build_model(eai680.load(path))
    rows = {a.id: a.inputs for a in sheets.amplifier_sheet(model)}
    assert rows == {"A001": "ic=0.5, +1:10, -1, max=0.8", "A002": "fb=P001, A001"}
    wires = model.patch.wires
    monkeypatch.setattr(type(model.patch), "wires", lambda p: [
        w if w.src != "-1" else replace(w, gain=10.0) for w in wires()])
    assert sheets.amplifier_sheet(model)[0].inputs == "ic=0.5, +1:10, -1:10, max=0.8"


def test_fig_a3_1_overlap_pots_read_five_hundredths():
    """App. C: "Pot settings given in Figure A3-1 are for a spool overlap of .001 inches":
    .001 in of [e/.020] is .05 MU on pots 031 (from -1) and 038 (from +1)."""
    import eai680
    model = eai680.compile_patch("patches/copying_system.patch", case="appendix-c-overlap")
    for pot in ("P031", "P038"):
        assert round(model.elements[pot].k, 4) == 0.05


BROKEN = """
[elements]
P001 pot in=A009 k=0.5
A001 int in=P001 label=[x/1]
"""


@pytest.mark.parametrize("extra", [[], ["--amplifiers"], ["--amplifiers", "--no-run"]])
def test_a_patch_that_does_not_compile_is_refused(write_patch, cli, extra):
    """An unknown source: no sheet, the errors and exit 2, as `run` gives."""
    path = write_patch(BROKEN)
    rc, out, err = cli("pots", path, *extra)
    assert rc == 2 and out == ""
    assert f"{path}:2:13: P001 input: unknown element 'A009'" in err


def test_verify_against_a_patch_that_does_not_compile_is_refused(write_patch, cli, tmp_path):
    sheet = tmp_path / "s.csv"
    sheet.write_text("pot,setting\nP001,0.5000\n")
    rc, out, err = cli("pots", write_patch(BROKEN), "--verify", sheet)
    assert rc == 2 and "unknown element 'A009'" in err


@pytest.mark.parametrize("resolution, k, run_uses, setting", [
    ("0.001", "0.1234", 0.123, "0.1230"),     # a 3-decimal dial
    ("0.0001", "0.12345", 0.1234, "0.1234"),  # half a step: compile rounds to even, 0.1234
])
def test_sheet_shows_the_setting_the_run_uses(write_patch, cli, resolution, k, run_uses,
                                              setting):
    """With pot_resolution on, compile rounds the grouping; the sheet takes the compiled
    model's value, so it says what the run uses (the grouping itself, 0.12345, would
    print as 0.1235)."""
    path = write_patch(f"""
        [machine]
        pot_resolution = {resolution}
        [elements]
        P001 pot in=-1 k={k}
        A001 int in=P001 label=[x/1]
        """)
    model = build_model(eai680.load(path))
    assert model.elements["P001"].k == pytest.approx(run_uses, abs=1e-15)
    rows, _ = sheets.pot_sheet(eai680.load(path))
    assert rows[0].value == model.elements["P001"].k and rows[0].setting == setting
    rc, out, _ = cli("pots", path, "--format", "csv")
    assert rc == 0 and f"P001,{k},{k},{run_uses:g},{setting}," in out


def test_diff_settings_of_a_patch_that_does_not_compile(write_patch, cli):
    a = write_patch("[elements]\nP001 pot in=-1 k=0.5\nA001 int in=P001 label=[x/1]\n")
    b = write_patch("[elements]\nP001 pot in=A009 k=0.5\nA001 int in=P001 label=[x/1]\n",
                    "b.patch")
    rc, out, err = cli("diff", a, b, "--settings")
    assert rc == 1 and "settings not compared" in out and "unknown element 'A009'" in out


def test_an_impossible_pot_is_shown_but_other_errors_are_not(write_patch, cli):
    """A pot outside 0..1 is the sheet's finding (exit 1, the row flagged); beside an
    error of another kind the patch is refused (exit 2), the pot's error listed too."""
    ok = "P001 pot in=-1 k=1.5\nA001 int in=P001:10 label=[x/1]\n"
    rc, out, err = cli("pots", write_patch("[elements]\n" + ok))
    assert rc == 1 and "impossible" in out and "1.5000" in out
    rc, out, err = cli("pots", write_patch("[elements]\n" + ok + "P002 pot in=A009 k=0.5\n",
                                           "two.patch"))
    assert rc == 2 and out == ""
    assert "unknown element 'A009'" in err and "pot P001 setting 1.5 is outside 0..1" in err


def test_pot_sheet_reads_the_patch_wire_list(monkeypatch):
    """'input from / output to' come from Patch.wires(), the one list the drawing reads."""
    from eai680.emulator.patchfile import Patch

    patch = eai680.load(str(Path(__file__).resolve().parent.parent / "patches" /
                            "mass_spring.patch"))
    rows = {r.id: r for r in sheets.pot_sheet(patch)[0]}
    assert rows["P001"].outputs == ["A001.in"] and rows["P001"].gains == ["10"]
    real = Patch.wires
    monkeypatch.setattr(Patch, "wires",
                        lambda self: [w for w in real(self) if w.src != "P001"])
    rows = {r.id: r for r in sheets.pot_sheet(patch)[0]}
    assert rows["P001"].outputs == [] and "unused" in rows["P001"].flags
