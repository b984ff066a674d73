"""Patch text that reads one way to a person and could read another to the parser: byte-
order marks, line ends, Unicode look-alikes and separators, misspelt headers, mistyped
label scales, a source listed twice."""
from __future__ import annotations

import pytest

import eai680
from eai680.emulator.patchfile import parse_text, split_lines
from eai680.errors import PatchErrors

BODY = "[elements]\nP001 pot in=+1 k=0.5\nA001 sum in=P001 label=[y/1]\n"


def errors(text):
    with pytest.raises(PatchErrors) as exc:
        parse_text(text, "t.patch")
    return [(d.line, d.col, d.message) for d in exc.value.errors]


def test_utf8_byte_order_mark_is_accepted(cli, tmp_path):
    """A BOM (Windows editors) gave 'expected a section header' on every line."""
    p = tmp_path / "bom.patch"
    p.write_bytes(b"\xef\xbb\xbf[machine]\nuntil = 1\n" + BODY.encode())
    rc, out, err = cli("check", p)
    assert (rc, err) == (0, "") and out.startswith(f"{p}: ok (2 elements")


def test_set_keeps_a_byte_order_mark(cli, tmp_path):
    p = tmp_path / "bom.patch"
    p.write_bytes(b"\xef\xbb\xbf[machine]\nuntil = 1\n" + BODY.encode())
    rc, _, err = cli("set", p, "P001=0.25")
    assert rc == 0, err
    assert p.read_bytes() == b"\xef\xbb\xbf[machine]\nuntil = 1\n" + \
        BODY.replace("k=0.5", "k=0.25").encode()


@pytest.mark.parametrize("sep", ["\u2028", "\u2029", "\x85", "\x0c", "\x0b", "\x1c", "\x1d",
                                 "\x1e"])
def test_unicode_separators_in_a_comment_do_not_split_the_line(sep):
    """Text after one of these inside a comment ran as patch text, and the line numbers
    after it shifted."""
    text = f"# note{sep}P002 pot in=+1 k=2\n[machine]\nuntil = 1\n" + BODY
    patch = parse_text(text, "t.patch")
    assert [e.id for e in patch.elements] == ["P001", "A001"]
    assert patch.machine_setting("until").loc.line == 3
    assert errors(text.replace("until = 1", "until = zz +")) == [
        (3, 9, "expected an arithmetic expression, could not read 'zz +'")]


def test_lines_end_only_at_newline_crlf_and_cr():
    assert split_lines("a\r\nb\rc\nd\u2028e\x0cf") == ["a", "b", "c", "d\u2028e\x0cf"]
    patch = parse_text("[machine]\r\nuntil = 2\r" + BODY.replace("\n", "\r\n"), "t.patch")
    assert patch.machine_setting("until").loc.line == 2 and len(patch.elements) == 2


@pytest.mark.parametrize("ch, shown", [("\x0c", "(U+000C)"), ("\u2028", "(U+2028)"),
                                       ("\x1c", "(U+001C)")])
def test_a_separator_outside_a_comment_is_an_error_at_its_column(ch, shown):
    assert errors(f"[machine]\nuntil = 1{ch}0\n" + BODY) == [
        (2, 10, f"unexpected character {shown}: outside comments a patch is ASCII (names "
                "are letters, digits and _)")]


def test_full_width_letters_are_not_read_as_ascii():
    """k=Ｖ０/ｓ＿ｖ was silently read as V0/s_v (Python folds identifiers with NFKC)."""
    text = "[parameters]\nV0 = 0.8\ns_v = 1\n[elements]\nP001 pot in=+1 k=Ｖ０/ｓ＿ｖ\n" \
           "A001 sum in=P001 label=[y/1]\n"
    assert errors(text) == [(5, 18, "unexpected character 'Ｖ' (U+FF36): outside comments a "
                                    "patch is ASCII (names are letters, digits and _)")]


def test_full_width_letters_in_a_set_value_are_refused(cli, tmp_path):
    p = tmp_path / "t.patch"
    p.write_text("[parameters]\nV0 = 0.5\n" + BODY.replace("k=0.5", "k=V0"))
    rc, _, err = cli("run", p, "--set", "V0=Ｖ０", "--out", tmp_path / "o")
    assert rc == 2 and "unexpected character 'Ｖ' (U+FF36)" in err
    rc, _, err = cli("set", p, "V0=Ｖ０")
    assert rc == 2 and "unexpected character 'Ｖ' (U+FF36)" in err


def test_non_ascii_in_comments_is_fine():
    patch = parse_text("# Überblick — ünïcode ✓\n[machine]\nuntil = 1  # ½ s\n" + BODY,
                       "t.patch")
    assert patch.machine_setting("until").comment == "½ s"


def test_one_misspelt_header_is_one_error_and_its_lines_are_skipped():
    """[element] gave one error for every following line (11 for one typo)."""
    text = "[machine]\nuntil = 1\n[element]\nP001 pot in=+1 k=0.5\nA001 sum in=P001\n" \
           "A002 sum in=P001\n[parameters]\na = 1\n"
    assert errors(text) == [(3, 1, "unknown section '[element]' (expected [machine], "
                                   "[parameters], [case NAME], [elements] or [equations])")]


def test_malformed_label_scale_is_an_error_at_its_column():
    """label=[x/(s_x] was taken as a description and the x column vanished."""
    text = "[parameters]\ns_x = 2\n[elements]\nP001 pot in=+1 k=0.5\n" \
           "A001 sum in=P001 label=[x/(s_x]\n"
    [(line, col, msg)] = errors(text)
    assert (line, col) == (5, 27)
    assert msg.startswith("label [x/(s_x]: the scale '(s_x' is not an expression")


def test_a_scale_grouped_in_parentheses_is_a_scale_with_its_column(tmp_path):
    """label=[y/(2*s_y)] was taken as a description (any '(' did) and the y column vanished;
    only a function in the scale ([P_L/sqrt(s_PL)]) makes a label a description."""
    p = tmp_path / "t.patch"
    p.write_text("[parameters]\ns_y = 0.25\n[elements]\nP001 pot in=+1 k=0.5\n"
                 "A001 sum in=P001 label=[-y/(2*s_y)]\nA002 sum in=P001 label=[z/sqrt(s_y)]\n")
    r = eai680.run(str(p), until=0.01)
    assert r.labels == ["y"]
    # A001 = -0.5 MU = [-y/(2*s_y)], so y = 0.5 * 2 * 0.25
    assert r.trace("y")[-1] == pytest.approx(0.25, abs=1e-12)


def test_a_source_listed_twice_is_a_warning(tmp_path, cli):
    """in=P003, P003 silently doubled the gain."""
    p = tmp_path / "t.patch"
    p.write_text("[elements]\nP003 pot in=+1 k=0.5\nA001 sum in=P003, P003 label=[y/1]\n")
    rc, out, err = cli("check", p)
    assert rc == 0
    assert out.splitlines()[0] == (f"{p}:3:19: warning: A001 in: P003 is listed 2 times, so "
                                   "its gains add up (1 + 1); write it once if that was not "
                                   "meant")
    r = eai680.run(str(p), until=0.01)
    assert r.mu("A001")[-1] == pytest.approx(-1.0, abs=1e-12)   # both inputs count
