"""eai680 scale / eai680 rescale: scale a problem file into a patch; rescale a patch.

scale exit codes: 0 derivation printed (and the patch written with --out); 1 a pot
cannot be set (above 1 even into a gain-10 input: the patch is not written); 2 bad
input (a problem-file error, file:line:col, or an operation the elements cannot
mechanize).
rescale exit codes: 0 nothing overloads with the proposed (or written) maxima; 1 an
overload remains; 2 bad input.
"""
from __future__ import annotations

import sys

from ..emulator.files import atomic_write
from ..errors import UsageError
from ..scaling import rescale as rs
from ..scaling.scale import scale_file
from .common import EXIT_FINDINGS, EXIT_OK


def add_parsers(sub):
    s = sub.add_parser("scale", help="scale a problem file: the derivation, step by step, "
                                     "and (--out) the patch")
    s.add_argument("problem")
    s.add_argument("--case", help="show the derivation with this case's numbers (default: "
                                  "the problem's default_case, else its first case)")
    s.add_argument("--out", metavar="PATCH", help="write the scaled patch here")
    s.add_argument("--format", choices=("text", "md"), default="text")
    s.set_defaults(func=cmd_scale)
    r = sub.add_parser("rescale", help="run a case and propose new maxima for the scales that "
                                       "overloaded or sit low; --write applies them")
    r.add_argument("patch")
    r.add_argument("--case", help="named case (default: the patch's default_case)")
    r.add_argument("--headroom", type=float, default=rs.DEFAULT_HEADROOM,
                   help="new maximum = peak / headroom, rounded up (default 0.8)")
    r.add_argument("--write", action="store_true",
                   help="apply the new maxima in place (as eai680 set does) and run again")
    r.set_defaults(func=cmd_rescale)


def cmd_scale(args) -> int:
    sc = scale_file(args.problem)
    sys.stdout.write(sc.derivation(args.case, args.format))
    bad = sc.impossible
    if bad:
        for pot in bad:
            print(f"{args.problem}: pot {pot.id} = {pot.formula()} reaches {pot.top:.4g} > 1 "
                  "even into a gain-10 input; rescale as suggested above", file=sys.stderr)
        if args.out:
            print(f"not written: {args.out} (a pot could not be set)", file=sys.stderr)
        return EXIT_FINDINGS
    if args.out:
        atomic_write(args.out, sc.patch)
        print(f"wrote {args.out}: {sum(1 for ln in sc.emitted.lines if ln.id)} elements, "
              f"{len(sc.problem.cases)} cases")
    return EXIT_OK


def cmd_rescale(args) -> int:
    if not 0 < args.headroom <= 1:
        raise UsageError(f"--headroom {args.headroom:g}: expected a number in (0, 1]")
    res = rs.propose(args.patch, args.case, args.headroom)
    case = res.case or "(none)"
    print(f"Rescale: {args.patch}, case {case}, headroom {args.headroom:g}")
    if res.overloads_before:
        for o in res.overloads_before:
            print(f"  overloaded: {o.element} {o.label or '(unlabelled)'} peak {o.peak_MU:.4g} MU")
    else:
        print("  nothing overloaded")
    if not res.proposals:
        print("no scale to change")
    for p in res.proposals:
        print(f"  {p.scale}: {p.old:g} -> {p.new:g}   ({', '.join(p.variables)}: peak "
              f"{p.unit_peak:.4g}, {p.old_mu:.3f} MU -> {p.new_mu:.3f} MU; {p.why})")
    for p, why in res.dropped:
        print(f"  kept {p.scale} = {p.old:g} ({', '.join(p.variables)} {p.why}): {why}")
    for el, label in res.untouchable:
        print(f"  {el} {label} still overloads: no free scale parameter of its own removes it")
    if res.pots:
        print("pot settings that change:")
        for pid, old, new, scaled in res.pots:
            print(f"  {pid}: {old} -> {new}   ({scaled})")
    if res.lines:
        print("new scaled equations:")
        for line in res.lines:
            print(f"  {line}")
    if args.write and res.proposals:
        changes = rs.write(res)
        for ch in changes:
            print(f"{args.patch}:{ch}")
        print(f"wrote {len(changes)} value{'s' if len(changes) != 1 else ''} in {args.patch}; "
              "ran the case again")
    elif res.proposals:
        print("(checked by a run with the new maxima; --write applies them)")
    if res.proposals:
        left = res.overloads_after
        print(f"after: {len(left)} overload{'s' if len(left) != 1 else ''}"
              + (": " + ", ".join(f"{o.element} {o.label}" for o in left) if left else ""))
        if res.agreement is not None:
            print(f"agreement with the original run in problem units: {res.agreement:.2g} of "
                  f"full scale (worst: {res.worst_name})")
    return EXIT_FINDINGS if res.overloads_after else EXIT_OK
