"""The generated EKF (generated/<real>/wmr_ekf.c) against the NumPy
reference of program.ekf (the model lambdified, matrix products and
np.linalg.solve), on synthetic streams whose truth is the exact arc of (3)
with known slip and gyro bias: the C in double to 1e-12, the C in float
within a small fraction of the filter's own standard deviation, the float
covariance positive definite over a long run with irregular fixes; each
status with the state left as it was; the firmware rules (strict
compilers, nm, no writable data, only wmr_ekf_ exports)."""

import ctypes
import math
import re
import shutil
import subprocess

import numpy as np
import pytest

from wmrslip.checks import size, strict
from wmrslip.codegen import ekf_lib
from wmrslip.codegen.render import render_all
from wmrslip.config.gains import load_gains
from wmrslip.paths import generated
from wmrslip.program import ekf
from wmrslip.program import ekf_program as ep

GENERATED = generated()
STATUS = ep.STATUS
COMPILERS = [pytest.param(cc, marks=pytest.mark.skipif(shutil.which(cc) is None,
                                                        reason=f"{cc} not installed"))
             for cc in ("gcc", "clang")]
EXPORTS = {"wmr_ekf_params_default", "wmr_ekf_configure", "wmr_ekf_init", "wmr_ekf_predict",
           "wmr_ekf_update_gyro", "wmr_ekf_update_fix", "wmr_ekf_step"}
X0 = (0.05, -0.05, 0.3)
VAR0 = (0.1, 0.1, 0.1, 0.01)  # position, heading, u, bias
P0 = np.diag([VAR0[0], VAR0[0], VAR0[1], VAR0[2], VAR0[2], VAR0[3]])
# A start as after a calibration (slip known to a few %, heading to 0.03
# rad): the drive the C is compared on. From the broad start (VAR0, u = 1
# with standard deviation 0.3) the first second's identification of u_L
# and u_R from the gyro alone amplifies rounding some 1e4-fold: there two
# NumPy evaluations (solve or inv) differ by 3e-11 and the C from either by
# 1e-9 (scaled covariance; each single step agrees to 1e-13, see
# test_each_update_from_the_same_state_equals_the_reference).
START = (np.array([*X0, 0.82, 0.88, 0.0]), np.diag([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-4]))
# the geometry wmr_ekf_params_default holds (the shipped gains')
GEOMETRY = tuple(load_gains().step_params()[s.name] for s in ekf.GEOMETRY)


@pytest.fixture(scope="module")
def libs():
    return {real: ekf_lib.load(real, src=GENERATED / real) for real in ("double", "float")}


def stream(n, seed, jitter=0.0, fix_every=0.1, outliers=0.0, outage=(), switch=None, dt=0.01,
           late=0):
    """A drive with wheel speeds varying over time, true inverse slip u
    (switched at time `switch` if given), gyro bias 0.02 rad/s with 5e-3
    noise, 2 cm fixes at exponential intervals of mean `fix_every` (none
    in the `outage` interval), a fraction `outliers` of them 3 m off; each
    fix `late` steps old (the position at the end of step k - late, its age
    the time since).
    Truth: the exact arc of (3) over each period, written from the paper
    (sin(x)/x by numpy), not from the toolkit."""
    rng = np.random.default_rng(seed)
    b, r = GEOMETRY
    h = dt * (1 + jitter * rng.uniform(-1, 1, n))
    t = np.cumsum(h)
    wheels = np.column_stack([6 + 3 * np.sin(0.3 * t), 6 + 3 * np.cos(0.17 * t)])
    u = np.tile([0.8, 0.9], (n, 1))
    if switch is not None:
        u[t >= switch] = [0.6, 0.95]
    s = np.array([0.0, 0.0, 0.3])
    gyro, fixes, truth = np.zeros(n), np.full((n, 2), np.nan), np.zeros((n, 3))
    next_fix = 0.0
    for k in range(n):
        v = r * (wheels[k, 0] * u[k, 0] + wheels[k, 1] * u[k, 1]) / 2
        w = r * (wheels[k, 1] * u[k, 1] - wheels[k, 0] * u[k, 0]) / b
        half = w * h[k] / 2
        chord = v * h[k] * np.sinc(half / np.pi)
        s = s + [chord * np.cos(s[2] + half), chord * np.sin(s[2] + half), w * h[k]]
        truth[k] = s
        gyro[k] = w + 0.02 + rng.normal(0, 5e-3)
        if t[k] >= next_fix and not (outage and outage[0] < t[k] < outage[1]):
            fixes[k] = truth[max(k - late, 0), :2] + rng.normal(0, 0.02, 2)
            if rng.uniform() < outliers:
                fixes[k] += 3.0
            next_fix = t[k] + rng.exponential(fix_every)
    ages = t - t[np.maximum(np.arange(n) - late, 0)]
    return {"h": h, "wheels": wheels, "gyro": gyro, "fixes": fixes, "u": u, "truth": truth,
            "ages": ages}


def noise_of(lib):
    p = lib.params_default()
    return ekf.Noise(q_pose=p.q_pose, q_u=p.q_u, q_b=p.q_b, r_fix=p.r_fix, r_gyro=p.r_gyro)


def configured(lib, **params):
    p = lib.params_default()
    for name, value in params.items():
        setattr(p, name, value)
    status, c = lib.configure(p)
    assert status == STATUS["OK"]
    return c


def detector_of(lib):
    p = lib.params_default()
    return ekf.Detector(variance=p.switch_variance, refractory=p.switch_refractory,
                        gate_gyro=p.switch_gate_gyro, gate_fix=p.switch_gate_fix)


def initial(lib):
    status, s = lib.init(*X0, *VAR0)
    assert status == STATUS["OK"]
    return s


def state_arrays(s):
    x = np.array([getattr(s, v.name) for v in ekf.STATE])
    P = np.zeros((6, 6))
    for (i, j), v in zip(ep.P_INDEX, ep.P_SYMBOLS, strict=True):
        P[i, j] = P[j, i] = getattr(s, v.name)
    return x, P


def set_state(lib, x, P):
    s = lib.State()
    for i, v in enumerate(ekf.STATE):
        setattr(s, v.name, float(x[i]))
    for (i, j), v in zip(ep.P_INDEX, ep.P_SYMBOLS, strict=True):
        setattr(s, v.name, float(P[i, j]))
    return s


def inputs(lib, wheels, h, gyro, fix=None, age=0.0):
    inp = lib.Inputs(omega_L=wheels[0], omega_R=wheels[1], h=h, omega_gyro=gyro)
    if fix is not None and not np.isnan(fix[0]):
        inp.X_fix, inp.Y_fix, inp.fix_age, inp.fix_valid = fix[0], fix[1], age, 1
    else:  # no fix: the fields hold NaN, which must not matter
        inp.X_fix, inp.Y_fix, inp.fix_age, inp.fix_valid = math.nan, math.nan, math.nan, 0
    return inp


def run_c(lib, d, start=None, ages=True, **params):
    """The C step over stream d from `start` (x, P), else wmr_ekf_init's;
    `ages`: pass each fix's age (else 0: the fix taken as current)."""
    c, out = configured(lib, **params), lib.Outputs()
    s = initial(lib) if start is None else set_state(lib, *start)
    n = len(d["gyro"])
    xs, Ps, status = np.zeros((n, 6)), np.zeros((n, 6, 6)), np.zeros(n, int)
    nis_g, nis_f = np.zeros(n), np.full(n, np.nan)
    for k in range(n):
        status[k] = lib.step(c, inputs(lib, d["wheels"][k], d["h"][k], d["gyro"][k],
                                       d["fixes"][k], d["ages"][k] if ages else 0.0), s, out)
        xs[k], Ps[k] = state_arrays(s)
        nis_g[k] = out.nis_gyro
        if status[k] & (STATUS["FLAG_FIX_USED"] | STATUS["FLAG_FIX_GATED"]):
            nis_f[k] = out.nis_fix
    return xs, Ps, status, nis_g, nis_f


def scaled_covariance_error(P, P_ref):
    """|P - P_ref| over sqrt(P_ii P_jj) of the reference: relative to the
    entry's natural scale (an off-diagonal entry may pass through 0)."""
    sd = np.sqrt(np.einsum("kii->ki", P_ref))
    return np.max(np.abs(P - P_ref) / (sd[:, :, None] * sd[:, None, :]))


def bits(s):
    return bytes(s)


# -- the filter against the reference -------------------------------------------------------

@pytest.fixture(scope="module")
def drive():
    return stream(2000, seed=3, jitter=0.2, outliers=0.02, switch=10.0, late=5)


@pytest.fixture(scope="module")
def reference(libs, drive):
    d, lib = drive, libs["double"]
    return ekf.trace(GEOMETRY, d["h"], d["wheels"], d["gyro"], d["fixes"], *START,
                     noise_of(lib), gate=lib.params_default().gate_fix, detector=detector_of(lib),
                     ages=d["ages"])


def test_double_equals_the_reference_to_1e_12(libs, drive, reference):
    xs, Ps, status, nis_g, nis_f = run_c(libs["double"], drive, START)
    assert np.all(status >= 0)
    has_fix = ~np.isnan(drive["fixes"][:, 0])
    # the gate decided the same fixes, and some outliers were gated
    assert np.array_equal(status & STATUS["FLAG_FIX_GATED"] != 0, reference.gated)
    assert np.array_equal(status & STATUS["FLAG_FIX_USED"] != 0, has_fix & ~reference.gated)
    assert 0 < reference.gated.sum() < 0.1 * has_fix.sum()
    # and the switch detector fired at the same steps (the slip switches at 10 s)
    assert np.array_equal(status & STATUS["FLAG_SWITCH"] != 0, reference.switched)
    assert reference.switched.sum() > 0
    assert np.max(np.abs(xs - reference.x) / np.maximum(1, np.abs(reference.x))) < 1e-12
    assert scaled_covariance_error(Ps, reference.P) < 1e-12
    # the NIS, whose innovation is a difference of near values, to 1e-10
    assert np.max(np.abs(nis_g - reference.nis_gyro) / np.maximum(1, reference.nis_gyro)) < 1e-10
    assert np.max(np.abs(nis_f[has_fix] - reference.nis_fix[has_fix])
                  / np.maximum(1, reference.nis_fix[has_fix])) < 1e-10


def test_each_update_from_the_same_state_equals_the_reference(libs, drive, reference):
    """From the reference's own states along the drive, one call of each C
    function against one step of the reference: outputs to 1e-12."""
    lib = libs["double"]
    c, out = configured(lib), lib.Outputs()
    fns = ekf.compiled(GEOMETRY)
    noise = noise_of(lib)
    for k in range(1, 2000, 37):
        x, P = reference.x[k - 1], reference.P[k - 1]
        wheels, h, gyro = drive["wheels"][k], drive["h"][k], drive["gyro"][k]
        fix = drive["fixes"][k] if not np.isnan(drive["fixes"][k, 0]) else x[:2] + 0.01
        age = drive["ages"][k]
        s = set_state(lib, x, P)
        inp = inputs(lib, wheels, h, gyro, fix, age)
        assert lib.predict(c, inp, s) == STATUS["OK"]
        xr, Pr = ekf.predict(fns, x, P, wheels, h, noise)
        xc, Pc = state_arrays(s)
        assert np.max(np.abs(xc - xr) / np.maximum(1, np.abs(xr))) < 1e-12
        assert scaled_covariance_error(Pc[None], Pr[None]) < 1e-12
        for fn, ref, names in (
                (lib.update_gyro, ekf.update_gyro(fns, xc, Pc, wheels, h, gyro, noise),
                 ("nis_gyro", "innovation_gyro")),
                (lib.update_fix, ekf.update_fix(fns, xc, Pc, wheels, h, fix, noise, age),
                 ("nis_fix", "innovation_fix_X", "innovation_fix_Y"))):
            s = set_state(lib, xc, Pc)
            status = fn(c, inp, s, out)
            assert status >= 0
            got = [getattr(out, n) for n in names]
            want = [ref[2], *np.atleast_1d(ref[3])]
            assert abs(got[0] - want[0]) < 1e-12 * max(1.0, want[0])
            # innovations relative to the values they are differences of
            assert np.max(np.abs(np.subtract(got[1:], want[1:]))) < 1e-12 * max(
                1.0, np.max(np.abs(xc)))
            if status != STATUS["FLAG_FIX_GATED"]:
                xn, Pn = state_arrays(s)
                assert np.max(np.abs(xn - ref[0]) / np.maximum(1, np.abs(ref[0]))) < 1e-12
                assert scaled_covariance_error(Pn[None], ref[1][None]) < 1e-12


def test_the_filter_tracks_the_truth(libs, drive, reference):
    """What the estimates mean, from the stream's construction: 10 s after
    the switch to (0.6, 0.95) the inverse slip factors within 5 % and 3 of
    the filter's standard deviations, the position within 10 cm, the gyro
    bias (0.02 rad/s) within 5e-3."""
    xs = reference.x
    err = np.abs(xs[-1, 3:5] - drive["u"][-1])
    assert np.all(err < 0.05 * drive["u"][-1])
    assert np.all(err < 3 * np.sqrt(np.diag(reference.P[-1])[3:5]))
    assert np.max(np.abs(xs[:, :2] - drive["truth"][:, :2])) < 0.1
    assert abs(xs[-1, 5] - 0.02) < 5e-3


def test_float_stays_within_a_fraction_of_a_standard_deviation(libs, drive):
    """Float against double on the same stream: every state within 0.05 of
    the double filter's own standard deviation, the covariance within 1e-3
    of its entries' scale, and the same decisions (statuses)."""
    xd, Pd, sd_, _, _ = run_c(libs["double"], drive, START)
    xf, Pf, sf, _, _ = run_c(libs["float"], drive, START)
    assert np.array_equal(sd_, sf)
    sigma = np.sqrt(np.einsum("kii->ki", Pd))
    assert np.max(np.abs(xf - xd) / sigma) < 0.05
    assert scaled_covariance_error(Pf, Pd) < 1e-3


def test_float_covariance_stays_positive_definite_over_a_long_run(libs):
    """200 s at a jittered 100 Hz, fixes at exponential intervals (mean 0.1
    s) with a 10 s outage and 1 % outliers, a slip switch at 100 s: every
    step succeeds, and the covariance (symmetric by construction: only its
    upper triangle is stored) is positive definite at every step, its
    smallest eigenvalue above 1e-7 of its largest diagonal entry."""
    d = stream(20000, seed=11, jitter=0.2, outliers=0.01, outage=(60.0, 70.0), switch=100.0)
    xs, Ps, status, _, _ = run_c(libs["float"], d)
    assert np.all(status >= 0)
    assert np.sum(status & STATUS["FLAG_FIX_GATED"] != 0) > 0
    ev = np.linalg.eigvalsh(Ps)
    assert np.min(ev[:, 0] / np.max(np.einsum("kii->ki", Ps), axis=1)) > 1e-7
    # and it followed the switch: u within 5 % of (0.6, 0.95) 100 s later
    assert np.all(np.abs(xs[-1, 3:5] - [0.6, 0.95]) < 0.05 * np.array([0.6, 0.95]))


# -- a late fix --------------------------------------------------------------------------

def test_a_late_fix_is_compared_with_the_pose_it_describes(libs):
    """Fixes 50 ms old (5 steps) at ~0.5 m/s, 2.5 cm of travel: with their
    age the filter is consistent (fix NIS mean near 2, chi^2 with 2 dof)
    and its position error below 1.5 cm RMS; taken as current, the same
    fixes hold the estimate back along the path, where it stays consistent
    with them: a position error of more than twice as much."""
    d = stream(12000, seed=21, late=5)
    lib = libs["double"]
    t = np.cumsum(d["h"])
    out = {}
    for with_age in (True, False):
        xs, _, status, _, nis_f = run_c(lib, d, START, ages=with_age)
        after = t > 20
        rms = np.sqrt(np.mean(np.sum((xs[after, :2] - d["truth"][after, :2]) ** 2, axis=1)))
        used = after & ~np.isnan(nis_f)
        out[with_age] = (float(np.mean(nis_f[used])), float(rms))
    assert 1.6 < out[True][0] < 2.6 and out[True][1] < 0.015, out
    assert out[False][1] > 2 * out[True][1] and out[False][1] > 0.02, out


# -- the switch detector ---------------------------------------------------------------------

def reentry(xs, d, t_switch, band=0.02):
    """Seconds after t_switch until both inverse slip estimates are within
    `band` of the truth for good, and the RMS of the larger error from 20 s
    after the switch on."""
    t = np.cumsum(d["h"])
    err = np.max(np.abs(xs[:, 3:5] - d["u"]), axis=1)
    outside = np.nonzero((t >= t_switch) & (err >= band))[0]
    return (t[outside[-1]] - t_switch if len(outside) else 0.0,
            float(np.sqrt(np.mean(err[t > t_switch + 20] ** 2))))


@pytest.mark.parametrize("seed", [0, 1])
def test_detector_shortens_the_reentry_after_a_slip_switch(libs, seed):
    """u from (0.8, 0.9) to (0.6, 0.95) at 100 s (float, 100 Hz, 10 Hz
    fixes): with the detector the estimates are back within 2 % in under 4
    s and in under half the time the plain random walk (switch_variance 0)
    needs, a detection within 0.1 s of the switch, the steady error below
    0.5 % RMS either way."""
    d = stream(20000, seed=seed, switch=100.0)
    lib = libs["float"]
    t = np.cumsum(d["h"])
    on = run_c(lib, d)
    off = run_c(lib, d, switch_variance=0.0)
    r_on, rms_on = reentry(on[0], d, 100.0)
    r_off, rms_off = reentry(off[0], d, 100.0)
    assert r_on < 4.0 and r_on < 0.5 * r_off, (r_on, r_off)
    assert rms_on < 0.005 and rms_off < 0.005
    fired = t[on[2] & STATUS["FLAG_SWITCH"] != 0]
    assert np.any((fired >= 100.0) & (fired < 100.1))
    assert not np.any(off[2] & STATUS["FLAG_SWITCH"])


@pytest.mark.parametrize("real", ["double", "float"])
def test_the_bias_widens_on_an_alarm_only_while_fixes_arrive(libs, real):
    """A gyro reading 5 rad/s off (an alarm) through wmr_ekf_step, from
    one state with the fix timer at 0.5 s and from the same state with it
    run out: both raise the slip's variances (FLAG_SWITCH), only the first
    the bias's, by exactly switch_variance_bias; the timer runs down by h.
    A fix, gated or not, restarts it at switch_bias_fix_window."""
    lib = libs[real]
    c, h = configured(lib), 0.01
    results = {}
    for timer in (0.5, 0.0):
        s, out = initial(lib), lib.Outputs()
        s.fix_timer = timer
        status = lib.step(c, inputs(lib, (5.0, 5.0), h, 5.0), s, out)
        assert status & STATUS["FLAG_SWITCH"] and status >= 0
        results[timer] = s
    fixed, unfixed = results[0.5], results[0.0]
    assert fixed.fix_timer == pytest.approx(0.5 - h) and unfixed.fix_timer == 0.0
    assert fixed.P33 == unfixed.P33 and fixed.P44 == unfixed.P44
    assert fixed.P55 - unfixed.P55 == pytest.approx(c.switch_variance_bias, rel=1e-5)
    assert c.switch_variance_bias > 0
    for offset in (0.0, 30.0):  # a fix where the filter expects it, and an outlier
        s, out = initial(lib), lib.Outputs()
        lib.step(c, inputs(lib, (5.0, 5.0), h, 0.0, fix=(X0[0] + offset, X0[1])), s, out)
        assert s.fix_timer == c.switch_bias_fix_window == 2.0


@pytest.mark.parametrize("dt,steps", [(0.01, 40000), (0.001, 60000)])
def test_detector_false_alarms_on_a_drive_without_a_switch(libs, dt, steps):
    """No switch: after the start's transient (20 s at 100 Hz, 5 s at 1
    kHz), at most one detection over 380 s at 100 Hz and 55 s at 1 kHz
    (10 Hz fixes, 1 % outliers). The gates' nominal rates: 1e-6 per gyro
    sample and about 1e-6 per pair of fixes (1e-4 per pair of outliers)."""
    d = stream(steps, seed=12, outliers=0.01, dt=dt)
    status = run_c(libs["float"], d)[2]
    t = np.cumsum(d["h"])
    settle = 20.0 if dt == 0.01 else 5.0
    assert np.sum((status & STATUS["FLAG_SWITCH"] != 0) & (t > settle)) <= 1


# -- statuses: each leaves the state as it was ------------------------------------------------

@pytest.fixture(params=["double", "float"])
def lib(request, libs):
    return libs[request.param]


def _good(lib):
    c, s = configured(lib), initial(lib)
    inp = inputs(lib, (6.0, 6.5), 0.01, 0.2, (0.06, -0.04), 0.05)
    return c, s, inp


READS = {"predict": ("omega_L", "omega_R", "h"),
         "update_gyro": ("omega_L", "omega_R", "omega_gyro"),
         "update_fix": ("omega_L", "omega_R", "X_fix", "Y_fix", "fix_age"),
         "step": ("omega_L", "omega_R", "h", "omega_gyro", "X_fix", "Y_fix", "fix_age")}


def _call(lib, name, c, inp, s, out):
    fn = getattr(lib, name)
    return fn(c, inp, s) if name == "predict" else fn(c, inp, s, out)


@pytest.mark.parametrize("name", list(READS))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_an_input_error(lib, name, bad):
    for field in READS[name]:
        c, s, inp = _good(lib)
        setattr(inp, field, bad)
        before, out = bits(s), lib.Outputs(nis_gyro=7.0)
        status = _call(lib, name, c, inp, s, out)
        assert status == STATUS["ERR_INPUT"], field
        assert bits(s) == before
        if name != "predict":
            assert out.status == status and out.nis_gyro == 0.0 and out.nis_fix == 0.0


@pytest.mark.parametrize("name", list(READS))
def test_non_finite_state_is_a_state_error(lib, name):
    """Each field the function reads: the updates read the filter's 27,
    predict and the step every field (the detector's too)."""
    for v in ep.STATE if name in ("predict", "step") else ep.STATE[:27]:
        for bad in (math.nan, math.inf):
            c, s, inp = _good(lib)
            setattr(s, v.name, bad)
            before = bits(s)
            status = _call(lib, name, c, inp, s, lib.Outputs())
            assert status == STATUS["ERR_STATE"], (v.name, bad)
            assert bits(s) == before


def test_negative_period_or_fix_age_is_an_input_error(lib):
    c, s, inp = _good(lib)
    inp.h = -0.01
    before = bits(s)
    assert lib.predict(c, inp, s) == STATUS["ERR_INPUT"] and bits(s) == before
    c, s, inp = _good(lib)
    inp.fix_age = -0.01
    for name in ("update_fix", "step"):
        assert _call(lib, name, c, inp, s, lib.Outputs()) == STATUS["ERR_INPUT"]
        assert bits(s) == before


def test_no_fix_ignores_the_fix_fields(lib):
    """Without the valid flag the fix (NaN here) is not read: the step is
    predict and the gyro update alone."""
    c, s, inp = _good(lib)
    inp.fix_valid, inp.X_fix, inp.Y_fix, inp.fix_age = 0, math.nan, math.nan, math.nan
    s2 = lib.State.from_buffer_copy(s)
    out = lib.Outputs()
    assert lib.step(c, inp, s, out) == STATUS["OK"] and out.nis_fix == 0.0
    assert lib.predict(c, inp, s2) == STATUS["OK"]
    assert lib.update_gyro(c, inp, s2, lib.Outputs()) == STATUS["OK"]
    assert bits(s) == bits(s2)
    before = bits(s)
    assert lib.update_fix(c, inp, s, out) == STATUS["OK"] and bits(s) == before


def test_singular_innovation_covariance(lib):
    """With P_XX = P_YY = 0, P_XY = r_fix, S = P_xy + r_fix I is singular
    (det 0); with P_XX = P_YY = -2 r_fix, P_XY = 0, S = -r_fix I has a
    positive determinant but a negative diagonal. Both are innovation
    errors, the state untouched."""
    c, s, inp = _good(lib)
    inp.fix_age = 0.0  # S = P_xy + r_fix I
    rf = c.r_fix
    for p00, p11, p01 in ((0.0, 0.0, rf), (-2 * rf, -2 * rf, 0.0)):
        s.P00, s.P11, s.P01 = p00, p11, p01
        before = bits(s)
        out = lib.Outputs()
        assert lib.update_fix(c, inp, s, out) == STATUS["ERR_INNOVATION"]
        assert bits(s) == before and out.status == STATUS["ERR_INNOVATION"]


def test_gyro_innovation_variance_not_positive(lib):
    c, s, inp = _good(lib)
    s.P55 = -2 * c.r_gyro  # S = H P H^T + r_gyro < 0 (P33 = P44 = 0 here)
    s.P33 = s.P44 = 0.0
    before = bits(s)
    assert lib.update_gyro(c, inp, s, lib.Outputs()) == STATUS["ERR_INNOVATION"]
    assert bits(s) == before


def test_outlier_is_gated_and_not_used(lib):
    """A fix 1.5 m off with 0.32 m standard deviations of position: NIS =
    1.5^2 / (0.1 + r_fix) = 22 > gate: flagged, the state unchanged by update_fix, and
    the step equals the step without the fix; its NIS is reported."""
    c, s, inp = _good(lib)
    inp.X_fix, inp.Y_fix, inp.fix_age = s.X + 1.5, s.Y, 0.0
    before = bits(s)
    out = lib.Outputs()
    assert lib.update_fix(c, inp, s, out) == STATUS["FLAG_FIX_GATED"]
    assert bits(s) == before
    sd2 = s.P00 + c.r_fix
    assert out.nis_fix == pytest.approx(1.5**2 / sd2, rel=1e-5) and out.nis_fix > c.gate_fix
    s_no = lib.State.from_buffer_copy(s)
    inp_no = lib.Inputs.from_buffer_copy(inp)
    inp_no.fix_valid = 0
    assert lib.step(c, inp, s, out) == STATUS["FLAG_FIX_GATED"]
    assert lib.step(c, inp_no, s_no, lib.Outputs()) == STATUS["OK"]
    # the same but for the detector's count of fixes above its own gate
    # (an outlier alone does not alarm) and its fix timer (a fix arrived)
    assert s.switch_fix_count == float(out.nis_fix > c.switch_gate_fix)
    assert s_no.switch_fix_count == 0.0
    assert s.fix_timer == c.switch_bias_fix_window and s_no.fix_timer == 0.0
    s_no.switch_fix_count, s_no.fix_timer = s.switch_fix_count, s.fix_timer
    assert bits(s) == bits(s_no)
    # a fix where the filter expects it is used
    s = initial(lib)
    inp.X_fix = s.X
    assert lib.update_fix(c, inp, s, out) == STATUS["FLAG_FIX_USED"] and bits(s) != before


def test_covariance_that_would_lose_positive_definiteness(lib):
    """A variance of u_L below -q_u h: the predicted variance is negative."""
    c, s, inp = _good(lib)
    s.P33 = -1.0
    before = bits(s)
    for name in ("predict", "step"):
        assert _call(lib, name, c, inp, s, lib.Outputs()) == STATUS["ERR_COVARIANCE"]
        assert bits(s) == before


def test_overflow_is_an_output_error(libs):
    lib = libs["double"]
    c, s, inp = _good(lib)
    inp.omega_L = 1e300  # finite, but F P F^T overflows
    before = bits(s)
    for name in ("predict", "step"):
        assert _call(lib, name, c, inp, s, lib.Outputs()) == STATUS["ERR_OUTPUT"]
        assert bits(s) == before


def test_configure_rejects_each_invalid_parameter(lib):
    default = lib.params_default()
    for i, (name, _) in enumerate(lib.Params._fields_, start=1):
        sym = ep.PARAMS[i - 1]
        bads = [math.nan, math.inf, -1.0] + ([0.0] if sym.is_positive else [])
        for bad in bads:
            p = lib.Params.from_buffer_copy(default)
            setattr(p, name, bad)
            c = lib.Config(*[123.0] * len(lib.Config._fields_))
            status, _ = lib.configure(p, c)
            assert status == i, (name, bad)
            assert all(getattr(c, f) == 123.0 for f, _ in c._fields_)
    status, c = lib.configure(lib.Params.from_buffer_copy(default))
    assert status == STATUS["OK"]
    assert bytes(c) == bytes(default)


def test_init_rejects_non_finite_arguments_and_variances(lib):
    good = (*X0, *VAR0)
    for i in range(len(good)):
        for bad in (math.nan, math.inf) + ((0.0, -1.0) if i >= 3 else ()):
            s = lib.State(X=42.0)
            args = list(good)
            args[i] = bad
            status, _ = lib.init(*args, state=s)
            assert status == STATUS["ERR_INPUT"] and s.X == 42.0
    status, s = lib.init(*good)
    x, P = state_arrays(s)
    assert status == STATUS["OK"]
    assert np.array_equal(x, np.array([*X0, 1.0, 1.0, 0.0], dtype=np.float32 if
                                      lib.real == "float" else float))
    assert np.array_equal(P, np.diag(np.diag(P0)).astype(np.float32 if lib.real == "float"
                                                          else float))
    assert s.switch_timer == 0.0 and s.switch_fix_count == 0.0 and s.fix_timer == 0.0


# -- the generated files and the firmware rules -----------------------------------------------

def test_committed_files_are_the_rendered_build():
    for real in ("double", "float"):
        src = ekf_lib.source_dir(real)
        for name in ekf_lib.SOURCES:
            assert (GENERATED / real / name).read_bytes() == (src / name).read_bytes()


def test_float_and_double_differ_only_in_the_real_type():
    files = render_all(load_gains())
    d, f = files["double/wmr_ekf.h"], files["float/wmr_ekf.h"]
    assert (d.replace("typedef double wmr_ekf_real;", "typedef float wmr_ekf_real;")
            .replace("WMR_EKF_REAL_MAX DBL_MAX", "WMR_EKF_REAL_MAX FLT_MAX")) == f
    c, cd = files["float/wmr_ekf.c"], files["double/wmr_ekf.c"]
    assert "double" not in c and "float" not in cd
    unsuffixed = re.sub(r"(\d[\d.]*(?:e[-+]?\d+)?)F\b", r"\1", c)
    unsuffixed = re.sub(r"\b(sqrt|fabs|cos|sin)f\(", r"\1(", unsuffixed)
    assert unsuffixed == cd


def test_each_function_numbers_its_temporaries_in_order():
    text = (GENERATED / "double" / "wmr_ekf.c").read_text()
    bodies = re.split(r"\n(?=static (?:int32_t|void) wmr_ekf_(?:\w+_into|late_innovation)\()",
                      text)[1:]
    assert len(bodies) == 5
    for body in bodies:
        tmps = [int(n) for n in re.findall(r"const \w+ _tmp(\d+) =", body)]
        assert tmps and tmps == list(range(len(tmps)))
    assert re.search(r"Total ops: \d+", text)


@pytest.mark.parametrize("cc", COMPILERS)
@pytest.mark.parametrize("real", ["double", "float"])
def test_strict_compile_symbols_and_no_writable_data(cc, real, tmp_path):
    obj = tmp_path / "wmr_ekf.o"
    src = GENERATED / real
    assert strict.compile_strict(cc, src / "wmr_ekf.c", [src], obj) == ""
    assert strict.symbol_findings(obj) == []
    rows = [line.split() for line in subprocess.run(["nm", str(obj)], capture_output=True,
                                                    text=True, check=True).stdout.splitlines()]
    exported = {r[2] for r in rows if len(r) == 3 and r[1].isupper() and r[1] != "U"}
    assert exported == EXPORTS
    undefined = {r[1] for r in rows if len(r) == 2 and r[0] == "U"}
    assert undefined and undefined <= strict.libm_symbols()  # sin/cos (or sincos)


def test_the_header_and_the_ctypes_structs_agree(libs):
    """Field order and sizes: the header's counts and a C compile of
    sizeof against ctypes.sizeof."""
    h = (GENERATED / "double" / "wmr_ekf.h").read_text()
    for macro, n in (("N_STATE", len(ep.STATE)), ("N_INPUTS", len(ep.INPUTS)),
                     ("N_PARAMS", len(ep.PARAMS)), ("N_OUTPUTS", len(ep.output_names()))):
        assert f"#define WMR_EKF_{macro} ({n})" in h
    for real, lib in libs.items():
        for cls in (lib.Params, lib.Inputs, lib.State, lib.Outputs):
            fields = re.search(r"typedef struct \{\n([^}]*)\} " + cls.__name__ + ";",
                               (GENERATED / real / "wmr_ekf.h").read_text()).group(1)
            names = re.findall(r"^\s+\w+ (\w+);", fields, re.M)
            assert names == [n for n, _ in cls._fields_]
        assert ctypes.sizeof(lib.State) == len(ep.STATE) * (8 if real == "double" else 4)


@pytest.mark.cross
def test_cortex_m4f_float_step_size_and_stack():
    """The float EKF step on the M4F (-Os, what `wmrslip check size`
    prints): no data or bss; its text (the step and every function it
    calls) within the 6144 B target, and the stack of its deepest call
    path (the step's copy of the state, then the fix update) within the
    256 B target. Measured: 5822 B, 256 B (the step's 144 B and the fix
    update's 112 B). Inside the fix update, the late fix's retrodiction
    (its sinf/cosf calls, across which the update kept its four pointers in
    saved registers) made the update's frame 120 B; in its own function,
    called by the step before the update (wmr_ekf_late_innovation), the
    update calls no libm function."""
    m = size.measure_ekf("float", src=GENERATED / "float")
    assert m["data"] == 0 and m["bss"] == 0
    assert 0 < m["step_text"] <= 6144 and 0 < m["step_stack"] <= 256
    assert set(m["libm_calls"]) <= {"sinf", "cosf", "sincosf"}
