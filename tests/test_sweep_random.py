"""Random small circuits: every variant of a sweep is its single run.

tests/test_sweep.py checks the batch against single runs on chosen patches; each defect
found there (the overload tolerance, a runaway, a sliding comparator) was a rule the
batch had its own copy of, or lacked. Here a seeded generator builds circuits from every
element kind (integrators with and without a feedback limiter, summers with limits,
pots, multipliers, absolute value, dead zone, function generator, comparator and
switch), some stable, some not, some driven into overload or onto a switching surface,
and sweeps one pot's parameter over three values. Each variant's status, fault element,
overloaded amplifiers, events and final label values must be its single run's. The
tolerance is the solver's (TOL_MU, as in test_sweep.py): a batching mistake moves a
value by far more.
"""
from __future__ import annotations

import random

import pytest

import eai680

TOL_MU = 1e-6
N_CIRCUITS = 80
SEED = 680


def random_patch(rng: random.Random) -> str:
    """A patch of 2 to 3 integrators fed through pots, summers and one nonlinear stage;
    parameter k0 is the pot the sweep varies."""
    lines = ["[machine]", f"until = {rng.choice([1.5, 2.5, 4])}", "sample = 0.05",
             "[parameters]", "k0 = 0.5", "[elements]"]
    n_int = rng.choice([2, 3])
    ints = [f"A{i + 1:03d}" for i in range(n_int)]
    pots = []

    def pot(src, k=None):
        pid = f"P{len(pots) + 1:03d}"
        pots.append(pid)
        lines.append(f"{pid} pot in={src} k={k if k is not None else round(rng.uniform(0.05, 0.95), 3)}")
        return pid

    # the summer that closes the loop, from the last integrator, through a varied pot
    p_loop = pot(ints[-1], "k0")
    inv = "A101"
    lines.append(f"{inv} sum in={p_loop}:{rng.choice([1, 10])}"
                 + (f" max={rng.choice([0.8, 1.2])} min=-{rng.choice([0.8, 1.2])}"
                    if rng.random() < 0.3 else "") + " label=[s/1]")
    # the nonlinear stage, on the first integrator
    stages = {"mul": ("M01", f"M01 mul x={ints[0]} y={ints[-1]}"),
              "abs": ("A102", f"A102 abs in={ints[0]}"),
              "dz": ("A102", f"A102 dz in={ints[0]} width=0.1"),
              "fn": ("F01", f"F01 fn in={ints[0]} points=-1:-0.5, 0:0, 0.5:0.8, 1:0.9"),
              "none": (ints[0], None)}
    kind = rng.choice(sorted(stages) + ["switch"])
    if kind == "switch":
        up, down = pot("+1"), pot("-1")
        lines.append(f"C01 cmp a={ints[0]}" + (" hyst=0.05" if rng.random() < 0.5 else ""))
        lines.append(f"S101 switch in={up} alt={down} ctl=C01")
        nl = "S101"
    else:
        nl, line = stages[kind]
        if line:
            lines.append(line)
    p_nl = pot(nl)
    # the chain of integrators: A001 from the loop and the nonlinear stage, each next
    # from the one before
    limit = f" max={rng.choice([0.7, 1.0])} min=-{rng.choice([0.7, 1.0])}" \
        if rng.random() < 0.3 else ""
    ic = pot("+1", round(rng.uniform(0.05, 0.6), 3))   # (inside any limiter's levels)
    lines.append(f"{ints[0]} int in={inv}, {p_nl} ic={ic}{limit} label=[x/1]")
    for a, b in zip(ints, ints[1:]):
        p = pot(a)
        lines.append(f"{b} int in={p}:{rng.choice([1, 10])} label=[{b.lower()}/1]")
    return "\n".join(lines) + "\n"


def _single(path, k0):
    try:
        return eai680.run(path, set={"k0": k0}), None
    except eai680.RunFault as exc:
        return None, exc


@pytest.mark.parametrize("n", range(N_CIRCUITS))
def test_every_variant_of_a_random_circuit_is_its_single_run(write_patch, n):
    rng = random.Random(SEED * 1000 + n)
    text = random_patch(rng)
    path = write_patch(text)
    values = [0.2, 0.5, 0.9]
    sw = eai680.sweep(path, vary={"k0": values})
    for v, k0 in enumerate(values):
        single, fault = _single(path, k0)
        run = sw.runs[v]
        where = f"circuit {n}, k0 = {k0}:\n{text}"
        if fault is not None:
            assert run.fault is not None, where
            assert (run.fault.element, str(run.fault)) == (fault.element, str(fault)), where
            continue
        assert run.fault is None, (str(run.fault), where)
        assert sw.status[v] == ("halted" if single.halted else "overload" if single.overloads
                                else "ok"), where
        # (overloads are listed by their first T: two within rounding may swap)
        first = {o.element: o.first_T for o in single.overloads}
        assert {o.element for o in run.overloads} == set(first), where
        for o in run.overloads:
            assert abs(o.first_T - first[o.element]) < 1e-6, (o.element, where)
        assert [e[1:] for e in run.events] == [e[1:] for e in single.events], where
        assert [c.element for c in run.chatter] == [c.element for c in single.result.chatter]
        for lab, sig, f in single.model.label_columns():
            got, want = sw.final(lab)[v], f * single.result.Y[-1, sig]
            # (an unstable circuit ends far past full scale: relative there)
            assert abs(got - want) <= TOL_MU * max(abs(f), abs(want)), (lab, got, want, where)
