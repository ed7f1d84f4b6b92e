"""Replay a recorded robot log through an estimator: the log's messages
turned into the multi-rate stream a firmware would receive, one function
`run_estimator(stream, config)` that runs the configured estimator on it,
the metrics of `replay_metrics` on every window, and the outputs (CSV
trace, JSON summary, Markdown report with figures, a ROS 2 bag).

The stream (`build_stream`): samples t_k = k Ts (s after the log's start);
at each, the latest odometry message and the latest IMU message at or
before t_k (each placed at its header stamp minus its configured delay,
zero-order held), the odometry's v, omega as the commanded rim speeds u_R,
u_L = v +- b omega / 2 over the period just ended (or, from a JointState
topic, r times each side's mean wheel-joint speed), and a position fix
flagged only on the first sample at or after its header stamp, with its age
t_k - (stamp - fix delay).

Estimators (`ESTIMATORS`): each is `make(stream, config) -> step`, `step`
called once per sample with the firmware's inputs and returning its outputs
(`drive`). The generated EKF (`ekf`) and the generated step run as an
estimator (`observer`: the reference held at its own estimate), and two
baselines, neither the paper's estimator: `odometry` (the wheel odometry
dead-reckoned, factors 1) and `gyro_odometry` (heading from the gyro minus
a constant bias, speed from the odometry, factors 1).
"""

import csv
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pymap3d

from wmrslip import paths
from wmrslip.codegen import ekf_lib
from wmrslip.codegen.ctypes_api import load_step_library
from wmrslip.config.base import ConfigError, check_output, dumps
from wmrslip.config.conditions import require_valid_gains
from wmrslip.config.replay import ESTIMATOR_KINDS, Replay, load_replay
from wmrslip.harness import replay_metrics as rm
from wmrslip.harness.logs import BagSeries, Log, check_bag_output, read_log, write_run_bag
from wmrslip.harness.plots import replay_figures
from wmrslip.harness.tables import fmt, markdown_table
from wmrslip.program import ekf_program as ep
from wmrslip.program.step import Variant

# The per-sample contract of an estimator (its step's arguments and
# results, in this order).
INPUTS = ("u_L", "u_R", "gyro", "X_fix", "Y_fix", "fix_valid", "fix_age")
OUTPUTS = ("X_hat", "Y_hat", "theta_hat", "a_hat_L", "a_hat_R", "b_hat")
TRACE_COLUMNS = ("t",) + OUTPUTS + INPUTS
MAX_SAMPLES = 20_000_000
# A message stamped at most this much after a sample counts as at it (stamps
# are integer nanoseconds, the grid k Ts is a float: exact ties must not
# depend on rounding).
TIME_EPS = 1e-6
NO_ORIENTATION = ("the IMU reports no orientation: there is no heading reference, so "
                  "the heading is not scored")
UNOBSERVABLE = ("the slip factors a_L, a_R of (14) are unobservable without position "
                "fixes, and the log has none: the gyro sees one combination of them (the yaw "
                "rate of (4)), nothing sees the speed; only the heading from the gyro and "
                "from the odometry is estimated and scored")


@dataclass
class Stream:
    """The estimator's inputs on its sample grid, and the reference series
    the metrics use (not inputs)."""
    Ts: float
    b: float  # the track width of (4), the estimators' kinematics
    odometry_b: float  # the odometry's own: u_R - u_L = odometry_b x its omega
    r: float
    t: np.ndarray
    u_L: np.ndarray
    u_R: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    gyro: np.ndarray
    fix_valid: np.ndarray
    X_fix: np.ndarray
    Y_fix: np.ndarray
    fix_age: np.ndarray
    ref: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)

    @property
    def has_fixes(self) -> bool:
        return bool(self.fix_valid.any())

    def inputs(self, k: int) -> tuple:
        """Sample k's inputs, in the order of INPUTS."""
        return (self.u_L[k], self.u_R[k], self.gyro[k], self.X_fix[k], self.Y_fix[k],
                bool(self.fix_valid[k]), self.fix_age[k])


# -- the IMU's yaw rate and yaw --------------------------------------------------

def _rotation_row3(qx, qy, qz, qw):
    """The third row of the rotation matrix of unit quaternions (world-z of each axis)."""
    return (2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy))


def yaw_rate(imu: dict, how: str, mounting_rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    """"orientation": the world-z component of the angular velocity rotated
    by the message's orientation; "mounting": the robot-z component of it
    rotated by the mounting (roll, pitch, yaw in degrees, R = Rz Ry Rx)."""
    w = (imu["wx"], imu["wy"], imu["wz"])
    if how == "orientation":
        r = _rotation_row3(imu["qx"], imu["qy"], imu["qz"], imu["qw"])
    else:
        roll, pitch, _ = np.radians(mounting_rpy)
        r = (-math.sin(pitch), math.cos(pitch) * math.sin(roll),
             math.cos(pitch) * math.cos(roll))
    return r[0] * w[0] + r[1] * w[1] + r[2] * w[2]


def orientation_yaw(imu: dict) -> np.ndarray:
    """The yaw of the orientation: the heading of the IMU's x axis in the
    world's horizontal plane (the Z-Y-X yaw)."""
    qx, qy, qz, qw = imu["qx"], imu["qy"], imu["qz"], imu["qw"]
    return np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


def enu(fix: dict, origin) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Fixes as east, north (m) of the local ENU frame at `origin` ("first":
    the first fix) through pymap3d.geodetic2enu (WGS 84)."""
    o = [float(fix["lat"][0]), float(fix["lon"][0]), float(fix["alt"][0])] \
        if origin == "first" else [float(x) for x in origin]
    e, n, _ = pymap3d.geodetic2enu(fix["lat"], fix["lon"], fix["alt"], *o)
    return np.asarray(e, dtype=float), np.asarray(n, dtype=float), o


# -- the stream --------------------------------------------------------------------

def _held(times: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the latest time at or before each t (zero-order hold)."""
    return np.searchsorted(times, t + TIME_EPS, side="right") - 1


def build_stream(log: Log, cfg: Replay) -> Stream:
    m = cfg.model
    Ts, b_rim = m.estimator.Ts, m.robot.rim_b
    t_imu = log.imu["t"] - m.delays.imu
    t_odo = log.odometry["t"] - m.delays.odometry
    spans = {"the IMU": t_imu, "the odometry": t_odo}
    if log.wheels is not None:
        t_whl = log.wheels["t"] - m.delays.wheels
        spans["the wheel joints"] = t_whl
    first = max(s[0] for s in spans.values())
    last = min(s[-1] for s in spans.values())
    if last <= first:
        raise ConfigError(f"{log.path}: " + ", ".join(f"{k} ({s[0]:.3f}-{s[-1]:.3f} s)"
                                                      for k, s in spans.items())
                          + " do not overlap in time")
    k0, k1 = math.ceil((first - TIME_EPS) / Ts), math.floor((last + TIME_EPS) / Ts)
    if k1 - k0 + 1 > MAX_SAMPLES:
        raise ConfigError(f"{cfg.source}: [estimator].Ts: {k1 - k0 + 1} samples, above the "
                          f"limit of {MAX_SAMPLES}")
    if k1 - k0 < 2:
        raise ConfigError(f"{log.path}: only {k1 - k0 + 1} samples of Ts = {Ts:g} s where "
                          "the IMU and the odometry overlap")
    t = np.arange(k0, k1 + 1) * Ts
    io, ii = _held(t_odo, t), _held(t_imu, t)
    if log.wheels is not None:  # u_k = r omega_k of the held joint speeds
        iw = _held(t_whl, t)
        u_L, u_R = m.robot.r * log.wheels["left"][iw], m.robot.r * log.wheels["right"][iw]
        v, omega = (u_L + u_R) / 2, (u_R - u_L) / b_rim
    else:  # the odometry's v, omega as the commanded rim speeds
        v, omega = log.odometry["v"][io], log.odometry["omega"][io]
        u_L, u_R = v - b_rim * omega / 2, v + b_rim * omega / 2
    rate = yaw_rate(log.imu, m.imu.yaw_rate, m.imu.mounting_rpy)
    gyro = rate[ii]
    n = len(t)
    valid = np.zeros(n, dtype=bool)
    X = np.zeros(n)
    Y = np.zeros(n)
    age = np.zeros(n)
    yaw = orientation_yaw(log.imu) if log.imu["oriented"].all() else None
    ref = {"t_imu": t_imu, "yaw_imu": yaw, "gyro_imu": rate,
           "t_odo": t_odo, "v_odo": log.odometry["v"], "omega_odo": log.odometry["omega"]}
    counts = {"notes": [] if yaw is not None else [NO_ORIENTATION],
              "samples": n, "fixes_in_log": 0, "fixes_arrived": 0, "fixes_superseded": 0,
              "fixes_outside_grid": 0, "fixes_unusable": log.fix_dropped}
    if log.fix is not None:
        e, nn, origin = enu(log.fix, m.fix.origin)
        stamp = log.fix["t"]
        arrive = np.searchsorted(t, stamp - TIME_EPS, side="left")
        inside = (arrive < n) & (stamp >= t[0] - TIME_EPS)
        counts["fixes_in_log"] = len(stamp)
        counts["fixes_outside_grid"] = int((~inside).sum())
        for i in np.flatnonzero(inside):  # later fixes on the same sample win
            k = arrive[i]
            counts["fixes_superseded"] += int(valid[k])
            valid[k] = True
            X[k], Y[k] = e[i], nn[i]
            # a stamp up to TIME_EPS after t_k counts as at it: age 0, not a
            # negative rounding residue (which the generated C refuses)
            age[k] = max(t[k] - (stamp[i] - m.delays.fix), 0.0)
        counts["fixes_arrived"] = int(valid.sum())
        # the firmware's registers hold the last fix between arrivals
        held = np.maximum.accumulate(np.where(valid, np.arange(n), -1))
        has = held >= 0
        X = np.where(has, X[np.maximum(held, 0)], 0.0)
        Y = np.where(has, Y[np.maximum(held, 0)], 0.0)
        ref.update(t_fix=stamp - m.delays.fix, X_fix=e, Y_fix=nn, origin=origin,
                   fix_var=(log.fix["var_e"] + log.fix["var_n"]) / 2)
    return Stream(Ts, m.robot.b, b_rim, m.robot.r, t, u_L, u_R, v, omega, gyro, valid, X, Y,
                  age, ref, counts)


# -- estimators --------------------------------------------------------------------

Step = Callable[..., tuple]


def drive(step: Step, stream: Stream) -> dict[str, np.ndarray]:
    """Call `step(*inputs)` once per sample (INPUTS in order) and collect its
    OUTPUTS into trace columns, with t."""
    rows = [step(*stream.inputs(k)) for k in range(len(stream.t))]
    cols = np.asarray(rows, dtype=float).reshape(len(rows), len(OUTPUTS))
    out = {"t": stream.t.copy()}
    out.update({name: cols[:, i] for i, name in enumerate(OUTPUTS)})
    return out


def fix_alignment(stream: Stream, rate: np.ndarray, distance: float) -> tuple[float, str]:
    """The initial heading (rad) that best aligns the track dead-reckoned
    from the odometry speed and `rate` (the baseline's own heading source,
    starting at 0) with the fixes, over the fixes until one lies `distance`
    m from the first: the angle of sum(d x f), sum(d . f) over the
    displacement pairs from the first fix (2-D Procrustes)."""
    k_fix = np.flatnonzero(stream.fix_valid)
    if k_fix.size < 2:
        return 0.0, "fewer than two fixes: the baselines' heading starts at 0"
    # as the baselines' step integrates: nothing over the period before sample 0
    rate = np.concatenate(([0.0], rate[1:]))
    v = np.concatenate(([0.0], stream.v[1:]))
    th = np.cumsum(rate * stream.Ts)
    mid = th - rate * stream.Ts / 2
    x = np.cumsum(v * stream.Ts * np.cos(mid))
    y = np.cumsum(v * stream.Ts * np.sin(mid))
    fx, fy = stream.X_fix[k_fix] - stream.X_fix[k_fix[0]], stream.Y_fix[k_fix] - \
        stream.Y_fix[k_fix[0]]
    far = np.flatnonzero(np.hypot(fx, fy) >= distance)
    end = far[0] + 1 if far.size else len(k_fix)
    dx, dy = x[k_fix[:end]] - x[k_fix[0]], y[k_fix[:end]] - y[k_fix[0]]
    cross, dot = np.sum(dx * fy[:end] - dy * fx[:end]), np.sum(dx * fx[:end] + dy * fy[:end])
    if cross == 0 and dot == 0:
        return 0.0, "the robot does not move while the first fixes arrive: heading starts at 0"
    note = "" if far.size else (f"the fixes never lie {distance:g} m from the first: aligned "
                                "over all of them")
    return float(np.arctan2(cross, dot)), note


def _initial_heading(stream: Stream, cfg: Replay, rate: np.ndarray) -> float:
    """[estimator] initial_heading (rad), fix_alignment's on `rate` if so
    configured; a note on how it was found joins the stream's notes, once."""
    est = cfg.model.estimator
    th0, note = (fix_alignment(stream, rate, est.align_distance)
                 if est.initial_heading == "fix_alignment"
                 else (math.radians(est.initial_heading), ""))
    if note and note not in stream.counts["notes"]:
        stream.counts["notes"].append(note)
    return th0


def _start_pose(stream: Stream, cfg: Replay) -> tuple[float, float, float]:
    """Where the generated estimators start: the first fix (the origin
    without fixes) and the initial heading on the gyro minus [estimator]
    gyro_bias."""
    k_fix = np.flatnonzero(stream.fix_valid)
    x0, y0 = (stream.X_fix[k_fix[0]], stream.Y_fix[k_fix[0]]) if k_fix.size else (0.0, 0.0)
    return x0, y0, _initial_heading(stream, cfg, stream.gyro - cfg.model.estimator.gyro_bias)


def _dead_reckoning_step(stream: Stream, cfg: Replay, use_gyro: bool) -> Step:
    """A baseline as a per-sample step: heading integrated from its rate
    (odometry omega, or gyro minus the configured bias), position
    dead-reckoned from the odometry speed along the midpoint heading from
    the ENU origin, set to the first fix when it arrives and to every later
    one too when [estimator].position is "fix_reset" (each fix propagated by
    its age along the heading); slip factors 1."""
    bias = cfg.model.estimator.gyro_bias if use_gyro else 0.0
    rate = stream.gyro - bias if use_gyro else stream.omega
    th0 = _initial_heading(stream, cfg, rate)
    reset = cfg.model.estimator.position == "fix_reset"
    Ts, b = stream.Ts, stream.odometry_b  # the odometry's own omega, whatever (4)'s b
    state = {"x": 0.0, "y": 0.0, "th": th0, "started": False, "fixed": False}

    def step(u_L, u_R, gyro, X_fix, Y_fix, fix_valid, fix_age):
        v = (u_L + u_R) / 2
        w = gyro - bias if use_gyro else (u_R - u_L) / b
        s = state
        if s["started"]:
            mid = s["th"] + w * Ts / 2
            s["th"] += w * Ts
            s["x"] += v * Ts * math.cos(mid)
            s["y"] += v * Ts * math.sin(mid)
        s["started"] = True
        if fix_valid and (reset or not s["fixed"]):
            s["fixed"] = True
            s["x"] = X_fix + v * fix_age * math.cos(s["th"])
            s["y"] = Y_fix + v * fix_age * math.sin(s["th"])
        return (s["x"], s["y"], math.remainder(s["th"], 2 * math.pi), 1.0, 1.0, bias)

    return step


def odometry_estimator(stream: Stream, cfg: Replay) -> Step:
    """Baseline: the raw wheel odometry (heading from the odometry's own
    omega)."""
    return _dead_reckoning_step(stream, cfg, use_gyro=False)


def gyro_odometry_estimator(stream: Stream, cfg: Replay) -> Step:
    """Baseline: heading from the gyro minus [estimator].gyro_bias, speed
    from the odometry."""
    return _dead_reckoning_step(stream, cfg, use_gyro=True)


def ekf_fix_variance(stream: Stream, cfg: Replay) -> tuple[float, str]:
    """[ekf] r_fix in m^2 and where it came from: the number, or the median
    of the fixes' reported NavSatFix variances times r_fix_scale (a
    ConfigError when the log reports none)."""
    e = cfg.model.ekf
    if e.r_fix != "navsatfix":
        return float(e.r_fix), "[ekf] r_fix"
    var = stream.ref.get("fix_var")
    good = var[np.isfinite(var) & (var > 0)] if var is not None else np.zeros(0)
    if good.size == 0:
        if not stream.has_fixes:
            return 1.0, "no fixes (unused)"
        raise ConfigError(f"{cfg.source}: [ekf].r_fix = \"navsatfix\": the log's fixes report "
                          "no position_covariance; give r_fix in m^2")
    return float(np.median(good)) * e.r_fix_scale, \
        f"NavSatFix median of {good.size} fixes x {e.r_fix_scale:g}"


def _check_finite(stream: Stream, source: str, who: str) -> None:
    """The generated estimator's inputs, checked before any work: a
    non-finite one is a ConfigError naming the input and its sample."""
    cols = {"u_L": stream.u_L, "u_R": stream.u_R, "gyro": stream.gyro,
            "fix_age": stream.fix_age,
            "X_fix": np.where(stream.fix_valid, stream.X_fix, 0.0),
            "Y_fix": np.where(stream.fix_valid, stream.Y_fix, 0.0)}
    for name, col in cols.items():
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            k = int(bad[0])
            raise ConfigError(f"{source}: the {who}'s input {name} is not finite at sample {k} "
                              f"(t = {stream.t[k]:.3f} s) and {bad.size - 1} more: refused")


def ekf_estimator(stream: Stream, cfg: Replay) -> Step:
    """The generated extended Kalman filter (wmr_ekf.c through
    codegen.ekf_lib): wheel speeds omega_k = u_k / r from the stream's rim
    speeds, held over the period; the gyro update every sample; a fix,
    propagated by its age along the estimated velocity, when one arrives,
    gated by its NIS. The state starts at the first fix (the origin without
    fixes), the heading at [estimator] initial_heading (fix_alignment on the
    gyro's track), b_g at [estimator] gyro_bias, u = 1. Outputs: a_hat_k =
    1/u_k, b_hat = b_g. A step the C refuses (status < 0: the state is left
    as it was) is counted in `step.report`, never raised."""
    m, e = cfg.model, cfg.model.ekf
    _check_finite(stream, cfg.source, "ekf")
    lib = ekf_lib.load(e.real)
    r_fix, r_fix_from = ekf_fix_variance(stream, cfg)
    p = lib.params_default()
    for name, value in (("b", stream.b), ("r", stream.r), ("q_pose", e.q_pose),
                        ("q_u", e.q_u), ("q_b", e.q_b), ("r_fix", r_fix),
                        ("r_gyro", e.r_gyro), ("gate_fix", e.gate),
                        ("switch_variance_bias", e.switch_variance_bias),
                        ("switch_bias_fix_window", e.switch_bias_fix_window)):
        setattr(p, name, value)
    rc, conf = lib.configure(p)
    if rc != 0:
        raise ConfigError(f"{cfg.source}: [ekf]: the generated filter refuses its parameter "
                          f"{ep.PARAMS[rc - 1].name if 0 < rc <= len(ep.PARAMS) else rc}")
    x0, y0, th0 = _start_pose(stream, cfg)
    rc, state = lib.init(x0, y0, th0, e.var0_position, e.var0_theta, e.var0_u, e.var0_b)
    if rc != 0:
        raise ConfigError(f"{cfg.source}: [ekf]: wmr_ekf_init refuses the initial state ({rc})")
    state.b_g = m.estimator.gyro_bias
    inp, out = lib.Inputs(), lib.Outputs()
    names = {v: k for k, v in ep.STATUS.items()}
    report = {"real": e.real, "r_fix_m2": r_fix, "r_fix_from": r_fix_from, "steps": 0,
              "fixes_used": 0, "fixes_gated": 0, "refused": 0,
              "refused_by_status": {}, "first_refused_sample": None}
    Ts = stream.Ts

    def step(u_L, u_R, gyro, X_fix, Y_fix, fix_valid, fix_age):
        k = report["steps"]
        report["steps"] += 1
        inp.omega_L, inp.omega_R = u_L / stream.r, u_R / stream.r
        inp.h = Ts if k else 0.0
        inp.omega_gyro = gyro
        inp.fix_valid = int(bool(fix_valid))
        if fix_valid:  # the fix was measured fix_age ago: carry it forward
            v = (u_L * state.u_L + u_R * state.u_R) / 2
            inp.X_fix = X_fix + v * fix_age * math.cos(state.theta)
            inp.Y_fix = Y_fix + v * fix_age * math.sin(state.theta)
        else:
            inp.X_fix, inp.Y_fix = 0.0, 0.0
        rc = lib.step(conf, inp, state, out)
        if rc < 0:
            report["refused"] += 1
            name = names.get(rc, str(rc))
            report["refused_by_status"][name] = report["refused_by_status"].get(name, 0) + 1
            if report["first_refused_sample"] is None:
                report["first_refused_sample"] = k
        else:
            report["fixes_used"] += bool(rc & ep.STATUS["FLAG_FIX_USED"])
            report["fixes_gated"] += bool(rc & ep.STATUS["FLAG_FIX_GATED"])
        report["sigma_u_final"] = [math.sqrt(max(state.P33, 0.0)), math.sqrt(max(state.P44, 0.0))]
        return (state.X, state.Y, math.remainder(state.theta, 2 * math.pi), 1.0 / state.u_L,
                1.0 / state.u_R, state.b_g)

    step.report = report
    return step


def observer_estimator(stream: Stream, cfg: Replay) -> Step:
    """The generated step (wmr.c of the `[estimator] gains` file's law and
    observer variant, double) as an estimator: nobody drove the robot with
    its control law, so the step runs with the reference held at its own
    estimate (x_ref, y_ref the position it reads, step 0; theta_ref its
    heading estimate (30) from (23)) and the reference velocities v_r,
    omega_r the odometry's rim speeds through the current slip estimates, v
    = (u_L / a_hat_L + u_R / a_hat_R) / 2, omega = (u_R / a_hat_R - u_L /
    a_hat_L) / b of (4). Then e = 0 in (8): (10) passes v_r, omega_r
    through, the update law's tracking terms vanish, and what runs is the
    firmware's estimator: the observer (23) (fed the bias-corrected gyro),
    the bias update and the composite law's prediction-error terms (the
    gyro and the position increments against what the wheel speeds
    predict). With the derived law (no prediction-error terms) the slip
    estimates stay where they start. No wheel limit (the robot was driven by
    someone else); the gains' Ts replaced by the stream's, their conditions
    checked again at it. Starts at the first fix, heading as the ekf's
    ([estimator] initial_heading), slip 1, b_hat [estimator] gyro_bias."""
    _check_finite(stream, cfg.source, "observer")
    gains = require_valid_gains(cfg.gains.replace(Ts=stream.Ts, b=stream.b, r=stream.r),
                                f"{cfg.source}: [estimator] gains at Ts = {stream.Ts:g} s")
    lib = load_step_library(Variant.of(gains))
    params = gains.step_params() | {"wheel_limit": 0.0}
    config = lib.config_of(params)
    x0, y0, th0 = _start_pose(stream, cfg)
    rc, state = lib.init(config, x0, y0, th0)
    if rc != 0:
        raise ConfigError(f"{cfg.source}: wmr_init refuses the initial state ({rc})")
    has_bias = hasattr(state, "b_hat")
    if has_bias:
        state.b_hat = cfg.model.estimator.gyro_bias
    inp, out = lib.Inputs(), lib.Outputs()
    report = {"law": gains.law, "observer": gains.variant, "steps": 0, "refused": 0,
              "first_refused_sample": None, "max_tracking_error": 0.0}
    Ts, b, L = stream.Ts, stream.b, params["L"]
    last = {"X": x0, "Y": y0}

    def step(u_L, u_R, gyro, X_fix, Y_fix, fix_valid, fix_age):
        k = report["steps"]
        report["steps"] += 1
        if fix_valid:
            last["X"], last["Y"] = X_fix, Y_fix
        # step 0: the position the step reads (the fix carried over its age,
        # else the prediction), and (23), (30) at it: the reference is put
        # there (the step's own arithmetic, mirrored; `max_tracking_error`,
        # the largest |e1|, |e2|, |sin e3| the step then reports, checks it)
        arc = fix_age * state.v_prev if fix_valid else 0.0
        X, Y = ((last["X"] + arc * state.cos_theta_hat_prev,
                 last["Y"] + arc * state.sin_theta_hat_prev) if fix_valid else
                (state.X_prev + Ts * state.v_prev * state.cos_theta_hat_prev,
                 state.Y_prev + Ts * state.v_prev * state.sin_theta_hat_prev))
        z3, z4 = state.alpha + L * X, state.beta + L * Y
        n = math.hypot(z3, z4)
        rim_L, rim_R = u_L / state.a_hat_L, u_R / state.a_hat_R
        inp.X, inp.Y = last["X"], last["Y"]
        inp.x_ref, inp.y_ref = X, Y
        inp.cos_theta_ref, inp.sin_theta_ref = (z3 / n, z4 / n) if n > 0 else (1.0, 0.0)
        inp.v_ref, inp.omega_ref = (rim_L + rim_R) / 2, (rim_R - rim_L) / b
        inp.omega_gyro, inp.fix_valid, inp.fix_age = gyro, float(bool(fix_valid)), fix_age
        rc = lib.step(config, inp, state, out)
        if rc < 0:
            report["refused"] += 1
            if report["first_refused_sample"] is None:
                report["first_refused_sample"] = k
        else:  # the reference was where the step reads its estimate: e = 0 to rounding
            report["max_tracking_error"] = max(report["max_tracking_error"], abs(out.e1),
                                               abs(out.e2), abs(out.sin_e3))
        # the heading estimate (30) the step read (its output, but also on a refused step)
        return (X, Y, math.atan2(z4, z3), state.a_hat_L, state.a_hat_R,
                state.b_hat if has_bias else 0.0)

    step.report = report
    return step


# kind -> make(stream, config) -> step. The integration point of an
# estimator: add "<kind>": <make> here (and its name to
# wmrslip.config.replay.ESTIMATOR_KINDS); see docs/replay.md.
ESTIMATORS: dict[str, Callable[[Stream, Replay], Step]] = {
    "odometry": odometry_estimator,
    "gyro_odometry": gyro_odometry_estimator,
    "ekf": ekf_estimator,
    "observer": observer_estimator,
}
assert tuple(ESTIMATORS) == ESTIMATOR_KINDS
# The entries that are baselines (dead reckoning, factors 1), not the design's estimator.
BASELINES = ("odometry", "gyro_odometry")


def run_estimator(stream: Stream, config: Replay, kind: str | None = None) -> dict:
    """The trace columns (t and OUTPUTS) of the configured estimator (or
    `kind`) on `stream`."""
    kind = kind or config.model.estimator.kind
    return drive(ESTIMATORS[kind](stream, config), stream)


# -- metrics -------------------------------------------------------------------------

def score(trace: dict, stream: Stream, window) -> dict:
    """Every metric of `replay_metrics` on one window."""
    ref = stream.ref
    if ref["yaw_imu"] is None:
        out = {"heading": {"value_deg": None, "offset_deg": None, "points": 0, "window": None}}
    else:
        out = {"heading": rm.heading_rms(trace["t"], trace["theta_hat"], ref["t_imu"],
                                         ref["yaw_imu"], ref["t_odo"], ref["v_odo"], window)}
    if "t_fix" in ref:
        out["dead_reckoning"] = rm.dead_reckoning(
            trace, stream.t, stream.u_L, stream.u_R, stream.Ts, stream.b, ref["t_fix"],
            ref["X_fix"], ref["Y_fix"], window, b_raw=stream.odometry_b)
        spread = rm.slip_spread(trace["t"], trace["a_hat_L"], trace["a_hat_R"], window)
        if spread.get("a_L") and spread.get("a_R"):
            spread["effective_track_m"] = rm.effective_track(
                stream.b, spread["a_L"]["mean"], spread["a_R"]["mean"])
        out["slip"] = spread
    else:
        out["dead_reckoning"] = None
        out["slip"] = None
    return out


# -- the whole replay ----------------------------------------------------------------

@dataclass
class ReplayRun:
    """What `replay` returns: `doc` (the JSON summary), the stream, and
    each estimator's trace (kind -> columns)."""
    doc: dict
    stream: Stream
    traces: dict[str, dict]


def replay(log: str | Path, config: str | Path | Replay | None = None, out: Path | None = None,
           trace: Path | None = None, bag: Path | None = None,
           estimator: str | None = None) -> ReplayRun:
    """Read and check the config, the outputs and the log (one-line
    ConfigErrors before any work), build the stream, run the configured
    estimator and the baselines, score them on every window, and write
    what was asked for."""
    t_start = time.perf_counter()
    cfg = config if isinstance(config, Replay) else \
        load_replay(paths.REPLAY_HUSKY if config is None else config)
    if estimator:
        cfg = cfg.with_estimator(estimator)
    check_output(out, "--out", directory=True)
    check_output(trace, "--trace")
    check_bag_output(bag, "--bag")
    m = cfg.model
    joints = m.robot.wheel_speeds == "joint_states"
    data = read_log(log, m.topics.imu, m.topics.odometry, m.topics.fix, m.fix.min_status,
                    need_orientation=m.imu.yaw_rate == "orientation",
                    wheels_topic=m.topics.wheels if joints else "",
                    left_joints=m.robot.left_joints, right_joints=m.robot.right_joints)
    t_read = time.perf_counter()
    stream = build_stream(data, cfg)
    t_stream = time.perf_counter()
    kinds = [m.estimator.kind] + [k for k in m.evaluation.baselines if k != m.estimator.kind]
    steps = {k: ESTIMATORS[k](stream, cfg) for k in kinds}
    traces = {k: drive(st, stream) for k, st in steps.items()}
    reports = {k: st.report for k, st in steps.items() if hasattr(st, "report")}
    t_est = time.perf_counter()
    log_end = float(stream.t[-1])
    windows = {}
    for name, (lo, hi) in m.evaluation.windows.items():
        win = rm.clip_window((lo, hi), (0.0, log_end))
        if win is None:
            raise ConfigError(f"{cfg.source}: [evaluation].windows.{name}: [{lo:g}, {hi:g}] "
                              f"s lies outside the log (0-{log_end:.1f} s)")
        windows[name] = win
    metrics = {k: {name: score(tr, stream, win) for name, win in windows.items()}
               for k, tr in traces.items()}
    lag = {name: rm.measured_lag(stream.ref["t_imu"] + m.delays.imu, stream.ref["gyro_imu"],
                                 stream.ref["t_odo"] + m.delays.odometry,
                                 stream.ref["omega_odo"], win)
           for name, win in windows.items()}
    yaw_scale = {name: rm.measured_yaw_scale(stream.ref["t_imu"], stream.ref["gyro_imu"],
                                             stream.ref["t_odo"], stream.ref["omega_odo"], win)
                 for name, win in windows.items()}
    t_metrics = time.perf_counter()
    doc = {
        "log": {"path": str(data.path), "kind": data.kind, "duration_s": data.duration,
                "start_time_ns": data.start_ns,
                "topics": {t: {"type": ty, "messages": n} for t, (ty, n) in data.topics.items()}},
        "config": {"name": m.name, "source": cfg.source, "b_m": m.robot.b,
                   "odometry_b_m": m.robot.rim_b, "r_m": m.robot.r,
                   "wheel_speeds": m.robot.wheel_speeds, "Ts_s": m.estimator.Ts,
                   "delays_s": m.delays.model_dump(), "imu_yaw_rate": m.imu.yaw_rate,
                   "estimator": m.estimator.kind, "gyro_bias": m.estimator.gyro_bias,
                   "position": m.estimator.position,
                   "fix_origin": stream.ref.get("origin")},
        "stream": {k: v for k, v in stream.counts.items() if k != "notes"},
        "notes": list(stream.counts.get("notes", [])),
        "slip_observable": stream.has_fixes,
        "windows": {k: list(v) for k, v in windows.items()},
        "measured_odometry_lag_s": lag,
        "measured_yaw_scale": yaw_scale,
        "estimators": metrics,
        "filter_status": reports,
        "roles": {k: "baseline" if k in BASELINES else "estimator" for k in traces},
    }
    if not stream.has_fixes:
        doc["notes"].insert(0, UNOBSERVABLE)
    doc["notes"] += yaw_scale_notes(yaw_scale, m.robot.b, m.robot.rim_b)
    plots, t_out = [], {}
    if out is not None:
        t0 = time.perf_counter()
        plots = [str(p) for p in replay_figures(stream, traces, windows, Path(out))]
        t_out["figures"] = time.perf_counter() - t0
    if trace is not None:
        t0 = time.perf_counter()
        write_trace(traces[m.estimator.kind], stream, trace)
        t_out["trace"] = time.perf_counter() - t0
    if bag is not None:
        t0 = time.perf_counter()
        write_replay_bag(traces[m.estimator.kind], stream, bag, data.start_ns)
        t_out["bag"] = time.perf_counter() - t0
    t_end = time.perf_counter()
    doc["timing_s"] = {"read_log": t_read - t_start, "stream": t_stream - t_read,
                       "estimators": t_est - t_stream, "metrics": t_metrics - t_est,
                       "replay": t_metrics - t_start,
                       "outputs": {k: round(v, 4) for k, v in t_out.items()},
                       "total": t_end - t_start}
    doc["plots"] = plots
    if out is not None:
        Path(out, "summary.json").write_text(dumps(doc, indent=2) + "\n")
        Path(out, "report.md").write_text(report_markdown(doc, plots))
    return ReplayRun(doc, stream, traces)


# How far (4)'s turn may be from the gyro's, relatively, before replay says so.
YAW_SCALE_TOLERANCE = 0.05


def yaw_scale_notes(scales: dict, b: float, odometry_b: float) -> list[str]:
    """A note for each window where (4) with b turns more than
    YAW_SCALE_TOLERANCE away from the gyro: with u_R - u_L = odometry_b
    omega, (4) turns odometry_b / b times the odometry's omega, the gyro s
    times it (`measured_yaw_scale`)."""
    return [f"on the {name} window the gyro turns {s:.4g} x the odometry's omega and (4) "
            f"with b = {b:g} m turns {odometry_b / b:.4g} x it: [robot] b = odometry_b / "
            f"{s:.4g} = {odometry_b / s:.4g} m would turn as the gyro"
            for name, s in scales.items()
            if s is not None and s > 0 and abs(odometry_b / (b * s) - 1) > YAW_SCALE_TOLERANCE]


# -- outputs -------------------------------------------------------------------------

def write_trace(trace: dict, stream: Stream, path: Path) -> None:
    """The CSV trace: t, the estimator's outputs, and its inputs, per sample."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = [trace["t"]] + [trace[k] for k in OUTPUTS] + [getattr(stream, k) for k in INPUTS]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRACE_COLUMNS)
        for row in zip(*cols, strict=True):
            w.writerow([repr(float(x)) for x in row])


def write_replay_bag(trace: dict, stream: Stream, path: Path, start_ns: int) -> Path:
    """The run as a ROS 2 bag (MCAP): /estimate (nav_msgs/Odometry: pose
    estimate, the odometry's twist), /fix_enu (the fixes in the local ENU
    frame as nav_msgs/Odometry, on the sample they arrive) and
    /slip_estimate (geometry_msgs/Vector3Stamped: a_hat_L, a_hat_R, b_hat)."""
    series = [BagSeries("/estimate", trace["t"], (trace["X_hat"], trace["Y_hat"],
                                                  trace["theta_hat"], stream.v, stream.omega)),
              BagSeries("/slip_estimate", trace["t"], (trace["a_hat_L"], trace["a_hat_R"],
                                                       trace["b_hat"]), vector=True)]
    k = np.flatnonzero(stream.fix_valid)
    if k.size:
        zero = np.zeros(k.size)
        series.append(BagSeries("/fix_enu", stream.t[k], (stream.X_fix[k], stream.Y_fix[k],
                                                          zero, zero, zero), child="gps"))
    return write_run_bag(path, series, start_ns)


def _metric_rows(doc: dict) -> list[list[str]]:
    rows = []
    for kind, wins in doc["estimators"].items():
        for name, mtr in wins.items():
            h = mtr["heading"]
            row = [kind, name, fmt(h["value_deg"]), str(h["points"])]
            dr = mtr["dead_reckoning"]
            for H in ("10", "30"):
                if dr is None or dr[H]["estimated"]["n"] == 0:
                    row += ["-", "-", "0"]
                    continue
                e, r = dr[H]["estimated"], dr[H]["raw"]
                row += [f"{fmt(e['median_m'])} / {fmt(e['p90_m'])}",
                        f"{fmt(r['median_m'])} / {fmt(r['p90_m'])}", str(e["n"])]
            s = mtr["slip"]
            if s and s.get("a_L"):
                row += [f"{s['a_L']['mean']:.4g} / {s['a_R']['mean']:.4g}",
                        f"{100 * s['a_L']['spread_rel']:.2f} / "
                        f"{100 * s['a_R']['spread_rel']:.2f}", fmt(s["effective_track_m"])]
            else:
                row += ["-", "-", "-"]
            rows.append(row)
    return rows


def _winners(doc: dict) -> list[str]:
    """One line per window: which estimator has the least heading RMS and
    the least 30 s dead-reckoning median."""
    lines = []
    windows = next(iter(doc["estimators"].values())).keys()
    for name in windows:
        best = []
        for label, get in (("heading RMS", lambda m: m["heading"]["value_deg"]),
                           ("DR 30 s median", lambda m: (m["dead_reckoning"] or {})
                            .get("30", {}).get("estimated", {}).get("median_m"))):
            vals = {k: get(w[name]) for k, w in doc["estimators"].items()}
            vals = {k: v for k, v in vals.items() if v is not None}
            if vals:
                k = min(vals, key=vals.get)
                best.append(f"least {label}: `{k}` ({fmt(vals[k])})")
        if best:
            lines.append(f"- Window {name}: " + "; ".join(best) + ".")
    return lines + ([""] if lines else [])


def report_markdown(doc: dict, plots: list[str]) -> str:
    c, s = doc["config"], doc["stream"]
    lines = [f"# Replay of {Path(doc['log']['path']).name}", "",
             f"{doc['log']['kind']}, {doc['log']['duration_s']:.1f} s; configuration "
             f"`{c['source']}` ({c['name']}); estimator `{c['estimator']}`, Ts = "
             f"{c['Ts_s']:g} s, b = {c['b_m']:g} m of (4), rim speeds "
             + ("r x the wheel joints' speeds" if c["wheel_speeds"] == "joint_states" else
                f"u_R, u_L = v +- {c['odometry_b_m']:g} omega / 2 (the odometry's track)")
             + f", delays {c['delays_s']} s.", "",
             f"Stream: {s['samples']} samples, {s['fixes_arrived']} fixes arrived "
             f"({s['fixes_superseded']} superseded on the same sample, "
             f"{s['fixes_outside_grid']} outside the grid, {s['fixes_unusable']} unusable).", ""]
    lines += [f"- {n}" for n in doc["notes"]]
    if doc["notes"]:
        lines.append("")
    lines += ["The `odometry` and `gyro_odometry` estimators are baselines (dead reckoning "
              "with slip factors 1), not the observer of (23) with the adaptation of (20); "
              "`ekf` is the generated extended Kalman filter (state X, Y, theta, u_L, u_R, "
              "b_g with u_k = 1/a_k of (14)); `observer` the generated step run as an "
              "estimator, the reference held at its own estimate (e = 0 in (8)): the "
              "observer (23) and the update law's prediction-error terms.",
              "", "## Metrics", "",
              "Heading: RMS of the heading estimate against the IMU orientation's yaw with "
              "their circular-mean offset removed, on the 0.1 s grid where the odometry speed "
              "is >= 0.2 m/s. Dead reckoning (DR): from start fixes 1 s apart, (4) integrated "
              "H s from the estimator's state with the rim speeds divided by its slip "
              "factors, distance to the fix nearest t + H, median / p90; raw: the same with "
              "factors 1 and the odometry's own track (its v, omega). Slip: the mean of "
              "a_hat_L / a_hat_R over the window's last 60 s, their spread (max - min) / "
              "mean, and the effective track width 2 b / (1/a_L + 1/a_R) they imply (b = "
              "{b:g} m of (4)).".format(b=c["b_m"]), ""]
    header = ["estimator", "window", "heading RMS (deg)", "points", "DR 10 s (m)",
              "raw 10 s (m)", "n", "DR 30 s (m)", "raw 30 s (m)", "n", "a_L / a_R (last 60 s)",
              "spread (%)", "b_eff (m)"]
    lines += markdown_table(header, _metric_rows(doc)) + [""]
    lines += _winners(doc)
    for kind, rep in doc.get("filter_status", {}).items():
        if kind == "observer":
            lines += [f"Estimator `{kind}` (the generated step, {rep['law']} law, "
                      f"{rep['observer']} observer, double): {rep['steps']} steps, "
                      f"{rep['refused']} refused; the reference held at its estimate to "
                      f"|e1|, |e2|, |sin e3| <= {rep['max_tracking_error']:.2g}.", ""]
            continue
        lines += [f"Filter `{kind}` (generated extended Kalman filter, {rep['real']}): "
                  f"{rep['steps']} steps, {rep['fixes_used']} fixes used, {rep['fixes_gated']} "
                  f"gated (NIS above the gate), {rep['refused']} steps refused "
                  f"{rep['refused_by_status'] or ''}; r_fix = {fmt(rep['r_fix_m2'])} m^2 "
                  f"({rep['r_fix_from']}).", ""]
    lag = ", ".join(f"{k}: {fmt(v)} s" for k, v in doc["measured_odometry_lag_s"].items())
    scale = ", ".join(f"{k}: {fmt(v)}" for k, v in doc["measured_yaw_scale"].items())
    lines += [f"Measured lag of the odometry's omega behind the gyro (before the configured "
              f"delays): {lag}. Measured yaw-rate scale, gyro = s x the odometry's omega + c "
              f"(after the delays): {scale}; (4) turns as the gyro with b = "
              f"{c['odometry_b_m']:g} / s.", ""]
    t = doc["timing_s"]
    outs = ", ".join(f"{k} {v:.2f} s" for k, v in t["outputs"].items()) or "none"
    lines += [f"Timing: the replay took {t['replay']:.2f} s ({t['read_log']:.2f} s reading "
              f"the log, {t['estimators']:.2f} s estimating, {t['metrics']:.2f} s scoring); "
              f"outputs: {outs}.", ""]
    for p in plots:
        lines += [f"![{Path(p).stem}]({Path(p).name})", ""]
    return "\n".join(lines)
