"""Scaling patches/copying_system.problem reproduces Appendix C and the hand patch.

* every pot setting the thesis prints (tests/golden/appendix_c_pots.csv, rows not marked
  inferred) appears in the generated patch with the same grouping (the same factors,
  scales as numbers, as the golden 'scaled' column writes them), the same setting to
  .0001 and the same gain (gain-10 input, or the amplifier's feedback);
* the derivation prints Appendix C's scaled equations;
* the generated patch passes the checks, its static check agrees with its [equations],
  and its runs match patches/copying_system.patch within 1e-6 of each variable's full
  scale (Q_h, ill-conditioned where P_L crosses 0, within 1e-5). Both patches
  mechanize the same equations with the same solver tolerance (rtol 1e-8), so they may
  differ only by the solver's error, far below 1e-6.
"""
from __future__ import annotations

import ast
import csv
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import eai680
from eai680.emulator.compile import build_model
from eai680.emulator.patchfile import parse_text
from eai680.emulator.sheets import pot_sheet
from eai680.emulator.static import static_check
from eai680.scaling.scale import scale_file

ROOT = Path(__file__).resolve().parent.parent
PROBLEM = str(ROOT / "patches" / "copying_system.problem")
HAND = str(ROOT / "patches" / "copying_system.patch")
GOLDEN = ROOT / "tests" / "golden" / "appendix_c_pots.csv"
RUN_TOL = 1e-6          # of full scale: the bound; measured ~1e-10 (Q_h apart)
#: Q_h = k sqrt(|P_L|) sgn P_L has an infinite slope at P_L = 0: where P_L passes through
#: zero (the no-load cases) the two runs' ~1e-12 MU differences in P_L show as up to
#: 3.9e-6 of full scale in Q_h. As in tests/test_copying_physics.py and docs/ACCURACY.md,
#: Q_h gets ten times the tolerance.
QH_FACTOR = 10.0


@pytest.fixture(scope="module")
def scaled():
    return scale_file(PROBLEM)


@pytest.fixture(scope="module")
def generated(scaled, tmp_path_factory):
    path = tmp_path_factory.mktemp("scaled") / "copying_scaled.patch"
    path.write_text(scaled.patch, encoding="utf-8")
    return str(path)


def factors(text: str):
    """(numerator, denominator) multisets of a product/quotient, numbers as floats."""
    num, den = Counter(), Counter()

    def walk(node, up):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult):
            walk(node.left, up)
            walk(node.right, up)
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div):
            walk(node.left, up)
            walk(node.right, not up)
        elif isinstance(node, ast.Constant):
            if float(node.value) != 1:
                (num if up else den)[repr(float(node.value))] += 1
        else:
            (num if up else den)[ast.unparse(node)] += 1

    walk(ast.parse(text, mode="eval").body, True)
    return num, den


def thesis_rows():
    with open(GOLDEN, newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))]
    return [r for r in rows if "inferred" not in r["flags"]
            and r["pot"] not in ("P015", "P045")]   # sin generator: not printed either


def test_the_golden_thesis_rows_are_the_seventeen_appendix_c_prints():
    assert len(thesis_rows()) == 17


@pytest.mark.parametrize("row", thesis_rows(), ids=lambda r: r["pot"])
def test_every_printed_setting_is_reproduced(scaled, generated, row):
    rows, _ = pot_sheet(eai680.load(generated), "appendix-c")
    want = factors(row["scaled"])
    match = [r for r in rows if factors(r.scaled) == want]
    assert match, f"no generated pot groups {row['scaled']} ({row['pot']})"
    r = match[0]
    assert r.setting == row["setting"], (r.id, r.setting, row)
    gain = {"fb": "fb"}.get(row["gain"], row["gain"])
    assert gain in r.gains, (r.id, r.gains, row)


APPENDIX_C_LINES = [
    # Appendix C, "Using (3.14), applied to a pot feedback amplifier"
    "[e/.02] = -{ [-X_c/.6] + [Y_c/.6] } / (G_m*0.02/0.6)",
    # (3.18) and its two summers
    "[-F_dyn/405] = -{ [Theta1/300] x [Theta2/1.35] }",
    "[Theta1/300] = -{ (F1/300) [-1] + 10 (10*F2/(10*300)) [-Ydot_c/10] }",
    "[Theta2/1.35] = -{ (1/1.35) [-1] + (eps/1.35) [-sin(omega t)/1] }",
    # (3.15)
    "d[-Ydot_c/10]/dT = -{ 10 (600*A/(10*m*B_s*10)) [P_L/600] + (B/(m*B_s)) [-Ydot_c/10] "
    "+ 10 (405/(10*m*B_s*10)) [-F_dyn/405] }",
    # (3.12)
    "d[-P_L/600]/dT = -{ 10 (4*2*beta_e/(10*V_o*B_s*600)) [Q_L/4] + 10 "
    "(10*2*beta_e*A/(10*V_o*B_s*600)) [-Ydot_c/10] + 10 (2*beta_e*L_t/(10*V_o*B_s)) "
    "[-P_L/600] + (0.5*2*beta_e/(V_o*B_s*600)) [-Q_h/.5] }",
    # (3.9), the multiplier with pot feedback, and gamma2
    "[-Q_L/4] = -{ [gamma1/800] x [e_eff/.02] } / (4/(800*0.02))",
    "[gamma1/800] = (C_d*G_a*sqrt(2500)/(800*sqrt(rho))) [sqrt(gamma2/2500)]",
    "[gamma2/2500] = -{ (P_s/2500) [-1] + (600/2500) [P_L/600] sgn e }",
    # (3.13)
    "[-Q_h/.5] = (sqrt(2)*C_d*A_h*sqrt(600)/(0.5*sqrt(rho))) [sqrt(|P_L|/600) sgn P_L]",
]


def test_derivation_prints_appendix_c_scaled_equations(scaled):
    text = scaled.derivation("appendix-c")
    for line in APPENDIX_C_LINES:
        assert line in text, line


def test_derivation_states_the_gain_ten_decision_and_the_inverters(scaled):
    text = scaled.derivation("appendix-c")
    assert ("P011 = 600*A/(10*m*B_s*10) = 0.9231   (the grouping is 9.231: above 1, so "
            "divided by ten, into a gain-10 input)") in text
    b_ext = scaled.derivation("B-extension")
    assert ("= 600*A/(10*m*B_s*10) = 0.4615   (the grouping is 4.615, and 9.231 in case "
            "appendix-c: above 1, so divided by ten, into a gain-10 input)") in b_ext
    inv = [ln for ln in text.splitlines() if ln.strip().startswith("Inverter")]
    assert len(inv) == 2                       # [P_L/600] and [Q_L/4], as in Appendix C
    assert any("[P_L/600]" in ln and "a switch on a sign needs both" in ln for ln in inv)
    assert any("[Q_L/4]" in ln for ln in inv)


def test_generated_patch_compiles_every_case_and_agrees_statically(generated):
    patch = eai680.load(generated)
    assert patch.equations, "the patch carries the unscaled [equations]"
    for case in patch.cases:
        model = build_model(patch, case)
        assert not [d for d in model.diagnostics if d.severity == "error"]
    for case in ("appendix-c", "B-retraction", "step-noload"):
        res = static_check(build_model(patch, case))
        assert res.equations and not res.failures, case


def test_labels_carry_the_scales_and_the_pot_comments_the_thesis_form(scaled):
    text = scaled.patch
    assert "label=[-Ydot_c/s_Yd]" in text and "label=[e/s_e]" in text
    assert "k=s_PL*A/(10*m*B_s*s_Yd)    # 600*A/(10*m*B_s*10) = 0.4615, into a gain-10" in text


def _worst(a, b):
    """The largest difference over the labelled variables, per full scale (Q_h's / 10)."""
    worst, name = 0.0, ""
    for n, _, f in a.model.label_columns():
        d = float(np.max(np.abs(a.trace(n) - b.trace(n)))) / abs(f)
        d /= QH_FACTOR if n == "Q_h" else 1.0
        if d > worst:
            worst, name = d, n
    return worst, name


CASES = ["appendix-c", "appendix-c-rescaled", "appendix-c-overlap", "A-extension",
         "B-extension", "B-retraction", "C-extension", "C-extension-rescaled", "C-retraction",
         "D-sawtooth", "D-sawtooth-rescaled", "E-extension", "step-noload", "step-A",
         "noload-ramp"]


def test_the_problem_has_the_hand_patchs_cases(scaled):
    assert list(scaled.problem.cases) == list(eai680.load(HAND).cases) == CASES


@pytest.mark.parametrize("case", CASES)
def test_runs_match_the_hand_patch_early(generated, case):
    """The first 0.1 s of every case (the ramp, its end or the step, the transient)."""
    a = eai680.run(HAND, case=case, until=0.1)
    b = eai680.run(generated, case=case, until=0.1)
    assert np.array_equal(a.t, b.t)
    assert sorted(a.labels) == sorted(b.labels)
    worst, name = _worst(a, b)
    assert worst < RUN_TOL, (case, name, worst)
    assert {o.label.replace("-", "") for o in a.overloads if o.label} == \
        {o.label.replace("-", "") for o in b.overloads if o.label}


FULL_DEFAULT = ("appendix-c", "B-retraction")     # the rest full-length with -m slow


@pytest.mark.parametrize("case", [c if c in FULL_DEFAULT else pytest.param(
    c, marks=pytest.mark.slow) for c in CASES])
def test_runs_match_the_hand_patch_full_length(generated, case):
    a = eai680.run(HAND, case=case)
    b = eai680.run(generated, case=case)
    worst, name = _worst(a, b)
    assert worst < RUN_TOL, (case, name, worst)


def test_scaling_the_problem_twice_gives_the_same_patch(scaled):
    assert scale_file(PROBLEM).patch == scaled.patch
    parse_text(scaled.patch, "x.patch")
