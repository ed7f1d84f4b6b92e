"""Canonical forms used to decide exact identities.

`simplify` is slow and not canonical; these are. An expression is rewritten
with sin(x), cos(x) of each angle x as polynomial generators, reduced modulo
sin^2 + cos^2 = 1, and brought over a common denominator. Its numerator is
zero exactly when the identity holds (for the angles appearing linearly,
which is all this design uses).
"""

from functools import lru_cache

import sympy as sp


def _trig_reduce(expr: sp.Expr) -> sp.Expr:
    """Expand trig of sums, then replace cos^2 x by 1 - sin^2 x."""
    expr = sp.expand_trig(sp.expand(expr))
    angles = {f.args[0] for f in expr.atoms(sp.sin, sp.cos)}
    subs = {}
    for x in angles:
        s, c = sp.Dummy("s"), sp.Dummy("c")
        subs[x] = (s, c)
    if not subs:
        return sp.expand(expr)
    rep = {}
    for x, (s, c) in subs.items():
        rep[sp.sin(x)] = s
        rep[sp.cos(x)] = c
    poly = sp.expand(expr.xreplace(rep))
    for s, c in subs.values():
        # Reduce every power of c above one with c^2 = 1 - s^2.
        poly = sp.expand(sp.rem(sp.Poly(poly, c), sp.Poly(c**2 + s**2 - 1, c)).as_expr())
    back = {s: sp.sin(x) for x, (s, c) in subs.items()}
    back.update({c: sp.cos(x) for x, (s, c) in subs.items()})
    return sp.expand(poly.xreplace(back))


@lru_cache(maxsize=4096)
def canonical(expr: sp.Expr) -> sp.Expr:
    """A canonical form of `expr`: zero iff `expr` is identically zero."""
    num, den = sp.fraction(sp.together(sp.expand(expr)))
    num = _trig_reduce(num)
    if num == 0:
        return sp.S.Zero
    return num / den


def is_zero(expr: sp.Expr) -> bool:
    return canonical(sp.sympify(expr)) == 0


def residual(lhs: sp.Expr, rhs: sp.Expr) -> sp.Expr:
    """lhs - rhs in canonical form (0 where the identity holds), factored for
    reading."""
    res = canonical(sp.sympify(lhs) - sp.sympify(rhs))
    return res if res == 0 else sp.factor(res)
