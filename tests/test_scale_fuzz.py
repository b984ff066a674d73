"""Corrupted problem files: the scaler reports (PatchErrors, UsageError) and never crashes.

Each example deletes, duplicates or garbles lines of a shipped problem, or splices a
junk fragment into one; scaling it must either succeed or raise one of the emulator's
error types with a file:line:col diagnostic.
"""
from __future__ import annotations

from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from eai680.errors import PatchErrors, UsageError
from eai680.scaling.scale import scale_file

ROOT = Path(__file__).resolve().parent.parent
SOURCES = [(ROOT / "patches" / n).read_text(encoding="utf-8").splitlines()
           for n in ("van_der_pol.problem", "relaxation_oscillator.problem",
                     "draining_tank.problem", "dilution.problem")]
JUNK = st.sampled_from(["", "=", "[", "]", "max=", "unit=", "sign=-", "x*y", "sqrt(", "/0",
                        "1e999", "__import__('os')", "d(x)/dt", "[case a]", "init=-1",
                        "max=0", "sgn(v)", "abs(", "**5", "scale=s_q", "t", ")", "#"])


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(src=st.sampled_from(range(len(SOURCES))), data=st.data())
def test_corrupted_problems_never_crash(tmp_path, src, data):
    lines = list(SOURCES[src])
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(lines) - 1))
        op = data.draw(st.sampled_from(["delete", "duplicate", "splice"]))
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        else:
            at = data.draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:at] + data.draw(JUNK) + lines[i][at:]
    p = tmp_path / "f.problem"
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    try:
        scale_file(str(p))
    except PatchErrors as exc:
        assert exc.errors and all(d.line >= 1 and d.col >= 1 for d in exc.errors)
    except UsageError:
        pass
