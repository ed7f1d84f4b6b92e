"""Each build of the compiled step (update law x observer variant x real
type, through the harness's loader) against the Python evaluation of the same
design step, design.evaluate.compiled_step(Variant(law, observer)): configure, init
and step.

Norms (status codes must be equal in both):
- double, fieldwise: |c - py| <= 1e-12 * max(1, |py|) for every output and
  next-state field;
- float, normwise: max_f |c_f - py_f| <= 1e-5 * max(1, max_f |py_f|) over the
  same fields, the Python reference fed the float32-rounded arguments the C
  saw. Fieldwise is not a fair float norm: a wheel speed is a/r (v + b w/2)
  and cancels, so its float error scales with |v|, |w| (up to 3e-5 fieldwise
  at 10^4 points, 3.6e-6 normwise)."""

import ctypes
import math
import sys

import numpy as np
import pytest
import sympy as sp

from wmrslip.codegen.ctypes_api import load_plant_library, to_dict, to_struct
from wmrslip.harness import clib
from wmrslip.program.evaluate import compiled_plant, compiled_step
from wmrslip.program.step import (
    INPUTS,
    LAWS,
    OBSERVERS,
    OMEGA_SOURCES,
    PARAMS,
    STATUS,
    Variant,
    params_of,
    state_of,
)

TOL = {"double": 1e-12, "float": 1e-5}
N_RANDOM = 10_000
BUILDS = [(law, obs, real) for obs in OBSERVERS for law in LAWS for real in ("double", "float")]
IDS = [f"{a}-{b}-{c}" for a, b, c in BUILDS]


@pytest.fixture(scope="module", params=BUILDS, ids=IDS)
def lib(request):
    return clib.load(Variant(*request.param))


def reference(lib):
    return compiled_step(lib.variant)


def random_points(n, seed=3, observer="plain"):
    """n (inputs, state, params) dicts of the `observer` build, generated
    column-wise."""
    g = np.random.default_rng(seed)
    u = g.uniform
    th_r = u(-np.pi, np.pi, n)
    a_min = u(0.5, 1.5, n)
    cols = {
        "X": u(-5, 5, n), "Y": u(-5, 5, n), "x_ref": u(-5, 5, n), "y_ref": u(-5, 5, n),
        "cos_theta_ref": np.cos(th_r), "sin_theta_ref": np.sin(th_r),
        "v_ref": u(-2, 2, n), "omega_ref": u(-2, 2, n), "omega_gyro": u(-3, 3, n),
        # fixes arriving irregularly, on time or up to 0.3 s late
        "fix_valid": (g.random(n) < 0.5).astype(float),
        "fix_age": np.where(g.random(n) < 0.3, 0.0, u(0, 0.3, n)),
        # the heading estimate of the sample before
        "cos_theta_hat_prev": np.cos(th_r + 0.1), "sin_theta_hat_prev": np.sin(th_r + 0.1),
        "a_hat_L": u(0.8, 6, n), "a_hat_R": u(0.8, 6, n), "alpha": u(-8, 8, n),
        "beta": u(-8, 8, n), "v_prev": u(-3, 3, n), "omega_prev": u(-3, 3, n),
        "b": u(0.2, 1, n), "r": u(0.05, 0.3, n), "k1": u(0.1, 10, n), "k2": u(0.1, 10, n),
        "k3": u(0.1, 10, n), "rho_L": u(0.1, 50, n), "rho_R": u(0.1, 50, n),
        "gamma": u(0, 2, n), "gamma_v": u(0, 2, n), "L": u(0.1, 3, n), "a_min": a_min,
        "a_max": a_min + u(0, 5, n),
        "wheel_limit": np.where(g.random(n) < 0.5, 0.0, u(1, 100, n)),
        "Ts": u(1e-4, 1e-2, n), "epsilon": np.full(n, 1e-6),
        # the fix gate off, or inside the innovations drawn (they reach about 0.1 m)
        "fix_gate": np.where(g.random(n) < 0.5, 0.0, u(0.005, 0.1, n)),
        # a fix read as it is, or weighted against the prediction (by binary
        # fractions: w X is exact, so the float build rounds the read as at w =
        # 1, within its tolerance; other weights: test_multirate, in double)
        # (drawn apart, so that the other columns are the draws they were)
        "fix_weight": np.random.default_rng(seed + 1).choice([1.0, 0.5, 0.25, 0.125], n),
        "omega_source": g.integers(0, len(OMEGA_SOURCES), n),
    }
    # the previous position; observer "bias": the estimate, the gain
    cols.update({"b_hat": u(-0.2, 0.2, n), "X_prev": cols["X"] + u(-0.05, 0.05, n),
                 "Y_prev": cols["Y"] + u(-0.05, 0.05, n), "rho_b": u(0.01, 5, n)})
    for i in range(n):
        yield tuple({s.name: cols[s.name][i].item() for s in group}
                    for group in (INPUTS, state_of(observer), params_of(observer)))


def as_real(real, d):
    """The values a `real` struct holds (float32 rounding for the float step)."""
    if real == "double":
        return dict(d)
    return {k: (v if isinstance(v, int) else float(np.float32(v))) for k, v in d.items()}


def configs(lib, params):
    """(C config struct, Python config dict) of the same parameters; both
    configurations must succeed and, in double, hold the same values."""
    ref = reference(lib)
    status, c = lib.configure(to_struct(lib.Params, params))
    ref_status, pc = ref.configure(params)
    assert status == ref_status == 0, (status, ref_status)
    if lib.real == "double":
        assert to_dict(c) == pc
    return c, pc


def compare(lib, inputs, state, params):
    inputs, state, params = (as_real(lib.real, d) for d in (inputs, state, params))
    c, pc = configs(lib, params)
    status, out, nxt = lib.step_dicts(inputs, state, c)
    ref_status, ref_out, ref_nxt = reference(lib)(inputs, state, pc)
    assert status == ref_status, (status, ref_status, inputs, state, params)
    assert out["status"] == status
    # outputs and next state separately (a_hat_L names a field of each)
    pairs = [(n, out[n], ref_out[n]) for n in lib.real_outputs]
    pairs += [(f"next {n}", nxt[n], ref) for n, ref in ref_nxt.items()]
    if lib.real == "double":
        for n, cv, ref in pairs:
            assert abs(cv - ref) <= TOL["double"] * max(1.0, abs(ref)), n
    else:
        scale = max(1.0, *(abs(ref) for _, _, ref in pairs))
        n, cv, ref = max(pairs, key=lambda x: abs(x[1] - x[2]))
        assert abs(cv - ref) <= TOL["float"] * scale, n
    return status


def test_random_points(lib):
    statuses = set()
    for inputs, state, params in random_points(N_RANDOM, observer=lib.observer):
        statuses.add(compare(lib, inputs, state, params))
    # the sample exercises plain, limited and projected steps (no projection
    # with fixed estimates)
    expected = {0, STATUS["FLAG_LIMITED"]}
    if lib.law != "fixed":
        expected.add(STATUS["FLAG_PROJECTED"])
    assert expected <= statuses


def base_point(law="composite", observer="plain"):
    th = math.pi / 4
    inputs = {"X": -2.0, "Y": -2.0, "x_ref": 0.1, "y_ref": 0.1, "cos_theta_ref": math.cos(th),
              "sin_theta_ref": math.sin(th), "v_ref": 0.5, "omega_ref": 0.0, "omega_gyro": 0.1,
              "fix_valid": 1.0, "fix_age": 0.0}
    lib = clib.load(Variant(law, observer, "double"))
    p = lib.params_default()
    _, c = lib.configure(p)
    status, s = lib.init(c, -2.0, -2.0, 0.0)
    assert status == 0
    return inputs, to_dict(s), to_dict(p)


def edge_cases():
    L = 1.2
    cases = {}
    for src, sv in OMEGA_SOURCES.items():
        cases[f"omega={src}"] = ({}, {}, {"omega_source": sv})
    cases["v_ref=0"] = ({"v_ref": 0.0, "omega_ref": 0.0}, {}, {})
    cases["at reference"] = ({"x_ref": -2.0, "y_ref": -2.0, "cos_theta_ref": 1.0,
                              "sin_theta_ref": 0.0, "v_ref": 0.0}, {}, {})
    cases["a at a_min"] = ({}, {"a_hat_L": 1.0, "a_hat_R": 1.0}, {})
    cases["a at a_max"] = ({}, {"a_hat_L": 5.0, "a_hat_R": 5.0}, {})
    cases["a outside bounds"] = ({}, {"a_hat_L": 0.5, "a_hat_R": 7.0}, {})
    cases["a_min = a_max"] = ({}, {}, {"a_min": 2.0, "a_max": 2.0})
    for sign in (1, -1):
        # z_hat = (-1, +-1e-9): heading estimate at +-pi
        cases[f"heading {'+' if sign > 0 else '-'}pi"] = (
            {}, {"alpha": -1.0 + 2.0 * L, "beta": sign * 1e-9 + 2.0 * L}, {})
        cases[f"reference heading {sign}pi"] = (
            {"cos_theta_ref": -1.0, "sin_theta_ref": sign * 1e-12}, {}, {})
    cases["limit active"] = ({}, {}, {"wheel_limit": 30.0})
    cases["limit active, far"] = ({"x_ref": 50.0, "y_ref": -40.0}, {}, {"wheel_limit": 30.0})
    cases["limit inactive"] = ({}, {}, {"wheel_limit": 1e6})
    cases["observer norm 2 epsilon"] = ({"X": 0.0, "Y": 0.0}, {"alpha": 2e-6, "beta": 0.0}, {})
    cases["gamma = 0"] = ({}, {}, {"gamma": 0.0})
    # the speed error: moved since the last sample (X_prev = X0), its weight on
    cases["moved, gamma_v = 1"] = ({"X": -1.9, "Y": -2.05}, {}, {"gamma_v": 1.0})
    # observer "bias" (ignored by "plain"): moved since the last sample, a bias estimate
    cases["moved, bias estimate"] = ({"X": -1.9, "Y": -2.05}, {"b_hat": 0.03}, {})
    return cases


@pytest.mark.parametrize("case", list(edge_cases()))
@pytest.mark.parametrize("law,observer,real", BUILDS, ids=IDS)
def test_edge_cases(law, observer, real, case):
    di, ds, dp = edge_cases()[case]
    inputs, state, params = base_point(law, observer)
    inputs.update(di)
    state.update({k: v for k, v in ds.items() if k in state})
    params.update(dp)
    status = compare(clib.load(Variant(law, observer, real)), inputs, state, params)
    assert status >= 0
    if case.startswith("limit active"):
        assert status & STATUS["FLAG_LIMITED"]
    if case == "a outside bounds" and law != "fixed":
        assert status & STATUS["FLAG_PROJECTED"]


def raw(struct) -> bytes:
    return ctypes.string_at(ctypes.addressof(struct), ctypes.sizeof(struct))


def run_failing(lib, inputs, state, params, expected, reference=True):
    c, pc = configs(lib, params)
    i, s = to_struct(lib.Inputs, inputs), to_struct(lib.State, state)
    before = raw(s)
    out = lib.Outputs(**{n: 7.0 for n in lib.real_outputs})
    status = lib.step(c, i, s, out)
    assert status == expected == out.status
    assert raw(s) == before, "state changed on error"
    assert all(getattr(out, n) == 0.0 for n in lib.real_outputs)
    if reference:
        assert compiled_step(lib.variant)(inputs, state, pc)[0] == expected


FIELDS = [("inputs", s.name) for s in INPUTS] + [("state", s.name) for s in state_of("plain")]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("group,field", FIELDS)
def test_non_finite_field(lib, group, field, bad):
    inputs, state, params = base_point(lib.law, lib.observer)
    (inputs if group == "inputs" else state)[field] = bad
    code = STATUS["ERR_INPUT"] if group == "inputs" else STATUS["ERR_STATE"]
    run_failing(lib, inputs, state, params, code)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_non_finite_variant_state(bad):
    """The state fields an observer variant adds (b_hat, X_prev, Y_prev)."""
    extra = [(obs, s.name) for obs in OBSERVERS for s in state_of(obs)
             if s not in state_of("plain")]
    assert extra
    for obs, name in extra:
        lib = clib.load(Variant("composite", obs, "double"))
        inputs, state, params = base_point("composite", obs)
        state[name] = bad
        run_failing(lib, inputs, state, params, STATUS["ERR_STATE"])


INVALID = {"b": [0.0, -1.0], "r": [0.0], "k1": [0.0, -2.0], "k2": [0.0], "k3": [-1.0],
           "rho_L": [0.0], "rho_R": [-5.0], "gamma": [-0.1],
           "gamma_v": [-0.1], "L": [0.0], "a_min": [0.0],
           "a_max": [0.5], "wheel_limit": [-1.0], "Ts": [0.0], "epsilon": [0.0, 1.0, 1e-160],
           "fix_gate": [-0.1, float("nan")], "fix_weight": [0.0, -0.2, 1.5],
           "omega_source": [-1, 2], "rho_b": [0.0, -1.0]}
ALL_PARAMS = list(dict.fromkeys(s for obs in OBSERVERS for s in params_of(obs)))


@pytest.mark.parametrize("name", [s.name for s in ALL_PARAMS])
def test_configure_rejects_invalid_parameter(lib, name):
    _, _, params = base_point(lib.law, lib.observer)
    names = [s.name for s in params_of(lib.observer)]
    if name not in names:  # a parameter of another variant: not in this struct
        assert not hasattr(lib.Params(), name)
        return
    index = 1 + names.index(name)
    # NaN and +-inf must fail every real condition (b > 0 alone admits inf).
    nonfinite = [] if params_of(lib.observer)[index - 1].is_integer else [math.nan, math.inf,
                                                                          -math.inf]
    good_status, config = lib.configure(to_struct(lib.Params, params))
    assert good_status == 0
    before = raw(config)
    for value in INVALID[name] + nonfinite:
        bad = dict(params, **{name: value})
        assert lib.configure(to_struct(lib.Params, bad), config)[0] == index, (name, value)
        assert raw(config) == before, "config changed on error"
        assert reference(lib).configure(bad)[0] == index


# Parameters whose derived constants may not be finite in double: a
# denormal k2 (1/k2 and rho/(b k2) of the update laws overflow), a denormal r
# (1/r of the wheel map (15)). (epsilon^2 cannot overflow: epsilon < 1.)
NON_FINITE_CONSTANTS = [("k2", 1e-310), ("r", 1e-310)]


def expected_configure_status(law, params, observer="plain") -> int:
    """Independently of the float arithmetic: each constant evaluated exactly
    (rationals); the first whose magnitude exceeds DBL_MAX names its parameter."""
    ref = compiled_step(Variant(law, observer))
    names = list(params_of(observer))
    exact = {s: sp.Rational(params[s.name]) for s in names}
    big = sp.Float(sys.float_info.max, 30)
    for d in ref.configured.divisors:  # parameters divided by: 1/p must be finite
        if abs(1 / exact[d]) > big:
            return 1 + names.index(d)
    for f in ref.configured.config:
        if f.is_int:
            continue
        value = sp.sympify(f.expr).xreplace(exact)
        exact[f.symbol] = value
        if abs(value) > big:
            return 1 + names.index(f.blame)
    return 0


@pytest.mark.parametrize("name,value", NON_FINITE_CONSTANTS)
@pytest.mark.parametrize("observer", list(OBSERVERS))
@pytest.mark.parametrize("law", list(LAWS))
def test_configure_rejects_non_finite_derived_constant(law, observer, name, value):
    lib = clib.load(Variant(law, observer, "double"))
    _, _, params = base_point(law, observer)
    bad = dict(params, **{name: value})
    # the parameter itself passes its condition
    assert compiled_step(Variant(law, observer)).check_params(bad) == 0
    expected = expected_configure_status(law, bad, observer)
    if law != "fixed" or name != "k2":  # fixed estimates need no 1/k2
        assert expected == 1 + [s.name for s in params_of(observer)].index(name)
    _, config = lib.configure(to_struct(lib.Params, params))
    before = raw(config)
    assert lib.configure(to_struct(lib.Params, bad), config)[0] == expected
    if expected:
        assert raw(config) == before
    assert compiled_step(Variant(law, observer)).configure(bad)[0] == expected


def test_k2_denormal_is_no_longer_a_projected_step():
    """Issue 8's bug: with k2 = 1e-310 the update rate was NaN, the
    projection turned it into a bound and the step reported status 2. Now
    wmr_configure rejects k2 (above) and, should a non-finite rate arise
    anyway, it reaches the output check: here a configuration with an
    infinite 1/k2 is forced into the C and the Python step."""
    lib = clib.load(Variant("composite", "plain", "double"))
    inputs, state, params = base_point("composite")
    c, pc = configs(lib, params)
    ref = compiled_step(Variant("composite"))
    blamed = [f.symbol.name for f in ref.configured.config
              if f.blame.name == "k2" or "k2" in {s.name for s in f.expr.free_symbols}]
    assert blamed, "no constant depends on k2"
    for n in blamed:
        if n != "k2":
            setattr(c, n, math.inf)
            pc[n] = math.inf
    i, s = to_struct(lib.Inputs, inputs), to_struct(lib.State, state)
    before = raw(s)
    out = lib.Outputs()
    assert lib.step(c, i, s, out) == STATUS["ERR_OUTPUT"]
    assert raw(s) == before
    assert ref(inputs, state, pc)[0] == STATUS["ERR_OUTPUT"]


def test_header_macros_match_design():
    from wmrslip.codegen.render import source_dir

    header = (source_dir(Variant("composite", "plain", "double")) / "wmr.h").read_text()
    for i, s in enumerate(PARAMS, start=1):
        assert f"#define WMR_PARAM_{s.name.upper()} ({i})\n" in header
    for k, v in STATUS.items():
        assert f"#define WMR_{k} ({v})\n" in header
    assert '#define WMR_LAW_NAME "composite"\n' in header
    bias = (source_dir(Variant("composite", "bias", "double")) / "wmr.h").read_text()
    for i, s in enumerate(params_of("bias"), start=1):
        assert f"#define WMR_PARAM_{s.name.upper()} ({i})\n" in bias


@pytest.mark.parametrize("near", [0.0, 1e-7])
def test_zero_observer_state(lib, near):
    inputs, state, params = base_point(lib.law, lib.observer)
    state["alpha"] = -params["L"] * inputs["X"] + near
    state["beta"] = -params["L"] * inputs["Y"]
    run_failing(lib, inputs, state, params, STATUS["ERR_OBSERVER"])


def test_overflow_is_err_output(lib):
    inputs, state, params = base_point(lib.law, lib.observer)
    big = 1e308 if lib.real == "double" else 3e38  # e1 finite, k1 e1 overflows
    inputs.update({"x_ref": big, "y_ref": -big})
    # (the float32 overflow is not one in the float64 reference)
    run_failing(lib, inputs, state, params, STATUS["ERR_OUTPUT"], reference=lib.real == "double")


def test_observer_overflow_is_err_output(lib):
    inputs, state, params = base_point(lib.law, lib.observer)
    state["alpha"] = 1e200 if lib.real == "double" else 1e30  # |z_hat|^2 overflows
    run_failing(lib, inputs, state, params, STATUS["ERR_OUTPUT"], reference=lib.real == "double")


def test_init(lib):
    p = lib.params_default()
    _, c = lib.configure(p)
    status, s = lib.init(c, -2.0, -2.0, 0.3, 1.5, 2.0)
    assert status == 0
    tol = TOL[lib.real] * 10
    assert abs(s.alpha - (math.cos(0.3) + p.L * 2.0)) <= tol
    assert abs(s.beta - (math.sin(0.3) + p.L * 2.0)) <= tol
    assert (s.a_hat_L, s.a_hat_R, s.v_prev, s.omega_prev) == (1.5, 2.0, 0.0, 0.0)
    if lib.observer == "bias":  # no bias known; the first increment is zero
        assert (s.b_hat, s.X_prev, s.Y_prev) == (0.0, -2.0, -2.0)
    _, ref = reference(lib).init(to_dict(c), -2.0, -2.0, 0.3, 1.5, 2.0)
    if lib.real == "double":
        assert ref == to_dict(s)
    before = raw(s)
    for bad in range(5):
        args = [-2.0, -2.0, 0.3, 1.5, 2.0]
        args[bad] = math.nan
        assert lib.init(c, *args, state=s)[0] == STATUS["ERR_INPUT"]
        assert raw(s) == before
        assert reference(lib).init(to_dict(c), *args)[0] == STATUS["ERR_INPUT"]


def test_plant_matches_design():
    plant = load_plant_library()
    g = np.random.default_rng(5)
    for _ in range(2000):
        inputs = {"omega_L": g.uniform(-40, 40), "omega_R": g.uniform(-40, 40),
                  "a_L": g.uniform(1, 5), "a_R": g.uniform(1, 5)}
        state = {"X": g.uniform(-10, 10), "Y": g.uniform(-10, 10),
                 "theta": g.uniform(-7, 7), "distance": g.uniform(0, 50)}
        params = {"b": g.uniform(0.2, 1), "r": g.uniform(0.05, 0.3), "h": g.uniform(1e-4, 0.05)}
        out, nxt = plant.step_dicts(inputs, state, params)
        _, ref_out, ref_nxt = compiled_plant()(inputs, state, params)
        for d, ref in ((out, ref_out), (nxt, ref_nxt)):
            for n, v in ref.items():
                assert abs(d[n] - v) <= 1e-12 * max(1.0, abs(v)), n
