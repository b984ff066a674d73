"""eai680 set / eai680 diff: edit a patch file in place; compare two patches by meaning.

set exit codes: 0 written (or nothing to change); 2 refused, the file left byte-identical
(an unknown name, a bad value, or an edit that would make the patch invalid).
diff exit codes: 0 the same in meaning; 1 they differ; 2 bad input.
"""
from __future__ import annotations

import sys

from ..emulator import api
from ..errors import PatchErrors, merge_cases
from .common import EXIT_BAD_INPUT, EXIT_FINDINGS, EXIT_OK


def add_parsers(sub):
    s = sub.add_parser("set", help="change parameters, pot settings or machine settings in "
                                   "place (comments and layout kept)")
    s.add_argument("patch")
    s.add_argument("items", nargs="+", metavar="NAME=VALUE",
                   help="a parameter, pot id or machine setting and its new value")
    s.add_argument("--case", help="edit (or add) the assignment in this case instead")
    s.add_argument("--dry-run", action="store_true", help="check and show, write nothing")
    s.set_defaults(func=cmd_set)
    d = sub.add_parser("diff", help="the semantic difference of two patches")
    d.add_argument("a")
    d.add_argument("b")
    d.add_argument("--settings", action="store_true",
                   help="also list evaluated pot settings that differ, per common case")
    d.set_defaults(func=cmd_diff)


def cmd_set(args) -> int:
    items = api.parse_items(args.items)
    try:
        changes = api.set_values(args.patch, items, args.case, args.dry_run)
    except PatchErrors as exc:
        for line in summarise(exc.errors):
            print(line, file=sys.stderr)
        print(f"refused: the edit would make {args.patch} invalid; file left unchanged",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    verb = "would change" if args.dry_run else "changed"
    for ch in changes:
        print(f"{args.patch}:{ch}")
    real = [c for c in changes if c.old != c.new]
    print(f"{verb} {len(real)} value{'s' if len(real) != 1 else ''} in {args.patch}")
    for ch in changes:
        if ch.kept_by:
            print(f"note: {ch.name} is set in case(s) {', '.join(ch.kept_by)}, which keep their "
                  "own value (use --case to edit one)")
    return EXIT_OK


def summarise(diags) -> list:
    """One line per distinct problem, with the cases it appears in merged."""
    return [str(d) for d in merge_cases(diags)]


def cmd_diff(args) -> int:
    pa, pb = api.load(args.a), api.load(args.b)
    lines = api.semantic_diff(pa, pb, "a", "b")
    if args.settings:
        lines += api.settings_diff(pa, pb)
    for line in lines:
        print(line)
    if not lines:
        print(f"{args.a} and {args.b}: the same in meaning")
        return EXIT_OK
    print(f"{len(lines)} difference{'s' if len(lines) != 1 else ''} (a = {args.a}, "
          f"b = {args.b})", file=sys.stderr)
    return EXIT_FINDINGS
