"""codegen.to_casadi: SymPy -> CasADi SX agrees with SymPy's own numeric
evaluation, node type by node type and on the whole design step."""

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from wmrslip.codegen.to_casadi import step_function, to_casadi
from wmrslip.program.evaluate import compiled_step
from wmrslip.program.step import INPUTS, LAWS, OBSERVERS, Variant, build_step

x, y = sp.symbols("x y", real=True)
n = sp.Symbol("n", integer=True)
EXPRS = [
    x + 2 * y - sp.Rational(3, 7), x * y / 3, x**2, x**-3, sp.sqrt(x**2 + 1),
    1 / sp.sqrt(x**2 + y**2 + 1), (x**2 + 1) ** sp.Rational(1, 3), x**5,
    sp.sin(x) * sp.cos(y), sp.atan2(y, x), sp.Abs(x - y), sp.Min(x, y, 0.5), sp.Max(x, y),
    sp.exp(-x**2) + sp.tanh(y), sp.pi * x + sp.Float(0.25),
    sp.Piecewise((x, x > y), (y**2, sp.Eq(n, 1)), (0, True)),
    sp.Piecewise((1, sp.And(x > 0, sp.Or(y < 0, sp.Ne(n, 0)))), (2, sp.Not(x < -1)), (3, True)),
    sp.Piecewise((x, x >= 0), (-x, x <= 0)),
]


@pytest.mark.parametrize("expr", EXPRS, ids=range(len(EXPRS)))
def test_node_types(expr):
    X, Y, N = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("n")
    f = ca.Function("f", [X, Y, N], [to_casadi(expr, {"x": X, "y": Y, "n": N})])
    ref = sp.lambdify([x, y, n], expr, modules="math")
    g = np.random.default_rng(0)
    for _ in range(200):
        a, b, k = g.uniform(-3, 3), g.uniform(-3, 3), int(g.integers(0, 3))
        want = float(ref(a, b, k))
        got = float(f(a, b, k))
        assert got == pytest.approx(want, rel=1e-12, abs=1e-12)


def test_unsupported_and_unknown_symbols_raise():
    with pytest.raises(TypeError):
        to_casadi(sp.gamma(x), {"x": ca.SX.sym("x")})
    with pytest.raises(KeyError):
        to_casadi(x + y, {"x": ca.SX.sym("x")})


@pytest.mark.parametrize("observer", list(OBSERVERS))
@pytest.mark.parametrize("law", list(LAWS))
def test_step_function_matches_design(law, observer):
    step = build_step(Variant(law, observer))
    state_syms, param_syms = step.state, step.params
    f = step_function(step)
    ev = compiled_step(Variant(law, observer))
    names = [n for n, _ in step.outputs]
    g = np.random.default_rng(1)
    for _ in range(300):
        inputs = {s.name: g.uniform(-3, 3) for s in INPUTS}
        # a fix or none, late by up to 0.3 s (a negative age is an input error)
        inputs.update(fix_valid=float(g.integers(0, 2)), fix_age=g.uniform(0, 0.3))
        state = {s.name: g.uniform(0.5, 4) for s in state_syms}
        params = {s.name: (int(g.integers(0, 2 if s.name == "omega_source" else 4))
                           if s.is_integer else g.uniform(0.2, 3)) for s in param_syms}
        params["a_max"] = params["a_min"] + 2.0
        params["epsilon"] = 1e-6
        params["fix_weight"] = params["fix_weight"] / 3  # in (0, 1]
        status, out, nxt = ev.run(inputs, state, params)
        assert status >= 0
        o, s = f([inputs[v.name] for v in INPUTS], [state[v.name] for v in state_syms],
                 [params[v.name] for v in param_syms])
        o, s = np.asarray(o).ravel(), np.asarray(s).ravel()
        np.testing.assert_allclose(o, [out[k] for k in names], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s, [nxt[v.name] for v in state_syms], rtol=1e-12, atol=1e-12)
