"""The Python API a notebook user reaches for, and the plain-data form of a patch."""
from __future__ import annotations

import json

import numpy as np
import pytest

import eai680

PATCH = "patches/copying_system.patch"


def test_parsed_patch_is_plain_json_ready_data():
    d = eai680.load(PATCH).to_dict()
    again = json.loads(json.dumps(d))
    assert again == d
    el = {e["id"]: e for e in d["elements"]}
    assert el["A012"]["kind"] == "sum"
    assert el["A012"]["fields"]["fb"]["src"] == "P012"
    assert [c["src"] for c in el["A020"]["fields"]["in"]] == ["P021", "P022", "P023"]
    assert [c["gain"] for c in el["A020"]["fields"]["in"]] == [10.0, 1.0, 10.0]
    assert el["P021"]["fields"]["k"]["expr"] == "s_PL*A/(10*m*B_s*s_Yd)"
    assert "B-extension" in d["cases"]


def test_run_gives_numpy_traces_in_problem_units_and_mu():
    r = eai680.run(PATCH, case="B-retraction", set={"P_s": 1000}, until=0.2)
    assert isinstance(r.t, np.ndarray) and r.t[-1] == pytest.approx(0.2)
    assert np.allclose(r.T, 100 * r.t)
    # X_c in inches unscaled from [-X_c/.6] on A066: a retraction at 1.5 in/s
    np.testing.assert_allclose(r.trace("X_c"), -1.5 * r.t, atol=1e-12)
    np.testing.assert_allclose(r.mu("A066"), -r.trace("X_c") / 0.6, atol=1e-12)
    assert r.model.values.params["P_s"] == 1000
    assert {"X_c", "Y_c", "Ydot_c", "P_L", "e", "Q_L", "Q_h", "F_dyn", "CTN"} <= set(r.labels)
    with pytest.raises(KeyError):
        r.trace("nope")


def test_compile_once_and_run_the_model():
    model = eai680.compile_patch(PATCH, case="appendix-c")
    a, b = eai680.run(model), eai680.run(model)
    np.testing.assert_array_equal(a.result.Y, b.result.Y)   # deterministic
    assert model.D.shape == (len(model.integrators), model.n_sig)
