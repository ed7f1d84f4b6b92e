"""The continuous loop the sampled one tends to (program/continuous.py,
harness/casadi_model.py): the step's Ts -> 0 limit agrees with the loop
assembled from the design where both describe the same thing; the hybrid
integration keeps the wheel limit's common scaling and the projection; the
tuned design's sampled loop converges to it at order one."""

import numpy as np
import pytest
import sympy as sp

from wmrslip.config.gains import load_gains
from wmrslip.config.scenario import load_scenario
from wmrslip.design.symbols import GAIN_SYMBOLS, a_L, a_R
from wmrslip.harness import casadi_model, crosscheck
from wmrslip.harness.sim import initial_state
from wmrslip.paths import SCENARIOS
from wmrslip.program import continuous, straightline
from wmrslip.program.step import Variant


@pytest.mark.parametrize("law", ["derived", "composite"])
@pytest.mark.parametrize("source", ["commanded", "gyro"])
def test_the_steps_limit_is_the_designs_continuous_loop(law, source):
    """Without a wheel limit and with the plain observer the step's limit
    (derived from the step's code) and casadi_model.closed_loop_rhs
    (assembled from design/: (23), (30), (8), (10), (15), (4), the update
    laws) are the same field, at random states."""
    g = load_gains().replace(law=law, omega_source=source)
    loop = continuous.continuous_loop(Variant(law, "plain"))
    f = straightline.compile_code([*loop.state, *loop.inputs], loop.assignments,
                                  list(loop.rates))
    S, _, (vr, wr), rhs = casadi_model.closed_loop_rhs(law, source)
    params = g.step_params("plain")
    rng = np.random.default_rng(7)
    for _ in range(5):
        x = rng.uniform(-1, 1, 10)
        x[6:8] = rng.uniform(1, 3, 2)
        th = rng.uniform(-3, 3)
        x[8], x[9] = np.cos(th) - g.L * x[0], np.sin(th) - g.L * x[1]
        slip = dict(zip(("a_L", "a_R", "v_r", "omega_r"), rng.uniform(0.5, 2, 4), strict=True))
        inputs = [params.get(s.name, slip.get(s.name)) for s in loop.inputs]
        new = np.array(f([*x, *inputs]), float)
        sub = {sym: getattr(g, n) for n, sym in GAIN_SYMBOLS.items()}
        sub.update({a_L: slip["a_L"], a_R: slip["a_R"], vr: slip["v_r"], wr: slip["omega_r"]})
        sub.update(dict(zip(S, x, strict=True)))
        old = np.array([float(sp.sympify(e).subs(sub)) for e in rhs])
        assert np.max(np.abs(new - old)) < 1e-10 * (1 + np.max(np.abs(old)))


def test_hybrid_integration_keeps_the_wheel_limit_and_the_box():
    """The tuned circle's first 3 s (3 m off the path: at the 30 rad/s limit,
    estimates driven onto their bounds): at every 10 ms the applied wheel
    speeds are within the limit and the estimates within [a_min, a_max], and
    the switches were located (the limit's, the projection's)."""
    sc = load_scenario(SCENARIOS / "paper_circle_tuned.toml").with_run(duration=3.0)
    g = sc.gains
    hl = casadi_model.HybridLoop(sc)
    t = np.arange(0, 300) * 0.01
    xs = hl.integrate(t, crosscheck._segments(sc), casadi_model.initial_state(
        sc, initial_state(sc)))
    kinds = {k for _, k in hl.events}
    assert kinds == {"branch", "bound"}, hl.events
    i_L, i_R = hl.loop.index("a_hat_L"), hl.loop.index("a_hat_R")
    at_limit = 0
    for ti, x in zip(t, xs, strict=True):
        vals, _ = hl.values(ti, x, (1.0, 1.0))
        by = {s.name: v for s, v in vals.items()}
        wheels = [by["wheel_gain"] * (by[f"omega_{w}_cmd"] / by["wheel_divisor"]) for w in "LR"]
        assert max(abs(w) for w in wheels) <= g.wheel_limit * (1 + 1e-12)
        at_limit += max(abs(w) for w in wheels) > g.wheel_limit * (1 - 1e-9)
        assert g.a_min - 1e-12 <= x[i_L] <= g.a_max + 1e-12
        assert g.a_min - 1e-12 <= x[i_R] <= g.a_max + 1e-12
    assert at_limit > 10


def test_tuned_design_converges_to_its_continuous_loop():
    """The first 3 s of the tuned line in the configuration it ships in
    (gyro, bias-estimating observer, 30 rad/s): the error shrinks with Ts at
    order one (before the continuous model had the limit and the observer
    variant, the order over 45 s was -0.27 to 0.29)."""
    r = crosscheck.convergence(load_scenario(SCENARIOS / "paper_line_tuned.toml"), 3.0)
    assert r["required"] and r["resolved"] and r["ok"], r
    assert 0.9 <= r["observed_order"] <= 1.2
    errs = r["errors"]
    assert all(a > b for a, b in zip(errs, errs[1:], strict=False)), errs
