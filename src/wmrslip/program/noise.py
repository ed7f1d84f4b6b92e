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


@dataclass(frozen=True)
class Linearised:
    """The multi-rate loop about its converged periodic motion, one period
    of it: x_{k+1} = J_k x_k + B_k n_k at sample k (x the reduced state,
    n_k = (fix X, fix Y, gyro) noise; B_k's fix columns zero between
    fixes). `xs` the motion's states, `names` the state's coordinates,
    `rows` the readout of each REPORTED quantity (`_readout`), `period`
    what `_second_order` re-evaluates."""
    names: list
    xs: list
    J: list          # n x n, the noise coordinates' columns zero
    B: list          # n x 3
    fix: list        # 1.0 on a fix sample, 0.0 between fixes
    rows: dict
    period: _Period

    @property
    def monodromy(self) -> np.ndarray:
        return _monodromy(self.J)


def linearise(gains, v_r: float, omega_r: float, spec: SensorSpec,
              slip: tuple[float, float] | None = None) -> Linearised:
    """The loop of `gains` at the line (omega_r = 0) or circle reference
    (v_r, omega_r) under `spec`'s fix schedule, linearised about its
    periodic motion at the true slip `slip` (default `sampled.slip(gains)`;
    strictly inside [a_min, a_max], where the projection is inactive)."""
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
    # The state at a sample's start carries no noise of its own: the noise
    # coordinates are set, sample by sample, to n_k (the fix's only on a
    # fix sample).
    keep = np.ones(len(names))
    keep[noise] = 0
    fix = [v for v, _ in _schedule(spec, p["Ts"])]
    Bs = [J[:, noise] * np.array([f, f, 1.0])[None, :] for J, f in zip(Js, fix, strict=True)]
    return Linearised(names, xs, [J * keep[None, :] for J in Js], Bs, fix,
                      _readout(names, gains.variant), period)


def _stable_radius(eigenvalues) -> float:
    """The period map's spectral radius; NoEquilibrium unless it is below 1."""
    radius = float(np.max(np.abs(eigenvalues)))
    if not radius < 1:
        raise sampled.NoEquilibrium(f"the multi-rate loop is not stable at this reference "
                                    f"(period map radius {radius:.6f})")
    return radius


def spread(gains, v_r: float, omega_r: float, spec: SensorSpec,
           slip: tuple[float, float] | None = None) -> Spread:
    """The predicted steady-state spread of the loop of `gains` at the
    line (omega_r = 0) or circle reference (v_r, omega_r) under `spec`'s
    white noise, at the true slip `slip` (`linearise`)."""
    return spread_of(linearise(gains, v_r, omega_r, spec, slip), spec)


def spread_of(lin: Linearised, spec: SensorSpec) -> Spread:
    """`spread` of a loop linearised under `spec`'s fix schedule."""
    n = len(lin.names)
    Q = np.diag([spec.xy_std**2, spec.xy_std**2, spec.gyro_std**2])
    M = lin.monodromy
    W = np.zeros((n, n))
    for J, B in zip(lin.J, lin.B, strict=True):
        W = J @ W @ J.T + B @ Q @ B.T
    radius = _stable_radius(np.linalg.eigvals(M))
    P = solve_lyapunov(M, W)
    var = {k: 0.0 for k in lin.rows}
    mean = {k: 0.0 for k in lin.rows}
    # P_k at each sample of the period (cyclic: P_N = P_0); WATCHED at
    # sample k are what sample k - 1 commanded, so the period's sum is that
    # of every sample's command.
    Cs = []
    at = [lin.names.index(k) for k in sampled.NOISE]
    for x, J, B, fix in zip(lin.xs, lin.J, lin.B, lin.fix, strict=True):
        noise_cov = np.zeros((n, n))     # this sample's noise coordinates, for the shift
        noise_cov[np.ix_(at, at)] = np.diag([fix, fix, 1.0]) @ Q
        Cs.append(P + noise_cov)
        for k, c in lin.rows.items():
            var[k] += float(c @ P @ c)
            mean[k] += float(c @ x)
        P = J @ P @ J.T + B @ Q @ B.T
    N = len(lin.xs)
    shift = _mean_shift(lin.period, lin.xs, lin.J, Cs)
    return Spread({k: math.sqrt(max(v, 0.0) / N) for k, v in var.items()},
                  {k: m / N for k, m in mean.items()}, radius, N,
                  {k: float(np.mean([c @ d for d in shift])) for k, c in lin.rows.items()})


@dataclass(frozen=True)
class PeakGains:
    """The loop's peak-to-peak gains at one reference: for each REPORTED
    quantity y, limsup |y - y*| <= position[y] delta_p + gyro[y] delta_g
    for every noise sequence with |(fix X, fix Y) error| <= delta_p (the
    Euclidean norm) and |gyro error| <= delta_g, to first order in the
    noise (the linearised loop; the nonlinear one adds O(delta^2)).
    `converged`: the series' tail bound fell below PEAK_TOL of its sum
    (else the figures are still upper bounds, looser)."""
    position: dict
    gyro: dict
    period: int
    converged: bool


# The peak gains' series is summed in blocks over which the period map
# shrinks by PEAK_SHRINK (so the norm that bounds the tail contracts by a
# fair factor), in chunks of about PEAK_CHUNK samples, until the bound on
# what is left is below PEAK_TOL of the sum (or after PEAK_BLOCKS blocks).
PEAK_SHRINK, PEAK_CHUNK, PEAK_TOL, PEAK_BLOCKS = 0.5, 2000, 1e-4, 200
PEAK_SLOW = 0.5 ** (1 / 50000)      # a mode halving over more samples than this is split off


def _channel_norms(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row sums of each input sample's response norm: Z's columns are
    (fix X, fix Y, gyro) per input sample; the fix pair's Euclidean norm
    (the worst fix error of length delta_p points along it) and the
    gyro's absolute value."""
    Z = Z.reshape(Z.shape[0], -1, 3)
    return np.hypot(Z[..., 0], Z[..., 1]).sum(axis=1), np.abs(Z[..., 2]).sum(axis=1)


def peak_gains(lin: Linearised) -> PeakGains:
    """The l1 norm of the linearised loop's impulse response from each
    noise channel to each REPORTED quantity, at its worst over the period's
    phases: the exact peak-to-peak gain of x_{k+1} = J_k x_k + B_k n_k
    (the worst noise sequence points each sample's error along its
    response, so the bound is reached).

    At phase f of a period, x_f = Phi(f, 0) x_0 + sum_{k<f} Phi(f, k+1)
    B_k n_k, and x_0 = sum_{m>=0} M^m G u_{-m-1} (M the monodromy, G =
    [Phi(N, k+1) B_k]_k, u a period's noise). The series is summed in
    blocks of periods; what is left after block q is bounded through a
    quadratic norm in which the block map contracts (P = M_b^T P M_b + I,
    ||M_b||_P <= kappa = sqrt(1 - 1/lambda_max(P))): for a row r,
    sum_{m>=q} |r M_b^m g| <= ||r M_b^q||_{P^-1} ||g||_P / (1 - kappa).
    So each figure is an upper bound (in floats) that the series meets to
    PEAK_TOL.

    A real mode slower than PEAK_SLOW per sample (an estimate adapted over
    hours, the bias at a tiny rho_b) would need a horizon of its time
    constant many times over: it is split off (M = M_f + sum_s lambda_s
    v_s w_s, the projector commuting with M) and summed in closed form,
    sum_m |lambda_s|^m |r v_s| |w_s g| = |r v_s| |w_s g| / (1 - |lambda_s|),
    beside the series of the rest (the triangle inequality between the
    parts: still an upper bound, exact where one part dominates)."""
    N, n = len(lin.J), len(lin.names)
    names = list(lin.rows)
    C = np.array([lin.rows[k] for k in names])               # q x n
    # Phi(f, 0) and the period's inputs Phi(f, k+1) B_k, k < f, per phase
    Phi, H = np.eye(n), np.zeros((n, 0))
    rows, intra_p, intra_g = [], [], []
    for J, B in zip(lin.J, lin.B, strict=True):
        rows.append(C @ Phi)
        p_, g_ = _channel_norms(C @ H) if H.shape[1] else (np.zeros(len(C)),) * 2
        intra_p.append(p_)
        intra_g.append(g_)
        Phi, H = J @ Phi, np.hstack([J @ H, B])
    M, G = Phi, H                                             # n x n, n x 3N
    R = np.vstack(rows)                                       # N q x n
    acc_p, acc_g = np.concatenate(intra_p), np.concatenate(intra_g)
    lam, V = np.linalg.eig(M)
    rho = _stable_radius(lam)
    slow = [i for i in range(n) if abs(lam[i]) > PEAK_SLOW ** N and lam[i].imag == 0]
    if slow and np.linalg.cond(V) < 1e8:
        Vs = V[:, slow].real
        Ws = np.linalg.inv(V)[slow].real                      # the left eigenvectors
        for lam_s, v_s, w_s in zip(lam[slow].real, Vs.T, Ws, strict=True):
            p_, g_ = _channel_norms(np.outer(R @ v_s, w_s @ G))
            acc_p, acc_g = acc_p + p_ / (1 - abs(lam_s)), acc_g + g_ / (1 - abs(lam_s))
        G = G - Vs @ (Ws @ G)                                  # the rest: (I - P_s) G
        M = M - (Vs * lam[slow].real) @ Ws                     # M_f
        rho = float(np.max(np.abs(np.linalg.eigvals(M))))
    periods = 1 if rho == 0 else max(1, math.ceil(math.log(PEAK_SHRINK) / math.log(rho)))
    per_chunk = max(1, PEAK_CHUNK // N)
    chunks, Mm = [], np.eye(n)          # [M^m G for m in the chunk], m < periods
    for start in range(0, periods, per_chunk):
        cols = []
        for _ in range(min(per_chunk, periods - start)):
            cols.append(Mm @ G)
            Mm = M @ Mm
        chunks.append(np.hstack(cols))
    Mb = Mm                                                   # M^periods
    P = solve_lyapunov(Mb.T, np.eye(n))
    p_eig = np.linalg.eigvalsh(P)
    if not (np.all(np.isfinite(p_eig)) and p_eig[0] > 0):
        raise sampled.NoEquilibrium("the multi-rate loop is not stable at this reference "
                                    "(no quadratic norm in which it contracts)")
    kappa = math.sqrt(max(0.0, 1 - 1 / p_eig[-1]))

    def p_norms(cols):       # sum over input samples of ||column||_P
        return float(np.sqrt(np.einsum("ij,ik,kj->j", cols, P, cols)).sum())
    ins = [Z.reshape(n, -1, 3) for Z in chunks]
    tail_in_p = sum(p_norms(Z[..., 0]) + p_norms(Z[..., 1]) for Z in ins)  # hypot <= |a|+|b|
    tail_in_g = sum(p_norms(Z[..., 2]) for Z in ins)
    Pinv = np.linalg.inv(P)
    converged = False
    for _ in range(PEAK_BLOCKS):
        for Z in chunks:
            p_, g_ = _channel_norms(R @ Z)
            acc_p, acc_g = acc_p + p_, acc_g + g_
        R = R @ Mb
        r_norm = np.sqrt(np.einsum("ij,jk,ik->i", R, Pinv, R)) / (1 - kappa)
        tail_p, tail_g = r_norm * tail_in_p, r_norm * tail_in_g
        if np.all(tail_p <= PEAK_TOL * acc_p) and np.all(tail_g <= PEAK_TOL * acc_g):
            converged = True
            break
    gp = (acc_p + tail_p).reshape(N, len(names)).max(axis=0)
    gg = (acc_g + tail_g).reshape(N, len(names)).max(axis=0)
    return PeakGains(dict(zip(names, map(float, gp), strict=True)),
                     dict(zip(names, map(float, gg), strict=True)), N, converged)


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


__all__ = ["REPORTED", "Linearised", "PeakGains", "SensorSpec", "Spread", "linearise",
           "peak_gains", "periodic_motion", "solve_lyapunov", "spread", "spread_of"]
