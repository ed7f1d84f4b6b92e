"""LaSalle: the largest invariant set inside {V-dot = 0} (Theorem 2, (31)-(34)).

For a constant reference (v_r, omega_r) the closed loop in
x = (e1, e2, e3, atilde_L, atilde_R) is autonomous. With a certificate
V-dot = -sum c_i m_i^2 (c_i > 0), {V-dot = 0} = {m_i = 0}. On it, in the
domain D of Theorem 2, sin e3 = 0 means e3 = 0. A trajectory that stays in
that set keeps e1 = e3 = 0, so e1-dot = e3-dot = 0 there too; the remaining
equations are solved exactly for the remaining states. Each solution family
found is then checked to consist of equilibria (the whole vector field
vanishes on it), which makes it invariant, so the set is exactly that family.
"""

from dataclasses import dataclass
from functools import cache, reduce
from itertools import combinations

import sympy as sp

from wmrslip.design.algebra import canonical
from wmrslip.design.control import Derivation, closed_loop_vector_field, substitute_velocity_law
from wmrslip.design.symbols import a_til_L, a_til_R, e1, e2, e3, v_r, w_r

STATES = (e1, e2, e3, a_til_L, a_til_R)


@dataclass(frozen=True)
class InvariantSet:
    reference: str
    constraints: tuple[sp.Expr, ...]  # the equations solved (= 0)
    solutions: tuple[dict, ...]  # state -> expression; states absent are free
    equilibria: bool  # every solution is a set of equilibria (hence invariant)
    trivial: bool  # only e = 0 with exact estimates

    def describe(self) -> str:
        if self.trivial:
            return "{e = 0, atilde = 0} only"
        parts = []
        for sol in self.solutions:
            free = [str(x) for x in STATES if x not in sol]
            fixed = ", ".join(f"{k} = {sp.factor(vv)}" for k, vv in sol.items())
            parts.append(f"{{{fixed}; free: {', '.join(free) or 'none'}}}")
        return " or ".join(parts)


REFERENCES = {
    # Straight line: omega_r = 0; circle: omega_r != 0. v_r > 0 in both.
    "straight": {w_r: sp.S.Zero},
    "circle": {},
}


@cache
def largest_invariant_set(derivation: Derivation, reference: str) -> InvariantSet:
    design = derivation.design
    vr = sp.Symbol("v_r", positive=True)
    ref = {v_r: vr, **REFERENCES[reference]}
    field = {x: f.subs(ref) for x, f in closed_loop_vector_field(design, derivation.laws).items()}
    zero_on_set = {}
    constraints = []
    for _, c, m in derivation.certificate.terms:
        if canonical(c) == 0:
            continue
        if m == e1:
            zero_on_set[e1] = sp.S.Zero
        elif m == sp.sin(e3):
            zero_on_set[e3] = sp.S.Zero  # sin e3 = 0 in D = {|e3| < pi}
        else:
            constraints.append(substitute_velocity_law(m, design).subs(ref))
    # Staying on the set: the constrained states must not move.
    constraints += [field[x] for x in zero_on_set]
    constraints = [canonical(c.subs(zero_on_set)) for c in constraints]
    constraints = [c for c in constraints if c != 0]
    unknowns = [x for x in STATES if x not in zero_on_set]
    numerators = [sp.fraction(sp.together(c))[0] for c in constraints]
    solutions = sp.solve(numerators, [a_til_L, a_til_R, *[u for u in unknowns
                                                           if u not in (a_til_L, a_til_R)]],
                         dict=True) if numerators else [{}]
    full = []
    for sol in solutions:
        sol = {**zero_on_set, **{k: sp.factor(vv) for k, vv in sol.items()}}
        full.append(sol)
    equilibria = all(canonical(f.subs(sol)) == 0 for sol in full for f in field.values())
    trivial = len(full) == 1 and all(full[0].get(x, x) == 0 for x in STATES) and equilibria
    return InvariantSet(reference, tuple(constraints), tuple(full), equilibria, trivial)


def degeneracy_conditions(derivation: Derivation, reference: str = "circle"):
    """Factors whose vanishing lets the trivial solution lose isolation: the
    gcd of the maximal minors of the linearised invariance equations at
    e = 0, atilde = 0 (the combinations of v_r, omega_r, b at which they
    lose rank: the regressor vanishes)."""
    inv = largest_invariant_set(derivation, reference)
    unknowns = [x for x in STATES if x not in (e1, e3)]
    eqs = [sp.fraction(sp.together(c))[0] for c in inv.constraints]
    if len(eqs) < len(unknowns):
        return None
    J = sp.Matrix(eqs).jacobian(unknowns).subs({x: 0 for x in unknowns})
    rows = J.rank()
    if rows < len(unknowns):
        return None
    # The rank drops where every maximal minor vanishes: their gcd.
    minors = [J.extract(list(idx), list(range(J.cols))).det()
              for idx in combinations(range(J.rows), len(unknowns))]
    minors = [sp.factor(m) for m in minors if sp.expand(m) != 0]
    if not minors:
        return None
    return sp.factor(reduce(sp.gcd, minors))
