"""The discrete step is the continuous design, sampled: exact identities
between the step's expressions and the design's."""

import math

import sympy as sp

from wmrslip.design import model
from wmrslip.design.algebra import is_zero
from wmrslip.design.control import derive, paper_design
from wmrslip.program.evaluate import compiled_step
from wmrslip.program.step import ON_TIME_FIX, STATUS, Variant, build_step

STEP = build_step(Variant("derived"))
# Each assignment as written (in earlier assignment symbols), and inlined for
# the first few (small) ones.
RAW = {sym.name: expr for sym, expr in STEP.assignments}
SYM = {sym.name: sym for sym, _ in STEP.assignments}
# (with a fix every sample on time, read as it is, and no fix gate: the
# position read is the measured one), up to the errors (8)
ENV = {**ON_TIME_FIX, "fix_gate": 0, "fix_weight": 1}
for _sym, _expr in STEP.assignments:
    ENV[_sym.name] = _expr.xreplace({s: ENV[s.name] for s in _expr.free_symbols if s.name in ENV})
    if _sym.name == "cos_e3":
        break
S = {s.name: s for s in (*STEP.inputs, *STEP.state, *STEP.params)}


def test_wheel_map_realises_the_command_when_estimates_are_exact():
    # (15) then (4) with a_k = ahat_k gives back the commanded (v, omega).
    wl, wr = RAW["omega_L_cmd"], RAW["omega_R_cmd"]
    body = model.body_velocity_a(wl, wr, S["a_hat_L"], S["a_hat_R"])
    body = body.subs({sp.Symbol("b", positive=True): S["b"], sp.Symbol("r", positive=True): S["r"]})
    assert is_zero(body[0] - SYM["v_cmd"]) and is_zero(body[1] - SYM["omega_cmd"])


def test_step_errors_are_8_with_the_normalised_observer_state():
    th, thr = sp.symbols("th thr", real=True)
    sub = {S["alpha"]: sp.cos(th) - S["L"] * S["X"], S["beta"]: sp.sin(th) - S["L"] * S["Y"],
           S["cos_theta_ref"]: sp.cos(thr), S["sin_theta_ref"]: sp.sin(thr)}
    e1 = ENV["e1"].subs(sub)
    dx, dy = S["x_ref"] - S["X"], S["y_ref"] - S["Y"]
    assert is_zero(sp.simplify(e1) - (sp.cos(th) * dx + sp.sin(th) * dy))
    assert is_zero(sp.simplify(ENV["sin_e3"].subs(sub)) - sp.sin(thr - th))
    assert is_zero(sp.simplify(ENV["cos_e3"].subs(sub)) - sp.cos(thr - th))


def test_step_rate_is_the_derived_law():
    der = derive(paper_design())
    # a_hat_L_euler = a_hat_L + Ts * rate (Euler)
    rate = sp.expand((RAW["a_hat_L_euler"] - S["a_hat_L"]) / S["Ts"])
    law = der.laws[0].subs({sp.Symbol("v", real=True): SYM["v_applied"],
                            sp.Symbol("omega", real=True): SYM["omega_applied"],
                            sp.sin(sp.Symbol("e3", real=True)): SYM["sin_e3"]})
    names = {"rho_L": S["rho_L"], "b": S["b"], "k2": S["k2"]}
    law = law.xreplace({s: names.get(s.name, s) for s in law.free_symbols if s.name in names})
    assert is_zero(rate - law)


def _euler_rate(law):
    raw = {sym.name: expr for sym, expr in build_step(Variant(law)).assignments}
    return sp.expand((raw["a_hat_L_euler"] - S["a_hat_L"]) / S["Ts"]), raw


def test_one_law_per_build():
    """Each build holds its law only, with no run-time law selector."""
    fixed = dict(build_step(Variant("fixed")).next_state)
    assert fixed["a_hat_L"] == S["a_hat_L"] and fixed["a_hat_R"] == S["a_hat_R"]
    derived, _ = _euler_rate("derived")
    composite, raw = _euler_rate("composite")
    printed, _ = _euler_rate("paper_printed")
    # composite = derived + the prediction-error terms, which only it has
    # (the derived build does not even form the speed error)
    comp_sym = {sym.name: sym for sym, _ in build_step(Variant("composite")).assignments}
    assert "speed_prediction_error" not in SYM
    errors = {comp_sym["prediction_error"]: 0, comp_sym["speed_prediction_error"]: 0}
    for eps in errors:
        assert eps not in derived.free_symbols and eps in composite.free_symbols
    assert is_zero(composite.subs(errors) - derived)
    # the paper's (20) as printed is not the derived law (the verifier says why)
    assert not is_zero(printed - derived)
    for law in ("fixed", "derived", "composite", "paper_printed"):
        assert "law" not in {s.name for s in build_step(Variant(law)).params}


def _paper_point():
    p = dict(b=0.5, r=0.125, k1=2.0, k2=6.0, k3=3.0, rho_L=20.0, rho_R=20.0, gamma=0.5,
             gamma_v=0.0, L=1.2, a_min=1.0, a_max=5.0, wheel_limit=0.0, Ts=1e-3, epsilon=1e-6,
             fix_gate=0.0, fix_weight=1.0, omega_source=0)
    th = math.pi / 4
    st = dict(a_hat_L=1.0, a_hat_R=1.0, alpha=math.cos(th) + 1.2 * 2, beta=math.sin(th) + 1.2 * 2,
              X_prev=-2.0, Y_prev=-2.0, v_prev=0.0, omega_prev=0.0,
              cos_theta_hat_prev=math.cos(th), sin_theta_hat_prev=math.sin(th))
    inp = dict(X=-2.0, Y=-2.0, x_ref=0.0, y_ref=0.0, cos_theta_ref=math.cos(th),
               sin_theta_ref=math.sin(th), v_ref=0.5, omega_ref=0.0, omega_gyro=0.0,
               fix_valid=1.0, fix_age=0.0)
    return inp, st, p


def test_reference_step_at_the_paper_initial_condition():
    # Robot at (-2, -2) heading pi/4, reference at the origin heading pi/4:
    # e1 = 2 sqrt 2 along the heading, e2 = 0, e3 = 0, v = v_r + k1 e1.
    inp, st, p = _paper_point()
    status, out, nxt = compiled_step(Variant("derived")).run(inp, st, p)
    assert status == STATUS["OK"]
    assert math.isclose(out["e1"], 2 * math.sqrt(2), rel_tol=1e-14)
    assert abs(out["e2"]) < 1e-14 and abs(out["sin_e3"]) < 1e-14
    assert math.isclose(out["v"], 0.5 + 2 * 2 * math.sqrt(2), rel_tol=1e-14)
    assert math.isclose(out["omega_L"], out["v"] / 0.125, rel_tol=1e-14)


def test_reference_step_errors_leave_state_untouched():
    inp, st, p = _paper_point()
    derived = compiled_step(Variant("derived"))
    assert derived.run({**inp, "X": math.nan}, st, p)[0] == STATUS["ERR_INPUT"]
    assert derived.run(inp, {**st, "beta": math.inf}, p)[0] == STATUS["ERR_STATE"]
    assert derived.configure({**p, "k1": -1.0})[0] == 3  # WMR_PARAM_K1
    zero = {**st, "alpha": 1.2 * 2, "beta": 1.2 * 2}  # zhat = 0
    status, out, nxt = compiled_step(Variant("derived")).run(inp, zero, p)
    assert status == STATUS["ERR_OBSERVER"] and nxt == zero and out["omega_L"] == 0.0


def test_wheel_limit_scales_both_wheels_and_keeps_curvature():
    inp, st, p = _paper_point()
    inp = {**inp, "omega_ref": 0.5, "y_ref": 0.3}
    _, free, _ = compiled_step(Variant("derived")).run(inp, st, p)
    status, lim, _ = compiled_step(Variant("derived")).run(inp, st, {**p, "wheel_limit": 10.0})
    assert status & STATUS["FLAG_LIMITED"]
    assert math.isclose(max(abs(lim["omega_L"]), abs(lim["omega_R"])), 10.0, rel_tol=1e-14)
    assert math.isclose(lim["omega_L"] / lim["omega_R"], free["omega_L"] / free["omega_R"],
                        rel_tol=1e-13)
