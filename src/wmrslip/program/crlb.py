"""The Cramér–Rao bound on the slip factors a_L, a_R from a stream of
position fixes (and the gyro), over a window of steady motion.

What a sensor suite allows at best, whatever the estimator: the inverse of
the Fisher information of the parameters behind the fixes. The motion is the
converged motion of a line or circle (v_r, omega_r) at true slip (a_L, a_R):
the wheels turn at the commanded speeds omega_k = a_k (v_r -/+ b omega_r/2)/r
of the wheel map (15), and the robot moves along the exact arc of (3) with
the body velocities of (4) written in u_k = 1/a_k, which are linear in u
(program.ekf: the EKF peer's process model, the same one-period plant). The
parameters are (X0, Y0, theta0, u_L, u_R, b_g): the pose at the window's
start, the slip factors and the gyro bias. `known` removes those the
estimator is given (the pose before a switch, a calibrated bias).

Fixes: sigma_p white per axis at fix_rate, the first one at the window's
start. Gyro (optional): sigma_g white per sample of period Ts, reading
omega + b_g. Fisher information of the initial parameters, accumulated over
the window, J = sum_j Phi_j^T H^T R^-1 H Phi_j with Phi_j = d x_j / d x_0
the product of the process Jacobians along the true motion (over one fix
interval each: the arc is exact for any period); the bound on a_k relative
to a_k is sqrt((J^-1)_uu) / u_k (first order: d a / a = -d u / u).
"""

from dataclasses import dataclass

import numpy as np

from wmrslip.program import ekf

PARAMETERS = ("X0", "Y0", "theta0", "u_L", "u_R", "b_g")
# The slip band of the re-entry metric: an estimate within 2 % of the truth.
BAND = 0.02
# The CRLB time asks a 3-sigma estimate inside the band.
SIGMAS = 3.0


@dataclass(frozen=True)
class Sensors:
    sigma_p: float            # m, per axis, white
    fix_rate: float           # Hz
    gyro_std: float | None    # rad/s per sample of Ts (None: no gyro)
    Ts: float = 0.001         # s, the gyro's (and the loop's) period


@dataclass(frozen=True)
class Bound:
    t: np.ndarray             # s: the window's length at each fix
    rel_std: np.ndarray       # (n, 2): CRLB std of a_L, a_R relative to a_k, per window
    known: tuple[str, ...]

    def at(self, window: float) -> tuple[float, float]:
        """The relative bound on (a_L, a_R) from a window of `window` s."""
        i = int(np.searchsorted(self.t, window + 1e-12, side="right")) - 1
        if i < 0:
            return (np.inf, np.inf)
        return tuple(float(x) for x in self.rel_std[i])

    def time_to_band(self, band: float = BAND, sigmas: float = SIGMAS) -> float:
        """The shortest window after which the bound allows a `sigmas`-sigma
        estimate of both factors inside `band` (inf: not within the window)."""
        ok = np.flatnonzero(sigmas * self.rel_std.max(axis=1) <= band)
        return float(self.t[ok[0]]) if len(ok) else float("inf")


def commanded_wheels(geometry, v_r: float, omega_r: float, a: tuple[float, float]):
    """(15) at the converged motion: the wheel speeds that give (v_r, omega_r)."""
    b, r = geometry
    return (a[0] * (v_r - b * omega_r / 2) / r, a[1] * (v_r + b * omega_r / 2) / r)


def bound(geometry, v_r: float, omega_r: float, a: tuple[float, float], sensors: Sensors,
          window: float, known: tuple[str, ...] = ("X0", "Y0", "theta0")) -> Bound:
    """The bound after every fix of a `window` s stream. `known`: parameters
    given to the estimator (removed from the information); b_g is removed
    too when there is no gyro (nothing then measures it)."""
    if not (sensors.sigma_p > 0 and sensors.fix_rate > 0 and window > 0 and sensors.Ts > 0):
        raise ValueError("crlb: sigma_p, fix_rate, window and Ts must be positive")
    if sensors.gyro_std is not None and not sensors.gyro_std > 0:
        raise ValueError("crlb: gyro_std must be positive (or None: no gyro)")
    unknown = [i for i, p in enumerate(PARAMETERS) if p not in known
               and not (p == "b_g" and sensors.gyro_std is None)]
    f, F, H_fix, _, H_gyro = ekf.compiled(tuple(geometry))
    wheels = commanded_wheels(geometry, v_r, omega_r, a)
    period = 1.0 / sensors.fix_rate  # the process model is exact for any period
    x = np.array([0.0, 0.0, 0.0, 1 / a[0], 1 / a[1], 0.0])
    phi, J_fix = np.eye(6), np.zeros((6, 6))
    with np.errstate(invalid="ignore", divide="ignore"):  # sinc's unselected branch
        H_p = np.asarray(H_fix(*x, *wheels, period), float)
        # The gyro reads omega + b_g: its row touches only (u_L, u_R, b_g), which
        # stay constant, so each sample adds the same information.
        h_g = np.asarray(H_gyro(*x, *wheels, period), float)
        J_gyro = (h_g.T @ h_g / sensors.gyro_std**2 if sensors.gyro_std is not None
                  else np.zeros((6, 6)))
        times, rel = [], []
        for j in range(int(np.floor(window * sensors.fix_rate + 1e-9)) + 1):
            t = j * period
            H = H_p @ phi  # d(fix j) / d(parameters at the window's start)
            J_fix += H.T @ H / sensors.sigma_p**2
            J = J_fix + np.floor(t / sensors.Ts + 1e-9) * J_gyro
            times.append(t)
            rel.append(_relative_std(J[np.ix_(unknown, unknown)], unknown, x))
            args = (*x, *wheels, period)
            phi = np.asarray(F(*args), float) @ phi
            x = np.asarray(f(*args), float).ravel()
    return Bound(np.array(times), np.array(rel), tuple(known))


def _relative_std(J: np.ndarray, unknown: list[int], x: np.ndarray) -> tuple[float, float]:
    iu = [unknown.index(3), unknown.index(4)]
    try:
        cov = np.linalg.inv(J)
    except np.linalg.LinAlgError:
        return (np.inf, np.inf)
    if not np.all(np.isfinite(cov)) or np.linalg.cond(J) > 1e14:
        return (np.inf, np.inf)
    var = np.diag(cov)[iu]
    return tuple(float(np.sqrt(v) / x[3 + j]) if v > 0 else np.inf for j, v in enumerate(var))
