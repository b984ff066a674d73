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


def test_a_compiled_model_refuses_case_set_and_until():
    """run(model, set=...) silently ignored all three: a sweep gave one answer."""
    model = eai680.compile_patch(PATCH, case="appendix-c")
    for kw in ({"set": {"P_s": 1000}}, {"until": 0.1}, {"case": "B-extension"}):
        with pytest.raises(eai680.UsageError, match="compiled model is fixed to one case"):
            eai680.run(model, **kw)


def test_a_sweep_through_the_patch_gives_different_answers():
    patch = eai680.load("patches/first_order_decay.patch")
    ends = [eai680.run(patch, set={"V0": v}, until=0.01).trace("v")[-1] for v in (40, 80)]
    # v(t) = V0 exp(-t/tau), tau = 0.02 s: exact to the solver's tolerance (1e-8 of 100 V)
    np.testing.assert_allclose(ends, [40 * np.exp(-0.5), 80 * np.exp(-0.5)], atol=1e-5)


def test_set_as_one_string_is_one_item():
    """set="V0=40" was iterated character by character."""
    r = eai680.run("patches/first_order_decay.patch", set="V0=40", until=0.01)
    assert r.model.values.params["V0"] == 40


def test_key_errors_name_the_choices():
    r = eai680.run("patches/first_order_decay.patch", until=0.01)
    with pytest.raises(KeyError) as exc:
        r.mu("A099")
    assert "no element 'A099' with an analog output (elements: P002, A001, P001)" in str(exc.value)
    with pytest.raises(KeyError) as exc:
        r.peak("v")
    assert "'v' is the label of A001: use A001, or trace('v')" in str(exc.value)
    with pytest.raises(KeyError, match=r"labels: v"):
        r.trace("x")


def test_public_api_has_docstrings():
    for name in eai680.__all__:
        assert getattr(eai680, name).__doc__, name
    for name in ("labels", "trace", "mu", "peak", "overloads", "events", "halted"):
        assert getattr(eai680.Run, name).__doc__, name


def test_check_lists_every_problem_of_every_configuration_once(tmp_path):
    p = tmp_path / "t.patch"
    p.write_text("[parameters]\nk1 = 0.5\n[case a]\nk1 = 0.2\n[case b]\nk1 = 0.3\n"
                 "[elements]\nP001 pot in=+1 k=2\nP002 pot in=+1 k=k1*4\n"
                 "A001 sum in=P001, P002 label=[y/1]\n")
    _, diags = eai680.check(str(p))
    assert [str(d) for d in diags] == [
        f"{p}:8:18: pot P001 setting 2 is outside 0..1: divide the grouping by 10 and use a "
        "gain-10 input",
        f"{p}:9:18: pot P002 setting 2 is outside 0..1: divide the grouping by 10 and use a "
        "gain-10 input",
        f"{p}:9:18: pot P002 setting 1.2 is outside 0..1 (case 'b'): divide the grouping by "
        "10 and use a gain-10 input"]
