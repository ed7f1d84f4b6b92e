"""The discrete sample step: what the generated C computes, as expressions.

This is the single description that the code generator prints and that the
harness evaluates in Python. Inputs, state, parameters and outputs are
explicit ordered lists (the C structs follow this order; a new symbol never
reorders anything silently). One step is built per update law and observer
variant (`build_step(Variant(law, observer))`): both are build-time choices, never
switched per sample.

One step at sample k (Euler, wheel speeds held over [k Ts, (k+1) Ts)):
  0. The position the step reads. Assumption 3's positions come as fixes at
     their own rate, late: `fix_valid` says whether a new fix arrived this
     sample and `fix_age` how long before this sample it describes the
     pose. A new fix is carried forward over its age along the motion of
     the period just ended; without one the step reads the prediction: the
     last position moved by Ts v_prev (cos, sin)(theta_hat_prev), the
     motion commanded over that period. Fed to (23), the prediction turns
     zhat by the yaw rate and pulls |zhat| towards 1, and leaves the
     composite law's speed error ~0, so no estimate takes a held, repeated
     position as new information. With a fix every sample on time this is
     (X, Y) exactly. `fix_weight` w < 1 (not in the paper) reads a new fix
     only w of the way from the prediction: a constant-gain filter of the
     fixes, for noisy ones. A read position farther than `fix_gate` (> 0)
     from the prediction is read `fix_gate` from it, in its direction (not
     in the paper: an outlier's effect bounded, never a lock-out).
  1. (23), (22): zhat = (alpha + L X, beta + L Y); its norm must exceed
     epsilon (guard), then (cos, sin) of the heading estimate = zhat/|zhat|.
     This is (30) without atan2: the control law needs only sin e3, cos e3.
  2. (8): tracking errors with the estimated heading; sin e3, cos e3 from
     the reference heading given as a unit vector.
  3. (10): velocity law; (15): wheel speeds with the current estimates.
  4. Optional wheel-speed limit: both wheels scaled by one factor, so the
     commanded curvature is kept; v, omega below are the applied ones.
  5. The update law of the build (fixed / derived / composite / paper (20)
     as printed), Euler step, projection onto [a_min, a_max]. The composite
     law's prediction errors pair what was measured over the period just
     ended (the gyro; the position increment along the heading estimate)
     with the command that produced it (v_prev, omega_prev).
  6. The observer variant's update: for "plain", (23) by Euler with v
     applied and omega applied or the gyro's; for "bias", (23)
     fed the bias-corrected gyro and the bias estimate's update from the
     position increments (design.bias_observer).
The position increments of steps 5 and 6 are those of the position read in
step 0 (X_prev: the one read the sample before).

Observer variants (`OBSERVERS`) plug in as objects with the interface of
`PlainObserver`: the state fields and gains they add, the conditions on
those gains, the heading estimate (z3_hat, z4_hat) of (23), the yaw rate
they read from the gyro (a bias-estimating variant returns the corrected
omega_gyro - b_hat, which the composite law's prediction error then uses),
their update (next state of their fields) and their initial state. To add
one: write such a class, register it in OBSERVERS under its name, and give
its gains a value in `Gains.step_params()` (wmr_params_default needs them;
generation names a missing one); the generator (`wmrslip generate
--observer NAME`), the build cache (`codegen.render.source_dir(Variant(law,
NAME, real))`), the Python evaluation (`compiled_step(Variant(law, NAME))`),
the ctypes binding and the harness loader (`harness.clib.load(Variant(law,
NAME, real))`)
follow from the lists it declares; its state is placed after the plain
observer's and before X_prev, its gains before omega_source. The origin
shift is derived for it (`origin_shift`). tests/test_observer_variants.py
runs a toy variant through all of it.
"""

from dataclasses import dataclass, field, replace
from functools import cache, wraps

import sympy as sp

from wmrslip.design import bias_observer, model, observer, paper
from wmrslip.design.control import composite_design, derive, paper_design
from wmrslip.design.symbols import (
    L,
    b,
    e1,
    e2,
    e3,
    k1,
    k2,
    k3,
    pred_err,
    pred_err_v,
    r,
    rho_L,
    rho_R,
    v,
    v_r,
    w,
    w_r,
)
from wmrslip.design.symbols import X as X_t
from wmrslip.design.symbols import X_r as X_r_t
from wmrslip.design.symbols import Y as Y_t
from wmrslip.design.symbols import Y_r as Y_r_t
from wmrslip.design.symbols import gamma as gamma_s
from wmrslip.design.symbols import gamma_v as gamma_v_s
from wmrslip.design.symbols import theta as theta_t
from wmrslip.design.symbols import theta_r as theta_r_t
from wmrslip.program.ranges import REAL_TYPES, admissible

# Update laws (one per build) and the observer's omega source (run-time).
LAWS = {"fixed": 0, "derived": 1, "composite": 2, "paper_printed": 3}
OMEGA_SOURCES = {"commanded": 0, "gyro": 1}


def _reals(names):
    return tuple(sp.Symbol(n, real=True) for n in names.split())


# fix_valid: 1 if (X, Y) is a new fix this sample, 0 if not (the step weights
# the fix against its prediction by it: other values blend the two); fix_age
# (s, >= 0: INPUT_DOMAIN): the fix describes the pose this long before the
# sample.
# X, Y are read only with a fix, but every input must be finite (pass the
# last fix).
INPUTS = _reals("X Y x_ref y_ref cos_theta_ref sin_theta_ref v_ref omega_ref omega_gyro "
                "fix_valid fix_age")
# What the inputs must satisfy besides being finite (else ERR_INPUT).
INPUT_DOMAIN = sp.GreaterThan(sp.Symbol("fix_age", real=True), 0)
# The inputs of a fix every sample, on time: with them (and fix_weight 1)
# step 0 reads (X, Y) as it is, and the step is the paper's sampled design.
ON_TIME_FIX = {"fix_valid": 1, "fix_age": 0}


def on_time_fix(S: dict) -> dict:
    """{symbol: value} that makes the step the loop with a fix every sample,
    on time (what verify's continuous analysis studies), for the step's
    symbols `S` by name: ON_TIME_FIX, and the heading of the sample before
    set to 0, since the prediction that reads it then feeds nothing (with
    fix_weight 1, or where the position read is replaced by X, as the
    continuous limit does). The sampled map takes ON_TIME_FIX alone: a
    weight below 1 reads that heading, so it stays a state there."""
    return {**{S[n]: x for n, x in ON_TIME_FIX.items()},
            S["cos_theta_hat_prev"]: 0, S["sin_theta_hat_prev"]: 0}
REAL_PARAMS = _reals("b r k1 k2 k3 rho_L rho_R gamma gamma_v L a_min a_max wheel_limit Ts "
                     "epsilon fix_gate fix_weight")
INT_PARAMS = (sp.Symbol("omega_source", integer=True),)
OUTPUT_NAMES = ("omega_L", "omega_R", "v", "omega", "e1", "e2", "sin_e3", "cos_e3",
                "cos_theta_hat", "sin_theta_hat", "a_hat_L", "a_hat_R", "prediction_error",
                "limit_active", "projection_active")
# Outputs that are 0/1 flags; the C step turns them into status bits.
FLAG_OUTPUTS = ("limit_active", "projection_active")
# Arguments of wmr_init besides the configuration.
INIT_ARGS = _reals("X0 Y0 heading_guess a_hat_L0 a_hat_R0")
# Arguments of wmr_shift_origin: the new origin in the old coordinates.
SHIFT_ARGS = _reals("dX dY")

# The design's symbols, renamed to the step's C-facing names.
_DESIGN_NAMES = {b: "b", r: "r", k1: "k1", k2: "k2", k3: "k3", rho_L: "rho_L", rho_R: "rho_R",
                 gamma_s: "gamma", gamma_v_s: "gamma_v", L: "L"}


def real(name: str) -> sp.Symbol:
    return sp.Symbol(name, real=True)


class PlainObserver:
    """The paper's heading observer (22)-(23), Euler-discretised, state
    (alpha, beta), fed v applied and omega applied or the gyro's."""

    name = "plain"
    state = _reals("alpha beta")
    real_params: tuple[sp.Symbol, ...] = ()

    def param_conditions(self, S):
        return ()

    def estimate(self, S):
        """(23): (z3_hat, z4_hat) from the state and the measured position."""
        return tuple(to_step(z, S) for z in
                     observer.observer_estimates(S["alpha"], S["beta"], S["X"], S["Y"]))

    def gyro(self, S):
        """The yaw rate the design reads from the gyro."""
        return S["omega_gyro"]

    def update(self, P, S, z3h, z4h, v_app, w_obs):
        """{state field: next value}: (23) by Euler."""
        d_alpha, d_beta = (to_step(x, S) for x in observer.observer_rates(z3h, z4h, v_app, w_obs))
        return {"alpha": P.let("alpha_next", S["alpha"] + S["Ts"] * d_alpha),
                "beta": P.let("beta_next", S["beta"] + S["Ts"] * d_beta)}

    def init(self, S, A):
        """{state field: initial value}: (23) solved so that z_hat is the unit
        vector of the heading guess at the initial position."""
        z3h, z4h = self.estimate({**S, "X": A["X0"], "Y": A["Y0"]})
        return {"alpha": sp.solve(sp.Eq(z3h, sp.cos(A["heading_guess"])), S["alpha"])[0],
                "beta": sp.solve(sp.Eq(z4h, sp.sin(A["heading_guess"])), S["beta"])[0]}


class BiasObserver(PlainObserver):
    """(23) fed the bias-corrected gyro omega_gyro - b_hat, and the
    bias estimate updated from the position increments of the last period
    (design.bias_observer.update_law with (Xdot, Ydot) Ts = (X - X_prev,
    Y - Y_prev)), whose certificate the verifier checks (bias.*)."""

    name = "bias"
    state = _reals("alpha beta b_hat")
    real_params = _reals("rho_b")

    def param_conditions(self, S):
        # V_o = v |ztilde|^2/2 + btilde^2/(2 rho_b): rho_b > 0.
        return ((S["rho_b"], S["rho_b"] > 0),)

    def gyro(self, S):
        return S["omega_gyro"] - S["b_hat"]

    def update(self, P, S, z3h, z4h, v_app, w_obs):
        out = super().update(P, S, z3h, z4h, v_app, w_obs)
        # Euler: b_hat + Ts rho_b (Xdot zhat_4 - Ydot zhat_3), Xdot Ts = X - X_prev,
        # zhat taken at the middle of the period the increment spans (w_obs is
        # that period's yaw rate).
        mid3, mid4 = bias_observer.period_midpoint(z3h, z4h, S["Ts"] * w_obs / 2)
        inc = {bias_observer.X_dot: S["X"] - S["X_prev"], bias_observer.Y_dot: S["Y"] - S["Y_prev"],
               bias_observer.zh3: mid3, bias_observer.zh4: mid4, bias_observer.rho_b: S["rho_b"]}
        out["b_hat"] = P.let("b_hat_next", S["b_hat"] + bias_observer.update_law().xreplace(inc))
        return out

    def init(self, S, A):
        # No bias known at start.
        return {**super().init(S, A), "b_hat": sp.Integer(0)}


OBSERVERS = {"plain": PlainObserver(), "bias": BiasObserver()}


# -- one build of the step ----------------------------------------------------------------
# Which update law is compiled in, which observer variant, which real type: the
# three are chosen at build time (one function per variant, as CMSIS-DSP does),
# never switched per sample. Every function that builds, renders, loads or
# analyses a step takes a Variant; the symbolic programs depend on its law and
# observer only, and `by_design` caches them on those two.

REALS = ("double", "float")


@dataclass(frozen=True)
class Variant:
    """A build of the step: `law` a key of LAWS, `observer` a key of
    OBSERVERS (a registry: a new observer variant registers there), `real`
    of REALS. The defaults are the design's: the composite law, the plain
    observer (23), double."""

    law: str = "composite"
    observer: str = "plain"
    real: str = "double"

    def __post_init__(self):
        for name, value, allowed in (("law", self.law, tuple(LAWS)),
                                     ("observer", self.observer, tuple(OBSERVERS)),
                                     ("real", self.real, REALS)):
            if value not in allowed:
                raise ValueError(f"Variant.{name}: {value!r} is not one of "
                                 f"{', '.join(allowed)}")

    @classmethod
    def of(cls, gains, real: str = "double") -> "Variant":
        """The build a gains file names (its law and observer variant)."""
        return cls(gains.law, gains.variant, real)

    def with_real(self, real: str) -> "Variant":
        return replace(self, real=real)

    @property
    def name(self) -> str:
        """law_observer_real: the build's name in file and library names."""
        return f"{self.law}_{self.observer}_{self.real}"


DEFAULT = Variant()  # the design's build: composite law, plain observer, double


def by_design(fn):
    """`functools.cache` for a function of a Variant (first argument) whose
    result depends on its law and observer only: a float and a double build
    share one symbolic program."""
    cached = cache(fn)

    @wraps(fn)
    def wrapper(variant: Variant = DEFAULT, *args, **kwargs):
        if not isinstance(variant, Variant):
            raise TypeError(f"{fn.__name__}: a Variant, not {variant!r}")
        return cached(replace(variant, real=REALS[0]), *args, **kwargs)

    wrapper.cache_clear = cached.cache_clear
    return wrapper


def _observer(name: str):
    if name not in OBSERVERS:
        raise ValueError(f"unknown observer variant {name!r} (one of {', '.join(OBSERVERS)})")
    return OBSERVERS[name]


def state_of(observer_name: str = "plain") -> tuple[sp.Symbol, ...]:
    # X_prev, Y_prev: the position read the sample before, for the increments
    # that the speed prediction error and the bias observer read; with v_prev,
    # the heading estimate (30) of the sample before predicts the increment
    # of the period now running (step 0).
    return (*_reals("a_hat_L a_hat_R"), *_observer(observer_name).state,
            *_reals("X_prev Y_prev v_prev omega_prev cos_theta_hat_prev sin_theta_hat_prev"))


def params_of(observer_name: str = "plain") -> tuple[sp.Symbol, ...]:
    return (*REAL_PARAMS, *_observer(observer_name).real_params, *INT_PARAMS)


STATE = state_of("plain")
PARAMS = params_of("plain")


def to_step(expr, S):
    """A design expression in the step's C-facing symbols."""
    return sp.sympify(expr).xreplace({d: S[n] for d, n in _DESIGN_NAMES.items()})


@dataclass(frozen=True)
class Step:
    """The step as straight-line code: `assignments` in order, each a fresh
    symbol bound to an expression of inputs, state, parameters and earlier
    symbols. The first `guard_count` assignments compute what `guard_ok`
    (the observer guard |z_hat|^2 >= epsilon^2) needs, checked before the
    rest. `outputs` and `next_state` name expressions in OUTPUT_NAMES /
    state order. `init` gives the initial state from `init_args`, and
    `conditions` the validity condition of each parameter."""

    name: str
    inputs: tuple[sp.Symbol, ...]
    state: tuple[sp.Symbol, ...]
    params: tuple[sp.Symbol, ...]
    assignments: tuple[tuple[sp.Symbol, sp.Expr], ...]
    guard_count: int
    guard: sp.Symbol | None
    outputs: tuple[tuple[str, sp.Expr], ...]
    next_state: tuple[tuple[str, sp.Expr], ...]
    guard_ok: sp.Basic | None = None
    init_args: tuple[sp.Symbol, ...] = ()
    init: tuple[tuple[str, sp.Expr], ...] = ()
    shift_args: tuple[sp.Symbol, ...] = ()
    shift: tuple[tuple[str, sp.Expr], ...] = ()
    conditions: tuple[tuple[sp.Symbol, sp.Basic], ...] = ()
    law: str = ""
    observer: str = ""
    flags: tuple[str, ...] = field(default=FLAG_OUTPUTS)

    def inlined(self) -> dict[str, sp.Expr]:
        """Every output and next state as one expression of the declared symbols."""
        env: dict[sp.Symbol, sp.Expr] = {}
        for sym, expr in self.assignments:
            env[sym] = expr.xreplace(env)
        out = {n: sp.sympify(e).xreplace(env) for n, e in self.outputs}
        out.update({f"next_{n}": sp.sympify(e).xreplace(env) for n, e in self.next_state})
        if self.guard is not None:
            out[self.guard.name] = env[self.guard]
        return out


class Program:
    """Builder of straight-line code: `let` binds a fresh symbol."""

    def __init__(self):
        self.assignments: list[tuple[sp.Symbol, sp.Expr]] = []

    def let(self, name: str, expr) -> sp.Symbol:
        sym = sp.Symbol(name, real=True)
        self.assignments.append((sym, sp.sympify(expr)))
        return sym

    def check_declared(self, declared) -> None:
        declared = set(declared)
        for sym, expr in self.assignments:
            unknown = expr.free_symbols - declared
            if unknown:
                raise AssertionError(f"{sym} depends on undeclared {sorted(map(str, unknown))}")
            declared.add(sym)


@by_design
def build_step(variant: Variant = DEFAULT) -> Step:
    """The sample step of `variant`'s update law (a key of LAWS) and observer
    variant (a key of OBSERVERS)."""
    law, observer = variant.law, variant.observer
    obs = _observer(observer)
    inputs, state, params = INPUTS, state_of(observer), params_of(observer)
    declared = {s.name: s for s in inputs + state + params}
    P = Program()
    # 0. The position read: a new fix carried forward over its age along the
    # motion of the period just ended (age v_prev (cos, sin) theta_hat_prev:
    # first order in the age, the error is age^2 v omega / 2), else the
    # prediction X_prev + Ts v_prev (cos, sin) theta_hat_prev. Arithmetic
    # rather than a branch, fix_valid in {0, 1} weighting the fix against the
    # prediction: every input then reaches the results, so the step's one
    # residue check covers them (hoist.finite_checks), and the step is 80 B
    # smaller on the M4F than with a branch. Written fix_valid X + (1 -
    # fix_valid) X_predicted, both are read to the bit (1 x = x, 0 x = 0 and
    # x + 0 = x for finite x): a held fix changes nothing, an on-time fix is
    # the measured position; a late fix's carry is one rounding more.
    # The weight of a fix against the prediction is fix_valid x fix_weight
    # (not in the paper: fix_weight 1 reads the fix as it is, to the bit; w
    # < 1 moves the read position w of the way from the prediction to the
    # fix, a constant-gain filter of the fixes, so that position noise
    # reaches (8), (23) and the increments w / (2 - w) as strongly in
    # variance; with a fix every sample it lags the position by O(Ts (1 -
    # w) / w), which vanishes with Ts).
    period_arc = P.let("period_arc", declared["Ts"] * declared["v_prev"])
    weight = P.let("fix_weight_applied", declared["fix_valid"] * declared["fix_weight"])
    # age >= 0: INPUT_DOMAIN, in the guard
    carry_arc = P.let("carry_arc", weight * declared["fix_age"] * declared["v_prev"])
    no_fix = P.let("no_fix", 1 - weight)
    read, predictions = [], []
    for n, trig in (("X", "cos_theta_hat_prev"), ("Y", "sin_theta_hat_prev")):
        heading = declared[trig]
        predicted = P.let(f"{n}_predicted", declared[f"{n}_prev"] + period_arc * heading)
        # its own statement: the sum is not reordered with the carry below
        weighted = P.let(f"{n}_weighted", weight * declared[n] + no_fix * predicted)
        read.append(P.let(f"{n}_read", weighted + carry_arc * heading))
        predictions.append(predicted)
    # 0b. The fix gate: a fix that would move the read position farther than
    # fix_gate from the prediction (an outlier, or the prediction's drift
    # over an outage; with fix_weight w, w times its distance) moves the read
    # position by fix_gate towards it, not all the way (a clipped innovation:
    # an outlier of any size moves every estimate as one just past the gate
    # would, and after an outage the read position catches up fix_gate per
    # fix, never locked out, the updates learning from the catch-up). 0: no
    # gate. Within the gate the read position is the one above, to the bit;
    # without a fix the innovation is 0.
    innovation = [P.let(f"{n}_innovation", x - xp)
                  for n, x, xp in zip("XY", read, predictions, strict=True)]
    innovation_sq = P.let("innovation_sq", innovation[0]**2 + innovation[1]**2)
    gated = sp.And(declared["fix_gate"] > 0, innovation_sq > declared["fix_gate"]**2)
    clip = P.let("fix_clip", sp.Piecewise(
        (declared["fix_gate"] / sp.sqrt(innovation_sq), gated), (1, True)))
    X_read, Y_read = (P.let(f"{n}_gated", sp.Piecewise((xp + clip * d, gated), (x, True)))
                      for n, x, xp, d in zip("XY", read, predictions, innovation, strict=True))
    # Everything below reads this position as X, Y.
    S = {**declared, "X": X_read, "Y": Y_read}
    # 1. Observer estimate (23) and its normalisation (30) without atan2.
    z3h, z4h = (P.let(n, z) for n, z in zip(("z3_hat", "z4_hat"), obs.estimate(S), strict=True))
    norm_sq = P.let("observer_norm_sq", z3h**2 + z4h**2)
    guard_count = len(P.assignments)
    inv_norm = P.let("inv_norm", 1 / sp.sqrt(norm_sq))
    c_hat = P.let("cos_theta_hat", z3h * inv_norm)
    s_hat = P.let("sin_theta_hat", z4h * inv_norm)

    # 2. (8) with the estimated heading; theta_r given as a unit vector.
    # e1, e2, sin e3, cos e3 are linear in (cos, sin) of the heading, so they
    # are formed from z_hat and scaled by 1/|z_hat| last (checked below):
    # the same values, with the sums computed while the square root runs.
    trig = {sp.cos(theta_t): z3h, sp.sin(theta_t): z4h,
            sp.cos(theta_r_t): S["cos_theta_ref"], sp.sin(theta_r_t): S["sin_theta_ref"],
            X_t: S["X"], Y_t: S["Y"], X_r_t: S["x_ref"], Y_r_t: S["y_ref"]}
    err = model.tracking_error_definition()
    exprs = {"e1": err[0], "e2": err[1],
             "sin_e3": sp.expand_trig(sp.sin(theta_r_t - theta_t)),
             "cos_e3": sp.expand_trig(sp.cos(theta_r_t - theta_t))}
    k = sp.Symbol("k", positive=True)
    scaled = {sp.cos(theta_t): k * sp.cos(theta_t), sp.sin(theta_t): k * sp.sin(theta_t)}
    for name, e in exprs.items():  # homogeneous of degree 1 in (cos, sin)
        assert sp.expand(e.xreplace(scaled) - k * e) == 0, name
    e1_k, e2_k, sin_e3, cos_e3 = (P.let(n, inv_norm * e.xreplace(trig)) for n, e in exprs.items())
    errs = {sp.sin(e3): sin_e3, sp.cos(e3): cos_e3, e1: e1_k, e2: e2_k,
            v_r: S["v_ref"], w_r: S["omega_ref"]}

    # 3. (10) and (15).
    plain = derive(paper_design())
    comp = derive(composite_design())
    v_cmd, w_cmd = (P.let(n, to_step(x.xreplace(errs), S))
                    for n, x in zip(("v_cmd", "omega_cmd"), plain.design.velocity_law, strict=True))
    wheels = [P.let(n, to_step(x, S)) for n, x in zip(
        ("omega_L_cmd", "omega_R_cmd"),
        model.wheel_speeds(v_cmd, w_cmd, S["a_hat_L"], S["a_hat_R"]), strict=True)]

    # 4. Wheel-speed limit: one factor for both wheels keeps the curvature.
    # Each limited value is wheel_limit * (x / peak), the quotient first:
    # |omega_k| <= peak, so the rounded quotient of a wheel is at most 1 in
    # magnitude and the limited wheel at most wheel_limit, bit for bit. (The
    # factor wheel_limit / peak first can round up, and where it is subnormal
    # the product exceeds the limit by up to 2x.)
    peak = P.let("wheel_peak", sp.Max(sp.Abs(wheels[0]), sp.Abs(wheels[1])))
    limited = sp.And(S["wheel_limit"] > 0, peak > S["wheel_limit"])
    limit_flag = P.let("limit_active", sp.Piecewise((1, limited), (0, True)))
    gain = P.let("wheel_gain", sp.Piecewise((S["wheel_limit"], limited), (1, True)))
    divisor = P.let("wheel_divisor", sp.Piecewise((peak, limited), (1, True)))

    def per_peak(name, x):
        return P.let(f"{name}_per_peak", x / divisor)

    v_app = P.let("v_applied", gain * per_peak("v", v_cmd))
    w_app = P.let("omega_applied", gain * per_peak("omega", w_cmd))
    wheels_app = [gain * per_peak(n, x) for n, x in zip(("omega_L", "omega_R"), wheels,
                                                        strict=True)]

    # 5. The update law in the applied (v, omega). The composite term pairs
    # the gyro error measured now with the command that produced it, which
    # was held over the previous period (v_prev, omega_prev).
    applied = {sp.sin(e3): sin_e3, e1: e1_k, e2: e2_k, v: v_app, w: w_app}
    gyro = obs.gyro(S)
    eps = P.let("prediction_error", gyro - S["omega_prev"])
    if law == "composite":
        # The speed error reads the position increment along the heading
        # estimate: the chord of the period's arc, which differs from v_prev
        # Ts by O((omega Ts)^2) when the estimates are exact. Only the
        # composite law reads it, and it is not an output: as one, it would
        # cost the step 10 instructions (make bench).
        step_along = (S["X"] - S["X_prev"]) * c_hat + (S["Y"] - S["Y_prev"]) * s_hat
        eps_v = P.let("speed_prediction_error", step_along / S["Ts"] - S["v_prev"])
    prev = {v: S["v_prev"], w: S["omega_prev"]}
    next_a, proj_flags = [], []
    for k, side in enumerate("LR"):
        a_hat = S[f"a_hat_{side}"]
        if law == "fixed":
            next_a.append(a_hat)
            continue
        if law == "paper_printed":
            rate = paper.update_law_20()[k].xreplace(applied)
        else:
            rate = plain.laws[k].xreplace(applied)
            if law == "composite":
                # Both weights share the wheel's rim speed of the previous
                # period, rho_k (2 v_prev -/+ b omega_prev) (their gcd):
                # written q (W/q eps + U/q eps_v), fewer operations.
                W, U = (sp.factor(comp.weights[e][k].xreplace(prev))
                        for e in (pred_err, pred_err_v))
                q = sp.factor(sp.gcd(sp.fraction(W)[0], sp.fraction(U)[0]))
                rate += sp.Mul(q, sp.factor(W / q) * eps + sp.factor(U / q) * eps_v,
                               evaluate=False)
        euler = P.let(f"a_hat_{side}_euler", a_hat + S["Ts"] * to_step(rate, S))
        next_a.append(P.let(f"a_hat_{side}_next", sp.Min(sp.Max(euler, S["a_min"]),
                                                          S["a_max"])))
        proj_flags.append(sp.Or(euler < S["a_min"], euler > S["a_max"]))
    proj_flag = (P.let("projection_active", sp.Piecewise((1, sp.Or(*proj_flags)), (0, True)))
                 if proj_flags else sp.Integer(0))

    # 6. The observer variant's update, fed v applied and omega applied or the gyro's.
    w_obs = P.let("omega_observer", sp.Piecewise(
        (gyro, sp.Eq(S["omega_source"], OMEGA_SOURCES["gyro"])), (w_app, True)))
    obs_next = obs.update(P, S, z3h, z4h, v_app, w_obs)

    outputs = {
        "omega_L": wheels_app[0], "omega_R": wheels_app[1], "v": v_app, "omega": w_app,
        "e1": e1_k, "e2": e2_k, "sin_e3": sin_e3, "cos_e3": cos_e3,
        "cos_theta_hat": c_hat, "sin_theta_hat": s_hat,
        "a_hat_L": S["a_hat_L"], "a_hat_R": S["a_hat_R"], "prediction_error": eps,
        "limit_active": limit_flag, "projection_active": proj_flag,
    }
    next_state = {"a_hat_L": next_a[0], "a_hat_R": next_a[1], **obs_next,
                  "X_prev": S["X"], "Y_prev": S["Y"], "v_prev": v_app, "omega_prev": w_app,
                  "cos_theta_hat_prev": c_hat, "sin_theta_hat_prev": s_hat}
    assert tuple(outputs) == OUTPUT_NAMES and tuple(next_state) == tuple(x.name for x in state)
    P.check_declared(inputs + state + params)

    # wmr_init: the estimates as given, the observer's state from the heading guess.
    A = {a.name: a for a in INIT_ARGS}
    # The first increment is zero: X_prev = X0 and v_prev = 0 (nothing is
    # predicted to move); the heading estimate before the first sample is the guess.
    init = {"a_hat_L": A["a_hat_L0"], "a_hat_R": A["a_hat_R0"], **obs.init(declared, A),
            "X_prev": A["X0"], "Y_prev": A["Y0"], "v_prev": sp.Integer(0),
            "omega_prev": sp.Integer(0), "cos_theta_hat_prev": sp.cos(A["heading_guess"]),
            "sin_theta_hat_prev": sp.sin(A["heading_guess"])}
    assert tuple(init) == tuple(x.name for x in state)
    shift = origin_shift(obs, declared)
    return Step("step", inputs, state, params, tuple(P.assignments), guard_count, norm_sq,
                tuple(outputs.items()), tuple(next_state.items()),
                guard_ok=sp.And(sp.GreaterThan(norm_sq, S["epsilon"] ** 2), INPUT_DOMAIN),
                init_args=INIT_ARGS,
                init=tuple(init.items()), shift_args=SHIFT_ARGS, shift=shift,
                conditions=param_conditions(observer), law=law,
                observer=observer)


def origin_shift(obs, S) -> tuple[tuple[str, sp.Expr], ...]:
    """The state in a local origin moved by (dX, dY): the observer's fields
    solved so that the heading estimate is the same after the shift as
    before it (positions X' = X - dX, Y' = Y - dY), and the last position
    moved; the rest of the state is unchanged by a shift."""
    dX, dY = SHIFT_ARGS
    before = obs.estimate(S)
    moved = [x for x in obs.state if any(e.has(x) for e in before)]
    new = {x: sp.Symbol(f"{x.name}_shifted", real=True) for x in moved}
    after = obs.estimate({**S, **{x.name: new[x] for x in moved},
                          "X": S["X"] - dX, "Y": S["Y"] - dY})
    (sol,) = sp.solve([a - b for a, b in zip(after, before, strict=True)], list(new.values()),
                      dict=True)
    out = tuple((x.name, sp.expand(sol[new[x]])) for x in moved)
    # X_prev, Y_prev hold the last measured position: they move with the
    # origin, so that the position increments are unchanged by a shift (the
    # predicted increment is v_prev and a heading: unchanged).
    out += (("X_prev", S["X_prev"] - dX), ("Y_prev", S["Y_prev"] - dY))
    for _, e in out:
        assert not e.has(S["X"], S["Y"]), "the shift must not depend on the measurement"
    return out


# -- the step's contract beyond its expressions -------------------------------
# The largest finite real of the C type (DBL_MAX or FLT_MAX): `b > 0` alone
# admits b = +inf, `b > 0 and b <= REAL_MAX` is exactly "positive and finite"
# (NaN fails both comparisons, -inf the first).
REAL_MAX = sp.Symbol("WMR_REAL_MAX", positive=True)


def range_bounds(name: str) -> tuple[sp.Symbol, sp.Symbol]:
    """The bounds WMR_<NAME>_MIN <= x < WMR_<NAME>_MAX of a parameter with a
    range derived from the real type (program.ranges.admissible gives their
    values per type)."""
    return tuple(sp.Symbol(f"WMR_{name.upper()}_{end}", positive=True) for end in ("MIN", "MAX"))

# Status of one step: >= 0 success (bit flags), < 0 error (state untouched).
# (-1 was "invalid parameters": wmr_configure now validates them once.)
STATUS = {
    "OK": 0,
    "FLAG_LIMITED": 1,       # the wheel-speed limit scaled the command
    "FLAG_PROJECTED": 2,     # an estimate was projected onto [a_min, a_max]
    "ERR_INPUT": -2,         # a non-finite input, or one outside INPUT_DOMAIN
    "ERR_STATE": -3,         # a non-finite state
    "ERR_OBSERVER": -4,      # |zhat| < epsilon: heading estimate undefined
    "ERR_OUTPUT": -5,        # a non-finite result (overflow)
}


@cache
def param_conditions(observer_name: str = "plain"):
    """Validity of each parameter, in params_of(observer) order: (symbol, condition).

    Every real parameter must be finite. The gain conditions are those the
    verifier derives (k1 > 0, k3/k2 > 0, k2 > 0, rho_k > 0 for V and V-dot;
    gamma, gamma_v >= 0 for the composite law; L > 0 for (27)); the rest are physical.
    A parameter with a range derived from the real type (program.ranges.admissible:
    epsilon) must lie in it instead. wmr_configure returns the 1-based index of
    the first invalid parameter (its condition fails, or 1/x is not finite for
    one the constants divide by), else of the first parameter of the first
    derived constant that is not finite, 0 if none."""
    obs = _observer(observer_name)
    S = {s.name: s for s in params_of(observer_name)}
    conditions = (
        (S["b"], S["b"] > 0), (S["r"], S["r"] > 0),
        (S["k1"], S["k1"] > 0), (S["k2"], S["k2"] > 0), (S["k3"], S["k3"] > 0),
        (S["rho_L"], S["rho_L"] > 0), (S["rho_R"], S["rho_R"] > 0),
        (S["gamma"], S["gamma"] >= 0), (S["gamma_v"], S["gamma_v"] >= 0), (S["L"], S["L"] > 0),
        (S["a_min"], S["a_min"] > 0), (S["a_max"], S["a_max"] >= S["a_min"]),
        (S["wheel_limit"], S["wheel_limit"] >= 0), (S["Ts"], S["Ts"] > 0),
        (S["epsilon"], S["epsilon"] > 0), (S["fix_gate"], S["fix_gate"] >= 0),
        (S["fix_weight"], sp.And(S["fix_weight"] > 0, S["fix_weight"] <= 1)),
        *obs.param_conditions(S),
        (S["omega_source"], sp.And(S["omega_source"] >= 0,
                                   S["omega_source"] <= max(OMEGA_SOURCES.values()))),
    )
    assert tuple(s for s, _ in conditions) == params_of(observer_name)
    ranged = {t: admissible(t) for t in REAL_TYPES}

    def bounded(sym, cond):
        if sym.is_integer:
            return cond
        if sym.name not in ranged["double"]:
            return sp.And(cond, sym <= REAL_MAX)
        # the derived range replaces the condition, which it implies
        assert all(cond.subs(sym, tb[sym.name].low) is sp.true for tb in ranged.values())
        low, high = range_bounds(sym.name)
        return sp.And(sym >= low, sym < high)

    return tuple((sym, bounded(sym, cond)) for sym, cond in conditions)
