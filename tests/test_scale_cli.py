"""eai680 scale as a command: formats, the patch it writes, a pot it cannot set; the
input kinds."""
from __future__ import annotations

import numpy as np
import pytest

import eai680
from eai680.scaling.scale import scale_file


def test_markdown_derivation(cli, patches_dir):
    rc, out, _ = cli("scale", patches_dir / "draining_tank.problem", "--format", "md")
    assert rc == 0
    assert "## Computer variables" in out and "## Signs and inverters" in out
    assert out.count("```") % 2 == 0 and "```" in out
    assert "    [q_out/.6] = (k*sqrt(1.2)/0.6) [sqrt(h/1.2)]   summer" in out


def test_out_writes_a_patch_that_checks_and_runs(cli, tmp_path, patches_dir):
    out_path = tmp_path / "tank.patch"
    rc, out, err = cli("scale", patches_dir / "draining_tank.problem", "--out", out_path)
    assert rc == 0, err
    assert out.rstrip().endswith(f"wrote {out_path}: 8 elements, 0 cases")
    rc, out, err = cli("check", out_path)
    assert rc == 0 and "ok (8 elements" in out
    r = eai680.run(str(out_path))
    assert r.overloads == []
    assert abs(r.trace("h")[-1] - 1.0) < 0.01       # settling to (q_in/k)^2 = 1 m


def test_a_pot_that_cannot_be_set_is_reported_and_nothing_written(cli, tmp_path):
    p = tmp_path / "fast.problem"
    p.write_text("[machine]\ntime_scale = 1\n[parameters]\na = 500 unit=1/s\n"
                 "[variables]\nx unit=m max=1 init=0.5\n[equations]\nd(x)/dt = -a*x\n")
    out_path = tmp_path / "fast.patch"
    rc, out, err = cli("scale", p, "--out", out_path)
    assert rc == 1
    assert "P001 = a/(10*B_s) is 50 in case (none): above 1" in out
    assert "reaches 50 > 1 even into a gain-10 input" in err
    assert f"not written: {out_path}" in err and not out_path.exists()


def test_sign_of_a_multiplier_is_refused(cli, tmp_path):
    p = tmp_path / "m.problem"
    p.write_text("[variables]\nx unit=m max=1 init=0.5\nq unit=m2 max=1 sign=-\n"
                 "[equations]\nq = x*x\nd(x)/dt = -q\n")
    rc, _, err = cli("scale", p)
    assert rc == 2 and "m.problem:3:1: sign= of 'q': the output sign of a mul" in err


def _triangle(t, rate, amp):
    period = 2 * amp / rate
    ph = np.mod(t, period) * rate
    return np.where(ph <= amp, ph, 2 * amp - ph)


@pytest.mark.parametrize("kind, exact", [
    ("ramp rate=2 stop=0.5", lambda t: np.minimum(2 * t, 0.5)),
    ("ramp rate=-2 stop=0.5", lambda t: -np.minimum(2 * t, 0.5)),
    ("step size=0.5", lambda t: 0.5 + 0 * t),
    ("sawtooth rate=2 amplitude=0.5", lambda t: _triangle(t, 2, 0.5)),
])
def test_input_kinds_give_the_template_signals(tmp_path, kind, exact):
    """A lag driven by each input kind; the input's trace against its closed form (the
    ramp's end and the sawtooth's reversals are located events: exact to solver error)."""
    p = tmp_path / "lag.problem"
    p.write_text("[machine]\nuntil = 1.5\nsample = 0.001\n[parameters]\ntau = 0.1 unit=s\n"
                 f"[variables]\nX unit=m max=0.6\ny unit=m max=0.6\n[inputs]\nX {kind}\n"
                 "[equations]\nd(y)/dt = (X - y)/tau\n")
    sc = scale_file(str(p))
    out = tmp_path / "lag.patch"
    out.write_text(sc.patch)
    r = eai680.run(str(out))
    assert r.overloads == []
    assert np.max(np.abs(r.trace("X") - exact(r.t))) / 0.6 < 1e-6
