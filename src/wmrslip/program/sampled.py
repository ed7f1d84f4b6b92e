"""Sampled-data stability of the loop that ships, at its converged motion.

The sampled closed loop is the generated step (`step.build_step`: the
expressions the C computes) followed by the exact one-period plant
(`plant.build_plant`: (4) with the wheel speeds held over Ts), the gyro
reading the true yaw rate of the period just ended. For a reference of
constant v_r and omega_r (the line, omega_r = 0, and the circle) the
converged motion is an equilibrium of that loop seen from the reference:

Reduced coordinates. The step reads positions only through differences and
through the observer's zhat = (alpha, beta) + L (X, Y) (23), and headings
only through rotations, so the loop is invariant under rigid motions of the
plane. At each sample it is written in the frame of the reference at that
sample (reference at the origin, heading 0): the pose (p1, p2, phi), the
heading estimate zhat = (q3, q4) (the observer fields it moves are solved
from (23)), the slip estimates, the observer variant's other fields (the
bias estimate), (d1, d2) = X - X_prev, the true position less the
position the step read the sample before (with fix_weight 1 and a fix
every sample: the last position increment), the last applied (v, omega),
the gyro's reading and the heading estimate of the sample before (the
prediction reads it where fix_weight < 1). One sample maps these to the
next sample's, in the next sample's frame (the reference turns by omega_r Ts
along the arc of (5)). The map is built here from the step's and the
plant's straight-line code by substitution only: no equation is re-typed.

Its nonsmooth nodes are resolved at the converged motion: the wheel-speed
limit is inactive there (the converged motion's wheel speeds are checked
to lie strictly below it, else the reference is not one the robot can
follow at that slip), the plant's sinc takes the branch the point selects,
the observer's yaw-rate source is the gains' choice, and the projection of
the estimates onto [a_min, a_max] is inactive: the true slip (`slip`) lies
strictly inside the box, and so do the converged estimates. (With no slip,
a_k = a_min = 1, the estimates rest on the projection's bound, where the
clamp acts on half of the perturbations and no linearisation describes the
loop: simulation shows the clamp can hold a loop that the unclamped map
says is unstable, and the reverse.)

Linearisation. The Jacobian of the resolved map is derived symbolically
(the chain rule through the straight-line code, `sympy.diff` per
statement); the converged motion is the fixed point of the map, found by
Newton's method (it differs from the ideal e = 0 motion by O(Ts): the Euler
observer's heading lag, the chord of the position increment). The
spectral radius at the fixed point is bounded rigorously (`certify`):
the fixed point enclosed by Krawczyk's test in interval arithmetic
(mpmath `iv`, outward rounding), the Jacobian evaluated over that box, and
its eigenvalues enclosed by a similarity to its numerical eigenbasis with
Gershgorin's discs of the transformed interval matrix (the basis inverse
itself enclosed through the residual of its approximation). The radius
reported is that enclosure's upper bound: no rounding can make a radius
above 1 read below it.
"""

import math
from dataclasses import dataclass
from functools import cache

import mpmath
import numpy as np
import sympy as sp
from mpmath import iv

from wmrslip.design.control import TRACKING_S, tracking_polynomial
from wmrslip.design.symbols import k1, k2, k3, v_r, w_r
from wmrslip.program import diskcache, ranges, straightline
from wmrslip.program import plant as plant_module
from wmrslip.program.step import DEFAULT, OBSERVERS, ON_TIME_FIX, Variant, build_step, by_design

# The reference and the true slip of the converged motion.
V_R, W_R, A_L, A_R = (sp.Symbol(n, real=True) for n in ("v_r", "omega_r", "a_L", "a_R"))
REFERENCE = (V_R, W_R, A_L, A_R)


def _real(name: str) -> sp.Symbol:
    return sp.Symbol(name, real=True)


@dataclass(frozen=True)
class ReducedMap:
    """One sample of the closed loop in the reference's frame: `state`
    (reduced coordinates), `params` (the step's parameters and REFERENCE),
    `assignments` (straight-line code: the step's, then the plant's, in
    those symbols) and `next` (the next sample's reduced coordinates),
    with `ideal` the exact converged motion's coordinates to first order
    (e = 0, estimates exact: Newton's start)."""

    law: str
    observer: str
    state: tuple[sp.Symbol, ...]
    params: tuple[sp.Symbol, ...]
    assignments: tuple[tuple[sp.Symbol, sp.Expr], ...]
    next: tuple[sp.Expr, ...]
    ideal: tuple[sp.Expr, ...]


def _rotate_back(angle, x, y):
    """(x, y) in a frame turned by `angle`: R(angle)^T (x, y)."""
    c, s = sp.cos(angle), sp.sin(angle)
    return c * x + s * y, -s * x + c * y


# The noisy, multi-rate map's extra coordinates (`reduced_map(multirate=True)`).
NOISE = ("noise_X", "noise_Y", "noise_gyro")     # this sample's fix and gyro noise
WATCHED = ("omega_L_out", "omega_R_out", "heading_error_out")  # what the sample commands


@by_design
def reduced_map(variant: Variant = DEFAULT, multirate: bool = False) -> ReducedMap:
    """The sampled loop of `variant`'s law and observer in reduced coordinates.

    `multirate`: the loop as it runs with fixes at their own rate, late and
    noisy (the step's position read in full, not `ON_TIME_FIX`). Then
    `fix_valid` and `fix_age` are parameters of each sample; the state adds
    the sample's noise (`NOISE`: the fix's X, Y error and the gyro's, each
    mapped to 0, so their Jacobian columns are the noise's input matrix)
    and what the sample commands (`WATCHED`: the wheel speeds and the sine
    of the heading estimate's error, mapped from the sample, read by
    nothing). A late fix describes the pose `fix_age` before: the fix is
    the position moved back along the true heading at v_r, first order in
    the age (as the step's carry is)."""
    law, observer = variant.law, variant.observer
    step, plant = build_step(variant), plant_module.build_plant()
    obs = OBSERVERS[observer]
    S = {s.name: s for s in (*step.inputs, *step.state, *step.params)}
    # The observer fields its estimate (23) reads become the estimate itself.
    q = (_real("q3"), _real("q4"))
    moved = [x for x in obs.state if any(e.has(x) for e in obs.estimate(S))]
    (back,) = sp.solve([e - qi for e, qi in zip(obs.estimate(S), q, strict=True)], moved,
                       dict=True)
    carried = [x for x in obs.state if x not in moved]
    p1, p2, phi, d1, d2, gyro = (_real(n) for n in ("p1", "p2", "phi", "d1", "d2", "gyro"))
    # the heading estimate of the sample before: the prediction reads it
    # where a fix is weighted below 1 (fix_weight) or absent
    prev_heading = (S["cos_theta_hat_prev"], S["sin_theta_hat_prev"])
    state = (p1, p2, phi, *q, S["a_hat_L"], S["a_hat_R"], *carried, d1, d2, S["v_prev"],
             S["omega_prev"], gyro, *prev_heading)
    # Sample k in the reference's frame: the reference at the origin, heading 0.
    at = {S["X"]: p1, S["Y"]: p2, S["x_ref"]: 0, S["y_ref"]: 0, S["cos_theta_ref"]: 1,
          S["sin_theta_ref"]: 0, S["v_ref"]: V_R, S["omega_ref"]: W_R, S["omega_gyro"]: gyro,
          S["X_prev"]: p1 - d1, S["Y_prev"]: p2 - d2,
          **{x: e.xreplace({S["X"]: p1, S["Y"]: p2}) for x, e in back.items()}}
    if not multirate:
        at.update({S[n]: x for n, x in ON_TIME_FIX.items()})
    else:
        nX, nY, ng = (_real(n) for n in NOISE)
        state = (*state, nX, nY, ng, *(_real(n) for n in WATCHED))
        at.update({S["X"]: p1 - S["fix_age"] * V_R * sp.cos(phi) + nX,
                   S["Y"]: p2 - S["fix_age"] * V_R * sp.sin(phi) + nY,
                   S["omega_gyro"]: gyro + ng})
    program = [(sym, e.xreplace(at)) for sym, e in step.assignments]
    outputs = {n: sp.sympify(e).xreplace(at) for n, e in step.outputs}
    nxt = {n: sp.sympify(e).xreplace(at) for n, e in step.next_state}
    P = {s.name: s for s in (*plant.inputs, *plant.state, *plant.params)}
    rename = {sym: _real(f"plant_{sym.name}") for sym, _ in plant.assignments}
    into = {P["omega_L"]: outputs["omega_L"], P["omega_R"]: outputs["omega_R"],
            P["a_L"]: A_L, P["a_R"]: A_R, P["X"]: p1, P["Y"]: p2, P["theta"]: phi,
            P["distance"]: 0, P["b"]: S["b"], P["r"]: S["r"], P["h"]: S["Ts"], **rename}
    # the travelled distance feeds no one: not part of the loop
    program += [(rename[sym], e.xreplace(into)) for sym, e in plant.assignments
                if sym.name != "distance_next"]
    moved_to = {n: sp.sympify(e).xreplace(into) for n, e in plant.next_state}
    body = {n: sp.sympify(e).xreplace(into) for n, e in plant.outputs}
    # The reference over the period: (5) with constant v_r, omega_r is the
    # same arc as the plant's (3), from the origin with heading 0.
    turn = W_R * S["Ts"]
    half = turn / 2
    chord = V_R * S["Ts"] * plant_module.sinc(half)
    ref_x, ref_y = chord * sp.cos(half), chord * sp.sin(half)
    Xn, Yn = moved_to["X"], moved_to["Y"]
    zn = obs.estimate({**S, **{x.name: nxt[x.name] for x in moved}, "X": Xn, "Y": Yn})
    new = {p1: None, p2: None}
    new[p1], new[p2] = _rotate_back(turn, Xn - ref_x, Yn - ref_y)
    new[phi] = moved_to["theta"] - turn
    new[q[0]], new[q[1]] = _rotate_back(turn, *zn)
    # the position the step read (the fix itself with fix_weight 1, a fix every sample)
    new[d1], new[d2] = _rotate_back(turn, Xn - nxt["X_prev"], Yn - nxt["Y_prev"])
    new[gyro] = body["omega"]  # the true yaw rate of the period just ended
    for x in (S["a_hat_L"], S["a_hat_R"], *carried, S["v_prev"], S["omega_prev"]):
        new[x] = nxt[x.name]
    ideal = {p1: 0, p2: 0, phi: 0, q[0]: 1, q[1]: 0, S["a_hat_L"]: A_L, S["a_hat_R"]: A_R,
             **{x: 0 for x in carried}, S["v_prev"]: V_R, S["omega_prev"]: W_R, gyro: W_R,
             prev_heading[0]: 1, prev_heading[1]: 0}
    ideal[d1], ideal[d2] = _rotate_back(turn, ref_x, ref_y)
    params = (*step.params, *REFERENCE)
    c_prev, s_prev = prev_heading
    new[c_prev], new[s_prev] = _rotate_back(turn, nxt[c_prev.name], nxt[s_prev.name])
    if multirate:
        c_hat, s_hat = outputs["cos_theta_hat"], outputs["sin_theta_hat"]
        watched = (outputs["omega_L"], outputs["omega_R"],
                   s_hat * sp.cos(phi) - c_hat * sp.sin(phi))  # sin(theta_hat - theta)
        added = state[-len(NOISE) - len(WATCHED):]
        for x, e in zip(added, (0, 0, 0, *watched), strict=True):
            new[x] = e
        ideal.update({x: 0 for x in added})
        ideal[added[len(NOISE)]], ideal[added[len(NOISE) + 1]] = (   # (15), exact estimates
            A_L * (V_R - S["b"] * W_R / 2) / S["r"], A_R * (V_R + S["b"] * W_R / 2) / S["r"])
        params = (*step.params, S["fix_valid"], S["fix_age"], *REFERENCE)
    return ReducedMap(law, observer, state, params, tuple(program),
                      tuple(sp.sympify(new[x]) for x in state),
                      tuple(sp.sympify(ideal[x]) for x in state))


# -- the map at a point: its smooth pieces, compiled --------------------------

class _Mode:
    """The map's smooth code for one set of branches, linearised and
    compiled: `floats(x)` -> (next, jacobian); `intervals(x)` the same in
    interval arithmetic (compiled when first asked for: only the
    certification at T_s needs it)."""

    def __init__(self, args, res: straightline.Resolution, code, jac):
        self.resolution = res
        self.checks = tuple((c, c.free_symbols) for c in res.conditions)
        self._source = (args, code, [list(res.outputs), [list(r) for r in jac]])
        self.floats = straightline.compile_code(*self._source, "float", "sampled jacobian")
        self._intervals = None

    def intervals(self, x):
        if self._intervals is None:
            self._intervals = straightline.compile_code(*self._source, "interval",
                                                        "sampled jacobian")
        return self._intervals(x)


class Program:
    """A reduced map ready for evaluation: the whole code in floats (to
    decide the branches), and one `_Mode` per set of branches met."""

    def __init__(self, m: ReducedMap):
        self.map = m
        self.args = (*m.state, *m.params)
        self.symbols = (*self.args, *(s for s, _ in m.assignments))
        self._full = straightline.compile_code(self.args, m.assignments,
                                               [[s for s, _ in m.assignments], list(m.next)],
                                               "float", "sampled map")
        self._ideal = straightline.compile_code(m.params, (), list(m.ideal), "float", "ideal")
        self.modes: dict[tuple, _Mode] = {}

    def values(self, x, p) -> tuple[dict, list]:
        """{symbol: float} of every symbol at state x, parameters p (a dict
        by name), and the map's value there (with the clamp and branches)."""
        args = [*x, *(p[s.name] for s in self.map.params)]
        stmts, nxt = self._full(args)
        vals = dict(zip(self.args, args, strict=True))
        vals.update(zip((s for s, _ in self.map.assignments), stmts, strict=True))
        return vals, nxt

    def ideal(self, p) -> list[float]:
        return self._ideal([p[s.name] for s in self.map.params])

    def mode_at(self, vals: dict) -> _Mode:
        for mode in self.modes.values():
            if all(bool(straightline.value_at(c, vals)) for c, _ in mode.checks):
                return mode
        res = straightline.resolve(self.map.assignments, self.map.next, vals,
                                   fixed=frozenset(self.map.params))
        if res.key not in self.modes:
            code, jac = straightline.chain_rule(res.assignments, res.outputs, self.map.state)
            self.modes[res.key] = _Mode(self.args, res, code, jac)
        return self.modes[res.key]


@by_design
def program(variant: Variant) -> Program:
    return Program(reduced_map(variant))


@by_design
def program_multirate(variant: Variant) -> Program:
    """The map of `reduced_map(multirate=True)`, ready for evaluation."""
    return Program(reduced_map(variant, multirate=True))


# -- the converged motion and its radius --------------------------------------

class NoEquilibrium(ArithmeticError):
    """Newton's method found no fixed point of the map near the ideal one."""


@dataclass(frozen=True)
class Equilibrium:
    x: np.ndarray            # the fixed point (reduced coordinates)
    jacobian: np.ndarray
    eigenvalues: np.ndarray
    radius: float            # max |eigenvalue|, floats
    mode: tuple              # the branches it lies in
    limit_margin: float | None  # wheel limit minus the peak wheel command (None: no limit)


def equilibrium(prog: Program, p: dict, iterations: int = 60, start=None) -> Equilibrium:
    """The fixed point of the map at parameters `p` (Newton from `start`,
    by default the ideal converged motion; least squares where the Jacobian
    of F(x) - x is singular, as where the equilibria form a curve) and its
    Jacobian, in the branches that hold there."""
    n = len(prog.map.state)
    x = np.array(prog.ideal(p) if start is None else start, float)
    eye = np.eye(n)
    mode = prog.mode_at(prog.values(x, p)[0])
    for _ in range(iterations):
        f, J = mode.floats([*x, *(p[s.name] for s in prog.map.params)])
        f, J = np.array(f, float), np.array(J, float)
        r = f - x
        if not np.all(np.isfinite(r)) or not np.all(np.isfinite(J)):
            raise NoEquilibrium("the map is not finite on the way to its fixed point")
        dx = np.linalg.lstsq(J - eye, -r, rcond=1e-13)[0]
        x = x + dx
        if np.max(np.abs(dx)) <= 1e-15 * (1 + np.max(np.abs(x))):
            break
    vals, _ = prog.values(x, p)
    mode = prog.mode_at(vals)
    f, J = mode.floats([*x, *(p[s.name] for s in prog.map.params)])
    J = np.array(J, float)
    residual = float(np.max(np.abs(np.array(f, float) - x)))
    if not residual <= 1e-10 * (1 + float(np.max(np.abs(x)))):
        raise NoEquilibrium(f"no fixed point near the converged motion (residual {residual:.2g})")
    ev = np.linalg.eigvals(J)
    margin = None
    if p["wheel_limit"] > 0:
        margin = p["wheel_limit"] - max(abs(vals[_stmt(prog, "omega_L_cmd")]),
                                        abs(vals[_stmt(prog, "omega_R_cmd")]))
    return Equilibrium(x, J, ev, float(np.max(np.abs(ev))), mode.resolution.key, margin)


def _stmt(prog: Program, name: str) -> sp.Symbol:
    (s,) = [s for s, _ in prog.map.assignments if s.name == name]
    return s


# -- a bound rounding cannot fool ----------------------------------------------

# Working precision of the interval arithmetic (bits): every operation is
# rounded outwards, so only the widths depend on it.
IV_PREC = 106
# Half-width of the box around the numerical fixed point in which Krawczyk's
# test looks for the exact one, relative to 1 + |x_i|: far above the float
# Newton iterate's error (1e-16 times the conditioning of F(x) - x).
BOX = 1e-9
# J^k for k up to POWERS is tried for the radius enclosure.
POWERS = 4


@dataclass(frozen=True)
class Certificate:
    """`radius_upper`: an upper bound on the spectral radius of the
    Jacobian at the exact fixed point (None: not established, `why`)."""

    radius_upper: float | None
    why: str = ""


class _precision:
    """mpmath's and its interval context's working precision, for a block."""

    def __init__(self, bits: int):
        self.bits = bits

    def __enter__(self):
        self.saved = (iv.prec, mpmath.mp.prec)
        iv.prec = mpmath.mp.prec = self.bits

    def __exit__(self, *exc):
        iv.prec, mpmath.mp.prec = self.saved


class IMat:
    """A real interval matrix [lo, hi] in floats, every operation rounded
    outwards: the float nearest to an exact sum or product is within half
    an ulp of it, so widening the computed endpoints by one ulp
    (`numpy.nextafter`) encloses the exact value."""

    def __init__(self, lo, hi=None):
        self.lo = np.asarray(lo, float)
        self.hi = self.lo if hi is None else np.asarray(hi, float)

    @classmethod
    def of(cls, rows):
        """From mpmath intervals (endpoints rounded outwards) or floats."""
        lo = [[_down(x) for x in r] for r in rows]
        hi = [[_up(x) for x in r] for r in rows]
        return cls(lo, hi)

    def __add__(self, o):
        return IMat(np.nextafter(self.lo + o.lo, -np.inf), np.nextafter(self.hi + o.hi, np.inf))

    def __sub__(self, o):
        return IMat(np.nextafter(self.lo - o.hi, -np.inf), np.nextafter(self.hi - o.lo, np.inf))

    def __matmul__(self, o):
        n, k = self.lo.shape
        m = o.lo.shape[1]
        lo, hi = np.zeros((n, m)), np.zeros((n, m))
        for t in range(k):
            a_lo, a_hi = self.lo[:, t:t + 1], self.hi[:, t:t + 1]
            b_lo, b_hi = o.lo[t:t + 1, :], o.hi[t:t + 1, :]
            prods = np.stack([a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi])
            p_lo = np.nextafter(prods.min(axis=0), -np.inf)
            p_hi = np.nextafter(prods.max(axis=0), np.inf)
            lo, hi = np.nextafter(lo + p_lo, -np.inf), np.nextafter(hi + p_hi, np.inf)
        return IMat(lo, hi)

    @property
    def T(self):
        return IMat(self.lo.T, self.hi.T)

    def mag(self) -> np.ndarray:
        """Upper bounds of |entries|."""
        return np.maximum(np.abs(self.lo), np.abs(self.hi))


def _down(x) -> float:
    lo = mpmath.mpf(x.a) if isinstance(x, iv.mpf) else mpmath.mpf(x)
    return float(np.nextafter(float(lo), -np.inf))


def _up(x) -> float:
    hi = mpmath.mpf(x.b) if isinstance(x, iv.mpf) else mpmath.mpf(x)
    return float(np.nextafter(float(hi), np.inf))


def _real_eigenbasis(J: np.ndarray, split: bool = True) -> np.ndarray:
    """A basis in which J is (nearly) block diagonal: a real eigenvector per
    dominant real eigenvalue and (Re v, Im v) per dominant complex pair (so
    that their blocks are scaled rotations [[alpha, beta], [-beta,
    alpha]], of 2-norm |lambda|), then (`split`) an orthonormal basis of
    the invariant subspace of the eigenvalues below half the largest modulus
    (the vectors the dominant left eigenvectors annihilate): those need no
    eigenbasis, only a small block. Without `split`, eigenvectors for all.

    The basis is only a similarity (the bound encloses whatever it is), so
    it is computed from J with its entries below 1e-14 of the largest set
    to 0: rounding residue of derivatives that cancel (1e-37 beside 15)
    makes LAPACK's balancing scale by powers of 2 that ruin the
    eigenvectors (residuals of 0.4)."""
    J = np.where(np.abs(J) < 1e-14 * np.max(np.abs(J)), 0.0, J)
    ev, V = np.linalg.eig(J)
    big = np.abs(ev) >= (0.5 if split else 0.0) * np.max(np.abs(ev))
    cols, used = [], set()
    for i in np.argsort(-np.abs(ev)):
        if i in used or not big[i]:
            continue
        used.add(i)
        if abs(ev[i].imag) <= 1e-12 * max(1.0, abs(ev[i])):
            v = V[:, i].real
            cols.append(v / np.linalg.norm(v))
            continue
        j = min((k for k in range(len(ev)) if k not in used),
                key=lambda k: abs(ev[k] - np.conj(ev[i])))
        used.add(j)
        v = V[:, i] if ev[i].imag > 0 else V[:, j]
        cols += [v.real / np.linalg.norm(v), v.imag / np.linalg.norm(v)]
    if len(cols) < len(J):
        # left eigenvectors of the dominant eigenvalues: rows of inv(V) there
        left = np.linalg.pinv(V)[big]
        Y = np.vstack([left.real, left.imag])
        _, sv, vh = np.linalg.svd(Y)
        rank = int(np.sum(sv > 1e-12 * sv[0]))
        cols += list(vh[rank:])
    return np.array(cols).T


def _up_sum(x) -> float:
    """An upper bound of the sum of nonnegative floats."""
    total = 0.0
    for v in np.ravel(x):
        total = float(np.nextafter(total + v, np.inf))
    return total


def radius_bound(Jbox: IMat, J: np.ndarray, split: bool = True) -> float:
    """An upper bound on the spectral radius of every matrix in the interval
    matrix `Jbox` (J: a matrix in it, in floats): with T the real eigenbasis
    of J and W its float inverse, G = W T, E = I - G (enclosed),
    rho(A) = rho(T^-1 A T) <= ||G^-1 (W A T)||_2 <= ||W A T||_2 / (1 - ||E||_2),
    ||E||_2 <= sqrt(||E||_1 ||E||_inf), and ||M||_2^2 the largest eigenvalue
    of the symmetric M^T M, bounded by Gershgorin's discs of its
    enclosure. Infinite if ||E||_2 >= 1."""
    T = _real_eigenbasis(J, split)
    if T.shape != J.shape or not np.linalg.cond(T) < 1e12:
        return math.inf
    W = np.linalg.inv(T)
    Ti, Wi = IMat(T), IMat(W)
    n = len(T)
    E = IMat(np.eye(n)) - Wi @ Ti
    mag = E.mag()
    e1 = max(_up_sum(mag[:, j]) for j in range(n))
    einf = max(_up_sum(mag[i, :]) for i in range(n))
    e2 = float(np.nextafter(np.sqrt(np.nextafter(e1 * einf, np.inf)), np.inf))
    if not e2 < 1:
        return math.inf
    M = Wi @ (Jbox @ Ti)
    B = M.T @ M
    Bm = B.mag()
    top = max(_up_sum([B.hi[i, i], *(Bm[i, j] for j in range(n) if j != i)])
              for i in range(n))
    norm = float(np.nextafter(np.sqrt(max(top, 0.0)), np.inf))
    den = float(np.nextafter(1 - e2, -np.inf))
    return float(np.nextafter(norm / den, np.inf))


def certify(prog: Program, p: dict, eq: Equilibrium) -> Certificate:
    """Krawczyk's test for the exact fixed point in a box around eq.x, the
    branch conditions of its mode over that box, and `radius_bound` of the
    Jacobian over it; all in interval arithmetic (the map's code in
    mpmath's `iv`, the matrix algebra in `IMat`)."""
    mode = prog.modes[eq.mode]
    n = len(eq.x)
    with _precision(IV_PREC):
        P = [ranges.point(p[s.name]) for s in prog.map.params]
        xc = [ranges.point(v) for v in eq.x]
        rad = [BOX * (1 + abs(v)) for v in eq.x]
        box = [iv.mpf([v - d, v + d]) for v, d in zip(eq.x.tolist(), rad, strict=True)]
        fc, _ = mode.intervals([*xc, *P])
        _, Jb = mode.intervals([*box, *P])
        env = {s: b for s, b in zip(prog.map.state, box, strict=True)}
        env.update({s: pv for s, pv in zip(prog.map.params, P, strict=True)})
        env = ranges.interval_values(prog.map.assignments, env)
        undecided = [c for c, _ in mode.checks if ranges.condition_truth(c, env) is not True]
    if undecided:
        return Certificate(None, f"the branch condition {undecided[0]} is not decided over the "
                           "box (the converged motion lies on a switch)")
    Jb = IMat.of(Jb)
    x = IMat(eq.x[:, None])
    F = IMat.of([[v] for v in fc])
    X = IMat.of([[b] for b in box])
    eye = IMat(np.eye(n))
    C = IMat(np.linalg.inv(eq.jacobian - np.eye(n)))
    # K = x - C (F(x) - x) + (I - C (J(X) - I)) (X - x): inside X proves one fixed point there
    K = x - C @ (F - x) + (eye - C @ (Jb - eye)) @ (X - x)
    if not (np.all(X.lo < K.lo) and np.all(K.hi < X.hi)):
        return Certificate(None, "Krawczyk's test finds no isolated fixed point in a box of "
                           f"half-width {BOX:g} (1 + |x|) around the numerical one")
    # rho(J) = rho(J^k)^(1/k): a defective eigenvalue (a nilpotent block at 0,
    # the delays' memory) has no eigenbasis, but J^k annihilates it.
    best, Jk, Jmid = math.inf, Jb, eq.jacobian
    for k in range(1, POWERS + 1):
        if k > 1:
            Jk, Jmid = Jk @ Jb, Jmid @ eq.jacobian
        for split in (False, True):
            bound = radius_bound(Jk, Jmid, split)
            if math.isfinite(bound):
                best = min(best, bound ** (1.0 / k) * (1 + 8 * 2.0**-52))
        if best <= eq.radius * (1 + 1e-6):
            break
    if not math.isfinite(best):
        return Certificate(None, "no eigenbasis of J, ..., J^4 is well-conditioned enough for "
                           "the enclosure")
    return Certificate(best)


# -- the envelope ----------------------------------------------------------------

# The envelope's reference speeds: this many, evenly spaced over
# [envelope] reference_speed (both ends included).
SPEEDS = 4
# The critical period is located to this relative precision (0.5 %).
TS_REL = 5e-3
TS_SEARCH_MAX = 1.0   # s: the gains files' largest Ts
TS_SEARCH_MIN = 1e-7  # s: below, "unstable at every period"


# Where a wheel limit is set, the envelope's references keep the converged
# motion's outer wheel at or below this share of it (at the limit itself
# the converged motion would sit on the limit's switch).
LIMIT_SHARE = 0.99
# The true slip of the converged motions: the paper's runs after both
# switches (Sec. VI-A (a), (b): a_L = 1.5 from t = 30 s, a_R = 2 from 40 s),
# inside [a_min, a_max] (else the box's midpoint).
PAPER_SLIP = (1.5, 2.0)


def slip(gains) -> tuple[float, float]:
    """(a_L, a_R) of the converged motions: PAPER_SLIP where it lies
    strictly inside the gains' [a_min, a_max], else the box's midpoint."""
    mid = (gains.a_min + gains.a_max) / 2
    return tuple(a if gains.a_min < a < gains.a_max else mid for a in PAPER_SLIP)


def _rim_max(gains) -> float:
    """The largest wheel rim speed r omega_k / a_k of a converged motion the
    envelope admits: LIMIT_SHARE of the wheel limit at the larger slip
    (15), inf without a limit."""
    if gains.wheel_limit <= 0:
        return math.inf
    return LIMIT_SHARE * gains.wheel_limit * gains.r / max(slip(gains))


def turn_rate_limit(gains, v_r: float) -> float:
    """The largest |omega_r| of the envelope's circles at speed v_r: within
    the speed box (|omega| <= omega_max); both wheels of the converged
    motion rolling forward at v_min or more, v_r - b |omega_r| / 2 >= v_min
    (Assumption 4 for each wheel: each slip estimate is excited; where a
    wheel stands still its slip parameter is unobservable and the
    linearisation has the eigenvalue 1 of a free estimate); and the outer
    wheel within `_rim_max`."""
    w = min(gains.omega_max, 2 * (v_r - gains.v_min) / gains.b,
            2 * (_rim_max(gains) - v_r) / gains.b)
    return max(0.0, w)


def envelope_points(gains) -> list[tuple[str, float, float]]:
    """(kind, v_r, omega_r) of the line and circle references checked: the
    line at SPEEDS speeds over the envelope's reference speeds (up to the
    fastest whose converged wheel speeds stay within `_rim_max`), the
    circles at those speeds with omega_r = +-turn_rate_limit / 2 and
    +-turn_rate_limit."""
    lo, hi = gains.reference_speed
    hi = max(lo, min(hi, _rim_max(gains)))
    speeds = [lo + (hi - lo) * i / (SPEEDS - 1) for i in range(SPEEDS)]
    out = [("line", v, 0.0) for v in speeds]
    for v in speeds:
        wc = turn_rate_limit(gains, v)
        if wc > 0:
            out += [("circle", v, s * f * wc) for f in (0.5, 1.0) for s in (1.0, -1.0)]
    return out


def parameters(gains, v_r: float, omega_r: float, Ts: float | None = None) -> dict:
    """The map's parameters: the gains' step parameters (Ts replaced if
    given), the reference, and the true slip `slip(gains)`."""
    p = dict(gains.step_params(gains.variant))
    if Ts is not None:
        p["Ts"] = Ts
    a_L, a_R = slip(gains)
    p.update(v_r=v_r, omega_r=omega_r, a_L=a_L, a_R=a_R)
    return p


def converged_wheel_speed(gains, v_r: float, omega_r: float) -> float:
    """The larger |wheel speed| of the converged motion, (15) with exact
    estimates a_k = `slip`."""
    a_L, a_R = slip(gains)
    return max(a_L * abs(v_r - gains.b * omega_r / 2),
               a_R * abs(v_r + gains.b * omega_r / 2)) / gains.r


def _radius(prog, gains, v, w, Ts) -> float:
    try:
        return equilibrium(prog, parameters(gains, v, w, Ts)).radius
    except (NoEquilibrium, np.linalg.LinAlgError, ValueError, ZeroDivisionError,
            OverflowError):
        return math.inf


def critical_period(prog: Program, gains, v: float, w: float, stable: bool) -> float:
    """Ts*: the smallest period at which the radius reaches 1, searched
    upwards from the gains' Ts if the loop is stable there (math.inf if it
    stays below 1 up to TS_SEARCH_MAX), downwards if not (0.0 if it is
    above 1 down to TS_SEARCH_MIN: the loop is unstable at every period,
    the continuous-time loop itself)."""
    Ts = gains.Ts
    if stable:
        lo, hi = Ts, Ts * 1.5
        while _radius(prog, gains, v, w, hi) < 1:
            lo, hi = hi, hi * 1.5
            if hi > TS_SEARCH_MAX:
                return math.inf
    else:
        lo, hi = Ts / 2, Ts
        while not _radius(prog, gains, v, w, lo) < 1:
            lo, hi = lo / 2, lo
            if lo < TS_SEARCH_MIN:
                return 0.0
    while hi - lo > TS_REL * lo:
        mid = (lo + hi) / 2
        if _radius(prog, gains, v, w, mid) < 1:
            lo = mid
        else:
            hi = mid
    return hi


# What each reduced coordinate is, as the slow modes' report names it.
COORDINATES = {"p1": "along-track position", "p2": "cross-track position", "phi": "heading",
               "q3": "z_hat", "q4": "z_hat", "a_hat_L": "a_hat_L", "a_hat_R": "a_hat_R",
               "b_hat": "b_hat", "d1": "position increment", "d2": "position increment",
               "v_prev": "applied (v, omega)", "omega_prev": "applied (v, omega)",
               "gyro": "gyro reading", "cos_theta_hat_prev": "heading estimate before",
               "sin_theta_hat_prev": "heading estimate before"}
SLOW_MODES = 3       # modes reported per reference
MODE_SHARE = 0.3     # an eigenvector entry named: at least this share of its largest


def slow_modes(prog: Program, eq: Equilibrium, Ts: float, count: int = SLOW_MODES) -> list:
    """The `count` slowest modes of the linearised loop at `eq` (a complex
    pair is one mode), slowest first: the decay rate -ln|lambda| / T_s in
    1/s (the radius is exp(-T_s x the slowest rate)), the oscillation
    |arg lambda| / T_s in rad/s, and what the mode moves: the coordinates
    whose eigenvector entries are at least MODE_SHARE of its largest, in
    the reduced coordinates' own units (m, rad, slip factor), named by
    COORDINATES. Where the radius sits near 1 these say which part of the
    design holds it there."""
    vals, vecs = np.linalg.eig(eq.jacobian)
    names = [COORDINATES.get(s.name, s.name) for s in prog.map.state]
    out = []
    for i in np.argsort(-np.abs(vals)):
        if vals[i].imag < 0 or not abs(vals[i]) > 0:
            continue
        mag = np.abs(vecs[:, i])
        parts = []
        for j in np.argsort(-mag):
            if mag[j] >= MODE_SHARE * mag.max() and names[j] not in parts:
                parts.append(names[j])
        out.append({"rate": float(-math.log(abs(vals[i])) / Ts),
                    "oscillation": float(abs(np.angle(vals[i])) / Ts), "parts": parts})
        if len(out) == count:
            break
    return out


@cache
def _tracking_coefficients():
    return sp.lambdify((k1, k2, k3, v_r, w_r),
                       sp.Poly(tracking_polynomial(), TRACKING_S).all_coeffs())


def tracking_rate(gains, v: float, w: float) -> float:
    """The slowest decay rate (1/s) of the tracking loop alone
    (`design.control.tracking_polynomial`: (16) under (10) with exact
    estimates, linearised at e = 0, continuous time) at this reference."""
    roots = np.roots(np.array(_tracking_coefficients()(gains.k1, gains.k2, gains.k3, v, w), float))
    return float(-np.max(roots.real))


def analyse_point(gains, kind: str, v: float, w: float) -> dict:
    """One reference of the envelope: the converged motion's radius
    (floats, and its certified upper bound), and Ts*."""
    row = {"kind": kind, "v_r": v, "omega_r": w, "a": list(slip(gains)), "Ts": gains.Ts}
    wheel = converged_wheel_speed(gains, v, w)
    if gains.wheel_limit > 0 and not wheel < gains.wheel_limit:
        return {**row, "feasible": False,
                "why": f"the converged motion needs {wheel:.4g} rad/s, at or above the "
                       f"{gains.wheel_limit:g} rad/s wheel limit"}
    prog = program(Variant.of(gains))
    p = parameters(gains, v, w)
    try:
        eq = equilibrium(prog, p)
    except NoEquilibrium as exc:
        return {**row, "feasible": True, "radius": None, "radius_upper": None,
                "ts_critical": None, "why": str(exc)}
    cert = certify(prog, p, eq)
    stable = cert.radius_upper is not None and cert.radius_upper < 1
    if cert.radius_upper is not None and not stable and eq.radius < 1:
        cert = Certificate(cert.radius_upper, f"the enclosure's bound {cert.radius_upper:.8f} is "
                           f"not below 1 (float radius {eq.radius:.8f}): not certified")
    ts = critical_period(prog, gains, v, w, eq.radius < 1)
    return {**row, "feasible": True, "radius": eq.radius, "radius_upper": cert.radius_upper,
            "certified": cert.radius_upper is not None, "stable": stable,
            "ts_critical": ts, "why": cert.why,
            "slow_modes": slow_modes(prog, eq, gains.Ts),
            "tracking_rate": tracking_rate(gains, v, w),
            "equilibrium_offset": float(np.max(np.abs(eq.x - np.array(prog.ideal(p))))),
            "limit_margin": eq.limit_margin}


def analyse(gains) -> dict:
    """Every point of `envelope_points`, and the summary a claim reads."""
    rows = [analyse_point(gains, *pt) for pt in envelope_points(gains)]
    return summarise(gains, rows)


def summarise(gains, rows: list[dict]) -> dict:
    live = [r for r in rows if r["feasible"]]

    def worst(kind):
        rs = [r for r in live if r["kind"] == kind]
        if not rs:
            return None
        if any(r.get("radius_upper") is None for r in rs):
            return math.inf
        return max(r["radius_upper"] for r in rs)

    ts = [r["ts_critical"] for r in live if r.get("ts_critical") is not None]
    holds = bool(live) and all(r.get("stable") for r in live)
    # the reference whose slowest mode is slowest: where the radius is largest
    moded = [r for r in live if r.get("slow_modes")]
    slowest = min(moded, key=lambda r: r["slow_modes"][0]["rate"]) if moded else None
    return {"law": gains.law, "observer": gains.variant, "Ts": gains.Ts,
            "slip": list(slip(gains)), "points": rows,
            "radius_line": worst("line"), "radius_circle": worst("circle"),
            "ts_critical": min(ts) if len(ts) == len(live) and ts else None,
            "holds": holds, "slowest": slowest}


def gains_key(gains) -> dict:
    return {k: v for k, v in gains.as_dict().items()}


def analysis(gains) -> dict:
    """`analyse(gains)`, kept on disk by content (`diskcache`): the same
    design code and gains give the same result without recomputing it."""
    return diskcache.cached("sampled", gains_key(gains), lambda: analyse(gains))


def margin_failure(gains, period_ratio: float | None = None,
                   radius: float | None = None) -> str | None:
    """Why `gains` miss the tuning margins (None: they keep them), in floats
    (a screen for candidates; verify and generate certify the radius): at
    the converged motion of every reference of the envelope, the spectral
    radius at T_s at most `radius`, and below 1 at T_s / period_ratio (so
    Ts* > T_s / period_ratio)."""
    prog = program(Variant.of(gains))
    for kind, v, w in envelope_points(gains):
        if gains.wheel_limit > 0 and not converged_wheel_speed(gains, v, w) < gains.wheel_limit:
            continue
        where = f"the {kind} v_r = {v:g} m/s, omega_r = {w:.4g} rad/s"
        if radius is not None:
            rho = _radius(prog, gains, v, w, gains.Ts)
            if not rho <= radius:
                return (f"sampled radius {rho:.8f} > {radius:g} at T_s = {gains.Ts:g} s "
                        f"({where})")
        if period_ratio is not None:
            Ts = gains.Ts / period_ratio
            rho = _radius(prog, gains, v, w, Ts)
            if not rho < 1:
                return (f"sampled radius {rho:.8f} >= 1 at T_s / {period_ratio:g} = {Ts:g} s, "
                        f"so Ts* < T_s / {period_ratio:g} ({where})")
    return None
