"""The step with position fixes at their own rate, late (the step's step 0):
between fixes it reads the predicted position and never a held one; a new
fix is carried forward over its age to the sample; the prediction turns the
heading estimate with the yaw rate alone. On every build of the compiled
step (law x observer, double)."""

import math

import numpy as np
import pytest

from wmrslip.codegen.ctypes_api import to_dict
from wmrslip.harness import clib
from wmrslip.program.step import LAWS, OBSERVERS, Variant

BUILDS = [(law, obs) for obs in OBSERVERS for law in LAWS]


@pytest.fixture(scope="module", params=BUILDS, ids=[f"{a}-{b}" for a, b in BUILDS])
def lib(request):
    return clib.load(Variant(*request.param, "double"))


def _configured(lib, omega_source=1, **fields):
    """The default parameters with `omega_source` and the given fields
    (fix_gate, fix_weight), configured."""
    p = lib.params_default()
    p.omega_source = omega_source
    for name, value in fields.items():
        assert hasattr(type(p), name), name   # a field of wmr_params, not a new attribute
        setattr(p, name, value)
    status, c = lib.configure(p)
    assert status == 0
    return p, c


def _inputs(X, Y, t=0.0, valid=1.0, age=0.0, gyro=0.05):
    th = 0.3
    return {"X": X, "Y": Y, "x_ref": 0.4 + 0.5 * t * math.cos(th),
            "y_ref": 0.2 + 0.5 * t * math.sin(th), "cos_theta_ref": math.cos(th),
            "sin_theta_ref": math.sin(th), "v_ref": 0.5, "omega_ref": 0.0, "omega_gyro": gyro,
            "fix_valid": valid, "fix_age": age}


def _moving_state(lib, c, samples=40):
    """The state after `samples` on-time fixes of a robot moving along the
    commanded motion: the step predicts an increment != 0."""
    _, s = lib.init(c, 0.0, 0.0, 0.2)
    state, X, Y = to_dict(s), 0.0, 0.0
    Ts = lib.params_default().Ts
    for k in range(samples):
        status, out, state = lib.step_dicts(_inputs(X, Y, k * Ts), state, c)
        assert status >= 0
        X += Ts * out["v"] * math.cos(0.2 + 0.01 * k)
        Y += Ts * out["v"] * math.sin(0.2 + 0.01 * k)
    assert abs(state["v_prev"]) > 0
    return state, X, Y


def _increment(state, over):
    """The increment the step predicts over `over` seconds: v_prev times the
    heading estimate of the sample before."""
    arc = over * state["v_prev"]
    return arc * state["cos_theta_hat_prev"], arc * state["sin_theta_hat_prev"]


def test_a_held_position_is_not_read(lib):
    """Without a new fix, the position inputs change nothing, bit for bit:
    the held fix, another position, a far one."""
    p, c = _configured(lib)
    state, X, Y = _moving_state(lib, c)
    runs = [lib.step_dicts(_inputs(x, y, valid=0.0), state, c)
            for x, y in ((X, Y), (X - 0.37, Y + 1.2), (1e6, -1e6))]
    for other in runs[1:]:
        assert other == runs[0]
    # and a held fix is not a measurement: fed again and again, the
    # estimates follow the prediction, not the stale position
    assert runs[0][0] >= 0


def test_between_fixes_the_step_reads_its_prediction(lib):
    """A sample without a fix is the sample with an on-time fix exactly at
    the predicted position (the last position read plus the increment the
    commanded motion gives), bit for bit."""
    p, c = _configured(lib)
    state, X, Y = _moving_state(lib, c)
    none = lib.step_dicts(_inputs(X, Y, valid=0.0), state, c)
    dX, dY = _increment(state, p.Ts)
    at_prediction = lib.step_dicts(_inputs(state["X_prev"] + dX, state["Y_prev"] + dY), state, c)
    assert none == at_prediction
    # what the next sample predicts from: this sample's speed and heading estimate
    status, out, nxt = none
    assert (nxt["v_prev"], nxt["cos_theta_hat_prev"], nxt["sin_theta_hat_prev"]) == (
        out["v"], out["cos_theta_hat"], out["sin_theta_hat"])


def test_a_late_fix_is_applied_to_the_pose_it_describes(lib):
    """A fix of age d that is the pose d before the sample along the
    predicted motion gives what the on-time fix of the sample's pose gives;
    the same fix taken as on time does not."""
    p, c = _configured(lib)
    state, X, Y = _moving_state(lib, c)
    Ts = p.Ts
    dX, dY = _increment(state, Ts)
    now = (state["X_prev"] + dX, state["Y_prev"] + dY)
    on_time = lib.step_dicts(_inputs(*now), state, c)
    for age in (0.02, 0.05, 0.25):
        back = _increment(state, age)
        then = (now[0] - back[0], now[1] - back[1])
        late = lib.step_dicts(_inputs(*then, age=age), state, c)
        assert late[0] == on_time[0]
        for part in (1, 2):
            for name, value in on_time[part].items():
                assert math.isclose(late[part][name], value, rel_tol=1e-9, abs_tol=1e-12), name
        naive = lib.step_dicts(_inputs(*then), state, c)
        assert not math.isclose(naive[1]["e1"], on_time[1]["e1"], rel_tol=1e-6)


def test_a_fix_beyond_the_gate_moves_the_read_position_by_the_gate(lib):
    """An outlier of 1 m or 1 km, fix_gate = 0.1 m: the step reads the
    position 0.1 m from its prediction towards the fix, so an outlier of any
    size does what one just past the gate does, and the next prediction
    starts from it."""
    p, c = _configured(lib, fix_gate=0.1)
    state, X, Y = _moving_state(lib, c)
    dX, dY = _increment(state, p.Ts)
    pred = (state["X_prev"] + dX, state["Y_prev"] + dY)
    direction = (0.6, -0.8)
    at_gate = lib.step_dicts(_inputs(pred[0] + 0.1001 * direction[0],
                                     pred[1] + 0.1001 * direction[1]), state, c)
    for size in (1.0, 1e3):
        far = lib.step_dicts(_inputs(pred[0] + size * direction[0],
                                     pred[1] + size * direction[1]), state, c)
        assert far[0] == at_gate[0]
        for part in (1, 2):
            for name, value in at_gate[part].items():
                assert math.isclose(far[part][name], value, rel_tol=1e-12, abs_tol=1e-12), name
        moved = math.dist((far[2]["X_prev"], far[2]["Y_prev"]), pred)
        assert moved == pytest.approx(0.1, rel=1e-12)


def test_within_the_gate_a_fix_is_read_as_it_is(lib):
    """A fix 0.05 m from the prediction, gate 0.1 m, and gate 0 (none) with
    an outlier of 1 m: the step is the ungated step, bit for bit."""
    _, plain = _configured(lib)
    p, c = _configured(lib, fix_gate=0.1)
    state, X, Y = _moving_state(lib, plain)
    dX, dY = _increment(state, p.Ts)
    near = _inputs(state["X_prev"] + dX + 0.03, state["Y_prev"] + dY - 0.04)
    assert lib.step_dicts(near, state, c) == lib.step_dicts(near, state, plain)
    p0, c0 = _configured(lib, fix_gate=0.0)
    far = _inputs(X + 1.0, Y)
    assert lib.step_dicts(far, state, c0) == lib.step_dicts(far, state, plain)
    # without a fix the innovation is 0: nothing is gated
    assert (lib.step_dicts(_inputs(X + 1.0, Y, valid=0.0), state, c)
            == lib.step_dicts(_inputs(X + 1.0, Y, valid=0.0), state, plain))


def test_a_negative_gate_is_refused(lib):
    """fix_gate < 0 or not a number: wmr_configure names it (WMR_PARAM_FIX_GATE,
    its 1-based place in wmr_params)."""
    index = 1 + [f for f, _ in lib.Params._fields_].index("fix_gate")
    for bad in (-0.1, math.nan):
        p = lib.params_default()
        p.fix_gate = bad
        status, _ = lib.configure(p)
        assert status == index


@pytest.mark.parametrize("weight", [0.25, 0.6])
def test_a_weighted_fix_is_read_that_share_of_the_way_from_the_prediction(lib, weight):
    """fix_weight w: a fix d from the prediction is read as the on-time fix
    at prediction + w d (to rounding), so the next prediction starts from
    there; a late fix is carried as with w = 1; without a fix, w changes
    nothing, bit for bit."""
    _, plain = _configured(lib)
    p, c = _configured(lib, fix_weight=weight)
    state, X, Y = _moving_state(lib, plain)
    dX, dY = _increment(state, p.Ts)
    pred = (state["X_prev"] + dX, state["Y_prev"] + dY)
    off = (0.03, -0.05)
    fix = (pred[0] + off[0], pred[1] + off[1])
    there = (pred[0] + weight * off[0], pred[1] + weight * off[1])
    for age in (0.0, 0.05):
        back = _increment(state, age)
        status, out, nxt = lib.step_dicts(_inputs(fix[0] - back[0], fix[1] - back[1], age=age),
                                          state, c)
        as_there = lib.step_dicts(_inputs(*there), state, plain)
        assert status == as_there[0]
        for name, value in as_there[1].items():
            assert math.isclose(out[name], value, rel_tol=1e-9, abs_tol=1e-12), name
        assert math.dist((nxt["X_prev"], nxt["Y_prev"]), there) < 1e-12
        # and not the fix itself
        assert math.dist((nxt["X_prev"], nxt["Y_prev"]), fix) > 0.5 * (1 - weight) * 0.05
    none = _inputs(X + 1.0, Y, valid=0.0)
    assert lib.step_dicts(none, state, c) == lib.step_dicts(none, state, plain)


def test_the_gate_bounds_the_weighted_move(lib):
    """fix_weight 0.5, gate 0.1 m: a fix 0.15 m away moves the read
    position 0.075 m (within the gate, not clipped), a fix 1 m away 0.1 m."""
    p, c = _configured(lib, fix_weight=0.5, fix_gate=0.1)
    state, X, Y = _moving_state(lib, c)
    dX, dY = _increment(state, p.Ts)
    pred = (state["X_prev"] + dX, state["Y_prev"] + dY)
    for size, moved in ((0.15, 0.075), (1.0, 0.1)):
        _, _, nxt = lib.step_dicts(_inputs(pred[0] + 0.6 * size, pred[1] - 0.8 * size), state, c)
        assert math.dist((nxt["X_prev"], nxt["Y_prev"]), pred) == pytest.approx(moved, rel=1e-9)


def test_a_weight_outside_0_1_is_refused(lib):
    """fix_weight <= 0, > 1 or not a number: wmr_configure names it
    (WMR_PARAM_FIX_WEIGHT, its 1-based place in wmr_params)."""
    index = 1 + [f for f, _ in lib.Params._fields_].index("fix_weight")
    for bad in (0.0, -0.5, 1.0001, math.nan):
        p = lib.params_default()
        p.fix_weight = bad
        status, _ = lib.configure(p)
        assert status == index


def test_a_negative_age_is_an_input_error(lib):
    """A fix from the future is refused (WMR_ERR_INPUT), the state kept."""
    p, c = _configured(lib)
    state, X, Y = _moving_state(lib, c)
    for age in (-1e-9, -0.5):
        status, out, nxt = lib.step_dicts(_inputs(X, Y, age=age), state, c)
        assert status == -2 and nxt == state and out["omega_L"] == 0.0
    assert lib.step_dicts(_inputs(X, Y, age=0.0), state, c)[0] >= 0


def test_the_prediction_turns_the_heading_with_the_yaw_rate_alone(lib):
    """(23) fed the prediction: zhat' = (I + Ts omega J) zhat + L Ts v
    (zhat/|zhat| - zhat), a turn by the observer's yaw rate plus a radial
    pull towards |zhat| = 1, so the heading estimate turns by
    atan2(Ts omega, 1 + L Ts v (1/|zhat| - 1)) (atan(Ts omega) at |zhat| = 1):
    no heading information comes from a prediction."""
    p, c = _configured(lib)
    state, X, Y = _moving_state(lib, c)
    state = {**state, "alpha": 1.3 * state["alpha"], "beta": 1.3 * state["beta"]}
    status, out, nxt = lib.step_dicts(_inputs(X, Y, valid=0.0), state, c)
    status2, out2, _ = lib.step_dicts(_inputs(X, Y, valid=0.0), nxt, c)
    assert status >= 0 and status2 >= 0
    dX, dY = _increment(state, p.Ts)
    z = math.hypot(state["alpha"] + p.L * (state["X_prev"] + dX),
                   state["beta"] + p.L * (state["Y_prev"] + dY))
    assert abs(z - 1) > 0.05
    w_obs = 0.05 - state.get("b_hat", 0.0)  # the gyro's (omega_source = 1), bias-corrected
    turned = math.atan2(out2["sin_theta_hat"], out2["cos_theta_hat"]) - math.atan2(
        out["sin_theta_hat"], out["cos_theta_hat"])
    expected = math.atan2(p.Ts * w_obs, 1 + p.L * p.Ts * out["v"] * (1 / z - 1))
    assert math.isclose(turned, expected, rel_tol=1e-9)
    assert not math.isclose(turned, math.atan(p.Ts * w_obs), rel_tol=1e-7)


def test_a_non_finite_position_is_refused_even_without_a_fix(lib):
    """Every input must be finite: a NaN position (or flag, or age) is an
    input error and leaves the state as it was."""
    p, c = _configured(lib)
    state, X, Y = _moving_state(lib, c)
    for bad in ({"X": math.nan}, {"fix_valid": math.nan}, {"fix_age": math.inf}):
        status, out, nxt = lib.step_dicts({**_inputs(X, Y, valid=0.0), **bad}, state, c)
        assert status == -2, bad
        assert nxt == state and out["omega_L"] == 0.0


def test_fixes_at_10_hz_track_like_fixes_every_sample():
    """The tuned line with noise-free fixes at 10 Hz, 50 ms late (the batch
    engine, which feeds fix_valid and fix_age): it tracks, and its slip
    estimates are within 2 % of the truth in the last second before each
    slip switch (Section VI-A's schedule), as with a fix every sample."""
    from wmrslip import paths
    from wmrslip.config.scenario import load_scenario
    from wmrslip.harness.sim import run_c

    sc = load_scenario(paths.SCENARIOS / "paper_line_tuned.toml")
    for res in (run_c(sc, "double"), run_c(sc.with_sensors(fix_rate=10.0, fix_latency=0.05),
                                            "double")):
        assert res.stop_reason == 0
        n = res.stop_index
        t = np.arange(n) * sc.gains.Ts
        err = np.hypot(res.col("X") - res.ref["x_ref"][:n], res.col("Y") - res.ref["y_ref"][:n])
        assert err[t > 20.0].max() < 0.05
        for end in (30.0, 40.0, 60.0, 70.0, 100.0):
            window = (t > end - 1.0) & (t < end)
            for side in "LR":
                a = res.col(f"a_{side}")[window]
                assert np.abs(res.col(f"a_hat_{side}")[window] - a).max() < 0.02 * a.max()
    assert np.count_nonzero(res.col("fix_valid")) < n / 50  # 10 Hz at Ts = 1 ms
