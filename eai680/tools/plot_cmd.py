"""eai680 plot: the strip chart of a run folder (the optional 'plot' extra draws it)."""
from __future__ import annotations

from ..drawing import chart
from ..drawing.rundir import read_run_dir
from .common import EXIT_OK


def add_parsers(sub):
    p = sub.add_parser("plot", help="strip chart of a folder written by 'eai680 run'")
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.add_argument("--vars", metavar="NAME,...",
                   help="variables to plot, comma separated (default: every labelled one)")
    p.add_argument("--out", required=True, metavar="FILE.png|FILE.svg")
    p.set_defaults(func=cmd_plot)


def cmd_plot(args) -> int:
    names = [n.strip() for n in args.vars.split(",")] if args.vars else None
    if names is not None and not all(names):
        from ..errors import UsageError
        raise UsageError(f"--vars {args.vars}: an empty name (a stray comma?)")
    rd = read_run_dir(args.run_dir)
    t, chans = chart.from_dir(rd, names)
    chart.plot(t, chans, args.out, title=args.run_dir)
    print(f"wrote {args.out} ({len(chans)} channels)")
    return EXIT_OK
