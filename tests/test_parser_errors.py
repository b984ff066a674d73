"""The parser and the compile-time checks: one test per error path, asserting line,
column and the exact message (as printed: ``file:line:col: message``)."""
from __future__ import annotations

import pytest

from eai680.emulator.patchfile import MAX_PATCH_BYTES, parse_file, parse_text
from eai680.errors import Diagnostic, PatchErrors, UsageError

POT_SYNTAX = "(syntax: P### pot in=SOURCE k=SETTING [label=[...]])"
FUNCS = "abs, cos, degrees, exp, log, log10, max, min, radians, sgn, sin, sqrt, tan"


def parse_errors(text):
    """[(line, col, message)] of the errors parse_text raises for text."""
    with pytest.raises(PatchErrors) as exc:
        parse_text(text, "t.patch")
    return [(d.line, d.col, d.message) for d in exc.value.errors]


# (id, patch text, line, col, message): every err() of patchfile.py and every
# FieldParseError of blocks/base.py.
PARSE_ERRORS = [
    ("empty", "", 1, 1, "empty patch: expected [parameters], [elements] and other sections"),
    ("blank", "  \n\t\n", 1, 1,
     "empty patch: expected [parameters], [elements] and other sections"),
    ("header-syntax", "[elements\n", 1, 1,
     "expected a section header such as [elements] or [case NAME], found '[elements'"),
    ("header-two-args", "[case a b]\n", 1, 1,
     "expected a section header such as [elements] or [case NAME], found '[case a b]'"),
    ("case-name", "[case a/b]\n", 1, 1, "case name 'a/b': expected letters, digits, - _ . +"),
    ("case-twice", "[case x]\n[case x]\n", 2, 1, "case 'x' defined twice (first at line 1)"),
    ("case-without-name", "  [case]\n", 1, 3,
     "unknown section '[case]' (expected [machine], [parameters], [case NAME], [elements] or [equations])"),
    ("machine-with-arg", "[machine x]\n", 1, 1, "unknown section '[machine x]' (expected "
     "[machine], [parameters], [case NAME], [elements] or [equations])"),
    ("line-before-section", "\n  x = 1\n", 2, 3, "expected a section header ([machine], "
     "[parameters], [case NAME], [elements] or [equations]) before this line"),
    ("element-twice", "[elements]\nP001 pot in=+1 k=0.1\nP001 pot in=+1 k=0.2\n", 3, 1,
     "element P001 declared twice (first at line 2)"),
    ("unknown-machine-key", "[machine]\n speed = 2\n", 2, 2, "unknown machine setting 'speed' "
     "(expected one of time_scale, until, sample, overload, clip, halt, reference_volts, "
     "pot_resolution, gains, inputs_per_gain, rtol, atol, max_step, sqrt_negative, "
     "hysteresis, overload_tol, switch_time, max_steps, max_wall, default_case)"),
    ("parameter-twice", "[parameters]\na = 1\n\na = 2\n", 4, 1,
     "parameter 'a' defined twice (first at line 2)"),
    ("case-sets-twice", "[parameters]\na = 1\n[case c]\na = 2\na = 3\n", 5, 1,
     "'a' set twice in case 'c'"),
    ("case-sets-unknown", "[case c]\nzz = 2\n", 2, 1,
     "case 'c' sets 'zz', which is not a parameter, a machine setting or a pot id"),
    ("default-case-unknown", "[machine]\ndefault_case = nope\n", 2, 16,
     "default_case 'nope' is not a case of this patch (cases: none)"),
    ("assignment-without-equals", "[parameters]\na 1\n", 2, 1,
     "expected 'name = value', found 'a 1'"),
    ("assignment-bad-name", "[parameters]\n2a = 1\n", 2, 1,
     "expected a name (letters, digits, _), found '2a'"),
    ("expression-missing", "[parameters]\na = \n", 2, 5, "expected an expression, found nothing"),
    ("expression-syntax", "[parameters]\na = 1 +* 2\n", 2, 8,
     "expected an arithmetic expression, could not read '1 +* 2'"),
    ("expression-attribute", "[parameters]\na = ().__class__\n", 2, 5,
     "attribute access ('.__class__') is not allowed: only numbers, parameter names, "
     "+ - * / **, comparisons, 'a if c else b' and simple functions"),
    ("expression-subscript", "[parameters]\na = 3 * b[0]\n", 2, 9,
     "only numbers, parameter names, + - * / **, comparisons, 'a if c else b' and simple "
     "functions are allowed here"),
    ("expression-string", "[parameters]\na = 'x'\n", 2, 5, "expected a number, found 'x'"),
    ("expression-bool", "[parameters]\na = True\n", 2, 5, "expected a number, found True"),
    ("expression-unknown-function", "[parameters]\na = 2*__import__('os')\n", 2, 7,
     f"unknown function '__import__' (expected one of {FUNCS})"),
    ("expression-keyword", "[parameters]\na = max(1, key=2)\n", 2, 5,
     "'max' takes 2 to 8 plain arguments, found 1"),
    ("expression-no-arguments", "[parameters]\na = max()\n", 2, 5,
     "'max' takes 2 to 8 plain arguments, found 0"),
    ("expression-too-long", "[parameters]\na = " + "1+" * 300 + "1\n", 2, 5,
     "expression longer than 500 characters"),
    ("equation-without-equals", "[equations]\nd(x)/dt\n", 2, 1,
     "expected 'd(NAME)/dt = expression' or 'NAME = expression', found 'd(x)/dt'"),
    ("equation-bad-target", "[equations]\nd(x)/dy = 1\n", 2, 1,
     "expected d(NAME)/dt or NAME before '=', found 'd(x)/dy'"),
    ("equation-expression", "[equations]\nx = 1 +\n", 2, 5,
     "expected an arithmetic expression, could not read '1 +'"),
    ("element-one-token", "[elements]\nP001\n", 2, 1, "expected 'ID KIND field=value ...' "
     "(e.g. 'P003 pot in=-1 k=F1/300'), found 'P001'"),
    ("element-bad-id", "[elements]\np001 pot in=+1 k=0.1\n", 2, 1,
     "expected an element id such as A010 or P035, found 'p001'"),
    ("element-unknown-kind", "[elements]\nP001 potx in=+1 k=0.1\n", 2, 6,
     "unknown element kind 'potx' (expected one of pot, sum, int, hg, mul, abs, dz, fn, cmp, "
     "switch)"),
    ("element-id-prefix", "[elements]\nA001 pot in=+1 k=0.1\n", 2, 1,
     f"A001: a pot element's id starts with 'P' {POT_SYNTAX}"),
    ("field-without-equals", "[elements]\nA001 sum 0.1\n", 2, 10,
     "expected field=value, found '0.1' (syntax: A### sum in=SRC[:GAIN], ... [fb=P###] "
     "[max=LEVEL] [min=LEVEL] [label=[...]])"),
    ("field-unknown", "[elements]\nP001 pot in=+1 k=0.1 gain=2\n", 2, 22,
     f"pot has no field 'gain' {POT_SYNTAX}"),
    ("field-twice", "[elements]\nP001 pot in=+1 k=0.1 k=0.2\n", 2, 22, "field 'k' given twice"),
    ("field-no-value", "[elements]\nP001 pot in=+1 k=\n", 2, 18,
     f"field 'k' has no value {POT_SYNTAX}"),
    ("field-required", "[elements]\nP001 pot k=0.1\n", 2, 6,
     f"P001: 'in' is not connected {POT_SYNTAX}"),
    ("source-two", "[elements]\nP001 pot in=+1, -1 k=0.1\n", 2, 13,
     "'in' takes one source, found 2 (two outputs on one input would short them together)"),
    ("source-bad", "[elements]\nP001 pot in=a01 k=0.1\n", 2, 13,
     "expected a source (an element id such as A012, or +1 / -1), found 'a01'"),
    ("source-empty", "[elements]\nP001 pot in=:1 k=0.1\n", 2, 13,
     "expected a source (an element id such as A012, or +1 / -1)"),
    ("source-takes-no-gain", "[elements]\nP001 pot in=+1:10 k=0.1\n", 2, 13,
     "'+1:10': this input takes no gain"),
    ("gain-not-a-number", "[elements]\nA001 sum in=+1:x\n", 2, 16,
     "expected an input gain after ':' (1 or 10), found 'x'"),
    ("input-list-empty-entry", "[elements]\nA001 sum in=+1,,-1\n", 2, 16,
     "empty entry in the input list (a stray comma?)"),
    ("ref-two", "[elements]\nA001 sum in=+1 fb=P001,P002\n", 2, 19, "'fb' takes one element id"),
    ("field-expression", "[elements]\nP001 pot in=+1 k=0.5*(\n", 2, 22,
     "expected an arithmetic expression, could not read '0.5*('"),
    ("logic-bad", "[elements]\nA001 int in=+1 hold=c1\n", 2, 21,
     "expected a comparator id such as C34 or !C34, found 'c1'"),
    ("label-without-brackets", "[elements]\nA001 sum in=+1 label=x/1\n", 2, 22,
     "expected a computer variable in brackets such as [-Ydot_c/10], found 'x/1'"),
    ("breakpoint-without-colon", "[elements]\nF01 fn in=+1 points=0:0, 1\n", 2, 26,
     "expected a breakpoint x:y, found '1'"),
    ("breakpoint-expression", "[elements]\nF01 fn in=+1 points=0:0, 1:(\n", 2, 26,
     "breakpoint '1:(': expected an arithmetic expression, could not read '('"),
    ("breakpoints-too-few", "[elements]\nF01 fn in=+1 points=0:0\n", 2, 21,
     "a function generator needs at least 2 breakpoints"),
    ("choice", "[elements]\nA001 int in=+1 mode=RUN\n", 2, 21,
     "expected one of OP, IC, HOLD for 'mode', found 'RUN'"),
]


@pytest.mark.parametrize("text, line, col, message", [p[1:] for p in PARSE_ERRORS],
                         ids=[p[0] for p in PARSE_ERRORS])
def test_parse_error(text, line, col, message):
    assert parse_errors(text) == [(line, col, message)]


def test_unknown_section():
    assert parse_errors("[foo]\n") == [(1, 1, "unknown section '[foo]' (expected [machine], "
                                              "[parameters], [case NAME], [elements] or [equations])")]


def test_section_messages_name_every_section():
    for text in ("[foo]\n", "x = 1\n"):
        assert "[equations]" in parse_errors(text)[0][2]


def test_call_of_an_attribute_is_refused():
    """__import__('os').system('x') is refused where it stands (line 2, column 5)."""
    [(line, col, message)] = parse_errors("[parameters]\na = __import__('os').system('x')\n")
    assert (line, col) == (2, 5)
    assert message.endswith(f"(expected one of {FUNCS})")


def test_call_of_an_attribute_message_is_clear():
    [(_, _, message)] = parse_errors("[parameters]\na = __import__('os').system('x')\n")
    assert "'this'" not in message


def test_every_problem_is_reported_at_once():
    text = "[parameters]\na = 1 +\nb = )\n[foo]\n[elements]\nP001 pot in=+1 k=2 k=3\n"
    assert parse_errors(text) == [
        (2, 5, "expected an arithmetic expression, could not read '1 +'"),
        (3, 5, "expected an arithmetic expression, could not read ')'"),
        (4, 1, "unknown section '[foo]' (expected [machine], [parameters], [case NAME], [elements] or [equations])"),
        (6, 20, "field 'k' given twice"),
    ]


def test_comments_and_blank_lines_keep_line_numbers():
    text = "# a comment\n\n[elements]   # trailing comment\n   # indented comment\nP001 pt\n"
    assert parse_errors(text) == [(5, 6, "unknown element kind 'pt' (expected one of pot, sum, "
                                         "int, hg, mul, abs, dz, fn, cmp, switch)")]


def test_diagnostic_prints_file_line_col_message():
    assert str(Diagnostic("p.patch", 3, 7, "oops")) == "p.patch:3:7: oops"
    assert str(Diagnostic("p.patch", 3, 7, "hm", "warning")) == "p.patch:3:7: warning: hm"
    with pytest.raises(PatchErrors) as exc:
        parse_text("[elements]\nP001 pot in=+1 k=0.1 k=0.2\n", "dir/p.patch")
    assert str(exc.value) == "dir/p.patch:2:22: field 'k' given twice"


# ------------------------------------------------------------- reading files
def test_missing_file(tmp_path):
    p = tmp_path / "none.patch"
    with pytest.raises(UsageError, match=r"^.*none\.patch: no such file$"):
        parse_file(str(p))


def test_directory(tmp_path):
    with pytest.raises(UsageError) as exc:
        parse_file(str(tmp_path))
    assert str(exc.value) == f"{tmp_path}: is a directory, expected a patch file"


def test_binary_file(tmp_path):
    p = tmp_path / "b.patch"
    p.write_bytes(b"[elements]\n\x00\x01\x02")
    with pytest.raises(UsageError) as exc:
        parse_file(str(p))
    assert str(exc.value) == f"{p}: binary data, expected a text patch file"


def test_not_utf8_names_the_line(tmp_path):
    p = tmp_path / "l.patch"
    p.write_bytes(b"[elements]\n# ok\nP001 pot in=+1 k=0.5  # caf\xe9\n")
    with pytest.raises(UsageError) as exc:
        parse_file(str(p))
    assert str(exc.value) == f"{p}:3: not UTF-8 text, expected a text patch file"


def test_huge_file(tmp_path):
    p = tmp_path / "h.patch"
    p.write_bytes(b"#" * (MAX_PATCH_BYTES + 1))
    with pytest.raises(UsageError) as exc:
        parse_file(str(p))
    assert str(exc.value) == f"{p}: larger than {MAX_PATCH_BYTES} bytes, not a patch file"


# ------------------------------------------------------ compile-time checks
# (id, patch text, case, line, col, message): the checks of compile.py and resolve.py
# that are not about one element kind's numbers (those are in test_elements.py).
COMPILE_ERRORS = [
    ("unknown-source", "[elements]\nA001 sum in=+1, A099\n", 2, 17,
     "A001 input: unknown element 'A099' (expected an id declared in [elements], or +1 / -1)"),
    ("unknown-ic-source", "[elements]\nA001 int in=+1 ic=P009\n", 2, 19,
     "A001 ic: unknown element 'P009' (expected an id declared in [elements], or +1 / -1)"),
    ("comparator-on-alt", "[elements]\nC01 cmp a=+1\nS01 switch in=+1 alt=C01 ctl=C01\n", 3, 22,
     "S01 alt: C01 is a comparator; its logic output drives ctl=, hold= or reset=, not an "
     "analog input"),
    ("feedback-unknown", "[elements]\nA001 sum in=+1 fb=P009\n", 2, 19,
     "A001 fb: unknown element 'P009' (expected the id of the pot or multiplier in the "
     "feedback path)"),
    ("logic-not-a-comparator", "[elements]\nP001 pot in=+1 k=0.5\nA001 int in=P001 hold=P001\n",
     3, 23, "A001 hold: expected a comparator id such as C34, found 'P001'"),
    ("logic-unknown", "[elements]\nA001 int in=+1 reset=!C09\n", 2, 22,
     "A001 reset: expected a comparator id such as C34, found 'C09'"),
    ("summer-feedback-not-a-pot", "[elements]\nA001 sum in=+1 fb=M01\nM01 mul x=A001 y=A001\n",
     2, 19, "A001 fb: a sum takes a pot in its feedback path, found M01 (mul); use an hg "
     "amplifier for other forms"),
    ("hg-feedback-kind", "[elements]\nA001 hg in=+1 fb=A002\nA002 sum in=A001\n", 2, 18,
     "A001 fb: expected a pot or a multiplier, found A002 (sum)"),
    ("hg-multiplier-shape", "[elements]\nP001 pot in=+1 k=0.5\nA001 hg in=-1 fb=M01\n"
     "M01 mul x=P001 y=P001\n", 3, 18, "A001 fb: multiplier M01 must take A001 on x and y "
     "(square root) or on one input (division)"),
    ("algebraic-loop", "[elements]\nA001 sum in=A002\nA002 sum in=A001\n", 2, 1,
     "algebraic loop that no element resolves: A001 -> A002 -> A001"),
    ("algebraic-loop-through-pot", "[elements]\nA001 sum in=+1, P001\nP001 pot in=A001 k=0.5\n",
     2, 1, "algebraic loop that no element resolves: A001 -> P001 -> A001; a pot in an "
     "amplifier's feedback path is declared with fb="),
    ("ic-depends-on-integrators", "[elements]\nA001 int in=+1 ic=A002\nA002 sum in=A001, +1\n",
     2, 19, "A001 ic: its IC input depends on integrator outputs, so the IC is not defined"),
    ("label-scale", "[elements]\nA001 sum in=+1 label=[x/s_q]\n", 2, 22,
     "A001 label [x/s_q]: unknown name 's_q' (expected a parameter)"),
    ("parameter-unknown-name", "[parameters]\na = 2*zz\n", 2, 5,
     "parameter 'a': unknown name 'zz' (expected a parameter)"),
    ("parameter-division-by-zero", "[parameters]\na = 1/(1 - 1)\n", 2, 5,
     "parameter 'a': division by zero in '1/(1 - 1)'"),
    ("pot-unknown-name", "[elements]\nP001 pot in=+1 k=zz\nA001 sum in=P001\n", 2, 18,
     "P001 k: unknown name 'zz' (expected a parameter)"),
    ("machine-setting-expression", "[machine]\nclip = zz\n", 2, 8,
     "machine setting 'clip': unknown name 'zz' (expected a parameter)"),
    ("until-not-positive", "[machine]\nuntil = 0\n", 2, 9,
     "machine setting 'until' must be > 0, got 0"),
    ("sample-not-positive", "[machine]\nsample = -1\n", 2, 10,
     "machine setting 'sample' must be > 0, got -1"),
    ("time-scale-from-parameter", "[parameters]\nB_s = 0\n[machine]\ntime_scale = B_s\n", 4, 14,
     "machine setting 'time_scale' must be > 0, got 0"),
    ("gains-list", "[machine]\ngains = max(1\n", 2, 9,
     "machine setting 'gains': expected numbers separated by commas (expected an arithmetic "
     "expression, could not read 'max(1')"),
]


@pytest.mark.parametrize("text, line, col, message", [p[1:] for p in COMPILE_ERRORS],
                         ids=[p[0] for p in COMPILE_ERRORS])
def test_compile_error(diagnostics_of, text, line, col, message):
    assert diagnostics_of(text) == [(line, col, message)]


def test_parameter_cycle_is_an_error_on_each_name(diagnostics_of):
    text = "[parameters]\na = b\nb = 2*a\n"
    assert diagnostics_of(text) == [
        (2, 5, "parameter 'a': parameters refer to each other in a circle: a -> b -> a"),
        (3, 5, "parameter 'b': parameters refer to each other in a circle: a -> b -> a"),
    ]


def test_case_value_error_names_the_case(diagnostics_of):
    text = ("[parameters]\nk1 = 0.5\n[case c]\nk1 = 1/0\nP001 = 2\n"
            "[elements]\nP001 pot in=+1 k=k1\nA001 sum in=P001\n")
    assert diagnostics_of(text, case="c") == [
        (4, 6, "parameter 'k1': division by zero in '1/0' (in case 'c')"),
        (7, 18, "pot P001 setting 2 is outside 0..1 (set by case) (case 'c'): divide the "
                "grouping by 10 and use a gain-10 input"),
    ]


def test_error_in_a_parameter_is_not_reported_again_as_unknown(diagnostics_of):
    text = "[parameters]\na = 1/0\n[elements]\nP001 pot in=+1 k=a\nA001 sum in=P001\n"
    assert diagnostics_of(text) == [(2, 5, "parameter 'a': division by zero in '1/0'")]


def test_unused_output_is_a_warning(diagnostics_of):
    text = "[elements]\nP001 pot in=+1 k=0.5\nA001 sum in=P001\nA002 sum in=P001 label=[y/1]\n"
    assert diagnostics_of(text) == []
    assert diagnostics_of(text, severity="warning") == [
        (3, 1, "output of A001 is not used (not an input anywhere and no label)")]


def test_case_cannot_set_an_element_that_is_not_a_pot(diagnostics_of):
    text = "[case c]\nA001 = 0.5\n[elements]\nA001 sum in=+1 label=[y/1]\n"
    assert diagnostics_of(text, case="c") != []


@pytest.mark.parametrize("line, col", [("A002 abs in=A099", 13), ("A002 dz in=A099 width=0.1", 12)])
def test_unknown_source_of_abs_or_dead_zone(diagnostics_of, line, col):
    assert diagnostics_of(f"[elements]\n{line} label=[y/1]\n") == [
        (2, col, "A002 input: unknown element 'A099' (expected an id declared in [elements], "
                 "or +1 / -1)")]


def test_patch_format_doc_lists_every_kind():
    """docs/PATCH_FORMAT.md carries every kind's syntax line verbatim, so the reference
    cannot silently fall behind the parser (the machine settings: tests/test_settings.py)."""
    from pathlib import Path

    from eai680.blocks import KINDS

    doc = (Path(__file__).resolve().parent.parent / "docs" / "PATCH_FORMAT.md").read_text()
    for kind in KINDS.values():
        assert f"    {kind.syntax}\n" in doc, kind.keyword