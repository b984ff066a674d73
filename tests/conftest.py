"""Shared fixtures: write a patch text into tmp_path, run it, collect its errors, call the CLI."""
from __future__ import annotations

import os
import textwrap
from pathlib import Path

import pytest

import eai680
from eai680.emulator.compile import build_model
from eai680.emulator.patchfile import parse_text
from eai680.errors import PatchErrors

ROOT = Path(__file__).resolve().parent.parent
PATCHES = ROOT / "patches"

# The suite runs on the numpy path unless EAI680_JIT says otherwise: with auto, a run's
# path would depend on the machine's speed (a run past compiled.JIT_AFTER switches), and
# a test comparing two runs bit for bit could see one on each path. test_compiled.py and
# test_sweep_compiled.py hold the compiled paths to the numpy ones; `EAI680_JIT=1 python
# -m pytest` runs the whole suite on them. (Set here, before any test, so that the CLI's
# subprocesses inherit it too.)
os.environ.setdefault("EAI680_JIT", "0")


@pytest.fixture(scope="session")
def patches_dir() -> Path:
    """The folder of the shipped patches."""
    return PATCHES


@pytest.fixture
def write_patch(tmp_path):
    """write_patch(text, name="t.patch") -> path of a file holding the dedented text."""
    def write(text: str, name: str = "t.patch") -> str:
        p = tmp_path / name
        p.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
        return str(p)
    return write


@pytest.fixture
def run_text(write_patch):
    """run_text(text, **kw) -> eai680.Run of the patch text (kw go to eai680.run)."""
    def run(text: str, **kw):
        return eai680.run(write_patch(text), **kw)
    return run


@pytest.fixture
def diagnostics_of():
    """diagnostics_of(text, case=None) -> [(line, col, message)] of every error.

    Parses the dedented text and compiles it; returns [] when it compiles. The path
    is "t.patch", so str(diagnostic) reads "t.patch:LINE:COL: message".
    """
    def diags(text: str, case=None, severity="error"):
        src = textwrap.dedent(text).lstrip("\n")
        try:
            model = build_model(parse_text(src, "t.patch"), case)
            found = model.diagnostics
        except PatchErrors as exc:
            found = exc.diagnostics
        return [(d.line, d.col, d.message) for d in found if d.severity == severity]
    return diags


@pytest.fixture
def cli(capsys):
    """cli(*argv) -> (exit code, stdout, stderr) of eai680.tools.cli.main, in process."""
    from eai680.tools.cli import main

    def call(*argv):
        capsys.readouterr()
        rc = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return rc, out, err
    return call
