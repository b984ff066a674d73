"""docs/SCALING_TUTORIAL.md: every command in it is run, and prints what it says.

Each ```console block holds commands (lines starting with "$ ") each followed by the
lines it prints: every shown line must appear, in that order, within the command's
output (stdout then stderr); "..." stands for lines left out. A shown line may be the
start of a longer printed line. The commands run in a fresh folder holding a copy of
patches/, in order, so that later ones see the files earlier ones wrote.
``` text blocks quoting a problem file must be found in patches/copying_system.problem.
"""
from __future__ import annotations

import re
import shlex
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TUTORIAL = ROOT / "docs" / "SCALING_TUTORIAL.md"


def blocks(kind):
    text = TUTORIAL.read_text(encoding="utf-8")
    return re.findall(rf"```{kind}\n(.*?)```", text, re.S)


def commands():
    out = []
    for block in blocks("console"):
        for line in block.splitlines():
            if line.startswith("$ "):
                out.append((line[2:], []))
            elif out:
                out[-1][1].append(line)
    return out


def test_the_tutorial_has_the_commands_of_every_step():
    names = [shlex.split(c)[1] for c, _ in commands()]
    for name in ("scale", "check", "static", "pots", "run", "rescale"):
        assert name in names


def test_every_command_prints_what_the_tutorial_says(tmp_path, monkeypatch, cli):
    shutil.copytree(ROOT / "patches", tmp_path / "patches")
    monkeypatch.chdir(tmp_path)
    for command, shown in commands():
        argv = shlex.split(command)
        assert argv[0] == "eai680"
        rc, out, err = cli(*argv[1:])
        assert rc == 0, (command, err)
        printed = (out + err).splitlines()
        at = 0
        for want in shown:
            if want.strip() == "..." or not want.strip():
                continue
            hits = [i for i in range(at, len(printed)) if printed[i].startswith(want)]
            assert hits, f"{command!r} did not print (in order): {want!r}"
            at = hits[0] + 1


def test_quoted_equations_are_the_problem_files():
    problem = (ROOT / "patches" / "copying_system.problem").read_text(encoding="utf-8")
    for block in blocks("text"):
        for line in block.splitlines():
            assert line in problem, line
