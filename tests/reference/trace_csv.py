"""trace.csv as it has always been written, cell by cell: the format's definition.

The streaming writer (eai680/emulator/report.py) must give these bytes exactly; the
tests check it (tests/test_report.py) and the benchmark times the two side by side
(benchmarks/bench_peers.py).
"""
from __future__ import annotations

import csv
import io


def reference_trace_csv(run) -> str:
    """trace.csv of ``run`` (an eai680 Run): csv.writer, one f-string per number."""
    names = ["T", "t"] + run.labels + list(run.model.signals[1:])
    cols = ([run.T, run.t] + [run.trace(n) for n in run.labels]
            + [run.result.Y[:, s] for s in range(1, run.model.n_sig)])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for i in range(len(run.T)):
        w.writerow([f"{c[i] + 0.0:.10g}" for c in cols])
    return buf.getvalue()
