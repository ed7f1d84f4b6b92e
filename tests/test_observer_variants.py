"""The observer-variant mechanism (design.step.OBSERVERS) end to end, with
a toy variant registered for the test: an extra state field and gain reach
the Step, the configuration, the generated C, the ctypes structs and the
Python evaluation, and C and Python agree. (The toy holds a constant gyro
bias estimate: it shows where a real bias-estimating variant plugs in.)"""

import math

import pytest
import sympy as sp

from wmrslip.codegen.ctypes_api import load_step_library, to_dict
from wmrslip.config.gains import Gains
from wmrslip.program import step as step_mod
from wmrslip.program.evaluate import compiled_step
from wmrslip.program.step import Variant


class ToyBias(step_mod.PlainObserver):
    name = "toy_bias"
    state = (*step_mod.PlainObserver.state, sp.Symbol("b_hat", real=True))
    real_params = (sp.Symbol("gamma_b", real=True),)

    def param_conditions(self, S):
        return ((S["gamma_b"], S["gamma_b"] >= 0),)

    def gyro(self, S):
        return S["omega_gyro"] - S["b_hat"]

    def update(self, P, S, z3h, z4h, v_app, w_obs):
        nxt = super().update(P, S, z3h, z4h, v_app, w_obs)
        return {**nxt, "b_hat": P.let("b_hat_next", S["b_hat"] * (1 - S["Ts"] * S["gamma_b"]))}

    def init(self, S, A):
        return {**super().init(S, A), "b_hat": sp.Integer(0)}


@pytest.fixture
def toy(monkeypatch):
    monkeypatch.setitem(step_mod.OBSERVERS, "toy_bias", ToyBias())
    # a variant's gains come from the gains file (here: added for the test)
    plain = Gains.step_params
    monkeypatch.setattr(Gains, "step_params",
                        lambda g, observer=None: {**plain(g, "plain"), "gamma_b": 0.25})
    yield "toy_bias"


def test_toy_variant_end_to_end(toy):
    st = step_mod.build_step(Variant("composite", toy))
    assert [s.name for s in st.state][-7:] == ["b_hat", "X_prev", "Y_prev", "v_prev",
                                                "omega_prev", "cos_theta_hat_prev",
                                                "sin_theta_hat_prev"]
    assert "gamma_b" in {s.name for s in st.params}
    lib = load_step_library(Variant("composite", toy, "double"))
    assert "b_hat" in dict(lib.State._fields_) and "gamma_b" in dict(lib.Params._fields_)
    p = lib.params_default()
    assert p.gamma_b == 0.25  # wmr_params_default holds the variant's gain too
    p.gamma_b = 0.5
    status, c = lib.configure(p)
    assert status == 0
    ref = compiled_step(Variant("composite", toy))
    rs, rc = ref.configure(to_dict(p))
    assert rs == 0 and rc == to_dict(c)
    _, s = lib.init(c, -2.0, -2.0, 0.2)
    s.b_hat = 0.03
    inputs = {"X": -2.0, "Y": -1.9, "x_ref": 0.1, "y_ref": 0.2, "cos_theta_ref": math.cos(0.7),
              "sin_theta_ref": math.sin(0.7), "v_ref": 0.5, "omega_ref": 0.1, "omega_gyro": 0.2,
              "fix_valid": 1.0, "fix_age": 0.0}
    status, out, nxt = lib.step_dicts(inputs, to_dict(s), c)
    ref_status, ref_out, ref_nxt = ref(inputs, to_dict(s), rc)
    assert status == ref_status >= 0
    # the corrected gyro reaches the composite law's prediction error
    assert out["prediction_error"] == pytest.approx(0.2 - 0.03, abs=1e-15)
    for k, v in ref_nxt.items():
        assert abs(nxt[k] - v) <= 1e-12 * max(1.0, abs(v)), k
    assert nxt["b_hat"] == pytest.approx(0.03 * (1 - 1e-3 * 0.5), rel=1e-15)
    # the new gain is validated by wmr_configure, naming it
    p.gamma_b = -1.0
    index = 1 + [s.name for s in st.params].index("gamma_b")
    assert lib.configure(p)[0] == index == ref.configure(to_dict(p))[0]
