"""eai680 draw: the circuit diagram of a patch as SVG (or PNG with the 'draw' extra)."""
from __future__ import annotations

import sys

from ..drawing import diagram
from ..drawing.rundir import read_run_dir
from ..emulator.api import CLI_WORDS, load, overrides
from .common import EXIT_OK, add_case_arguments


def add_parsers(sub):
    p = sub.add_parser("draw", help="draw the circuit of a patch as an analog programmer "
                                    "would (SVG, or PNG with the 'draw' extra)")
    p.add_argument("patch")
    add_case_arguments(p)
    p.add_argument("--run", metavar="RUN_DIR",
                   help="a folder written by 'eai680 run': mark overloads, write peaks "
                        "(its case and --set, from its run.csv, unless given)")
    p.add_argument("--out", required=True, metavar="FILE.svg|FILE.png")
    p.set_defaults(func=cmd_draw)


def cmd_draw(args) -> int:
    patch = load(args.patch)
    run = read_run_dir(args.run) if args.run else None
    case, sets = args.case, args.set
    if run is not None and "case" in run.run:       # the folder says what it ran (run.csv)
        ran = run.run["case"] or None
        if case is None and not sets:
            case, sets = ran, run.sets
        elif case != ran or sets != run.sets:
            print(f"note: {args.run} was run with case {ran or '(none)'}"
                  + (f" and --set {' --set '.join(run.sets)}" if run.sets else "")
                  + "; the drawing shows what --case/--set say", file=sys.stderr)
    lay, svg = diagram.diagram(patch, case, overrides(sets, words=CLI_WORDS), run)
    diagram.write(svg, args.out)
    print(f"wrote {args.out} ({len(patch.elements)} elements, {len(lay.routes)} wires)")
    return EXIT_OK
