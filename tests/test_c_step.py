"""The compiled step (ctypes) against the Python evaluation of the same
design step, design.evaluate.compiled_step().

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

import numpy as np
import pytest

from wmrslip.codegen.build import GENERATED
from wmrslip.codegen.ctypes_api import (
    REAL_OUTPUTS,
    load_plant_library,
    load_step_library,
    to_dict,
    to_struct,
)
from wmrslip.design.evaluate import compiled_plant, compiled_step
from wmrslip.design.step import INPUTS, LAWS, OMEGA_SOURCES, PARAMS, STATE, STATUS

TOL = {"double": 1e-12, "float": 1e-5}
N_RANDOM = 10_000


@pytest.fixture(scope="module", params=["double", "float"])
def lib(request):
    return load_step_library(request.param)


def random_points(n, seed=3):
    """n (inputs, state, params) dicts, generated column-wise."""
    g = np.random.default_rng(seed)
    u = g.uniform
    th_r = u(-np.pi, np.pi, n)
    a_min = u(0.5, 1.5, n)
    cols = {
        "X": u(-5, 5, n), "Y": u(-5, 5, n), "x_ref": u(-5, 5, n), "y_ref": u(-5, 5, n),
        "cos_theta_ref": np.cos(th_r), "sin_theta_ref": np.sin(th_r),
        "v_ref": u(-2, 2, n), "omega_ref": u(-2, 2, n), "omega_gyro": u(-3, 3, n),
        "a_hat_L": u(0.8, 6, n), "a_hat_R": u(0.8, 6, n), "alpha": u(-8, 8, n),
        "beta": u(-8, 8, n), "v_prev": u(-3, 3, n), "omega_prev": u(-3, 3, n),
        "b": u(0.2, 1, n), "r": u(0.05, 0.3, n), "k1": u(0.1, 10, n), "k2": u(0.1, 10, n),
        "k3": u(0.1, 10, n), "rho_L": u(0.1, 50, n), "rho_R": u(0.1, 50, n),
        "gamma": u(0, 2, n), "L": u(0.1, 3, n), "a_min": a_min, "a_max": a_min + u(0, 5, n),
        "wheel_limit": np.where(g.random(n) < 0.5, 0.0, u(1, 100, n)),
        "Ts": u(1e-4, 1e-2, n), "epsilon": np.full(n, 1e-6),
        "law": g.integers(0, len(LAWS), n), "omega_source": g.integers(0, len(OMEGA_SOURCES), n),
    }
    for i in range(n):
        yield tuple({s.name: cols[s.name][i].item() for s in group}
                    for group in (INPUTS, STATE, PARAMS))


def as_real(real, d):
    """The values a `real` struct holds (float32 rounding for the float step)."""
    if real == "double":
        return dict(d)
    return {k: (v if isinstance(v, int) else float(np.float32(v))) for k, v in d.items()}


def compare(lib, inputs, state, params):
    inputs, state, params = (as_real(lib.real, d) for d in (inputs, state, params))
    status, out, nxt = lib.step_dicts(inputs, state, params)
    ref_status, ref_out, ref_nxt = compiled_step()(inputs, state, params)
    assert status == ref_status, (status, ref_status, inputs, state, params)
    assert out["status"] == status
    # outputs and next state separately (a_hat_L names a field of each)
    pairs = [(n, out[n], ref_out[n]) for n in REAL_OUTPUTS]
    pairs += [(f"next {n}", nxt[n], ref) for n, ref in ref_nxt.items()]
    if lib.real == "double":
        for n, c, ref in pairs:
            assert abs(c - ref) <= TOL["double"] * max(1.0, abs(ref)), n
    else:
        scale = max(1.0, *(abs(ref) for _, _, ref in pairs))
        n, c, ref = max(pairs, key=lambda x: abs(x[1] - x[2]))
        assert abs(c - ref) <= TOL["float"] * scale, n
    return status


def test_random_points(lib):
    statuses = set()
    for inputs, state, params in random_points(N_RANDOM):
        statuses.add(compare(lib, inputs, state, params))
    # the sample exercises plain, limited and projected steps
    assert {0, STATUS["FLAG_LIMITED"], STATUS["FLAG_PROJECTED"]} <= statuses


def base_point():
    th = math.pi / 4
    inputs = {"X": -2.0, "Y": -2.0, "x_ref": 0.1, "y_ref": 0.1, "cos_theta_ref": math.cos(th),
              "sin_theta_ref": math.sin(th), "v_ref": 0.5, "omega_ref": 0.0, "omega_gyro": 0.1}
    lib = load_step_library("double")
    params = to_dict(lib.params_default())
    status, s = lib.init(lib.params_default(), -2.0, -2.0, 0.0)
    assert status == 0
    return inputs, to_dict(s), params


def edge_cases():
    L = 1.2
    cases = {}
    for law, lv in LAWS.items():
        for src, sv in OMEGA_SOURCES.items():
            cases[f"law={law},omega={src}"] = ({}, {}, {"law": lv, "omega_source": sv})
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
    cases["gamma = 0"] = ({}, {}, {"gamma": 0.0, "law": LAWS["composite"]})
    return cases


@pytest.mark.parametrize("case", list(edge_cases()))
@pytest.mark.parametrize("real", ["double", "float"])
def test_edge_cases(real, case):
    di, ds, dp = edge_cases()[case]
    inputs, state, params = base_point()
    inputs.update(di)
    state.update(ds)
    params.update(dp)
    status = compare(load_step_library(real), inputs, state, params)
    assert status >= 0
    if case.startswith("limit active"):
        assert status & STATUS["FLAG_LIMITED"]
    if case == "a outside bounds":
        assert status & STATUS["FLAG_PROJECTED"]


def raw(struct) -> bytes:
    return ctypes.string_at(ctypes.addressof(struct), ctypes.sizeof(struct))


def run_failing(lib, inputs, state, params, expected, reference=True):
    p, i, s = (to_struct(cls, d) for cls, d in
               ((lib.Params, params), (lib.Inputs, inputs), (lib.State, state)))
    before = raw(s)
    out = lib.Outputs(**{n: 7.0 for n in REAL_OUTPUTS})
    status = lib.step(p, i, s, out)
    assert status == expected == out.status
    assert raw(s) == before, "state changed on error"
    assert all(getattr(out, n) == 0.0 for n in REAL_OUTPUTS)
    if reference:
        assert compiled_step()(inputs, state, params)[0] == expected


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("group,field", [("inputs", s.name) for s in INPUTS]
                         + [("state", s.name) for s in STATE])
def test_non_finite_field(lib, group, field, bad):
    inputs, state, params = base_point()
    (inputs if group == "inputs" else state)[field] = bad
    code = STATUS["ERR_INPUT"] if group == "inputs" else STATUS["ERR_STATE"]
    run_failing(lib, inputs, state, params, code)


INVALID = {"b": [0.0, -1.0], "r": [0.0], "k1": [0.0, -2.0], "k2": [0.0], "k3": [-1.0],
           "rho_L": [0.0], "rho_R": [-5.0], "gamma": [-0.1], "L": [0.0], "a_min": [0.0],
           "a_max": [0.5], "wheel_limit": [-1.0], "Ts": [0.0], "epsilon": [0.0],
           "law": [-1, 4], "omega_source": [-1, 2]}


@pytest.mark.parametrize("name,index", [(s.name, i) for i, s in enumerate(PARAMS, start=1)])
def test_invalid_parameter(lib, name, index):
    inputs, state, params = base_point()
    # NaN and +-inf must fail every real condition (b > 0 alone admits inf).
    nonfinite = [] if PARAMS[index - 1].is_integer else [math.nan, math.inf, -math.inf]
    values = INVALID[name] + nonfinite
    for value in values:
        bad = dict(params, **{name: value})
        assert lib.params_check(to_struct(lib.Params, bad)) == index, (name, value)
        assert compiled_step().check_params(bad) == index
        run_failing(lib, inputs, state, bad, STATUS["ERR_PARAMS"])


def test_header_param_macros_match_design():
    header = (GENERATED / "double" / "wmr.h").read_text()
    for i, s in enumerate(PARAMS, start=1):
        assert f"#define WMR_PARAM_{s.name.upper()} {i}\n" in header
    for k, v in STATUS.items():
        assert f"#define WMR_{k} {v}\n" in header


@pytest.mark.parametrize("near", [0.0, 1e-7])
def test_zero_observer_state(lib, near):
    inputs, state, params = base_point()
    state["alpha"] = -params["L"] * inputs["X"] + near
    state["beta"] = -params["L"] * inputs["Y"]
    run_failing(lib, inputs, state, params, STATUS["ERR_OBSERVER"])


def test_overflow_is_err_output(lib):
    inputs, state, params = base_point()
    big = 1e308 if lib.real == "double" else 3e38  # e1 finite, k1 e1 overflows
    inputs.update({"x_ref": big, "y_ref": -big})
    # (the float32 overflow is not one in the float64 reference)
    run_failing(lib, inputs, state, params, STATUS["ERR_OUTPUT"], reference=lib.real == "double")


def test_observer_overflow_is_err_output(lib):
    inputs, state, params = base_point()
    state["alpha"] = 1e200 if lib.real == "double" else 1e30  # |z_hat|^2 overflows
    run_failing(lib, inputs, state, params, STATUS["ERR_OUTPUT"], reference=lib.real == "double")


def test_init(lib):
    p = lib.params_default()
    status, s = lib.init(p, -2.0, -2.0, 0.3)
    assert status == 0
    tol = TOL[lib.real] * 10
    assert abs(s.alpha - (math.cos(0.3) + p.L * 2.0)) <= tol
    assert abs(s.beta - (math.sin(0.3) + p.L * 2.0)) <= tol
    assert (s.a_hat_L, s.a_hat_R, s.v_prev, s.omega_prev) == (1.0, 1.0, 0.0, 0.0)
    p.a_min = 1.5
    assert lib.init(p, 0.0, 0.0, 0.0)[1].a_hat_L == 1.5  # 1 clamped to [a_min, a_max]
    before = raw(s)
    assert lib.init(p, math.nan, 0.0, 0.0, s)[0] == STATUS["ERR_INPUT"]
    p.k1 = -1.0
    assert lib.init(p, 0.0, 0.0, 0.0, s)[0] == STATUS["ERR_PARAMS"]
    assert raw(s) == before


def test_angles_for_display(lib):
    inputs, state, params = base_point()
    status, out, _ = lib.step_dicts(inputs, state, params)
    o = lib.last
    assert abs(lib.heading(o) - math.atan2(out["sin_theta_hat"], out["cos_theta_hat"])) < 1e-6
    assert abs(lib.e3(o) - math.atan2(out["sin_e3"], out["cos_e3"])) < 1e-6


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
