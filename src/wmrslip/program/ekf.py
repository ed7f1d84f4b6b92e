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


@cache
def model() -> Model:
    X, Y, th, uL, uR, bg = STATE
    wL, wR = INPUTS
    v, w = body_velocity_u(wL, wR, uL, uR)
    # the exact arc of (3) as the plant computes it (program.plant): chord
    # v h sinc(omega h / 2) along the period's middle heading
    half = w * PERIOD / 2
    chord = v * PERIOD * sinc(half)
    f = sp.Matrix([X + chord * sp.cos(th + half), Y + chord * sp.sin(th + half),
                   th + w * PERIOD, uL, uR, bg])
    x = sp.Matrix(STATE)
    fix = sp.Matrix([X, Y])
    gyro = sp.Matrix([w + bg])
    return Model(f, f.jacobian(x), fix, fix.jacobian(x), gyro, gyro.jacobian(x))


@dataclass(frozen=True)
class Noise:
    """Process densities and measurement variances: `q_pose` (m^2/s and
    rad^2/s on X, Y, theta: unmodelled motion), `q_u` (1/s: the random walk
    of u_k, how fast slip may change), `q_b` ((rad/s)^2/s: the gyro bias
    walk); `r_fix` (m^2 per axis), `r_gyro` ((rad/s)^2 per sample)."""
    q_pose: float = 1e-4
    q_u: float = 1e-3
    q_b: float = 1e-8
    r_fix: float = 4e-4
    r_gyro: float = 2.5e-5

    def Q(self, h: float) -> np.ndarray:  # noqa: N802 (the filter's letter)
        return np.diag([self.q_pose, self.q_pose, self.q_pose, self.q_u, self.q_u,
                        self.q_b]) * h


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


def run(geometry, h, wheels, gyro, fixes, x0, P0, noise: Noise = Noise()):
    """The filter over a stream sampled at h: `wheels` (n, 2) wheel speeds
    held over each period, `gyro` (n,) yaw rates, `fixes` (n, 2) with NaN
    rows where no fix arrived. Returns the states (n, 6), the covariances'
    diagonals (n, 6) and the fixes' normalised innovations squared."""
    f, F, H_fix, g, H_g = compiled(tuple(geometry))
    x, P = np.asarray(x0, float), np.asarray(P0, float)
    Q = noise.Q(h)
    xs, ds, nis = [], [], []
    for k in range(len(gyro)):
        wl, wr = wheels[k]
        args = (*x, wl, wr, h)
        x_pred = np.asarray(f(*args), float).ravel()
        Fk = np.asarray(F(*args), float)
        P = Fk @ P @ Fk.T + Q
        x = x_pred
        a = (*x, wl, wr, h)
        x, P, _ = joseph_update(x, P, np.array([gyro[k]]), np.asarray(g(*a), float).ravel(),
                                np.asarray(H_g(*a), float), np.array([[noise.r_gyro]]))
        if not np.isnan(fixes[k, 0]):
            a = (*x, wl, wr, h)
            x, P, e = joseph_update(x, P, fixes[k], x[:2], np.asarray(H_fix(*a), float),
                                    np.eye(2) * noise.r_fix)
            nis.append(e)
        xs.append(x)
        ds.append(np.diag(P).copy())
    return np.array(xs), np.array(ds), np.array(nis)
