"""The steady-state spread of the loop under its sensors' white noise.

The sampled loop as it runs with fixes at their own rate (one fix every N
samples, each `lag` samples late, the samples between read the prediction)
is periodic with period N samples. At a line or circle reference it has a
converged periodic motion (a fixed point of the N-sample map; with a fix
every sample, on time, it is `sampled.equilibrium`'s fixed point). About it
the loop is linear to first order in the noise:

    x_{k+1} = J_k x_k + B_k n_k,   n_k = (fix X, fix Y, gyro) noise,

with J_k, B_k the Jacobian of `sampled.reduced_map(multirate=True)` at
sample k of the motion. Over one period the covariance obeys the periodic
Lyapunov equation

    P_0 = M P_0 M^T + W,   M = J_{N-1} ... J_0,
    W = sum_k (J_{N-1} ... J_{k+1}) B_k Q_k B_k^T (J_{N-1} ... J_{k+1})^T,

Q_k = diag(sigma_p^2, sigma_p^2, sigma_g^2) on a fix sample, diag(0, 0,
sigma_g^2) between fixes (sigma_g the gyro's white noise per sample). Its
solution is propagated over the period; the predicted standard deviation
of each coordinate is that of the whole period (the mean of P_k's
diagonal), which is what a run's time series measures. M's spectral radius
is the multi-rate loop's (in floats: a figure, not a certificate).

What this leaves out, and says so: second-order effects of the noise (a
nonlinearity seen through a large spread: the projection, the wheel limit,
the arc tangent of a heading error of tenths of a radian), outliers and
outages (not white), and the gyro bias walk (the bias is constant here).
"""

import math
from dataclasses import dataclass

import numpy as np

from wmrslip.program import sampled
from wmrslip.program.step import Variant

# The coordinates whose spread is reported: (name, unit, how it is formed
# from the reduced state x: an index or a function of x).
REPORTED = ("along_track", "cross_track", "heading", "heading_estimate", "a_hat_L",
            "a_hat_R", "b_hat", "omega_L", "omega_R")
NEWTON_ITERATIONS = 30


@dataclass(frozen=True)
class SensorSpec:
    """The sensors the spread is predicted for: `xy_std` m of white noise on
    each fix's X and Y, one fix every `fix_every` samples, each `lag`
    samples late (the fix describes the pose lag Ts before it arrives),
    `gyro_std` rad/s of white noise on each gyro sample."""
    xy_std: float
    fix_every: int = 1
    lag: int = 0
    gyro_std: float = 0.0

    def __post_init__(self):
        for name in ("xy_std", "gyro_std"):
            x = getattr(self, name)
            if not (math.isfinite(x) and x >= 0):
                raise ValueError(f"{name}: {x!r} is not a finite number >= 0")
        if self.fix_every < 1 or self.lag < 0:
            raise ValueError(f"fix_every {self.fix_every} must be >= 1 and lag {self.lag} >= 0")


@dataclass(frozen=True)
class Spread:
    """The predicted spread at one reference: `std` and `mean` of each of
    REPORTED over the period (b_hat only for the bias observer), the period
    map's spectral radius (floats), the samples per period, and `bias`: how
    far the noise moves each mean from the noise-free motion, to second
    order (the map's curvature seen through the covariance)."""
    std: dict
    mean: dict
    radius: float
    period: int
    bias: dict      # the noise-induced shift of each mean (second order)


def _schedule(spec: SensorSpec, Ts: float) -> list[tuple[float, float]]:
    """(fix_valid, fix_age) of each sample of the period: a fix at sample
    0, the prediction after it."""
    return [(1.0, spec.lag * Ts)] + [(0.0, 0.0)] * (spec.fix_every - 1)


class _Period:
    def __init__(self, prog: sampled.Program, p: dict, spec: SensorSpec):
        self.prog, self.spec = prog, spec
        self.params = [{**p, "fix_valid": v, "fix_age": age}
                       for v, age in _schedule(spec, p["Ts"])]

    def run(self, x0: np.ndarray):
        """The states and Jacobians along one period from x0."""
        xs, Js, x = [], [], x0
        for p in self.params:
            vals, _ = self.prog.values(x, p)
            f, J = self.prog.mode_at(vals).floats([*x, *(p[s.name] for s in self.prog.map.params)])
            xs.append(x)
            Js.append(np.array(J, float))
            x = np.array(f, float)
        return xs, Js, x


def _monodromy(Js) -> np.ndarray:
    M = np.eye(len(Js[0]))
    for J in Js:
        M = J @ M
    return M


def periodic_motion(period: _Period, start: np.ndarray):
    """The fixed point of the period map (Newton), its states and Jacobians."""
    x = np.array(start, float)
    eye = np.eye(len(x))
    for _ in range(NEWTON_ITERATIONS):
        xs, Js, end = period.run(x)
        r = end - x
        if not np.all(np.isfinite(r)):
            raise sampled.NoEquilibrium("the period map is not finite near the converged motion")
        dx = np.linalg.lstsq(_monodromy(Js) - eye, -r, rcond=1e-13)[0]
        x = x + dx
        if np.max(np.abs(dx)) <= 1e-14 * (1 + np.max(np.abs(x))):
            break
    xs, Js, end = period.run(x)
    residual = float(np.max(np.abs(end - x)))
    if not residual <= 1e-9 * (1 + float(np.max(np.abs(x)))):
        raise sampled.NoEquilibrium(f"no periodic motion near the converged one "
                                    f"(residual {residual:.2g})")
    return xs, Js


def solve_lyapunov(M: np.ndarray, W: np.ndarray) -> np.ndarray:
    """P = M P M^T + W for a Schur-stable M (the vectorised linear system)."""
    n = len(M)
    P = np.linalg.solve(np.eye(n * n) - np.kron(M, M), W.reshape(-1)).reshape(n, n)
    return (P + P.T) / 2


def _readout(names: list[str], observer: str):
    """Row vectors forming each REPORTED quantity from the reduced state."""
    at = {n: i for i, n in enumerate(names)}
    n = len(names)

    def row(**weights):
        v = np.zeros(n)
        for k, w in weights.items():
            v[at[k]] = w
        return v
    rows = {"along_track": row(p1=1.0), "cross_track": row(p2=1.0), "heading": row(phi=1.0),
            "heading_estimate": row(heading_error_out=1.0),
            "a_hat_L": row(a_hat_L=1.0), "a_hat_R": row(a_hat_R=1.0),
            "omega_L": row(omega_L_out=1.0), "omega_R": row(omega_R_out=1.0)}
    if observer == "bias":
        rows["b_hat"] = row(b_hat=1.0)
    return rows


def spread(gains, v_r: float, omega_r: float, spec: SensorSpec,
           slip: tuple[float, float] | None = None) -> Spread:
    """The predicted steady-state spread of the loop of `gains` at the
    line (omega_r = 0) or circle reference (v_r, omega_r) under `spec`'s
    noise, at the true slip `slip` (default `sampled.slip(gains)`; strictly
    inside [a_min, a_max], where the projection is inactive)."""
    prog = sampled.program_multirate(Variant.of(gains))
    p = sampled.parameters(gains, v_r, omega_r)
    if slip is not None:
        if not all(gains.a_min < a < gains.a_max for a in slip):
            raise ValueError(f"slip {list(slip)}: the prediction needs each a_k strictly "
                             f"inside [a_min, a_max] = [{gains.a_min:g}, {gains.a_max:g}], "
                             f"where the projection is inactive")
        p["a_L"], p["a_R"] = slip
    names = [s.name for s in prog.map.state]
    period = _Period(prog, p, spec)
    start = np.array(prog.ideal({**p, "fix_valid": 1.0, "fix_age": 0.0}), float)
    xs, Js = periodic_motion(period, start)
    noise = [names.index(n) for n in sampled.NOISE]
    n = len(names)
    Qs = []
    for fix_valid, _ in _schedule(spec, p["Ts"]):
        Q = np.zeros((n, n))
        Q[noise[0], noise[0]] = Q[noise[1], noise[1]] = fix_valid * spec.xy_std**2
        Q[noise[2], noise[2]] = spec.gyro_std**2
        Qs.append(Q)
    # The state at a period's start carries no noise of its own: the noise
    # coordinates are set, sample by sample, to Q_k.
    keep = np.ones(n)
    keep[noise] = 0
    Js_in = [J * keep[None, :] for J in Js]   # the noise coordinates' columns apart
    Bs = [J * (1 - keep)[None, :] for J in Js]
    M = _monodromy(Js_in)
    W = np.zeros((n, n))
    for J_in, B, Q in zip(Js_in, Bs, Qs, strict=True):
        W = J_in @ W @ J_in.T + B @ Q @ B.T
    radius = float(np.max(np.abs(np.linalg.eigvals(M))))
    if not radius < 1:
        raise sampled.NoEquilibrium(f"the multi-rate loop is not stable at this reference "
                                    f"(period map radius {radius:.6f})")
    P = solve_lyapunov(M, W)
    rows = _readout(names, gains.variant)
    var = {k: 0.0 for k in rows}
    mean = {k: 0.0 for k in rows}
    # P_k at each sample of the period (cyclic: P_N = P_0); WATCHED at
    # sample k are what sample k - 1 commanded, so the period's sum is that
    # of every sample's command.
    Ps = []
    for x, J_in, B, Q in zip(xs, Js_in, Bs, Qs, strict=True):
        Ps.append(P)
        for k, c in rows.items():
            var[k] += float(c @ P @ c)
            mean[k] += float(c @ x)
        P = J_in @ P @ J_in.T + B @ Q @ B.T
    N = len(xs)
    shift = _mean_shift(period, xs, Js_in, [P + Q for P, Q in zip(Ps, Qs, strict=True)])
    return Spread({k: math.sqrt(max(v, 0.0) / N) for k, v in var.items()},
                  {k: m / N for k, m in mean.items()}, radius, N,
                  {k: float(np.mean([c @ d for d in shift])) for k, c in rows.items()})


def _second_order(period: _Period, k: int, x: np.ndarray, C: np.ndarray) -> np.ndarray:
    """E[F_k(x + e)] - F_k(x) for e of covariance C, to second order: half
    the Hessian contracted with C, by central second differences along C's
    principal axes at +-1 std (the sigma points; exact for a quadratic)."""
    p = period.params[k]
    f0 = np.array(period.prog.values(x, p)[1], float)
    out = np.zeros_like(f0)
    variances, axes = np.linalg.eigh((C + C.T) / 2)
    for var, axis in zip(variances, axes.T, strict=True):
        if var <= 0:
            continue
        h = math.sqrt(var) * axis
        up, down = (np.array(period.prog.values(x + s * h, p)[1], float) for s in (1, -1))
        out += (up - 2 * f0 + down) / 2
    return out


def _mean_shift(period: _Period, xs, Js_in, Cs) -> list[np.ndarray]:
    """The noise-induced shift of the mean motion at each sample of the
    period, to second order in the noise: delta_{k+1} = J_k delta_k + b_k,
    b_k the map's curvature seen through the covariance C_k at sample k,
    periodic (delta_N = delta_0)."""
    bs = [_second_order(period, k, x, C) for k, (x, C) in enumerate(zip(xs, Cs, strict=True))]
    carried = np.zeros(len(xs[0]))
    for J, b in zip(Js_in, bs, strict=True):
        carried = J @ carried + b
    d = np.linalg.solve(np.eye(len(carried)) - _monodromy(Js_in), carried)
    out = []
    for J, b in zip(Js_in, bs, strict=True):
        out.append(d)
        d = J @ d + b
    return out


__all__ = ["REPORTED", "SensorSpec", "Spread", "periodic_motion", "solve_lyapunov", "spread"]
