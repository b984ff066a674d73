"""The README and docs/ are true of the code: no link outside the repository, every
document named exists, every option of every command is in the README's table."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from eai680.tools.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_no_link_or_path_outside_the_repository(doc):
    """No relative link up out of the checkout and no absolute path of a development machine."""
    text = doc.read_text(encoding="utf-8")
    up, roots = "." + "./", ("work", "home")
    assert up not in text and not any(f"/{r}/" in text for r in roots)


def test_every_document_the_readme_names_exists():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    named = set(re.findall(r"`(docs/[A-Za-z_]+\.md)`", text))
    assert named and all((ROOT / n).is_file() for n in named), named


def _commands():
    ap = build_parser()
    sub = next(a for a in ap._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        yield name, [o for a in p._actions for o in a.option_strings
                     if o.startswith("--") and o != "--help"]


@pytest.mark.parametrize("command, flags", list(_commands()), ids=lambda x: str(x)[:20])
def test_readme_lists_every_flag_of_every_command(command, flags):
    rows = [ln for ln in (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
            if ln.startswith(f"| `eai680 {command} ")]
    assert len(rows) == 1, command
    synopsis = re.split(r"(?<!\\)\|", rows[0])[1]     # cells split at unescaped pipes
    missing = [f for f in flags if not re.search(re.escape(f) + r"(?![\w-])", synopsis)]
    assert not missing, f"README's eai680 {command} row lacks {missing}"
