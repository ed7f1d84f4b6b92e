"""Gains against the design's derived conditions: the sign conditions of
the Lyapunov derivative (derived by SymPy from the selected law, evaluated
exactly at the gains' binary values) and the observer's sample-period bound
(observer.euler_bound). `generate`, `simulate`, `sweep` and `tune` refuse
gains that fail them; `verify` reports them as claims. `generate` also
refuses a design whose sampled loop is not Schur stable at its converged
motions (`require_sampled_stability`)."""

import sympy as sp

from wmrslip.config.base import ConfigError
from wmrslip.config.gains import GAINS_SECTIONS, Gains
from wmrslip.design import bias_observer, observer
from wmrslip.design.control import Derivation, composite_design, derive, paper_design
from wmrslip.design.symbols import GAIN_SYMBOLS, L, v, w
from wmrslip.program import sampled

_KEY = {name: f"[{sec}] {name}" for sec, keys in GAINS_SECTIONS.items() for name in keys}


def selected_derivation(gains: Gains) -> Derivation:
    return derive(composite_design() if gains.law == "composite" else paper_design())


def check_gains(gains: Gains) -> list[str]:
    """Each derived sign condition evaluated at the gains; returns one message
    per violated condition, naming the key(s). a_k stay symbolic (positive)."""
    errors = []
    der = selected_derivation(gains)
    conds = list(der.conditions())
    conds.append(("observer: L v_min > 0 for (27)-(29)", L * sp.Symbol("v_min", positive=True)))
    if gains.variant == "bias":
        conds.append(("bias observer: V_o weight of btilde^2", 1 / (2 * bias_observer.rho_b)))
    # Exact binary value of each float (nsimplify would round 1e-40 to 0).
    values = {s: sp.Rational(getattr(gains, n)) for n, s in GAIN_SYMBOLS.items()}
    # (label, expression, strict): > 0, or >= 0 for a prediction error's weight
    checks = [(lab, c, True) for lab, c in conds]
    checks += [(lab, c, False) for lab, c in der.weight_conditions()]
    for label, cond, positive in checks:
        free = sorted(str(s) for s in sp.sympify(cond).free_symbols if str(s) in GAIN_SYMBOLS)
        val = sp.sympify(cond).subs(values)
        if (val.is_positive if positive else val.is_nonnegative) is not True:
            keys = ", ".join(f"{_KEY[k]} = {getattr(gains, k)}" for k in free)
            errors.append(f"{keys}: violates {sp.factor(cond)} {'>' if positive else '>='} 0 "
                          f"({label})")
    return errors


def sample_period_bound(gains: Gains) -> float:
    """The largest Ts for which the observer's Euler map contracts over the
    speed box v in [v_min, v_max], |omega| <= omega_max (observer.euler_bound)."""
    _, _, _, bound = observer.euler_contraction_bound()
    vals = {L: gains.L, w: gains.omega_max}
    return min(float(bound.subs({**vals, v: gains.v_min})),
               float(bound.subs({**vals, v: gains.v_max})))


def require_valid_gains(gains: Gains, source: str, sample_period: bool = True) -> Gains:
    """`gains` if they satisfy the derived sign conditions and (unless
    `sample_period` is False) the observer's sample-period bound, else a
    ConfigError naming the first offending key (for generate, simulate, tune)."""
    errors = check_gains(gains)
    if errors:
        raise ConfigError(f"{source}: {errors[0]}")
    if sample_period:
        bound = sample_period_bound(gains)
        if not gains.Ts < bound:
            raise ConfigError(f"{source}: [sampling] Ts = {gains.Ts} is not below the "
                              f"observer's Euler contraction bound {bound:.6g} s")
    return gains




# The update laws whose stability is the paper's claim (Theorem 2).
PAPER_LAWS = ("derived", "paper_printed")


def sampled_failure(gains: Gains, period_only: bool = False,
                    paper_exempt: bool = True) -> str | None:
    """Why the sampled loop of `gains` is refused (None: it is not), from
    program.sampled.analysis (cached on disk): a reference of the envelope
    at whose converged motion the certified spectral radius is not below 1.
    `period_only` (and for the paper's laws, unless not `paper_exempt`):
    only where the period is the cause, T_s at or above a positive critical
    period Ts* (a loop stable at shorter periods); not a converged motion
    unstable at every period (Ts* = 0: the continuous loop itself, for the
    paper's laws Theorem 2's erratum)."""
    a = sampled.analysis(gains)
    bad = [r for r in a["points"] if r["feasible"] and not r.get("stable")]
    if period_only or (paper_exempt and gains.law in PAPER_LAWS):
        bad = [r for r in bad if r.get("ts_critical") and 0 < r["ts_critical"] <= gains.Ts]
    if not bad:
        return None
    r = bad[0]
    radius = ("no isolated converged motion" if r.get("radius") is None
              else f"spectral radius {r['radius']:.8f}"
              + ("" if r.get("radius_upper") is not None else " (not certified)"))
    ts = r.get("ts_critical")
    ts_text = ("" if ts is None else "; unstable at every period" if ts == 0
               else f"; the radius reaches 1 at Ts* = {ts:.4g} s")
    return (f"the sampled loop is not Schur stable at the converged motion of the {r['kind']} "
            f"v_r = {r['v_r']:g} m/s, omega_r = {r['omega_r']:.4g} rad/s: {radius}{ts_text} "
            f"({r['why'] or 'wmrslip verify: sampled.schur_stable'})")


def require_sampled_stability(gains: Gains, source: str) -> Gains:
    """`gains`, or a ConfigError naming why the sampled loop is refused
    (for generate, as the observer's period bound): any converged motion
    whose certified radius is not below 1, except, for the paper's own
    laws, a loop unstable at every period (Theorem 2's erratum: the paper's
    design is generated as the paper states it, with a warning)."""
    why = sampled_failure(gains)
    if why is not None:
        raise ConfigError(f"{source}: [sampling] Ts = {gains.Ts}: {why}")
    return gains
