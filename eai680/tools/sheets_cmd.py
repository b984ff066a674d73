"""eai680 pots: the pot assignment sheet, the amplifier sheet, and checking a prepared sheet.

Exit codes: 0 printed (or a sheet verified clean); 1 a pot the patch cannot set
(outside 0..1), or a prepared sheet with mismatches; 2 bad input (an unreadable patch
or sheet, a patch that does not compile for other reasons, an unknown case, a bad --set).
"""
from __future__ import annotations

import sys

from ..emulator import sheets
from ..emulator.api import CLI_WORDS, compile_patch, default_case, load, overrides as parse_set
from ..errors import RunFault, UsageError
from .common import EXIT_FINDINGS, EXIT_OK, add_case_arguments


def add_parsers(sub):
    p = sub.add_parser("pots", help="print the pot assignment sheet (or --amplifiers), or "
                                    "--verify a prepared sheet")
    p.add_argument("patch")
    add_case_arguments(p)
    p.add_argument("--format", choices=("text", "csv", "md"), default="text",
                   help="output format (default: text)")
    p.add_argument("--amplifiers", action="store_true",
                   help="print the amplifier sheet instead (runs the case for the maxima)")
    p.add_argument("--no-run", action="store_true",
                   help="with --amplifiers: skip the run (no expected maxima)")
    p.add_argument("--verify", metavar="SHEET.csv",
                   help="check a prepared sheet (CSV with pot and setting columns)")
    p.set_defaults(func=cmd_pots)


def cmd_pots(args) -> int:
    patch = load(args.patch)
    overrides = parse_set(args.set, words=CLI_WORDS)
    if args.verify and args.amplifiers:
        raise UsageError("--verify checks a pot sheet; it cannot be combined with --amplifiers")
    if args.verify:
        return _verify(patch, args, overrides)
    if args.amplifiers:
        return _amplifiers(patch, args, overrides)
    rows, values = sheets.pot_sheet(patch, args.case, overrides)
    text = sheets.format_table(sheets.POT_COLUMNS, [r.cells() for r in rows], args.format)
    if args.format == "text":
        print(f"Pot assignment sheet: {patch.path}, case {values.case or '(none)'}, "
              f"B_s = {values.machine['time_scale']:g} ({len(rows)} pots)")
    sys.stdout.write(text)
    bad = [r for r in rows if "impossible" in r.flags]
    for r in bad:
        print(f"{patch.path}:{r.line}: pot {r.id}: setting {r.value:.6g} is outside 0..1",
              file=sys.stderr)
    return EXIT_FINDINGS if bad else EXIT_OK


def _verify(patch, args, overrides) -> int:
    entries = sheets.read_sheet(args.verify)
    found = sheets.verify_sheet(patch, entries, args.case, overrides, args.verify)
    case = args.case or default_case(patch)
    if not found:
        print(f"{args.verify}: clean: {len(entries)} pot settings agree with {patch.path} "
              f"(case {case or '(none)'}) within {sheets.VERIFY_TOL:g}")
        return EXIT_OK
    for _, msg in found:
        print(msg)
    n = len(found)
    print(f"{n} mismatch{'es' if n != 1 else ''} between {args.verify} and {patch.path} "
          f"(case {case or '(none)'})", file=sys.stderr)
    return EXIT_FINDINGS


def _amplifiers(patch, args, overrides) -> int:
    from ..emulator.api import run

    model = compile_patch(patch, args.case, args.set, words=CLI_WORDS)
    r = None
    if not args.no_run:
        try:
            r = run(model)
        except RunFault as exc:
            print(f"run fault, no expected maxima: {exc}", file=sys.stderr)
    peaks = {el.id: r.peak(el.id) for el in model.elements.values()
             if el.kind.amplifier} if r is not None else None
    rows = sheets.amplifier_sheet(model, peaks)
    if args.format == "text":
        print(f"Amplifier sheet: {patch.path}, case {model.values.case or '(none)'}, "
              f"B_s = {model.time_scale:g} ({len(rows)} amplifiers; static values at IC; "
              f"expected maxima {'from a run' if r is not None else 'not run'})")
    sys.stdout.write(sheets.format_table(sheets.AMP_COLUMNS, [x.cells() for x in rows],
                                         args.format))
    return EXIT_OK

