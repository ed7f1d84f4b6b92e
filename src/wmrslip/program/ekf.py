"""The extended Kalman filter peer of the heading observer (23), derived
from the same model: what robot makers run today (robot_localization's
EKF), here from the toolkit's own symbolic plant so that both estimators
are held to the same checks.

State x = (X, Y, theta, u_L, u_R, b_g): the pose, the inverse slip factors
u_k = 1/a_k = 1 - i_k of (14), and the gyro bias. The inverse is the
state, not a_k: the rim speeds of (2) are r omega_k u_k, so the body
velocities (4) are LINEAR in u (`velocity_is_linear_in_u`), and the filter's
linearisation error in the slip states vanishes (with a_k as the state,
the curvature of 1/a biases the estimate against a fast gyro).

Process model (one period h, wheel speeds held): the exact arc of (3) with
constant body velocities (the closed form of `program.plant`, the one the
sampled loop's plant uses and the toolkit proves), u_L, u_R
and b_g random walks. Measurements: a position fix (X, Y) when one
arrives; the gyro's yaw rate omega(x) + b_g every sample. The Jacobians are
SymPy's; the covariance update is Joseph's form (symmetric and positive
semi-definite for any gain, unlike (I - K H) P), evaluated here in NumPy
from the same expressions (`compiled`).
"""

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
import sympy as sp

from wmrslip.design.model import body_velocity_a
from wmrslip.design.symbols import a_L, a_R, b, r
from wmrslip.program.plant import sinc

_r = lambda names: tuple(sp.Symbol(n, real=True) for n in names.split())  # noqa: E731

STATE = _r("X Y theta u_L u_R b_g")
INPUTS = _r("omega_L omega_R")
PERIOD = sp.Symbol("h", positive=True)
GEOMETRY = (b, r)
# The filter's settings as symbols (the generated C's parameters): process
# densities and measurement variances (see `Noise`), and the gate on a
# fix's normalised innovation squared.
Q_POSE, Q_U, Q_B = sp.symbols("q_pose q_u q_b", nonnegative=True)
R_FIX, R_GYRO, GATE_FIX = sp.symbols("r_fix r_gyro gate_fix", positive=True)


def process_noise(h, q_pose=Q_POSE, q_u=Q_U, q_b=Q_B) -> sp.Matrix:
    """Q h: white-noise densities on the pose (unmodelled motion), random
    walks of u_L, u_R and of the gyro bias, integrated over one period h."""
    return sp.diag(q_pose, q_pose, q_pose, q_u, q_u, q_b) * h


def chi2_2dof_quantile(p: float) -> float:
    """The p-quantile of chi^2 with 2 degrees of freedom, whose CDF is
    1 - exp(-x/2): a consistent filter's fix NIS exceeds it with probability 1 - p."""
    return -2.0 * math.log1p(-p)


def chi2_1dof_quantile(p: float) -> float:
    """The p-quantile of chi^2 with 1 degree of freedom (a normalised
    scalar innovation squared): P(X > x) = erfc(sqrt(x / 2)), inverted by
    bisection."""
    lo, hi = 0.0, 1e3
    for _ in range(200):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if math.erfc(math.sqrt(mid / 2)) > 1 - p else (lo, mid)
    return (lo + hi) / 2


# Fixes whose NIS exceeds the 0.999-quantile are outliers (one good fix in
# a thousand is rejected).
FIX_GATE = chi2_2dof_quantile(0.999)
# The switch detector's settings (see `Detector`) as symbols.
SWITCH_VARIANCE, SWITCH_REFRACTORY = sp.symbols("switch_variance switch_refractory",
                                                nonnegative=True)
SWITCH_GATE_GYRO, SWITCH_GATE_FIX = sp.symbols("switch_gate_gyro switch_gate_fix", positive=True)
SWITCH_VARIANCE_POSITION, SWITCH_VARIANCE_HEADING, SWITCH_VARIANCE_BIAS = sp.symbols(
    "switch_variance_position switch_variance_heading switch_variance_bias", nonnegative=True)
SWITCH_BIAS_FIX_WINDOW = sp.Symbol("switch_bias_fix_window", nonnegative=True)


@dataclass(frozen=True)
class Detector:
    """The slip-switch detector: when the gyro update's NIS exceeds
    `gate_gyro`, or the NIS of two consecutive fixes exceeds `gate_fix`
    (chi^2 quantiles at 1 - 1e-6: a consistent filter alarms with
    probability 1e-6 per gyro sample and 1e-12 per pair of fixes; an
    isolated outlier does not alarm, a persistent drift does), and no
    detection happened in the last `refractory` seconds, `variance` is
    added to the variances of u_L and u_R (covariance resetting: the random
    walk's prior no longer holds the estimates at their old values);
    `variance` = 0 turns it off.

    When the fixes raise the alarm (two in a row above `gate_fix`), the
    pose may be what is wrong, not the slip: `variance_position` is added to
    the variances of X and Y and `variance_heading` to theta's. Without it a
    filter whose heading settled far off (a large initial heading error)
    rejects every true fix at the fix gate from then on and dead-reckons:
    the fix gate's lock-out. The pose's prior widened, the next fix passes
    the gate and pulls the pose back (PX4's EKF2 resets its position to the
    GNSS fix after a rejection timeout for the same reason).

    On every alarm `variance_bias` is added to the variance of b_g. The
    gyro reads omega + b_g, and omega is the differential of u_L, u_R: in
    the second after a switch the gyro's jump is shared between the
    widened u_L, u_R and the bias, and on a straight drive nothing but the
    slow curvature of the fixes' track tells the two apart again. Without
    the widening the bias took its share (0.1 rad/s on a 1 -> 1.8 switch)
    at its old, tight variance, and held both slip estimates 2-3 % off for
    tens of seconds; widened, the fixes pull it back within seconds (the
    reference filter on that run: within 0.01 % after 8 s). Only fixes
    pull a widened bias back: without them it turns the heading (on every
    alarm, 2e-4 took the heading RMS of a log without fixes, the
    Jackal's, from 38 to 103 deg). So the bias is widened only while fixes
    arrive: when a fix arrived within the last `bias_fix_window` seconds
    (the `fix_timer` of the state, restarted by every fix, gated or not,
    and counted down by the prediction); 0 never widens it. A bias widened
    shortly before an outage still costs distance in it (docs: Limits)."""
    variance: float = 0.01
    refractory: float = 1.0
    gate_gyro: float = chi2_1dof_quantile(1 - 1e-6)
    gate_fix: float = chi2_2dof_quantile(1 - 1e-6)
    variance_position: float = 1.0
    variance_heading: float = 0.25
    variance_bias: float = 2e-4
    bias_fix_window: float = 2.0


def body_velocity_u(omega_L, omega_R, u_L, u_R) -> sp.Matrix:
    """(4) with a_k = 1/u_k: the body (v, omega) from the wheel speeds."""
    vel = body_velocity_a(omega_L, omega_R, a_L, a_R).subs({a_L: 1 / u_L, a_R: 1 / u_R})
    return vel.applyfunc(sp.expand)


def velocity_is_linear_in_u() -> bool:
    """Every second derivative of (v, omega) in (u_L, u_R) is exactly 0."""
    X, Y, th, uL, uR, bg = STATE
    wL, wR = INPUTS
    vel = body_velocity_u(wL, wR, uL, uR)
    return all(sp.simplify(sp.diff(c, p, q)) == 0 for c in vel for p in (uL, uR)
               for q in (uL, uR))


@dataclass(frozen=True)
class Model:
    """The filter's symbolic model: `f` the next state over one period, `F`
    its Jacobian in the state, `fix`/`H_fix` the position measurement and
    `gyro`/`H_gyro` the yaw-rate measurement, each with its Jacobian."""
    f: sp.Matrix
    F: sp.Matrix
    fix: sp.Matrix
    H_fix: sp.Matrix
    gyro: sp.Matrix
    H_gyro: sp.Matrix


# The intermediates of the process model, as the straight-line programs
# (program.ekf_program) bind them.
V, OMEGA, HALF_TURN, SINC_HALF, CHORD, MID_HEADING = _r(
    "v omega half_turn sinc_half chord mid_heading")


def process_statements() -> tuple[tuple[tuple[sp.Symbol, sp.Basic], ...], sp.Matrix, sp.Matrix]:
    """The model as straight-line statements: ([(symbol, expr)], next state,
    gyro reading), each expression in the state, the wheel speeds, h and
    earlier symbols. The exact arc of (3) as the plant computes it
    (program.plant): chord v h sinc(omega h / 2) along the period's middle
    heading, u_L, u_R and b_g unchanged; the gyro reads omega + b_g."""
    X, Y, th, uL, uR, bg = STATE
    wL, wR = INPUTS
    v, w = body_velocity_u(wL, wR, uL, uR)
    stmts = ((V, v), (OMEGA, w), (HALF_TURN, OMEGA * PERIOD / 2), (SINC_HALF, sinc(HALF_TURN)),
             (CHORD, V * PERIOD * SINC_HALF), (MID_HEADING, th + HALF_TURN))
    f = sp.Matrix([X + CHORD * sp.cos(MID_HEADING), Y + CHORD * sp.sin(MID_HEADING),
                   th + OMEGA * PERIOD, uL, uR, bg])
    return stmts, f, sp.Matrix([OMEGA + bg])


FIX_AGE = sp.Symbol("fix_age", real=True)


def retrodicted_fix(age=FIX_AGE) -> tuple[tuple[tuple[sp.Symbol, sp.Basic], ...], sp.Matrix]:
    """What a fix taken `age` seconds ago measures: the position then, the
    process statements run back over the age (h = -age, the wheel speeds
    held: the exact arc of (3) backwards), and the variance the process
    adds to it over the age (q_pose age per axis) beside r_fix. Returns
    (statements, (X, Y) then); with age 0 it is (X, Y) exactly."""
    stmts, f, _ = process_statements()
    late = {s: sp.Symbol(f"late_{s.name}", real=True) for s, _ in stmts}
    late[PERIOD] = -age
    return (tuple((late[s], e.xreplace(late)) for s, e in stmts),
            sp.Matrix(f[:2]).xreplace(late))


def inline(stmts, expr):
    """`expr` with the statements' symbols replaced by their expressions."""
    for sym, e in reversed(stmts):
        expr = expr.xreplace({sym: e})
    return expr


@cache
def model() -> Model:
    X, Y = STATE[:2]
    stmts, f, gyro = process_statements()
    f, gyro = inline(stmts, f), inline(stmts, gyro)
    x = sp.Matrix(STATE)
    fix = sp.Matrix([X, Y])
    return Model(f, f.jacobian(x), fix, fix.jacobian(x), gyro, gyro.jacobian(x))


@dataclass(frozen=True)
class Noise:
    """Process densities and measurement variances: `q_pose` (m^2/s and
    rad^2/s on X, Y, theta: unmodelled motion), `q_u` (1/s: the random walk
    of u_k, how fast slip may change), `q_b` ((rad/s)^2/s: the gyro bias
    walk); `r_fix` (m^2 per axis), `r_gyro` ((rad/s)^2 per sample).
    q_u = 1e-5 with the switch detector: on a synthetic drive (2 cm fixes at
    10 Hz, a 100 Hz gyro with 5e-3 rad/s noise) the slip estimates stay
    within 0.2 % RMS and re-enter a 2 % band within about 2 s of a switch;
    1e-3 lets them wander by 1 % RMS, 1e-6 without the detector does not
    follow a switch (tests/test_ekf_c.py measures it)."""
    q_pose: float = 1e-4
    q_u: float = 1e-5
    q_b: float = 1e-8
    r_fix: float = 4e-4
    r_gyro: float = 2.5e-5

    def Q(self, h: float) -> np.ndarray:  # noqa: N802 (the filter's letter)
        return np.array(process_noise(h, self.q_pose, self.q_u, self.q_b), float)


@cache
def compiled(geometry: tuple[float, float]):
    """NumPy functions (f, F, H_fix, gyro, H_gyro) of (state, inputs, h) with
    (b, r) = geometry substituted, lambdified from `model()` (sinc is the
    plant's: its series near 0, so driving straight is no singularity)."""
    m = model()
    subs = dict(zip(GEOMETRY, geometry, strict=True))
    args = (*STATE, *INPUTS, PERIOD)
    mk = lambda e: sp.lambdify(args, e.subs(subs), "numpy")  # noqa: E731
    return mk(m.f), mk(m.F), mk(m.H_fix), mk(m.gyro), mk(m.H_gyro)


def joseph_update(x, P, z, z_pred, H, R):
    """One measurement update, Joseph form: P+ = (I-KH) P (I-KH)^T + K R K^T.
    Returns (x+, P+, normalised innovation squared)."""
    S = H @ P @ H.T + R
    nu = z - z_pred
    K = np.linalg.solve(S, H @ P).T
    IKH = np.eye(len(x)) - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T
    return x + K @ nu, 0.5 * (P + P.T), float(nu @ np.linalg.solve(S, nu))


def predict(fns, x, P, wheels, h, noise: Noise):
    """The time update: (f(x), F P F^T + Q h); `fns` from `compiled`."""
    f, F = fns[0], fns[1]
    args = (*x, *wheels, h)
    Fk = np.asarray(F(*args), float)
    return np.asarray(f(*args), float).ravel(), Fk @ P @ Fk.T + noise.Q(h)


def update_gyro(fns, x, P, wheels, h, omega_gyro, noise: Noise):
    """The gyro update: (x+, P+, NIS, innovation)."""
    g, H_g = fns[3], fns[4]
    a = (*x, *wheels, h)
    z_pred = np.asarray(g(*a), float).ravel()
    x, P, nis = joseph_update(x, P, np.array([omega_gyro]), z_pred, np.asarray(H_g(*a), float),
                              np.array([[noise.r_gyro]]))
    return x, P, nis, omega_gyro - z_pred[0]


def update_fix(fns, x, P, wheels, h, fix, noise: Noise, age: float = 0.0):
    """The fix update (ungated) of a fix taken `age` seconds ago: compared
    with the pose then, the process model run back over the age with the
    wheel speeds held (`retrodicted_fix`): (x+, P+, NIS, innovation)."""
    f, H_fix = fns[0], fns[2]
    H = np.asarray(H_fix(*x, *wheels, h), float)
    with np.errstate(invalid="ignore", divide="ignore"):  # sin(x)/x, unselected, at age 0
        z_pred = np.asarray(f(*x, *wheels, -age), float).ravel()[:2]
    x_new, P_new, nis = joseph_update(x, P, np.asarray(fix, float), z_pred, H,
                                      np.eye(2) * (noise.r_fix + noise.q_pose * age))
    return x_new, P_new, nis, np.asarray(fix, float) - z_pred


@dataclass(frozen=True)
class Trace:
    """The filter over a stream: per sample, the state `x` (n, 6) and the
    covariance `P` (n, 6, 6) after the sample's updates, the gyro update's
    NIS, the fix's NIS (NaN without a fix) and whether the fix was gated
    (NIS above the gate: not used)."""
    x: np.ndarray
    P: np.ndarray
    nis_gyro: np.ndarray
    nis_fix: np.ndarray
    gated: np.ndarray
    switched: np.ndarray


def trace(geometry, h, wheels, gyro, fixes, x0, P0, noise: Noise = Noise(),
          gate: float = math.inf, detector: Detector = Detector(), ages=0.0) -> Trace:
    """The filter over a stream: each sample, predict over h (a scalar or
    one period per sample) with the held wheel speeds, the gyro update, and
    the fix update where `fixes` has a row without NaN, unless its NIS
    exceeds `gate` (`ages`: how old each fix is, s, a scalar or one per
    sample); then the switch detector."""
    fns = compiled(tuple(geometry))
    x, P = np.asarray(x0, float), np.asarray(P0, float)
    n = len(gyro)
    hs = np.broadcast_to(np.asarray(h, float), (n,))
    age = np.broadcast_to(np.asarray(ages, float), (n,))
    xs, Ps = np.zeros((n, 6)), np.zeros((n, 6, 6))
    nis_g, nis_f, gated = np.zeros(n), np.full(n, np.nan), np.zeros(n, bool)
    switched, timer, count, fix_timer = np.zeros(n, bool), 0.0, 0, 0.0
    for k in range(n):
        x, P = predict(fns, x, P, wheels[k], hs[k], noise)
        timer -= min(timer, hs[k])
        fix_timer -= min(fix_timer, hs[k])
        x, P, nis_g[k], _ = update_gyro(fns, x, P, wheels[k], hs[k], gyro[k], noise)
        if not np.isnan(fixes[k, 0]):
            x_f, P_f, nis_f[k], _ = update_fix(fns, x, P, wheels[k], hs[k], fixes[k], noise,
                                               age[k])
            gated[k] = nis_f[k] > gate
            if not gated[k]:
                x, P = x_f, P_f
            # the detector's bookkeeping of every fix, used or gated
            count = count + 1 if nis_f[k] > detector.gate_fix else 0
            fix_timer = detector.bias_fix_window
        alarm = nis_g[k] > detector.gate_gyro or count >= 2
        if alarm and timer <= 0 and detector.variance > 0:
            pose = count >= 2  # the fixes alarmed: the pose's prior widens too
            vp = detector.variance_position if pose else 0.0
            vh = detector.variance_heading if pose else 0.0
            vb = detector.variance_bias if fix_timer > 0 else 0.0  # fixes to pull it back
            P = P + np.diag([vp, vp, vh, detector.variance, detector.variance, vb])
            timer, count, switched[k] = detector.refractory, 0, True
        xs[k], Ps[k] = x, P
    return Trace(xs, Ps, nis_g, nis_f, gated, switched)


def run(geometry, h, wheels, gyro, fixes, x0, P0, noise: Noise = Noise()):
    """The filter over a stream sampled at h: `wheels` (n, 2) wheel speeds
    held over each period, `gyro` (n,) yaw rates, `fixes` (n, 2) with NaN
    rows where no fix arrived. Returns the states (n, 6), the covariances'
    diagonals (n, 6) and the fixes' normalised innovations squared."""
    t = trace(geometry, h, wheels, gyro, fixes, x0, P0, noise)
    return t.x, np.diagonal(t.P, axis1=1, axis2=2).copy(), t.nis_fix[~np.isnan(t.nis_fix)]
