"""The EKF peer (`program.ekf`) as the straight-line programs the generated
C computes: the prediction over one period and the two measurement
updates, every entry of every matrix product written out symbolically from
the model's f, F, h and H, so that SymPy's CSE sees the whole computation
and the zeros and ones of the Jacobians vanish before printing.

State: x = (X, Y, theta, u_L, u_R, b_g) and the 21 entries P_ij (i <= j) of
its covariance's upper triangle; the lower triangle is the upper one, so the
stored covariance is symmetric by construction; and the switch detector's
refractory timer.

- predict: x+ = f(x, omega_L, omega_R, h), P+ = F P F^T + Q h (the standard
  EKF time update, Q of `ekf.process_noise`);
- detect: the optional slip-switch detector (`ekf.Detector`) after the
  updates of a step;
- late: a fix's innovation against the pose it describes (taken fix_age
  ago: the process run back over the age), its own function in C so that
  the fix update calls no libm function;
- gyro update (scalar) and fix update (2-D), the standard EKF measurement
  update with the covariance in Joseph's form:
      S = H P H^T + R,  K = P H^T S^-1 (S^-1 = adj(S) / det(S)),
      x+ = x + K nu,    P+ = (I - K H) P (I - K H)^T + K R K^T,
  each product bound to its own statements, so (I - K H) P (I - K H)^T is
  computed as written, never expanded into P - K H P (which loses the
  form's positive semi-definiteness in rounding). The normalised innovation
  squared nu^T S^-1 nu is an output of each update; a fix whose NIS exceeds
  the gate is not used.

Each program's guard (what must hold before the rest is computed: h >= 0;
S positive definite by its diagonal and its determinant) comes first, then
the rest; `positive` is the condition the updated covariance must meet
(every diagonal entry > 0) for the state to be replaced.
"""

import dataclasses
from dataclasses import dataclass
from functools import cache

import sympy as sp

from wmrslip.program import ekf
from wmrslip.program.step import Program

N = len(ekf.STATE)
P_INDEX = tuple((i, j) for i in range(N) for j in range(i, N))  # row-major upper triangle
P_SYMBOLS = tuple(sp.Symbol(f"P{i}{j}", real=True) for i, j in P_INDEX)
TIMER = sp.Symbol("switch_timer", real=True)  # s left of the detector's refractory time
COUNT = sp.Symbol("switch_fix_count", real=True)  # consecutive fixes with a NIS above the gate
FIX_TIMER = sp.Symbol("fix_timer", real=True)  # s left of switch_bias_fix_window since a fix
STATE = (*ekf.STATE, *P_SYMBOLS, TIMER, COUNT, FIX_TIMER)

OMEGA_GYRO = sp.Symbol("omega_gyro", real=True)
FIX = (sp.Symbol("X_fix", real=True), sp.Symbol("Y_fix", real=True))
# Real inputs (C struct order); the fix's valid flag (int32_t) follows them.
INPUTS = (*ekf.INPUTS, ekf.PERIOD, OMEGA_GYRO, *FIX, ekf.FIX_AGE)
FIX_VALID = "fix_valid"
FIX_READS = (*FIX, ekf.FIX_AGE)  # read only when fix_valid != 0
VALID = sp.Symbol(FIX_VALID, integer=True)  # what the detector reads of it
PARAMS = (*ekf.GEOMETRY, ekf.Q_POSE, ekf.Q_U, ekf.Q_B, ekf.R_FIX, ekf.R_GYRO, ekf.GATE_FIX,
          ekf.SWITCH_VARIANCE, ekf.SWITCH_REFRACTORY, ekf.SWITCH_GATE_GYRO, ekf.SWITCH_GATE_FIX,
          ekf.SWITCH_VARIANCE_POSITION, ekf.SWITCH_VARIANCE_HEADING, ekf.SWITCH_VARIANCE_BIAS,
          ekf.SWITCH_BIAS_FIX_WINDOW)
# What the detector reads of the step's updates (their outputs).
NIS = (sp.Symbol("nis_gyro", real=True), sp.Symbol("nis_fix", real=True))
# The fix minus the pose it describes (`late_fix`): the fix update's innovation,
# which it reads from the outputs, where late_fix wrote it.
FIX_INNOVATION = (sp.Symbol("innovation_fix_X", real=True),
                  sp.Symbol("innovation_fix_Y", real=True))

STATUS = {
    "OK": 0,
    "FLAG_FIX_USED": 1,       # a fix arrived and updated the state
    "FLAG_FIX_GATED": 2,      # a fix arrived, its NIS exceeded the gate: not used
    "FLAG_SWITCH": 4,         # the switch detector raised the slip variances
    "ERR_INPUT": -2,          # a non-finite input (or h < 0, fix_age < 0)
    "ERR_STATE": -3,          # a non-finite state
    "ERR_INNOVATION": -4,     # S not positive definite
    "ERR_COVARIANCE": -5,     # an updated variance <= 0
    "ERR_OUTPUT": -6,         # a non-finite result (overflow)
}


def covariance() -> sp.Matrix:
    """P as a symmetric matrix of the state's P_ij symbols."""
    sym = dict(zip(P_INDEX, P_SYMBOLS, strict=True))
    return sp.Matrix(N, N, lambda i, j: sym[(min(i, j), max(i, j))])


@dataclass(frozen=True)
class FilterProgram:
    """One function of the filter: `assignments` in order (the first
    `guard_count` compute what `guard_ok` needs, those up to `pre_count`
    the outputs, which `gate_ok` reads: the fix is used only when it holds,
    True otherwise), `reads` the real inputs it uses, `outputs` (name,
    expr), `next_state` (state name, expr) for all 27 fields and `positive`
    (the updated covariance's diagonal > 0)."""

    name: str
    reads: tuple[sp.Symbol, ...]
    assignments: tuple[tuple[sp.Symbol, sp.Basic], ...]
    guard_count: int
    pre_count: int
    guard_ok: sp.Basic
    outputs: tuple[tuple[str, sp.Basic], ...]
    next_state: tuple[tuple[str, sp.Basic], ...]
    gate_ok: sp.Basic
    positive: sp.Basic
    input_ok: sp.Basic = sp.true  # checked first (an input error otherwise)


def _bind(P: Program, name: str, expr) -> sp.Basic:
    """`expr` as a statement, unless it is a number, a symbol or a negated
    symbol (which the products that read it fold in)."""
    expr = sp.sympify(expr)
    return expr if expr.is_Atom or (-expr).is_Atom else P.let(name, expr)


def _bind_matrix(P: Program, name: str, M: sp.Matrix, symmetric: bool = False) -> sp.Matrix:
    """Each entry of M bound to a statement `name_ij` (the upper triangle
    only when `symmetric`, mirrored)."""
    out = sp.zeros(*M.shape)
    for i in range(M.rows):
        for j in range(M.cols):
            out[i, j] = out[j, i] if symmetric and j < i else _bind(P, f"{name}_{i}{j}", M[i, j])
    return out


def _congruence(P: Program, name: str, A: sp.Matrix, Pm: sp.Matrix, extra: sp.Matrix) -> sp.Matrix:
    """The upper triangle of A Pm A^T + extra, row by row: row i of A Pm
    (statements `name`_AP_ik), then the entries (i, j >= i) that read it, so
    that each row of A Pm is dead before the next is formed."""
    out = sp.zeros(N, N)
    for i in range(N):
        row = _bind_matrix(P, f"{name}_AP{i}", A[i, :] * Pm)
        for j in range(i, N):
            out[i, j] = out[j, i] = _bind(P, f"{name}_Pn_{i}{j}",
                                          (row * A[j, :].T)[0, 0] + extra[i, j])
    return out


def _next_state(x: sp.Matrix, Pn: sp.Matrix, timer=TIMER, count=COUNT,
                fix_timer=FIX_TIMER) -> tuple[tuple[str, sp.Basic], ...]:
    return (*((s.name, x[i]) for i, s in enumerate(ekf.STATE)),
            *((p.name, Pn[i, j]) for (i, j), p in zip(P_INDEX, P_SYMBOLS, strict=True)),
            (TIMER.name, timer), (COUNT.name, count), (FIX_TIMER.name, fix_timer))


def _diagonal_positive(Pn: sp.Matrix) -> sp.Basic:
    return sp.And(*(Pn[i, i] > 0 for i in range(N)))


def _forward_jacobian(P: Program, stmts, wrt) -> dict:
    """Forward-mode differentiation of straight-line statements: bind each
    statement, then the nonzero entries of its row of derivatives in `wrt`
    (chain rule, d s = sum over the operands o of ds/do d o, SymPy's diff
    per statement). Returns {symbol: row (1 x n Matrix)} for `wrt` and each
    statement's symbol (the statements are bound under their own names)."""
    n = len(wrt)
    rows = {x: sp.Matrix([[1 if j == i else 0 for j in range(n)]]) for i, x in enumerate(wrt)}
    for sym, expr in stmts:
        P.assignments.append((sym, expr))
        row = sp.zeros(1, n)
        for o in sorted(expr.free_symbols & rows.keys(), key=lambda s: s.name):
            row += sp.diff(expr, o) * rows[o]
        rows[sym] = sp.Matrix([[_bind(P, f"d_{sym.name}_{x.name}", row[j])
                                for j, x in enumerate(wrt)]])
    return rows


@cache
def predict() -> FilterProgram:
    """The time update over h with the wheel speeds held: x+ = f, P+ = F P
    F^T + Q h, f and F = df/dx from `ekf.process_statements` (the same
    statements `ekf.model` inlines)."""
    stmts, f, _ = ekf.process_statements()
    P = Program()
    h = ekf.PERIOD
    rows = _forward_jacobian(P, stmts, ekf.STATE)
    x = sp.Matrix([_bind(P, f"xn_{s.name}", e) for s, e in zip(ekf.STATE, f, strict=True)])
    F = sp.Matrix.vstack(*(sum((sp.diff(e, o) * rows[o]
                                for o in sorted(e.free_symbols & rows.keys(),
                                                key=lambda s: s.name)), sp.zeros(1, N))
                           for e in f))
    F = _bind_matrix(P, "F", F)
    Pn = _congruence(P, "predict", F, covariance(), ekf.process_noise(h))
    # h as a real input (the model's h is positive by assumption, so h >= 0 would be True)
    h_in = sp.Symbol(h.name, real=True)
    # the detector's two timers run down to 0 (Min keeps a NaN timer NaN)
    timer = _bind(P, "timer_next", TIMER - sp.Min(TIMER, h))
    fix_timer = _bind(P, "fix_timer_next", FIX_TIMER - sp.Min(FIX_TIMER, h))
    P.check_declared((*STATE, *INPUTS, *PARAMS))
    return FilterProgram("predict", (*ekf.INPUTS, h), tuple(P.assignments), 0, 0, h_in >= 0, (),
                         _next_state(x, Pn, timer, fix_timer=fix_timer), sp.true,
                         _diagonal_positive(Pn))


def _update(name: str, P: Program, H: sp.Matrix, R: sp.Matrix, z: sp.Matrix,
            z_pred: sp.Matrix, reads, gate: bool, state_first: bool,
            declared=()) -> FilterProgram:
    """The measurement update of z = h(x) + noise(R), H = dh/dx, Joseph form."""
    x, Pm = sp.Matrix(ekf.STATE), covariance()
    PHt = _bind_matrix(P, f"{name}_PHt", Pm * H.T)
    S = _bind_matrix(P, f"{name}_S", H * PHt + R, symmetric=True)
    det = _bind(P, f"{name}_det", S.det(method="berkowitz"))
    guard_count = len(P.assignments)
    # Sylvester's criterion, each diagonal entry too (NaN fails every test)
    guard_ok = sp.And(*(S[i, i] > 0 for i in range(S.rows)), det > 0)
    inv_det = _bind(P, f"{name}_inv_det", 1 / det)
    adj = S.adjugate() if S.rows > 1 else sp.Matrix([[1]])
    nu = _bind_matrix(P, f"{name}_nu", z - z_pred)
    nis = _bind(P, f"{name}_nis", (nu.T * adj * nu)[0, 0] * inv_det)
    pre_count = len(P.assignments)
    K = _bind_matrix(P, f"{name}_K", PHt * adj * inv_det)
    # `state_first`: x+ before P+ (else after), whichever needs fewer
    # registers on the M4F (wmrslip check size measures it)
    xn = _bind_matrix(P, f"{name}_x", x + K * nu) if state_first else None
    M = _bind_matrix(P, f"{name}_M", sp.eye(N) - K * H)
    Pn = _congruence(P, name, M, Pm, K * R * K.T)
    xn = xn if state_first else _bind_matrix(P, f"{name}_x", x + K * nu)
    P.check_declared((*STATE, *INPUTS, *PARAMS, *declared))
    labels = ("X", "Y") if nu.rows == 2 else ("",)
    outputs = ((f"nis_{name}", nis),
               *((f"innovation_{name}{'_' + lab if lab else ''}", nu[i])
                 for i, lab in enumerate(labels)))
    return FilterProgram(name, tuple(reads), tuple(P.assignments), guard_count, pre_count,
                         guard_ok, outputs, _next_state(xn, Pn),
                         nis <= ekf.GATE_FIX if gate else sp.true, _diagonal_positive(Pn))


@cache
def update_gyro() -> FilterProgram:
    """The gyro's yaw rate omega(x) + b_g (variance r_gyro), every sample."""
    stmts, _, gyro = ekf.process_statements()
    P = Program()
    rows = _forward_jacobian(P, [(s, e) for s, e in stmts if s == ekf.OMEGA], ekf.STATE)
    H = sum((sp.diff(gyro[0], o) * rows[o] for o in sorted(gyro[0].free_symbols & rows.keys(),
                                                           key=lambda s: s.name)), sp.zeros(1, N))
    return _update("gyro", P, H, sp.Matrix([[ekf.R_GYRO]]), sp.Matrix([OMEGA_GYRO]), gyro,
                   (*ekf.INPUTS, OMEGA_GYRO), gate=False, state_first=False)


@cache
def late_fix() -> FilterProgram:
    """The fix's innovation, the fix minus the pose a fix taken fix_age
    seconds ago describes: the pose then, by the process model run back over
    the age (`ekf.retrodicted_fix`), with the wheel speeds held. Its own
    program (and C function, which writes it to the outputs) so that the
    fix update, which reads it there as FIX_INNOVATION, calls no libm
    function: on the M4F no pointer or value of the Joseph update then
    waits in a saved register across a call (wmrslip check size measures
    the stack)."""
    P = Program()
    stmts, pose = ekf.retrodicted_fix()
    for sym, expr in stmts:
        P.let(sym.name, expr)
    P.check_declared((*STATE, *INPUTS, *PARAMS))
    nu = sp.Matrix(FIX) - pose
    return FilterProgram("late", (*ekf.INPUTS, *FIX, ekf.FIX_AGE), tuple(P.assignments), 0,
                         len(P.assignments), sp.true,
                         tuple((s.name, e) for s, e in zip(FIX_INNOVATION, nu, strict=True)),
                         (), sp.true, sp.true, input_ok=ekf.FIX_AGE >= 0)


@cache
def update_fix() -> FilterProgram:
    """A position fix (X, Y) (variance r_fix per axis), gated by its NIS,
    taken fix_age seconds ago: compared with the pose it describes (its
    innovation FIX_INNOVATION, of `late_fix`), its variance over the age
    added to R. H is
    the model's [I 0]: the retrodicted pose's dependence on theta, u_L and
    u_R (of the order of v fix_age) is left out of the gain."""
    m = ekf.model()
    P = Program()
    R = sp.eye(2) * (ekf.R_FIX + ekf.Q_POSE * ekf.FIX_AGE)
    prog = _update("fix", P, m.H_fix, R, sp.Matrix(FIX_INNOVATION), sp.zeros(2, 1),
                   (*ekf.INPUTS, *FIX, ekf.FIX_AGE), gate=True, state_first=True,
                   declared=FIX_INNOVATION)
    return dataclasses.replace(prog, input_ok=ekf.FIX_AGE >= 0)


@cache
def detect() -> FilterProgram:
    """The switch detector (`ekf.Detector`), after a step's updates: an
    alarm (the gyro's NIS above switch_gate_gyro, or the NIS of two
    consecutive fixes above switch_gate_fix: an isolated outlier does not
    alarm, a drift does) outside the refractory time (the timer, counted
    down by predict, at 0) adds switch_variance to the variances of u_L and
    u_R and restarts the timer, and switch_variance_bias to b_g's while
    fixes arrive (one within switch_bias_fix_window: the fix timer,
    restarted by every fix, is not 0); an alarm of the fixes adds
    switch_variance_position to the variances of X, Y and
    switch_variance_heading to theta's (the pose may be what is wrong:
    `ekf.Detector`); 0/1 output `switch`."""
    nis_g, nis_f = NIS
    P = Program()
    count = _bind(P, "detect_count", sp.Piecewise(
        (sp.Piecewise((COUNT + 1, nis_f > ekf.SWITCH_GATE_FIX), (0, True)), sp.Ne(VALID, 0)),
        (COUNT, True)))
    alarm = sp.Or(nis_g > ekf.SWITCH_GATE_GYRO, count >= 2)
    fire = sp.And(alarm, TIMER <= 0, ekf.SWITCH_VARIANCE > 0)
    bump = sp.Piecewise((ekf.SWITCH_VARIANCE, fire), (0, True))
    pose = sp.And(fire, count >= 2)
    bump_p = sp.Piecewise((ekf.SWITCH_VARIANCE_POSITION, pose), (0, True))
    bump_h = sp.Piecewise((ekf.SWITCH_VARIANCE_HEADING, pose), (0, True))
    fix_timer = _bind(P, "detect_fix_timer", sp.Piecewise(
        (ekf.SWITCH_BIAS_FIX_WINDOW, sp.Ne(VALID, 0)), (FIX_TIMER, True)))
    # the bias only while fixes arrive to pull it back (`ekf.Detector`)
    bump_b = sp.Piecewise((ekf.SWITCH_VARIANCE_BIAS, sp.And(fire, fix_timer > 0)), (0, True))
    Pn = covariance() + sp.diag(bump_p, bump_p, bump_h, bump, bump, bump_b)
    Pn = sp.Matrix(N, N, lambda i, j: _bind(P, f"detect_Pn_{i}{j}", Pn[i, j]) if i == j
                   else Pn[i, j])
    timer = _bind(P, "detect_timer", sp.Piecewise((ekf.SWITCH_REFRACTORY, fire), (TIMER, True)))
    count_next = _bind(P, "detect_count_next", sp.Piecewise((0, fire), (count, True)))
    P.check_declared((*STATE, *INPUTS, *PARAMS, *NIS, VALID))
    return FilterProgram("detect", (), tuple(P.assignments), 0, 0, sp.true,
                         (("switch", sp.Piecewise((1, fire), (0, True))),),
                         _next_state(sp.Matrix(ekf.STATE), Pn, timer, count_next, fix_timer),
                         sp.true,
                         _diagonal_positive(Pn))


def programs() -> tuple[FilterProgram, ...]:
    return predict(), update_gyro(), late_fix(), update_fix(), detect()


def output_names() -> tuple[str, ...]:
    """The real outputs of the filter (C struct order): each update's NIS
    and innovation."""
    return tuple(n for p in (update_gyro(), update_fix()) for n, _ in p.outputs)


# wmr_ekf_init: the initial pose, with no slip (u_L = u_R = 1) and no gyro
# bias, and the initial variances (P diagonal).
INIT_ARGS = tuple(sp.Symbol(n, real=True) for n in
                  "X0 Y0 theta0 var_position var_theta var_u var_b".split())


def initial_state() -> tuple[tuple[str, sp.Basic], ...]:
    """{state field: value} of wmr_ekf_init, in state order."""
    X0, Y0, th0, vp, vt, vu, vb = INIT_ARGS
    x = (X0, Y0, th0, sp.Integer(1), sp.Integer(1), sp.Integer(0))
    diag = (vp, vp, vt, vu, vu, vb)
    P = [diag[i] if i == j else sp.Integer(0) for i, j in P_INDEX]
    timers = (sp.Integer(0),) * 3  # refractory timer, fix count, fix timer
    return tuple((s.name, v) for s, v in zip(STATE, (*x, *P, *timers), strict=True))


@cache
def _compiled(name: str):
    prog = {p.name: p for p in programs()}[name]
    args = (*STATE, *INPUTS, *PARAMS, *NIS, VALID)
    env: dict = {}
    if name == "fix":  # its innovation, as late_fix computes it: inlined
        late = late_fix()
        for sym, expr in late.assignments:
            env[sym] = expr.xreplace(env)
        env.update({s: e.xreplace(env) for s, (_, e) in zip(FIX_INNOVATION, late.outputs,
                                                              strict=True)})
    for sym, expr in prog.assignments:
        env[sym] = expr.xreplace(env)
    exprs = [sp.sympify(e).xreplace(env) for e in (
        *(e for _, e in prog.outputs), *(e for _, e in prog.next_state), prog.gate_ok,
        prog.positive)]
    return (prog, sp.lambdify(args, prog.guard_ok.xreplace(env), "math"),
            sp.lambdify(args, exprs, "math"))


def evaluate(name: str, values: dict) -> dict:
    """One program evaluated in Python floats (its statements inlined and
    lambdified): {"guard_ok": bool} when the guard fails, else also
    {output or state name: value, "gate_ok", "positive": bool}; `values`
    maps every state, input and parameter name (and, for detect, the
    updates' NIS and fix_valid)."""
    prog, guard, fn = _compiled(name)
    args = [values.get(s.name, 0) if s in (*NIS, VALID) else values[s.name]
            for s in (*STATE, *INPUTS, *PARAMS, *NIS, VALID)]
    if not guard(*args):
        return {"guard_ok": False}
    names = [*(n for n, _ in prog.outputs), *(n for n, _ in prog.next_state), "gate_ok",
             "positive"]
    return {"guard_ok": True, **dict(zip(names, fn(*args), strict=True))}
