"""Issue 11: gyro bias in the observer (23) and the bias-estimating variant.

Exact checks go through design.bias_observer (canonical forms); the numeric
checks integrate the observer as firmware runs it (alpha, beta, betahat fed
a biased gyro and the position rates), written here with NumPy and
independent of the symbolic derivation."""

import math

import numpy as np
import pytest
import sympy as sp

from wmrslip.design import bias_observer as B
from wmrslip.design import symbols
from wmrslip.design.algebra import canonical
from wmrslip.design.control import composite_design, derive, prediction_error
from wmrslip.program.step import Variant

# -- exact ------------------------------------------------------------------------


def test_certificate_is_exact_and_needs_the_speed_weight():
    ws = B.find_weight()
    assert ws.weight == symbols.v
    assert B.certificate_residual() == 0
    # The textbook constant weight has no certificate: its residual is the
    # uncancelled btilde cross term.
    assert ws.constant_residual != 0
    assert B.b_til in ws.constant_residual.free_symbols


def test_invariant_set_is_trivial():
    sos, sols = B.invariant_set()
    assert canonical(sos - B.b_til**2) == 0
    assert sols == [0]


def test_sign_flipped_update_is_detected():
    flipped = -B.update_law()
    ws = B.find_weight(flipped)
    assert ws.weight == -symbols.v  # V_o would not be positive definite while moving
    assert B.certificate_residual(flipped) != 0
    # and its linearisation is unstable: s^2 + L v s - rho_b v has a root > 0
    _, _, J = B.linearised_heading_frame(flipped)
    num = J.subs({symbols.L: 1.2, symbols.v: 0.5, B.rho_b: 0.5})
    assert max(np.linalg.eigvals(np.array(num, dtype=float)).real) > 0


def test_update_without_the_speed_weight_has_no_certificate():
    # rho_b (zhat_4 cos theta - zhat_3 sin theta), unmeasurable but the
    # natural cross term: its weight is the constant 1, not v.
    natural = B.rho_b * (sp.cos(B.th) * B.zh4 - sp.sin(B.th) * B.zh3)
    assert B.find_weight(natural).weight == 1


def test_heading_offset_closed_form():
    off = B.heading_offset()
    p1, p2 = off.p
    bg = B.beta_g
    for rate in off.rates:
        assert canonical(rate.subs(off.equilibrium)) == 0
        assert not rate.free_symbols & {B.th, symbols.w}
    assert canonical(off.tan_offset - bg / (symbols.L * symbols.v)) == 0


def test_composite_with_corrected_gyro_at_random_points():
    der = derive(composite_design())
    vd, _ = B.composite_vdot_with_gyro_error(B.b_til)
    eps = prediction_error()
    rhs = der.certificate.form() - symbols.gamma * eps * B.b_til
    syms = sorted((vd - rhs).free_symbols, key=str)
    fn = sp.lambdify(syms, vd - rhs, "numpy")
    rng = np.random.default_rng(11)
    pts = rng.uniform(0.2, 2.0, size=(len(syms), 500))
    assert np.max(np.abs(fn(*pts))) < 1e-9
    # and the raw biased gyro really leaves V-dot > 0 at e1 = sin e3 = 0
    raw, _ = B.composite_vdot_with_gyro_error(B.beta_g)
    # gamma_v = 0: the yaw-rate term alone (the speed term adds -gamma_v eps_v^2)
    vals = {getattr(symbols, k): x for k, x in dict(
        b=0.5, k1=2.0, k2=6.0, k3=3.0, rho_L=20.0, rho_R=20.0, gamma=0.5, gamma_v=0.0,
        a_L=1.5, a_R=2.0, v_r=0.5, w_r=0.25, e1=0.0, e2=0.1, e3=0.0, v=0.5, w=0.25).items()}
    vals[B.beta_g] = 0.05
    eps_num = float(eps.subs(vals).subs({symbols.a_til_L: 0.0, symbols.a_til_R: 0.0}))
    assert eps_num == 0.0
    # pick atilde so that epsilon = -beta/2: V-dot = gamma beta^2/4 > 0
    sol = sp.solve(sp.Eq(eps.subs(vals).subs(symbols.a_til_R, 0), -0.025), symbols.a_til_L)
    got = float(raw.subs(vals).subs({symbols.a_til_L: sol[0], symbols.a_til_R: 0}))
    assert got == pytest.approx(0.5 * 0.05**2 / 4, rel=1e-9)


# -- numeric, independent: the observer as firmware runs it ---------------------------

LG, RHO = 1.2, 0.5


def _plant_and_observer(state, t, bias, estimate, speed, turn, v_fed_scale=1.0):
    """d/dt (X, Y, theta, alpha, beta, betahat): plant (3), observer (23)
    fed omega_gyro - betahat and v_fed, update rho_b (Xdot zhat4 - Ydot zhat3)."""
    X, Y, th, al, be, bh = state
    vv, ww = speed(t), turn(t)
    Xd, Yd = vv * math.cos(th), vv * math.sin(th)
    z3h, z4h = al + LG * X, be + LG * Y
    wo = ww + bias - (bh if estimate else 0.0)
    vo = v_fed_scale * vv
    dal = -z4h * wo - LG * z3h * vo
    dbe = z3h * wo - LG * z4h * vo
    dbh = RHO * (Xd * z4h - Yd * z3h) if estimate else 0.0
    return np.array([Xd, Yd, ww, dal, dbe, dbh])


def _rk4(f, x, t, h):
    k1_ = f(x, t)
    k2_ = f(x + h / 2 * k1_, t + h / 2)
    k3_ = f(x + h / 2 * k2_, t + h / 2)
    k4_ = f(x + h * k3_, t + h)
    return x + h / 6 * (k1_ + 2 * k2_ + 2 * k3_ + k4_)


def _start(th0, guess, X0=0.3, Y0=-0.2):
    return np.array([X0, Y0, th0, math.cos(guess) - LG * X0, math.sin(guess) - LG * Y0, 0.0])


def test_vdot_matches_finite_difference_along_trajectories():
    """V_o = v |ztilde|^2/2 + btilde^2/(2 rho_b) along integrated trajectories
    with time-varying v and omega: its finite-difference derivative equals
    the certificate -(L v^2 - vdot/2) |ztilde|^2."""
    rng = np.random.default_rng(17)
    bias = 0.04

    def speed(t):
        return 0.6 + 0.2 * math.sin(0.7 * t)

    def speed_dot(t):
        return 0.14 * math.cos(0.7 * t)

    def turn(t):
        return 0.3 * math.cos(0.4 * t)

    def f(x, t):
        return _plant_and_observer(x, t, bias, True, speed, turn)

    def V(x, t):
        X, Y, th, al, be, bh = x
        zt = np.array([math.cos(th) - al - LG * X, math.sin(th) - be - LG * Y])
        return speed(t) * zt @ zt / 2 + (bias - bh) ** 2 / (2 * RHO), zt

    h = 1e-4
    for _ in range(4):
        x, t = _start(rng.uniform(-3, 3), rng.uniform(-3, 3)), 0.0
        x[5] = rng.uniform(-0.1, 0.1)
        for _ in range(rng.integers(50, 400)):
            x, t = _rk4(f, x, t, 1e-2), t + 1e-2
        fwd, bwd = _rk4(f, x, t, h), _rk4(f, x, t, -h)
        fd = (V(fwd, t + h)[0] - V(bwd, t - h)[0]) / (2 * h)
        _, zt = V(x, t)
        cert = -(LG * speed(t) ** 2 - speed_dot(t) / 2) * (zt @ zt)
        assert fd == pytest.approx(cert, rel=1e-6, abs=1e-10)
        assert cert < 0


def _heading_error(x):
    X, Y, th, al, be, _ = x
    return math.atan2(math.sin(math.atan2(be + LG * Y, al + LG * X) - th),
                      math.cos(math.atan2(be + LG * Y, al + LG * X) - th))


@pytest.mark.parametrize("bias", [0.005, 0.05, -0.02])
def test_plain_observer_settles_at_the_closed_form_offset(bias):
    vv, ww = 0.5, 0.25
    off = B.heading_offset()
    expect = math.atan(float(off.tan_offset.subs({B.beta_g: bias, symbols.L: LG, symbols.v: vv})))
    x, t = _start(0.7, 0.7 + 0.4), 0.0
    for _ in range(4000):  # 40 s, time constant 1/(L v) = 1.7 s
        x, t = _rk4(lambda s, tt: _plant_and_observer(s, tt, bias, False,
                                                      lambda _: vv, lambda _: ww), x, t, 1e-2), \
            t + 1e-2
    assert _heading_error(x) == pytest.approx(expect, rel=1e-6)
    assert abs(expect) > 0.008  # the offset is there to see


def test_estimating_observer_removes_the_offset_and_finds_the_bias():
    vv, ww, bias = 0.5, 0.25, 0.05
    x, t = _start(0.7, 0.7 + 0.4), 0.0
    for _ in range(8000):  # 80 s; bias loop s^2 + L v s + rho_b v
        x, t = _rk4(lambda s, tt: _plant_and_observer(s, tt, bias, True,
                                                      lambda _: vv, lambda _: ww), x, t, 1e-2), \
            t + 1e-2
    assert abs(_heading_error(x)) < 1e-6
    assert x[5] == pytest.approx(bias, abs=1e-6)


def test_commanded_speed_mismatch_is_radial_only():
    """Fed 1.3 v (slip), the estimate's norm settles at 1/1.3 and the heading
    and the bias estimate are still exact: the mismatch term is radial."""
    vv, ww, bias = 0.5, -0.2, 0.03
    x, t = _start(0.1, 0.5), 0.0
    f = lambda s, tt: _plant_and_observer(s, tt, bias, True, lambda _: vv, lambda _: ww,  # noqa: E731
                                          v_fed_scale=1.3)
    for _ in range(8000):
        x, t = _rk4(f, x, t, 1e-2), t + 1e-2
    X, Y, th, al, be, bh = x
    assert math.hypot(al + LG * X, be + LG * Y) == pytest.approx(1 / 1.3, rel=1e-6)
    assert abs(_heading_error(x)) < 1e-6
    assert bh == pytest.approx(bias, abs=1e-6)


@pytest.mark.parametrize("vals", [{symbols.L: 1.2, symbols.v: 0.5, B.rho_b: 2.0},   # L/rho_b active
                                  {symbols.L: 1.2, symbols.v: 3.0, B.rho_b: 0.1}])  # 2/(L v) active
def test_euler_bound_is_sharp(vals):
    eb = B.euler_bound()
    _, _, J = B.linearised_heading_frame()
    tmax = float(eb.bound.subs(vals))
    Jn = np.array(J.subs(vals), dtype=float)
    for factor, contracts in ((0.99, True), (1.01, False)):
        M = np.eye(3) + factor * tmax * Jn
        assert (max(abs(np.linalg.eigvals(M))) < 1) == contracts


@pytest.mark.parametrize("factor, converges", [(0.95, True), (1.05, False)])
def test_euler_bound_on_the_discrete_firmware_map(factor, converges):
    """Straight line (omega = 0, where the heading frame is the fixed frame):
    the Euler observer with per-sample position increments, started near the
    truth, converges below L/rho_b and diverges above it."""
    rho, vv, bias = 2.0, 0.5, 0.01
    Ts = factor * LG / rho
    th = 0.3
    X, Y = 0.0, 0.0
    al, be, bh = math.cos(th + 0.01) - LG * X, math.sin(th + 0.01) - LG * Y, 0.0
    for _ in range(2000):
        z3h, z4h = al + LG * X, be + LG * Y
        wo = bias - bh
        al, be = al + Ts * (-z4h * wo - LG * z3h * vv), be + Ts * (z3h * wo - LG * z4h * vv)
        dX, dY = vv * Ts * math.cos(th), vv * Ts * math.sin(th)
        X, Y = X + dX, Y + dY
        bh = bh + rho * (dX * z4h - dY * z3h)
    err = abs(bh - bias) + abs(math.cos(th) - al - LG * X) + abs(math.sin(th) - be - LG * Y)
    assert (err < 1e-6) == converges


def _map_by_hand(LL, vv, ww, rho, Ts):
    """The step's Euler map linearised at the truth, in the heading frame of
    each sample, assembled by hand: rotate back by omega Ts after the Euler
    step of the fixed-frame error dynamics."""
    c, s = math.cos(ww * Ts), math.sin(ww * Ts)
    back = np.array([[c, s], [-s, c]])
    A = np.array([[1 - LL * vv * Ts, -ww * Ts], [ww * Ts, 1 - LL * vv * Ts]])
    M = np.zeros((3, 3))
    M[:2, :2] = back @ A
    M[:2, 2] = back @ np.array([0.0, -Ts])
    M[2, :] = [0.0, rho * vv * Ts, 1.0]
    return M


def _derived_map(LL, vv, ww, rho, Ts):
    Ts_, (c_, s_), M = B.discrete_map()
    return np.array(M.subs({symbols.L: LL, symbols.v: vv, symbols.w: ww, B.rho_b: rho, Ts_: Ts,
                            c_: math.cos(ww * Ts), s_: math.sin(ww * Ts)}), dtype=float)


def test_discrete_map_at_random_points():
    rng = np.random.default_rng(23)
    for _ in range(20):
        args = (rng.uniform(0.2, 3), rng.uniform(0.1, 4), rng.uniform(-8, 8),
                rng.uniform(0.05, 10), rng.uniform(1e-3, 0.2))
        assert np.allclose(_derived_map(*args), _map_by_hand(*args), atol=1e-12)


def test_straight_line_bound_is_not_enough_when_turning():
    """What the gyro-bias page says: with omega != 0, T_s below both the bound of (25)
    and L/rho_b can still leave the map's spectral radius above 1."""
    LL, vv, ww, rho = 1.36, 0.49, -4.84, 11.3
    plain = 2 * LL * vv / (LL**2 * vv**2 + ww**2)
    Ts = 0.7 * min(plain, LL / rho)
    assert max(abs(np.linalg.eigvals(_derived_map(LL, vv, ww, rho, Ts)))) > 1
    assert max(abs(np.linalg.eigvals(_derived_map(LL, vv, 0.0, rho, Ts)))) < 1


def test_discrete_jury_agrees_with_the_spectral_radius():
    Ts_, (c_, s_), _ = B.discrete_map()
    jury = [sp.lambdify([symbols.L, symbols.v, symbols.w, B.rho_b, Ts_, c_, s_], e, "math")
            for _, e in B.discrete_jury()]
    rng = np.random.default_rng(29)
    seen = set()
    for _ in range(400):
        LL, vv, ww, rho = rng.uniform(0.2, 3), rng.uniform(0.1, 4), rng.uniform(-8, 8), \
            10 ** rng.uniform(-1.5, 1.5)
        Ts = 10 ** rng.uniform(-3, -0.3)
        args = (LL, vv, ww, rho, Ts, math.cos(ww * Ts), math.sin(ww * Ts))
        stable = all(f(*args) > 0 for f in jury)
        radius = max(abs(np.linalg.eigvals(_map_by_hand(LL, vv, ww, rho, Ts))))
        if abs(radius - 1) > 1e-9:
            assert stable == (radius < 1), (args, radius)
            seen.add(stable)
    assert seen == {True, False}


def test_gains_check_of_the_bias_variant():
    from wmrslip.config.conditions import check_gains
    from wmrslip.config.gains import load_gains
    from wmrslip.verification import gains_claims

    g = load_gains().replace(variant="bias")
    assert check_gains(g) == []
    errs = check_gains(g.replace(rho_b=-0.5))
    assert errs and "[observer] rho_b = -0.5" in errs[0]
    claim = {c.id: c for c in gains_claims(g, "g")}["bias.gains.sample_period"]
    assert claim.holds
    # T_s = 0.2 s: inside L/rho_b = 2.4 s, but turning at 10 rad/s breaks the map
    bad = {c.id: c for c in gains_claims(g.replace(Ts=0.2), "g")}["bias.gains.sample_period"]
    assert not bad.holds and "omega" in bad.residual


def test_step_of_the_bias_variant():
    """The generated step's bias update is the derived law with the increments
    of the position read for (Xdot, Ydot) Ts, and the gyro it uses (observer and
    composite prediction error) is the corrected one; with b_hat = 0 every
    other statement is the plain variant's."""
    from wmrslip.design.algebra import is_zero
    from wmrslip.program.step import build_step

    st = build_step(Variant("composite", "bias"))
    S = {s.name: s for s in (*st.inputs, *st.state, *st.params)}
    a = {sym.name: e for sym, e in st.assignments}
    nxt = dict(st.next_state)
    z3h, z4h, w_obs = (sp.Symbol(n, real=True) for n in ("z3_hat", "z4_hat", "omega_observer"))
    # the increments are those of the position the step reads (its step 0,
    # after the fix gate)
    X_read, Y_read = (sp.Symbol(n, real=True) for n in ("X_gated", "Y_gated"))
    # zhat rotated back by half the period's turn (claim bias.update.pairing)
    half = S["Ts"] * w_obs / 2
    expect = S["b_hat"] + B.update_law().xreplace({
        B.X_dot: X_read - S["X_prev"], B.Y_dot: Y_read - S["Y_prev"],
        B.zh3: z3h + half * z4h, B.zh4: z4h - half * z3h, B.rho_b: S["rho_b"]})
    assert is_zero(a[nxt["b_hat"].name] - expect)
    assert nxt["X_prev"] == X_read and nxt["Y_prev"] == Y_read
    assert is_zero(a["prediction_error"] - (S["omega_gyro"] - S["b_hat"] - S["omega_prev"]))
    plain = build_step(Variant("composite", "plain"))
    for sym, e in plain.assignments:
        assert a[sym.name].subs(S["b_hat"], 0) == e, sym.name


@pytest.mark.parametrize("seed", range(5))
def test_increment_pairing_at_random_points(seed):
    """bias.update.pairing with NumPy: the increment of the unicycle over one
    period (exact for v, omega held), crossed with the end-of-period
    estimate rotated back by u = omega Ts/2 to first order, over Ts, is
    v sinc(u)(sin(thetatilde + u) - u cos(thetatilde + u)); it vanishes at
    thetatilde = atan(u) - u, where the unrotated estimate leaves v sinc(u)
    sin(u)."""
    rng = np.random.default_rng(seed)
    vv, ww, th0 = rng.uniform(0.1, 2.0), rng.uniform(-10, 10), rng.uniform(-np.pi, np.pi)
    Ts, err = 1e-3 * rng.uniform(0.5, 20), rng.uniform(-0.3, 0.3)
    u = ww * Ts / 2
    # exact flow of (3): theta = th0 + omega t
    dX = vv / ww * (math.sin(th0 + ww * Ts) - math.sin(th0))
    dY = -vv / ww * (math.cos(th0 + ww * Ts) - math.cos(th0))

    def cross(thetatilde, rotate):
        z3, z4 = math.cos(th0 + ww * Ts + thetatilde), math.sin(th0 + ww * Ts + thetatilde)
        m3, m4 = B.period_midpoint(z3, z4, u if rotate else 0.0)
        return (dX * m4 - dY * m3) / Ts

    sinc = math.sin(u) / u
    assert cross(err, True) == pytest.approx(
        vv * sinc * (math.sin(err + u) - u * math.cos(err + u)), rel=1e-9, abs=1e-12)
    assert abs(cross(math.atan(u) - u, True)) < 1e-12 * vv
    assert cross(0.0, False) == pytest.approx(vv * sinc * math.sin(u), rel=1e-9)
