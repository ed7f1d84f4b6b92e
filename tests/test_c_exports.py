"""Every function wmr.h exports, against its meaning in the design, in
every build (update law x observer variant x real type), at points spread
over its domain. The expected values are computed here from the design's
equations ((8), (10), (15), (23), (30)), not read from the generated
program or its Python evaluation.

Tolerances are error bounds of the real type: u = 2^-53 (double) or 2^-24
(float) times the conditioning of the quantity (the magnitudes that cancel
in it), so a formula that is wrong, not just rounded, fails."""

import math
import re
from fractions import Fraction
from functools import cache

import numpy as np
import pytest
import sympy as sp

from wmrslip.codegen.ctypes_api import to_dict, to_struct
from wmrslip.codegen.render import source_dir
from wmrslip.config.gains import EPSILON_MAX, EPSILON_MIN, load_gains
from wmrslip.design import bias_observer, paper
from wmrslip.design import symbols as D
from wmrslip.design.control import composite_design, derive, paper_design
from wmrslip.harness import clib
from wmrslip.program.evaluate import compiled_step
from wmrslip.program.ranges import REAL_TYPES, admissible
from wmrslip.program.step import LAWS, OBSERVERS, STATUS, Variant

BUILDS = [(law, obs, real) for obs in OBSERVERS for law in LAWS for real in ("double", "float")]
IDS = [f"{a}-{b}-{c}" for a, b, c in BUILDS]
U = {"double": 2.0**-53, "float": 2.0**-24}


@pytest.fixture(scope="module", params=BUILDS, ids=IDS)
def lib(request):
    return clib.load(Variant(*request.param))


def as_real(real, x):
    """x as the build's real type holds it (float32 rounding for float)."""
    if real == "double":
        return float(x)
    with np.errstate(over="ignore"):  # beyond FLT_MAX: inf, as the C struct holds it
        return float(np.float32(x))


def wrap(angle):
    """The angle in [-pi, pi] equal to `angle` modulo 2 pi."""
    return math.remainder(angle, 2 * math.pi)


def setup(lib, **params):
    """(params as the C holds them, configuration) of the default gains with
    `params` changed; the configuration must succeed."""
    p = dict(to_dict(lib.params_default()), **params)
    status, c = lib.configure(to_struct(lib.Params, p))
    assert status == STATUS["OK"], (status, params)
    return to_dict(to_struct(lib.Params, p)), c


def state_with_heading(lib, c, p, X, Y, theta_hat, rho=1.0):
    """A state whose observer estimate (23) at (X, Y) is rho (cos, sin) of
    `theta_hat`; the other fields from wmr_init."""
    status, s = lib.init(c, X, Y, 0.0, 1.5, 2.0)
    assert status == STATUS["OK"]
    s.alpha = rho * math.cos(theta_hat) - p["L"] * X
    s.beta = rho * math.sin(theta_hat) - p["L"] * Y
    return s


def inputs_at(lib, X, Y, theta_ref=0.0, **kw):
    values = dict(X=X, Y=Y, x_ref=X + 0.3, y_ref=Y - 0.2, cos_theta_ref=math.cos(theta_ref),
                  sin_theta_ref=math.sin(theta_ref), v_ref=0.5, omega_ref=0.1, omega_gyro=0.05,
                  fix_valid=1.0, fix_age=0.0)
    values.update(kw)
    return lib.Inputs(**values)


def heading_tolerance(real, p, s, X, Y):
    """Error bound of the heading of z_hat = (alpha + L X, beta + L Y): the
    rounding of the state, of L X and of the sums, relative to |z_hat|, and a
    few ulps for the normalisation and atan2."""
    z3, z4 = s.alpha + p["L"] * X, s.beta + p["L"] * Y
    spread = abs(s.alpha) + abs(p["L"] * X) + abs(s.beta) + abs(p["L"] * Y)
    return 16 * U[real] * (1 + spread / math.hypot(z3, z4))


# Headings over (-pi, pi], with both ends, the axes and -2.5 rad.
HEADINGS = sorted({*np.linspace(-math.pi, math.pi, 37)[1:].tolist(), math.pi,
                   -math.pi + 1e-6, math.pi - 1e-6, -2.5, 2.5, 1e-9, -1e-9, 0.0})
RADII = (1e-2, 0.5, 1.0, 2.0, 40.0)
POSITIONS = ((0.0, 0.0), (-3.5, 2.25), (150.0, -80.0))


def test_heading_is_the_angle_of_the_observer_estimate(lib):
    """wmr_heading: theta_hat of (30), atan2 of the unit vector z_hat/|z_hat|."""
    p, c = setup(lib)
    checked = 0
    for X, Y in POSITIONS:
        for rho in RADII:
            for th in HEADINGS:
                s = state_with_heading(lib, c, p, X, Y, th, rho)
                tol = heading_tolerance(lib.real, p, s, X, Y)
                if tol > 1e-3:  # float far from the origin: see docs "local origin"
                    continue
                out = lib.Outputs()
                assert lib.step(c, inputs_at(lib, X, Y), s, out) >= 0
                h = lib.heading(out)
                assert abs(h) <= as_real(lib.real, math.pi)  # pi rounded up in float
                assert abs(wrap(h - th)) <= tol, (X, Y, rho, th, h)
                checked += 1
    assert checked >= len(HEADINGS) * 10


def test_e3_is_the_reference_heading_minus_the_estimate(lib):
    """wmr_e3: e3 = theta_r - theta_hat of (8), in [-pi, pi], for estimates
    and reference headings over (-pi, pi] (differences over (-2 pi, 2 pi))."""
    p, c = setup(lib)
    X, Y = 0.5, -0.25
    grid = np.linspace(-math.pi, math.pi, 13)[1:].tolist() + [-2.5, 1e-9]
    for th in grid:
        for th_r in grid:
            s = state_with_heading(lib, c, p, X, Y, th)
            tol = heading_tolerance(lib.real, p, s, X, Y) + 4 * U[lib.real]
            out = lib.Outputs()
            assert lib.step(c, inputs_at(lib, X, Y, th_r), s, out) >= 0
            e3 = lib.e3(out)
            assert abs(e3) <= as_real(lib.real, math.pi)
            assert abs(wrap(e3 - (th_r - th))) <= tol, (th, th_r, e3)
            # the outputs it reads are (sin, cos) of that angle (8)
            assert abs(out.sin_e3 - math.sin(th_r - th)) <= tol
            assert abs(out.cos_e3 - math.cos(th_r - th)) <= tol


def test_angles_of_an_error_output_are_zero(lib):
    """On an error the outputs are zero, and so are the display angles
    (atan2(0, 0) = 0)."""
    p, c = setup(lib)
    s = state_with_heading(lib, c, p, 1.0, 1.0, 0.7, rho=0.0)
    out = lib.Outputs(sin_theta_hat=0.3, cos_theta_hat=-0.9, sin_e3=0.2, cos_e3=0.1)
    assert lib.step(c, inputs_at(lib, 1.0, 1.0), s, out) == STATUS["ERR_OBSERVER"]
    assert lib.heading(out) == 0.0 and lib.e3(out) == 0.0


# -- wmr_step: (23), (30), (8), (10), (15), the wheel limit, the update law ---

VP, WP, SIN_E3 = sp.symbols("v_prev omega_prev sin_e3", real=True)
LAW_ARGS = (D.e1, D.e2, SIN_E3, D.v, D.w, VP, WP, D.pred_err, D.pred_err_v, D.b, D.k2,
            D.rho_L, D.rho_R, D.gamma, D.gamma_v)


@cache
def design_rates(law):
    """The update law's (d a_hat_L/dt, d a_hat_R/dt) as functions of LAW_ARGS,
    from the design: (20) as printed, the derived laws, or the derived laws
    plus the composite law's prediction-error terms, whose weights are taken
    at the command that produced the measured error (v_prev, omega_prev)."""
    if law == "paper_printed":
        rates = paper.update_law_20()
    else:
        rates = derive(paper_design()).laws
    if law == "composite":
        comp = derive(composite_design())
        prev = {D.v: VP, D.w: WP}
        rates = [rates[k] + sum(comp.weights[e][k].xreplace(prev) * e
                                for e in (D.pred_err, D.pred_err_v)) for k in range(2)]
    rates = [sp.sympify(x).xreplace({sp.sin(D.e3): SIN_E3}) for x in rates]
    return sp.lambdify(LAW_ARGS, rates, modules="math")


def position_read(i, s, p):
    """The position the step reads: a new fix carried forward over its age
    along the motion of the period just ended, else the last position moved
    by that motion (the prediction); fix_weight w: the read position is w of
    the way from the prediction to the carried fix; one farther than
    fix_gate (> 0) from the prediction is read fix_gate from it, in its
    direction."""
    c_prev, s_prev = s["cos_theta_hat_prev"], s["sin_theta_hat_prev"]
    arc = p["Ts"] * s["v_prev"]
    pred = (s["X_prev"] + arc * c_prev, s["Y_prev"] + arc * s_prev)
    if not i["fix_valid"] > 0.5:
        return pred
    age = i["fix_age"] * s["v_prev"]
    carried = (i["X"] + age * c_prev, i["Y"] + age * s_prev)
    w = p.get("fix_weight", 1.0)
    fix = tuple(q + w * (f - q) for f, q in zip(carried, pred, strict=True)) if w != 1 else carried
    dist = math.dist(fix, pred)
    if p.get("fix_gate", 0.0) > 0 and dist > p["fix_gate"]:
        return tuple(q + p["fix_gate"] * (f - q) / dist for f, q in zip(fix, pred, strict=True))
    return fix


def design_step(law, observer, i, s, p, real="double"):
    """(status, outputs, next state) of one sample, from the design's
    equations, in float64 on the values the C holds (and on the position it
    reads, which it computes: rounded to `real`)."""
    X_read, Y_read = position_read(i, s, p)
    i = {**i, "X": as_real(real, X_read), "Y": as_real(real, Y_read)}
    z3, z4 = s["alpha"] + p["L"] * i["X"], s["beta"] + p["L"] * i["Y"]  # (23)
    norm = math.hypot(z3, z4)
    if not norm >= p["epsilon"]:  # the guard of (30)
        return STATUS["ERR_OBSERVER"], None, None, 1.0
    c, sn = z3 / norm, z4 / norm  # (30)
    dx, dy = i["x_ref"] - i["X"], i["y_ref"] - i["Y"]
    cr, sr = i["cos_theta_ref"], i["sin_theta_ref"]
    e1, e2 = c * dx + sn * dy, -sn * dx + c * dy  # (8)
    sin_e3, cos_e3 = sr * c - cr * sn, cr * c + sr * sn  # e3 = theta_r - theta_hat
    v = i["v_ref"] * cos_e3 + p["k1"] * e1  # (10)
    w = i["omega_ref"] + p["k2"] * i["v_ref"] * e2 + p["k3"] * sin_e3
    wheels = [s["a_hat_L"] / p["r"] * (v - p["b"] * w / 2),  # (15)
              s["a_hat_R"] / p["r"] * (v + p["b"] * w / 2)]
    peak = max(abs(x) for x in wheels)
    limited = p["wheel_limit"] > 0 and peak > p["wheel_limit"]
    k = p["wheel_limit"] / peak if limited else 1.0  # one factor: the curvature kept
    v_a, w_a = k * v, k * w
    gyro = i["omega_gyro"] - s.get("b_hat", 0.0)  # observer "bias": the corrected gyro
    w_obs = gyro if p["omega_source"] == 1 else w_a
    Ts = p["Ts"]
    nxt = {"alpha": s["alpha"] + Ts * (-z4 * w_obs - p["L"] * z3 * v_a),  # (23), Euler
           "beta": s["beta"] + Ts * (z3 * w_obs - p["L"] * z4 * v_a),
           "X_prev": i["X"], "Y_prev": i["Y"], "v_prev": v_a, "omega_prev": w_a,
           "cos_theta_hat_prev": c, "sin_theta_hat_prev": sn}
    projected, eulers = False, []
    if law == "fixed":
        nxt["a_hat_L"], nxt["a_hat_R"] = s["a_hat_L"], s["a_hat_R"]
    else:
        eps_v = ((i["X"] - s["X_prev"]) * c + (i["Y"] - s["Y_prev"]) * sn) / Ts - s["v_prev"]
        rates = design_rates(law)(e1, e2, sin_e3, v_a, w_a, s["v_prev"], s["omega_prev"],
                                  gyro - s["omega_prev"], eps_v, p["b"], p["k2"], p["rho_L"],
                                  p["rho_R"], p["gamma"], p["gamma_v"])
        for side, rate in zip("LR", rates, strict=True):
            euler = s[f"a_hat_{side}"] + Ts * rate
            eulers.append(euler)
            projected |= not p["a_min"] <= euler <= p["a_max"]
            nxt[f"a_hat_{side}"] = min(max(euler, p["a_min"]), p["a_max"])
    if observer == "bias":
        half = Ts * w_obs / 2
        mid3, mid4 = bias_observer.period_midpoint(z3, z4, half)
        rate_b = bias_observer.update_law().xreplace({
            bias_observer.X_dot: i["X"] - s["X_prev"], bias_observer.Y_dot: i["Y"] - s["Y_prev"],
            bias_observer.zh3: mid3, bias_observer.zh4: mid4, D.rho_b: p["rho_b"]})
        nxt["b_hat"] = s["b_hat"] + float(rate_b)
    out = {"omega_L": k * wheels[0], "omega_R": k * wheels[1], "v": v_a, "omega": w_a,
           "e1": e1, "e2": e2, "sin_e3": sin_e3, "cos_e3": cos_e3, "cos_theta_hat": c,
           "sin_theta_hat": sn, "a_hat_L": s["a_hat_L"], "a_hat_R": s["a_hat_R"],
           "prediction_error": gyro - s["omega_prev"]}
    status = (STATUS["FLAG_LIMITED"] if limited else 0) + (
        STATUS["FLAG_PROJECTED"] if projected else 0)
    # how close the point is to a switch of the limit or the projection
    margins = [abs(x - bound) for x in eulers for bound in (p["a_min"], p["a_max"])]
    if p["wheel_limit"] > 0 and peak > 0:
        margins.append(abs(peak - p["wheel_limit"]) / peak)
    margin = min(margins, default=1.0)
    return status, out, nxt, margin


def design_points(lib, n, seed):
    """(inputs, state, params) dicts spread over the step's domain: headings
    and reference headings over (-pi, pi], |z_hat| from 0.2 to 3, limited and
    unlimited, projected and not, both omega sources."""
    g = np.random.default_rng(seed)
    u = g.uniform
    names = {"inputs": [f for f, _ in lib.Inputs._fields_],
             "state": [f for f, _ in lib.State._fields_],
             "params": [f for f, _ in lib.Params._fields_]}
    for _ in range(n):
        th, th_r, rho = u(-math.pi, math.pi), u(-math.pi, math.pi), math.exp(u(-1.6, 1.1))
        X, Y = u(-5, 5), u(-5, 5)
        a_min = u(0.5, 1.5)
        p = {"b": u(0.2, 1), "r": u(0.05, 0.3), "k1": u(0.1, 10), "k2": u(0.1, 10),
             "k3": u(0.1, 10), "rho_L": u(0.1, 50), "rho_R": u(0.1, 50), "gamma": u(0, 2),
             "gamma_v": u(0, 2), "L": u(0.1, 3), "a_min": a_min, "a_max": a_min + u(0, 5),
             "wheel_limit": 0.0 if g.random() < 0.4 else u(1, 100), "Ts": u(1e-4, 1e-2),
             "epsilon": 1e-6, "fix_gate": 0.0 if g.random() < 0.5 else u(0.01, 0.5),
             "fix_weight": 1.0 if g.random() < 0.5 else u(0.05, 1.0),
             "omega_source": int(g.integers(0, 2)), "rho_b": u(0.01, 5)}
        i = {"X": X, "Y": Y, "x_ref": X + u(-3, 3), "y_ref": Y + u(-3, 3),
             "cos_theta_ref": math.cos(th_r), "sin_theta_ref": math.sin(th_r),
             "v_ref": u(-2, 2), "omega_ref": u(-2, 2), "omega_gyro": u(-3, 3),
             "fix_valid": float(g.random() < 0.5), "fix_age": u(0, 0.3)}
        s = {"a_hat_L": u(0.8, 6), "a_hat_R": u(0.8, 6),
             "X_prev": X + u(-0.05, 0.05), "Y_prev": Y + u(-0.05, 0.05), "v_prev": u(-3, 3),
             "omega_prev": u(-3, 3), "b_hat": u(-0.2, 0.2),
             "cos_theta_hat_prev": math.cos(th + u(-0.1, 0.1)),
             "sin_theta_hat_prev": math.sin(th + u(-0.1, 0.1))}
        # |z_hat| = rho at the position the step reads (a late fix carried,
        # or the prediction)
        X_read, Y_read = position_read(i, s, p)
        s["alpha"] = rho * math.cos(th) - p["L"] * X_read
        s["beta"] = rho * math.sin(th) - p["L"] * Y_read
        yield tuple({k: (v if isinstance(v, int) else as_real(lib.real, v))
                     for k, v in d.items() if k in names[group]}
                    for d, group in ((i, "inputs"), (s, "state"), (p, "params")))


TOL_STEP = {"double": 1e-13, "float": 1e-5}


def test_step_is_the_design(lib):
    """wmr_step against the design's equations at 400 points: every output
    and next-state field (normwise, as in test_c_step), and the status bits
    (the limit and the projection), away from their switching points."""
    seen, compared = set(), 0
    for i, s, p in design_points(lib, 400, seed=11):
        status, c = lib.configure(to_struct(lib.Params, p))
        assert status == STATUS["OK"]
        ref_status, ref_out, ref_next, margin = design_step(lib.law, lib.observer, i, s, p,
                                                              lib.real)
        st = to_struct(lib.State, s)
        out = lib.Outputs()
        got = lib.step(c, to_struct(lib.Inputs, i), st, out)
        if margin < 1e-4:  # rounding may decide a switch either way
            continue
        assert got == ref_status, (got, ref_status, i, s, p)
        pairs = [(n, getattr(out, n), ref_out[n]) for n in lib.real_outputs]
        pairs += [(f"next {n}", getattr(st, n), ref) for n, ref in ref_next.items()]
        scale = max(1.0, *(abs(ref) for _, _, ref in pairs))
        name, cv, ref = max(pairs, key=lambda x: abs(x[1] - x[2]))
        assert abs(cv - ref) <= TOL_STEP[lib.real] * scale, (name, cv, ref)
        seen.add(got)
        compared += 1
    assert compared >= 380
    assert STATUS["FLAG_LIMITED"] in {x & STATUS["FLAG_LIMITED"] for x in seen}
    if lib.law != "fixed":
        assert STATUS["FLAG_PROJECTED"] in {x & STATUS["FLAG_PROJECTED"] for x in seen}


# -- wmr_step at the edges: the observer guard and the wheel limit ------------

def test_smallest_epsilon_keeps_the_heading_a_unit_vector(lib):
    """At the smallest admissible epsilon (epsilon^2 the smallest normal),
    every |z_hat| that passes the guard gives a unit vector (30) to a few
    ulps, and z_hat = 0 or a |z_hat|^2 below it is ERR_OBSERVER. (With
    epsilon^2 subnormal, a step with z_hat ~ 1e-162 returned OK and a
    'unit' vector of squared length 1.97 in double, 1.77 in float; z_hat = 0
    returned ERR_OUTPUT.)"""
    eps = admissible(lib.real)["epsilon"].low
    p, c = setup(lib, epsilon=eps)
    assert p["epsilon"] == eps
    g = np.random.default_rng(2)
    passed = 0
    for scale in (1.0, 1.0 + 1e-6, 2.0, 1e3, 1e6):
        for th in g.uniform(-math.pi, math.pi, 40):
            s = state_with_heading(lib, c, p, 0.0, 0.0, th, rho=eps * scale)
            ratio = (s.alpha**2 + s.beta**2) / eps**2  # |z_hat|^2 / epsilon^2 (X = Y = 0)
            out = lib.Outputs()
            status = lib.step(c, inputs_at(lib, 0.0, 0.0), s, out)
            if status == STATUS["ERR_OBSERVER"]:  # |z_hat| rounded to just below epsilon
                assert ratio < 1 + 1e-5
                continue
            assert status >= 0 and ratio > 1 - 1e-5
            passed += 1
            assert abs(out.cos_theta_hat**2 + out.sin_theta_hat**2 - 1) <= 8 * U[lib.real]
            assert abs(wrap(lib.heading(out) - th)) <= 1e-5
    assert passed >= 150
    for alpha, beta in ((0.0, 0.0), (eps / 2, 0.0), (-1.5262356920515907e-162,
                                                     2.7329714140649864e-162)):
        s = state_with_heading(lib, c, p, 0.0, 0.0, 0.0)
        s.alpha, s.beta = alpha, beta
        assert lib.step(c, inputs_at(lib, 0.0, 0.0), s, lib.Outputs()) == STATUS["ERR_OBSERVER"]


# The wheel-limit reproducers (limit, v_ref): wheel_limit / peak subnormal,
# where the product with the old factor exceeded the limit by up to 2x
# (1.13x at these points), and a float limit of 1e-3 at v_ref ~ 1e37.
LIMIT_CASES = {"double": [(1e-300, 1.3e22), (1e-300, 1.43e22)],
               "float": [(1e-37, 4.6e6), (1e-37, 5.06e6), (1e-3, 1.04e37),
                         (1e-3, 1.1407760151935467e37)]}


def limited_pair(lib, limit, v_ref, **inputs):
    """(status, outputs) with the limit, and the unlimited outputs, of the
    same state and inputs."""
    results = []
    for wheel_limit in (limit, 0.0):
        p, c = setup(lib, wheel_limit=wheel_limit)
        s = state_with_heading(lib, c, p, 0.0, 0.0, 0.3)
        out = lib.Outputs()
        results.append((lib.step(c, inputs_at(lib, 0.0, 0.0, 0.3, v_ref=v_ref, **inputs), s,
                                 out), out, p))
    return results


def test_wheel_limit_holds_whenever_it_is_applied(lib):
    """With WMR_FLAG_LIMITED both wheels are within wheel_limit, exactly, and
    the flag is set exactly when the unlimited command exceeds it; the
    applied (v, omega) are the command times wheel_limit / peak (one factor,
    the curvature kept). The reproducers, then limits from the smallest
    subnormal to 1e4 rad/s against commands up to 1e37."""
    g = np.random.default_rng(4)
    top = 30.0 if lib.real == "double" else 36.0
    cases = LIMIT_CASES[lib.real] + [(10.0 ** g.uniform(-320 if lib.real == "double" else -45, 4),
                                      10.0 ** g.uniform(-2, top)) for _ in range(300)]
    flagged = 0
    for limit, v_ref in cases:
        (status, out, p), (free_status, free, _) = limited_pair(lib, limit, v_ref,
                                                                omega_ref=0.7)
        if free_status < 0:  # the command itself overflows: nothing to limit
            assert status < 0
            continue
        peak = max(abs(free.omega_L), abs(free.omega_R))
        lim = p["wheel_limit"]
        assert (status & STATUS["FLAG_LIMITED"] != 0) == (lim > 0 and peak > lim), (limit, v_ref)
        assert max(abs(out.omega_L), abs(out.omega_R)) <= (lim if lim > 0 else peak)
        if status & STATUS["FLAG_LIMITED"]:
            flagged += 1
            k = Fraction(lim) / Fraction(peak)  # the design's factor, exactly
            for n in ("omega_L", "omega_R", "v", "omega"):
                want = float(k * Fraction(getattr(free, n)))
                # a few ulps of the quotient and the product, or the
                # spacing of the smallest subnormal where the result is one
                tiny = {"double": 2.0**-1074, "float": 2.0**-149}[lib.real]
                assert abs(getattr(out, n) - want) <= 4 * U[lib.real] * abs(want) + 2 * tiny, n
    assert flagged >= 100


# -- wmr_params_default, wmr_configure ---------------------------------------

def test_params_default_are_the_generating_gains(lib):
    """wmr_params_default: the gains of the file the code was generated
    from (the paper's), as the real type holds them."""
    want = load_gains().step_params(lib.observer)
    got = to_dict(lib.params_default())
    assert got == {k: (v if isinstance(v, int) else as_real(lib.real, v)) for k, v in want.items()}


def test_configure_admits_exactly_the_derived_epsilon_range(lib):
    """wmr_configure enforces the table of program.ranges.admissible for its
    real type, and the gains model the same table over both types. The
    reproducers: epsilon = 1e-160 (double) and 1e-20 (float) have squares
    that are subnormal (both were accepted), 1e-170 and 1e-24 squares that
    round to 0 (accepted; z_hat = 0 then gave ERR_OUTPUT)."""
    r = admissible(lib.real)["epsilon"]
    index = 1 + [f for f, _ in lib.Params._fields_].index("epsilon")
    below = float(np.nextafter(np.float32(r.low), np.float32(0))) if lib.real == "float" \
        else math.nextafter(r.low, 0)
    under_high = float(np.nextafter(np.float32(1), np.float32(0))) if lib.real == "float" \
        else math.nextafter(1.0, 0)
    reproducers = {"double": (1e-160, 1e-170), "float": (1e-20, 1e-24)}[lib.real]
    for eps, ok in ((r.low, True), (under_high, True), (1e-6, True), (below, False),
                    (r.high, False), (2.0, False), *((x, False) for x in reproducers)):
        p = dict(to_dict(lib.params_default()), epsilon=eps)
        assert lib.configure(to_struct(lib.Params, p))[0] == (0 if ok else index), eps
    # epsilon^2 is the smallest normal at the bound
    assert as_real(lib.real, r.low) ** 2 == REAL_TYPES[lib.real].min_normal
    # the gains model: the range every generated type admits
    assert (EPSILON_MIN, EPSILON_MAX) == (max(admissible(t)["epsilon"].low for t in REAL_TYPES),
                                          min(admissible(t)["epsilon"].high for t in REAL_TYPES))


# One invalid value per parameter: its condition fails, or, for one the
# build's constants divide by (b, r, k2 of an adaptive law), its reciprocal
# overflows.
def invalid_values(lib):
    tiny = {"double": 5e-324, "float": 1e-45}[lib.real]
    divisors = {d.name for d in compiled_step(lib.variant).configured.divisors}
    bad = {"b": -1.0, "r": -1.0, "k1": 0.0, "k2": -1.0, "k3": -1.0, "rho_L": 0.0,
           "rho_R": math.nan, "gamma": -0.1, "gamma_v": -math.inf, "L": 0.0,
           "a_min": -1.0, "a_max": -math.inf, "wheel_limit": -1.0, "Ts": math.inf,
           "epsilon": 0.0, "fix_gate": -0.5, "fix_weight": 0.0, "omega_source": 2,
           "rho_b": 0.0}
    return {k: tiny if k in divisors else v for k, v in bad.items()}


def test_configure_names_the_first_invalid_parameter(lib):
    """The WMR_PARAM_<NAME> of the first invalid parameter in the header's
    order, whatever fails: every pair of invalid parameters names the first
    of the two. (b = 5e-324 with a_max = -inf returned A_MAX: the
    reciprocal of b was checked after every condition.)"""
    p0 = to_dict(lib.params_default())
    names = [f for f, _ in lib.Params._fields_]
    bad = invalid_values(lib)
    _, before = lib.configure(to_struct(lib.Params, p0))
    snapshot = bytes(before)
    ref = compiled_step(lib.variant)
    for i, first in enumerate(names):
        for second in names[i:]:
            p = dict(p0, **{first: bad[first], second: bad[second]})
            assert lib.configure(to_struct(lib.Params, p), before)[0] == 1 + i, (first, second)
            assert bytes(before) == snapshot  # *c untouched
            if lib.real == "double":
                assert ref.configure(p)[0] == 1 + i, (first, second)


# -- wmr_init, wmr_shift_origin ------------------------------------------------

def raw(struct) -> bytes:
    return bytes(struct)


def test_init_puts_the_estimate_on_the_heading_guess(lib):
    """wmr_init: z_hat of (23) at (X0, Y0) is (cos, sin) of the heading guess,
    for guesses over (-pi, pi] and beyond and positions up to 1e3 m; the
    estimates as given, the first increment zero, no bias known; the next
    step there reads the guess back as its heading."""
    p, c = setup(lib)
    L = p["L"]
    guesses = [*np.linspace(-math.pi, math.pi, 19)[1:].tolist(), -2.5, 7.0, -10.0, 0.0]
    for X0, Y0 in ((0.0, 0.0), (-3.5, 2.25), (150.0, -80.0), (1e3, 1e3)):
        for g in guesses:
            status, s = lib.init(c, X0, Y0, g, 1.25, 3.5)
            assert status == STATUS["OK"]
            X0r, Y0r = as_real(lib.real, X0), as_real(lib.real, Y0)
            tol = 4 * U[lib.real] * (1 + abs(L * X0r) + abs(L * Y0r))
            assert abs(s.alpha + L * X0r - math.cos(g)) <= tol
            assert abs(s.beta + L * Y0r - math.sin(g)) <= tol
            assert (s.a_hat_L, s.a_hat_R, s.X_prev, s.Y_prev, s.v_prev, s.omega_prev) == (
                1.25, 3.5, X0r, Y0r, 0.0, 0.0)
            if lib.observer == "bias":
                assert s.b_hat == 0.0
            if tol < 1e-4:
                out = lib.Outputs()
                assert lib.step(c, inputs_at(lib, X0, Y0), s, out) >= 0
                assert abs(wrap(lib.heading(out) - g)) <= 4 * tol


def test_init_errors_leave_the_state(lib):
    """A non-finite argument is ERR_INPUT; a position whose observer state
    L X0 overflows is ERR_OUTPUT (the header lists both); *s as it was."""
    p, c = setup(lib)
    big = REAL_TYPES[lib.real].max
    _, s = lib.init(c, 1.0, 2.0, 0.3)
    before = raw(s)
    for args, want in (((math.nan, 0.0, 0.0), "ERR_INPUT"), ((0.0, math.inf, 0.0), "ERR_INPUT"),
                       ((0.0, 0.0, -math.inf), "ERR_INPUT"), ((big, 0.0, 0.0), "ERR_OUTPUT"),
                       ((0.0, -big, 0.0), "ERR_OUTPUT")):
        assert lib.init(c, *args, state=s)[0] == STATUS[want], args
        assert raw(s) == before
    # the boundary: L X0 just finite is a valid state
    assert lib.init(c, big / p["L"] / 2, 0.0, 0.0)[0] == STATUS["OK"]


def test_shift_keeps_the_estimate_and_moves_the_last_position(lib):
    """wmr_shift_origin: after the shift, z_hat of (23) at the position
    measured from the new origin (X - dX, Y - dY) is z_hat at (X, Y) before;
    X_prev, Y_prev move with the origin; the other fields are unchanged."""
    p, c = setup(lib)
    L = p["L"]
    g = np.random.default_rng(8)
    for _ in range(300):
        X, Y = g.uniform(-50, 50, 2)
        dX, dY = g.uniform(-60, 60, 2) * (10.0 ** g.integers(-3, 2))
        s = state_with_heading(lib, c, p, X, Y, g.uniform(-math.pi, math.pi),
                               rho=g.uniform(0.5, 2))
        s.X_prev, s.Y_prev = X - 0.01, Y + 0.02
        before = to_dict(s)
        assert lib.shift_origin(c, dX, dY, s) == STATUS["OK"]
        after = to_dict(s)
        dXr, dYr = as_real(lib.real, dX), as_real(lib.real, dY)
        Xr, Yr = as_real(lib.real, X), as_real(lib.real, Y)
        for a, b, x, d in (("alpha", "X_prev", Xr, dXr), ("beta", "Y_prev", Yr, dYr)):
            z_before = before[a] + L * x
            z_after = after[a] + L * (x - d)
            tol = 4 * U[lib.real] * (abs(before[a]) + abs(L * x) + abs(L * d))
            assert abs(z_after - z_before) <= tol
            assert abs(after[b] - (before[b] - d)) <= U[lib.real] * abs(before[b] - d)
        for n in before:
            if n not in ("alpha", "beta", "X_prev", "Y_prev"):
                assert after[n] == before[n], n


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_shift_reports_a_non_finite_state(lib, bad):
    """A non-finite field of the state, whichever, is ERR_STATE and the state
    stays as it was (a non-finite a_hat, v_prev, omega_prev or b_hat was
    shifted with status OK; alpha or X_prev gave ERR_OUTPUT); a non-finite
    argument is ERR_INPUT before that; a moved field that overflows is
    ERR_OUTPUT."""
    p, c = setup(lib)
    for field, _ in lib.State._fields_:
        _, s = lib.init(c, 1.0, 2.0, 0.3)
        setattr(s, field, bad)
        before = raw(s)
        assert lib.shift_origin(c, 1.0, -1.0, s) == STATUS["ERR_STATE"], field
        assert raw(s) == before
        assert lib.shift_origin(c, bad, -1.0, s) == STATUS["ERR_INPUT"], field
        assert raw(s) == before
        if lib.real == "double":
            state = to_dict(s)
            assert compiled_step(lib.variant).shift_origin(
                to_dict(c), state, 1.0, -1.0)[0] == STATUS["ERR_STATE"]
    big = REAL_TYPES[lib.real].max
    _, s = lib.init(c, 0.0, 0.0, 0.0)
    s.X_prev = -big
    before = raw(s)
    assert lib.shift_origin(c, big, 0.0, s) == STATUS["ERR_OUTPUT"]
    assert raw(s) == before


# -- the header: every function, every status it can return -------------------

STATUS_MACROS = {f"WMR_{k}": v for k, v in STATUS.items()}


def header_docs(lib) -> dict[str, set[str]]:
    """{function: status macros its comment's "Returns:" lists} of the
    build's wmr.h (WMR_PARAM_<NAME> stands for every parameter's macro)."""
    text = (source_dir(lib.variant) / "wmr.h").read_text()
    params = {f"WMR_PARAM_{f.upper()}" for f, _ in lib.Params._fields_}
    docs = {}
    for comment, protos in re.findall(
            r"/\*((?:(?!\*/).)*)\*/\n((?:(?:void|int32_t|wmr_real) wmr_\w+\([^;]*\);\n)+)",
            text, flags=re.S):
        returns = comment.split("Returns:", 1)[1] if "Returns:" in comment else None
        for name in re.findall(r"(wmr_\w+)\(", protos):
            assert returns is not None, f"{name}: no Returns: in its comment"
            found = set(re.findall(r"WMR_[A-Z_]+(?:<NAME>)?", returns))
            macros = {m for m in found if m in STATUS_MACROS}
            if "WMR_PARAM_<NAME>" in found:
                macros |= params
            docs[name] = macros
    return docs


def status_names(lib, status: int) -> set[str]:
    if status < 0 or lib is None:
        return {m for m, v in STATUS_MACROS.items() if v == status} or {f"unknown {status}"}
    bits = {m for m, v in STATUS_MACROS.items() if v > 0 and status & v}
    return bits or {"WMR_OK"}


SPECIAL = [math.nan, math.inf, -math.inf, 0.0, 5e-324, 1e-300, 1e300, 1.7e308, -1.7e308, 3e38]


def observed_statuses(lib) -> dict[str, set[str]]:
    """The statuses each function returns over a corpus: the designed cases
    of every status, and random arguments with special values."""
    g = np.random.default_rng(5)
    p, c = setup(lib)
    names = [f for f, _ in lib.Params._fields_]
    seen = {"wmr_configure": set(), "wmr_init": set(), "wmr_shift_origin": set(),
            "wmr_step": set()}
    bad = invalid_values(lib)
    for n in [None, *names]:
        q = dict(p) if n is None else dict(p, **{n: bad[n]})
        st = lib.configure(to_struct(lib.Params, q))[0]
        seen["wmr_configure"].add("WMR_OK" if st == 0 else f"WMR_PARAM_{names[st - 1].upper()}")

    def pick(x):
        return SPECIAL[g.integers(len(SPECIAL))] if g.random() < 0.3 else x

    for _ in range(400):
        args = [pick(x) for x in (g.uniform(-5, 5), g.uniform(-5, 5), g.uniform(-4, 4),
                                  g.uniform(1, 3), g.uniform(1, 3))]
        seen["wmr_init"] |= status_names(lib, lib.init(c, *args)[0])
        _, s = lib.init(c, 1.0, -1.0, 0.4)
        for f, _ in lib.State._fields_:
            setattr(s, f, pick(getattr(s, f)))
        seen["wmr_shift_origin"] |= status_names(
            lib, lib.shift_origin(c, pick(g.uniform(-9, 9)), pick(g.uniform(-9, 9)), s))
    for i, s, q in design_points(lib, 300, seed=6):
        _, cq = lib.configure(to_struct(lib.Params, q))
        if g.random() < 0.5:
            group = i if g.random() < 0.5 else s
            for k in g.choice(list(group), 2):
                group[k] = as_real(lib.real, pick(group[k])) if g.random() < 0.8 else group[k]
        seen["wmr_step"] |= status_names(lib, lib.step(cq, to_struct(lib.Inputs, i),
                                                       to_struct(lib.State, s), lib.Outputs()))
    # the designed cases: a zero estimate, an overflow, a non-finite input and state
    zero = state_with_heading(lib, c, p, 1.0, 1.0, 0.0, rho=0.0)
    seen["wmr_step"] |= status_names(lib, lib.step(c, inputs_at(lib, 1.0, 1.0), zero,
                                                   lib.Outputs()))
    big = REAL_TYPES[lib.real].max
    for changes in ({"x_ref": big, "y_ref": -big}, {"X": math.nan}):
        s = state_with_heading(lib, c, p, 0.0, 0.0, 0.0)
        inp = inputs_at(lib, 0.0, 0.0)
        for k, v in changes.items():
            setattr(inp, k, v)
        seen["wmr_step"] |= status_names(lib, lib.step(c, inp, s, lib.Outputs()))
    s = state_with_heading(lib, c, p, 0.0, 0.0, 0.0)
    s.v_prev = math.inf
    seen["wmr_step"] |= status_names(lib, lib.step(c, inputs_at(lib, 0.0, 0.0), s,
                                                   lib.Outputs()))
    _, s = lib.init(c, 0.0, 0.0, 0.0)
    s.alpha = -big
    seen["wmr_shift_origin"] |= status_names(lib, lib.shift_origin(c, -big, 0.0, s))
    seen["wmr_init"] |= status_names(lib, lib.init(c, big, 0.0, 0.0)[0])
    return seen


def test_header_lists_every_status_each_function_returns(lib):
    """Each function's "Returns:" in wmr.h lists exactly the statuses it
    returns: all of them are reached, none other is (wmr_init's ERR_OUTPUT,
    wmr_shift_origin's ERR_STATE were missing). The fixed law never projects."""
    docs = header_docs(lib)
    assert docs["wmr_params_default"] == set() and docs["wmr_heading"] == set() == docs["wmr_e3"]
    for fn, seen in observed_statuses(lib).items():
        want = docs[fn] - ({"WMR_FLAG_PROJECTED"} if lib.law == "fixed" else set())
        assert seen == want, (fn, seen ^ want)


# Every function of wmr.h and the tests above that check it against its meaning.
TESTED = {
    "wmr_params_default": ["test_params_default_are_the_generating_gains"],
    "wmr_configure": ["test_configure_admits_exactly_the_derived_epsilon_range",
                      "test_configure_names_the_first_invalid_parameter"],
    "wmr_init": ["test_init_puts_the_estimate_on_the_heading_guess",
                 "test_init_errors_leave_the_state"],
    "wmr_shift_origin": ["test_shift_keeps_the_estimate_and_moves_the_last_position",
                         "test_shift_reports_a_non_finite_state"],
    "wmr_step": ["test_step_is_the_design", "test_smallest_epsilon_keeps_the_heading_a_unit_vector",
                 "test_wheel_limit_holds_whenever_it_is_applied"],
    "wmr_heading": ["test_heading_is_the_angle_of_the_observer_estimate",
                    "test_angles_of_an_error_output_are_zero"],
    "wmr_e3": ["test_e3_is_the_reference_heading_minus_the_estimate",
               "test_angles_of_an_error_output_are_zero"],
}


@pytest.mark.parametrize("observer", list(OBSERVERS))
def test_every_exported_function_is_tested(observer):
    """The functions wmr.h declares are exactly those this file tests (a new
    export without a test fails here), and each has a header comment."""
    lib = clib.load(Variant("composite", observer, "double"))
    declared = set(header_docs(lib))
    text = (source_dir(Variant("composite", observer, "double")) / "wmr.h").read_text()
    assert declared == set(re.findall(r"^(?:void|int32_t|wmr_real) (wmr_\w+)\(", text, re.M))
    assert declared == set(TESTED)
    for tests in TESTED.values():
        assert all(callable(globals().get(t)) for t in tests), tests
