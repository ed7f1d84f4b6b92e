"""wmr_shift_origin: firmware can work in a local origin. The shift leaves
the heading estimate exactly unchanged (exact simplification), the C and
Python shifts agree, and in double a closed-loop run shifted mid-way
matches the unshifted run to 1e-12."""

import ctypes
import math

import numpy as np
import pytest
import sympy as sp

from wmrslip.codegen.ctypes_api import plant_structs, to_dict
from wmrslip.design.algebra import is_zero
from wmrslip.harness import clib
from wmrslip.program.evaluate import compiled_step
from wmrslip.program.step import OBSERVERS, SHIFT_ARGS, STATUS, Variant, build_step


@pytest.mark.parametrize("observer", list(OBSERVERS))
def test_shift_keeps_the_estimate_exactly(observer):
    step = build_step(Variant("composite", observer))
    S = {s.name: s for s in (*step.inputs, *step.state, *step.params)}
    dX, dY = SHIFT_ARGS
    before = OBSERVERS[observer].estimate(S)
    shifted = {**S, **{n: e for n, e in step.shift}, "X": S["X"] - dX, "Y": S["Y"] - dY}
    after = OBSERVERS[observer].estimate(shifted)
    assert all(is_zero(sp.expand(a - b)) for a, b in zip(after, before, strict=True))
    # the estimate's fields and the last position; v_prev, b_hat untouched
    moved = {"alpha", "beta", "X_prev", "Y_prev"}
    assert {n for n, _ in step.shift} == moved
    # the speed prediction error and the bias update see the same increments
    # after the shift (each assignment in terms of inputs, state and params,
    # but the observer's omega, the gyro's or the applied one, kept a symbol:
    # it reads the tracking errors, which the closed-loop test below shifts)
    # The fix gate's innovations (the read position less the prediction) do
    # not move with the origin, nor what they decide (kept symbols); the
    # position read after the gate moves with it, branch by branch of the
    # gate, and is then kept a symbol that moves.
    decided = {"innovation_sq", "fix_clip"}
    opaque = {"omega_observer", "X_gated", "Y_gated"} | decided
    full = {}
    for sym, e in step.assignments:
        full[sym] = sym if sym.name in opaque else e.xreplace(full)
    by_name = {sym.name: e for sym, e in full.items()}
    sym_of = {sym.name: sym for sym in full}
    move = {S[k]: v for k, v in shifted.items() if k in S}
    for name in ("X_innovation", "Y_innovation"):
        assert is_zero(sp.expand(by_name[name].xreplace(move) - by_name[name])), name
    assignments = dict(step.assignments)
    for name, d in (("X_gated", dX), ("Y_gated", dY)):
        e = assignments[sym_of[name]].xreplace(full)
        diff = sp.piecewise_fold(e.xreplace(move) - (e - d))
        branches = [x for x, _ in diff.args] if isinstance(diff, sp.Piecewise) else [diff]
        assert all(is_zero(sp.expand(x)) for x in branches), name
    move |= {sym_of["X_gated"]: sym_of["X_gated"] - dX, sym_of["Y_gated"]: sym_of["Y_gated"] - dY}
    for name in ["speed_prediction_error"] + (["b_hat_next"] if observer == "bias" else []):
        assert is_zero(by_name[name].xreplace(move) - by_name[name]), name


def _loop(lib, config, n, shift_at=None, d=(0.0, 0.0)):
    """Paper line (Section VI) closed loop through ctypes; returns the wheel
    speeds, estimates and the (absolute) plant trajectory per sample."""
    P = plant_structs()
    pp = P["params"](b=0.5, r=0.125, h=0.001)
    x = P["state"](X=-2.0, Y=-2.0, theta=math.pi / 4, distance=0.0)
    y = P["outputs"]()
    _, s = lib.init(config, -2.0, -2.0, 0.0)
    out = lib.Outputs()
    ox, oy = 0.0, 0.0  # the controller's origin
    c = math.cos(math.pi / 4)
    rows = []
    for k in range(n):
        if k == shift_at:
            assert lib.shift_origin(config, d[0], d[1], s) == STATUS["OK"]
            ox, oy = d
        t = k * 0.001
        inp = lib.Inputs(X=x.X - ox, Y=x.Y - oy, x_ref=0.5 * t * c - ox, y_ref=0.5 * t * c - oy,
                         cos_theta_ref=c, sin_theta_ref=c, v_ref=0.5, omega_ref=0.0,
                         omega_gyro=y.omega, fix_valid=1.0, fix_age=0.0)
        assert lib.step(config, inp, s, out) >= 0
        rows.append([out.omega_L, out.omega_R, out.a_hat_L, out.a_hat_R, out.cos_theta_hat,
                     out.sin_theta_hat, x.X, x.Y, x.theta])
        u = P["inputs"](omega_L=out.omega_L, omega_R=out.omega_R, a_L=1.5, a_R=2.0)
        lib.lib.wmr_plant_step(ctypes.byref(pp), ctypes.byref(u), ctypes.byref(x),
                               ctypes.byref(y))
    return np.array(rows)


@pytest.mark.parametrize("observer", list(OBSERVERS))
def test_closed_loop_shifted_mid_way_matches_to_1e_12(observer):
    lib = clib.load(Variant("composite", observer, "double"))
    p = lib.params_default()
    _, config = lib.configure(p)
    plain = _loop(lib, config, 20_000)
    shifted = _loop(lib, config, 20_000, shift_at=10_000, d=(3.7, -2.1))
    assert np.max(np.abs(plain - shifted)) <= 1e-12
    assert np.max(np.abs(plain[:10_000] - shifted[:10_000])) == 0.0


@pytest.mark.parametrize("observer", list(OBSERVERS))
def test_c_and_python_shift_agree_and_reject_non_finite(observer):
    lib = clib.load(Variant("composite", observer, "double"))
    _, config = lib.configure(lib.params_default())
    _, s = lib.init(config, 1000.0, -250.0, 0.4)
    ref = compiled_step(Variant("composite", observer))
    before = to_dict(s)
    assert lib.shift_origin(config, 999.5, -250.25, s) == 0
    status, expected = ref.shift_origin(to_dict(config), before, 999.5, -250.25)
    assert status == 0 and to_dict(s) == expected
    moved = bytes(s)
    assert lib.shift_origin(config, math.nan, 0.0, s) == STATUS["ERR_INPUT"]
    assert lib.shift_origin(config, 0.0, math.inf, s) == STATUS["ERR_INPUT"]
    assert bytes(s) == moved
    assert ref.shift_origin(to_dict(config), before, math.nan, 0.0)[0] == STATUS["ERR_INPUT"]
