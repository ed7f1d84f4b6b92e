"""C99 printer for the step expressions, in double or float.

The float variant uses SymPy's type aliases (real -> float32), so literals get
an `F` suffix and calls become `sqrtf`, `fabsf`, ... and the output compiles
clean with -Wdouble-promotion. Beyond SymPy's printer:
- symbols print through a name map (`p->k1`, `in->X`, `s->alpha`), so no
  local can shadow a libm name such as `gamma`;
- small integer powers are products, x**-1/2 is 1/sqrt(x) (no `pow` call);
- Min/Max call the static inline helpers wmr_min/wmr_max of wmr.c, which
  have Python's `min`/`max` argument semantics (the reference evaluation
  lambdifies to them), so C and Python agree bit for bit even on NaN, and
  no libm call is made;
- Piecewise is a ternary: only the selected branch runs;
- integers print as real literals (`2.0`, `0.0F`: no mixed essential types,
  MISRA C:2012 rule 10.4) except in integer context (`int_mode`);
- a 0/1 int32_t value (a flag: a name in `flags`, declared by the caller)
  prints as `(x != 0)`; every other symbol must say what it is (real or
  integer): a symbol without assumptions is an error, not a guess, so a
  real value can never be printed as a flag.
"""

import sympy as sp
from sympy.codegen.ast import float32, real
from sympy.printing.c import C99CodePrinter

REALS = {"double": "double", "float": "float"}


class StepPrinter(C99CodePrinter):
    def __init__(self, real_type: str = "double", names: dict[str, str] | None = None,
                 flags=()):
        settings = {"type_aliases": {real: float32}} if real_type == "float" else {}
        super().__init__(settings)
        self.real_type = real_type
        self.names = dict(names or {})
        self.flags = set(flags)

    int_mode = False

    def _print_Symbol(self, expr):
        name = self.names.get(expr.name, expr.name)
        if expr.name in self.flags:
            return f"({name} != 0)"
        if expr.is_real is None and expr.is_integer is None:
            raise ValueError(f"symbol {expr.name} ({name}) is neither real, integer nor a "
                             "declared flag: create it with real=True (or declare the flag)")
        return name

    def _print_Integer(self, expr):
        if self.int_mode:
            return str(int(expr))
        return self._print(sp.Float(int(expr)))

    _print_Zero = _print_One = _print_NegativeOne = _print_Integer

    def _print_Add(self, expr, order=None):
        # MISRA C:2012 12.1: every product or quotient in a sum parenthesised.
        out = []
        for term in self._as_ordered_terms(expr, order=order):
            neg = term.could_extract_minus_sign()
            t = -term if neg else term
            text = self._print(t)
            if not (t.is_Atom or isinstance(t, sp.Function)):
                text = f"({text})"
            out.append((" - " if neg else " + ", text))
        first_sign, first = out[0]
        head = f"-{first}" if first_sign == " - " else first
        return head + "".join(sign + text for sign, text in out[1:])

    def _print_Rational(self, expr):
        if expr.is_Integer:
            return self._print_Integer(expr)
        return f"({self._print(sp.Integer(expr.p))}/{self._print(sp.Integer(expr.q))})"

    def _print_Mul(self, expr):
        # A sign or a rational coefficient as its own parenthesised factor:
        # (-1.0/2.0)*p->b, not -1.0/2.0*p->b (12.1).
        c, rest = expr.as_coeff_Mul()
        if c == 1 or c == -1:
            body = super()._print_Mul(rest)
            if c == -1:
                return f"-({body})" if isinstance(rest, sp.Mul) else f"-{body}"
            return body
        if c.is_Rational and not c.is_Integer:
            lit = self._print_Rational(c)
        else:
            lit = self._print(c) if c > 0 else f"({self._print(c)})"
        return f"{lit}*{self._print(rest)}" if not isinstance(rest, sp.Add) else \
            f"{lit}*({self._print(rest)})"

    def _print_Pow(self, expr):
        base, exp = expr.base, expr.exp
        one = self._print(sp.Float(1.0))
        if exp == sp.Rational(1, 2):
            return f"{self._print_Function_name('sqrt')}({self._print(base)})"
        if exp == -sp.Rational(1, 2):
            return f"{one}/{self._print_Function_name('sqrt')}({self._print(base)})"
        if exp.is_Integer and 0 < abs(int(exp)) <= 4:
            b = self.parenthesize(base, sp.printing.precedence.PRECEDENCE["Mul"] + 1)
            prod = "*".join([b] * abs(int(exp)))
            return prod if exp > 0 else f"{one}/({prod})"
        return super()._print_Pow(expr)

    def _print_Function_name(self, name):
        return name + ("f" if self.real_type == "float" else "")

    def _minmax(self, args, fn):
        # wmr_min(a, b) keeps a unless b < a, as Python's min (left to right).
        acc = self._print(args[0])
        for arg in args[1:]:
            acc = f"{fn}({acc}, {self._print(arg)})"
        return acc

    def _print_Min(self, expr):
        return self._minmax(expr.args, "wmr_min")

    def _print_Max(self, expr):
        return self._minmax(expr.args, "wmr_max")

    def _logic(self, args, op):
        # Every operand parenthesised: no precedence puzzles, no -Wparentheses.
        return f" {op} ".join(f"({self._print(a)})" for a in sorted(args, key=str))

    def _print_And(self, expr):
        return self._logic(expr.args, "&&")

    def _print_Or(self, expr):
        return self._logic(expr.args, "||")

    def _print_Not(self, expr):
        return f"!({self._print(expr.args[0])})"

    def _print_Piecewise(self, expr):
        if expr.args[-1].cond != sp.true:
            raise ValueError("Piecewise without a default branch cannot be printed")
        out = self._print(expr.args[-1].expr)
        for e, c in reversed(expr.args[:-1]):
            out = f"(({self._print(c)}) ? ({self._print(e)}) : ({out}))"
        return out

    def _print_Relational(self, expr):
        # integer operands (a selector) compare with integer literals
        if any(a.is_Symbol and a.is_integer for a in expr.args):
            lhs, rhs = self.int_expr(expr.lhs), self.int_expr(expr.rhs)
            return f"{lhs} {expr.rel_op} {rhs}"
        return super()._print_Relational(expr)

    def int_expr(self, expr) -> str:
        """`expr` printed with integers as integers (int32_t context)."""
        self.int_mode = True
        try:
            return self._print(expr)
        finally:
            self.int_mode = False


def printer(real_type: str, names: dict[str, str] | None = None, flags=()) -> StepPrinter:
    """A printer for `real_type`; `names`: C name of each symbol; `flags`:
    the names of the 0/1 int32_t values."""
    if real_type not in REALS:
        raise ValueError(f"real type must be one of {sorted(REALS)}, got {real_type!r}")
    return StepPrinter(real_type, names, flags)
