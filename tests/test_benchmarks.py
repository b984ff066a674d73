"""Smoke test of benchmarks/bench_peers.py at tiny sizes: every section runs and the
accuracy figures it prints are sane. Not a timing test: no wall time is asserted."""
from __future__ import annotations

import os
import sys

import pytest

pytest.importorskip("scipy")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "benchmarks"))
import bench_peers  # noqa: E402


def test_bench_peers_quick_runs_every_section():
    table = bench_peers.collect(["--quick", "--no-block-sims"])
    rows = {r[1]: r for r in table.rows}
    sections = {r[0] for r in table.rows} - {"setup"}   # (setup: the compiled path loaded)
    assert sections == {"appendix-c", "trace.csv", "sweep", "oscillators", "no load", "memory",
                        "targets"}
    assert rows["trace.csv of 101 rows x 81 columns, streamed writer"][5].endswith("identical")
    # the emulator at its default tolerance is within 1e-7 of P_L's range of the
    # tight reference (docs/ACCURACY.md: 1e-7 of full scale on every case)
    assert float(rows[f"emulator rtol 1e-08{bench_peers.PATH_NOTE}"][4]) < 1e-7
    if bench_peers.PATH_NOTE:    # the numpy path beside the compiled one, as accurate
        assert float(rows["emulator rtol 1e-08, numpy path"][4]) < 1e-7
    for method in bench_peers.SCIPY_METHODS:
        assert float(rows[f"scipy {method} rtol 1e-08"][4]) < 1e-5
        assert rows[f"  emulator rtol 1e-08 / {method}, matched accuracy"][5]
    # the oscillators against their exact solution, at rtol 1e-8 / atol 1e-10 MU
    assert float(rows["N=2 (13 signals) emulator run"][4]) < 1e-6
    assert float(rows["N=2 (13 signals) scipy RK45"][4]) < 1e-6
    # the sweep section at 2 x 2 variants: the sweep, one single run, the LSODA loop
    assert "x the single run" in rows["eai680.sweep, 4 variants, one batch"][5]
    assert "faster" in rows["loop of 4 scipy LSODA runs"][5]
    # the CLI run's peak memory is the child's own (tens of MB), not this process's
    what = "eai680 run copying_system.patch --until 1 --out DIR, EAI680_JIT=0 (numpy path)"
    assert 10 < float(rows[what][5].split()[2]) < 200
    # every target the sections measured is judged, met or not (bdsim and PathSim left out)
    targets = [r for r in table.rows if r[0] == "targets"]
    assert len(targets) == 8 and all(r[5].endswith((": met", ": NOT MET")) for r in targets)


def test_bench_peers_only_runs_the_sections_asked_for():
    table = bench_peers.collect(["--quick", "--only", "noload"])
    assert {r[0] for r in table.rows} - {"setup"} == {"no load", "targets"}
    with pytest.raises(SystemExit):
        bench_peers.collect(["--only", "sweep"])     # the sweep is set against single


def test_peer_circuit_is_the_emulators_circuit(patches_dir):
    """The element-for-element translation bdsim and PathSim run computes what the
    emulator computes, at states away from every switching surface (to rounding)."""
    import numpy as np

    import eai680
    import peer_circuits
    from eai680.emulator.circuit import Circuit

    model = eai680.compile_patch(str(patches_dir / "copying_system.patch"), case="appendix-c")
    circ = Circuit(model)
    rng = np.random.default_rng(7)
    for _ in range(5):
        x = rng.uniform(-0.5, 0.5, len(model.x0))
        circ.set_bits(circ.consistent_bits(x))
        y = circ.signals(x)[0]
        v = peer_circuits.evaluate(model, x)
        for sig, name in enumerate(model.signals):
            if name in v and sig:
                assert v[name] == pytest.approx(y[sig], rel=1e-12, abs=1e-12), name
