"""eai680 static: the static check, integrators held at test values (or at IC, --at-ic).

Exit codes: 0 every stated equation agrees within --tol; 1 any disagrees (or cannot be
evaluated at the held values); 2 bad input (a bad patch, --ic, --tol, or an equation
whose variable the patch does not label or that names an unknown name).
"""
from __future__ import annotations

import sys

from ..emulator import static
from ..emulator.api import CLI_WORDS, compile_patch, load
from .common import EXIT_FINDINGS, EXIT_OK, add_case_arguments


def add_parsers(sub):
    p = sub.add_parser("static", help="static check: integrators held, every output and "
                                      "integrator input compared with the unscaled equations")
    p.add_argument("patch")
    add_case_arguments(p)
    p.add_argument("--ic", action="append", default=[], metavar="NAME=VALUE",
                   help="hold an integrator at this value instead of its test value: an "
                        "integrator id in MU (A035=0.25) or the label of one in problem "
                        "units (Ydot_c=1.2)")
    p.add_argument("--at-ic", action="store_true",
                   help="hold the integrators not named by --ic at their ICs instead of "
                        "the test values")
    p.add_argument("--tol", type=float, default=static.DEFAULT_TOL,
                   help=f"largest difference, MU of the variable's full scale (default "
                        f"{static.DEFAULT_TOL:g}: exact arithmetic; ~1e-3 for console readings)")
    p.add_argument("--equations", metavar="FILE",
                   help="take the unscaled equations from FILE's [equations] section (patch "
                        "syntax, e.g. a problem file) instead of the patch's")
    p.add_argument("--format", choices=("text", "csv"), default="text")
    p.set_defaults(func=cmd_static)


def cmd_static(args) -> int:
    patch = load(args.patch)
    model = compile_patch(patch, args.case, args.set, words=CLI_WORDS)
    eqs = load(args.equations).equations if args.equations else None
    res = static.static_check(model, static.parse_ic(args.ic), args.tol, eqs, args.at_ic)
    if args.format == "csv":
        sys.stdout.write(static.table(res, "csv"))
    else:
        held = ", ".join(f"{el.id}={v + 0.0:.6g}" for el, v in zip(model.integrators, res.x))
        print(f"Static check: {patch.path}, case {model.values.case or '(none)'}, "
              f"B_s = {model.time_scale:g}; integrators held {res.held} (MU): {held}")
        sys.stdout.write(static.table(res, "text"))
        for r in res.rows:
            if r.note:
                print(f"note: {r.element} {r.label}: {r.note}")
        for note in res.untested:
            print(f"note: {note}")
        if res.overloaded:
            print(f"note: static outputs past the overload level: {', '.join(res.overloaded)}")
        print(_summary(res))
    for r in res.failures:
        got = ("cannot be evaluated: " + r.note if r.expected is None else
               f"gives {r.expected:.10g} (difference {r.diff:.3g}, {r.diff_mu:.3g} MU)")
        print(f"{r.status}: {r.element} {r.label} = {r.problem:.10g} in the circuit; "
              f"{r.source} {got}", file=sys.stderr)
    return EXIT_FINDINGS if res.failures else EXIT_OK


def _summary(res) -> str:
    """One line: how many equations disagree, how many could not be evaluated, and the
    largest difference among those evaluated (named as such, never as the failures')."""
    if not res.equations:
        return ("no [equations] stated: outputs and integrator inputs computed, nothing "
                "to compare them with")
    line = (f"{len(res.differing)} of {len(res.equations)} equations disagree beyond "
            f"{res.tol:g} MU")
    if res.not_evaluated:
        line += f", {len(res.not_evaluated)} cannot be evaluated at the held values"
    w = res.worst
    if w is not None:
        among = "; largest difference" if not res.not_evaluated else \
            "; largest difference among those evaluated"
        line += f"{among} {w.diff_mu:.3g} MU at {w.element} {w.label}"
    return line
