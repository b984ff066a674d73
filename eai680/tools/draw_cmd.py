"""eai680 draw: the circuit diagram of a patch as SVG (or PNG with the 'draw' extra)."""
from __future__ import annotations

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
                   help="a folder written by 'eai680 run': mark overloads, write peaks")
    p.add_argument("--out", required=True, metavar="FILE.svg|FILE.png")
    p.set_defaults(func=cmd_draw)


def cmd_draw(args) -> int:
    patch = load(args.patch)
    run = read_run_dir(args.run) if args.run else None
    lay, svg = diagram.diagram(patch, args.case, overrides(args.set, words=CLI_WORDS), run)
    diagram.write(svg, args.out)
    print(f"wrote {args.out} ({len(patch.elements)} elements, {len(lay.routes)} wires)")
    return EXIT_OK
