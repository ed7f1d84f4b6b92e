"""Every function wmr.h exports, against its meaning in the design, in
every build (update law x observer variant x real type), at points spread
over its domain. The expected values are computed here from the design's
equations ((8), (10), (15), (23), (30)), not read from the generated
program or its Python evaluation.

Tolerances are error bounds of the real type: u = 2^-53 (double) or 2^-24
(float) times the conditioning of the quantity (the magnitudes that cancel
in it), so a formula that is wrong, not just rounded, fails."""

import math

import numpy as np
import pytest

from wmrslip.codegen.ctypes_api import to_dict, to_struct
from wmrslip.harness import clib
from wmrslip.program.step import LAWS, OBSERVERS, STATUS

BUILDS = [(law, obs, real) for obs in OBSERVERS for law in LAWS for real in ("double", "float")]
IDS = [f"{a}-{b}-{c}" for a, b, c in BUILDS]
U = {"double": 2.0**-53, "float": 2.0**-24}


@pytest.fixture(scope="module", params=BUILDS, ids=IDS)
def lib(request):
    return clib.load(*request.param)


def as_real(real, x):
    """x as the build's real type holds it (float32 rounding for float)."""
    return float(np.float32(x)) if real == "float" else float(x)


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
                  sin_theta_ref=math.sin(theta_ref), v_ref=0.5, omega_ref=0.1, omega_gyro=0.05)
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
