"""Gains for a sensor suite: the design whose predicted steady-state spread
(`program.noise`) under the sensors' white noise is smallest against the
goal's figures, its slowest mode fast enough to follow a slip switch.

The predicted spread is that of the linearised sampled loop as it runs
(fixes at their own rate and late, the prediction between them), at the
converged motion of each scenario's reference (a line or a circle) at the
analysis slip `sampled.slip` (strictly inside the projection's box). The
cost of a design is, at its worst scenario, the sum of squares of each
figure over its target (TARGETS: the wheel-speed std, the slip estimates'
std relative to the slip, the position error's std); the constraint is the
slowest time constant of the period map, tau = -N Ts / ln(radius) <=
tau_max (a slip switch decays as exp(-t / tau): re-entering a 2 % band
after a jump of 1 in a takes about 4 tau). Optuna searches the gains'
logarithms over SEARCH, TPE over the whole box and then CMA-ES about the
best design found, starting from the given gains (so the result is never
worse than them, if they keep tau); rho_L = rho_R. `search` names the
gains searched (default all of SEARCH); the others keep the start's
values. The design returned is the best that also passes the derived sign
conditions and the discrete-time bounds on Ts, as `wmrslip tune` checks a
candidate (`tune.rejection`)."""

import math
from dataclasses import dataclass

from wmrslip.config.base import ConfigError
from wmrslip.config.gains import Gains
from wmrslip.config.scenario import Scenario
from wmrslip.harness.spread import sensor_spec
from wmrslip.harness.tune import rejection
from wmrslip.program import noise, sampled

# The goal's GNSS figures: wheel-speed std (rad/s), slip-estimate std / a,
# position error std (m).
TARGETS = {"wheel_std": 0.5, "slip_rel_std": 0.005, "position_std": 0.02}
# Log-uniform search ranges of each gain ("rho": rho_L = rho_R).
SEARCH = {"k1": (0.3, 50.0), "k2": (0.5, 500.0), "k3": (0.3, 50.0), "L": (0.05, 10.0),
          "rho": (0.1, 100.0), "gamma": (1e-3, 1.0), "gamma_v": (1e-3, 10.0),
          "rho_b": (1e-3, 10.0), "fix_weight": (0.05, 1.0)}
INFEASIBLE = 1e12   # the cost of a design refused or with no stable motion
PENALTY = 1e3       # the cost of each tau_max of slowness beyond tau_max


@dataclass(frozen=True)
class Design:
    gains: Gains
    cost: float
    figures: list[dict]   # per scenario: tau_s and TARGETS' figures
    trials: int
    start_cost: float


def figures(gains: Gains, scenarios: list[Scenario]) -> list[dict] | None:
    """Per scenario the predicted figures of `gains` (None where the loop has
    no stable periodic motion there)."""
    out = []
    for sc in scenarios:
        ref = sc.reference
        try:
            s = noise.spread(gains, ref["v_r"], ref["omega_r"], sensor_spec(sc))
        except (sampled.NoEquilibrium, ValueError, ZeroDivisionError, OverflowError,
                ArithmeticError):
            return None
        a_L, a_R = sampled.slip(gains)
        out.append({"scenario": sc.name, "tau_s": -s.period * gains.Ts / math.log(s.radius),
                    "wheel_std": max(s.std["omega_L"], s.std["omega_R"]),
                    "slip_rel_std": max(s.std["a_hat_L"] / a_L, s.std["a_hat_R"] / a_R),
                    "position_std": math.hypot(s.std["along_track"], s.std["cross_track"]),
                    "heading_estimate_std": s.std["heading_estimate"]})
    return out


def cost(figs: list[dict]) -> float:
    return max(sum((f[k] / t) ** 2 for k, t in TARGETS.items()) for f in figs)


def _changes(params: dict) -> dict:
    ch = {k: v for k, v in params.items() if k != "rho"}
    if "rho" in params:
        ch["rho_L"] = ch["rho_R"] = params["rho"]
    return ch


def design(start: Gains, scenarios: list[Scenario], trials: int, tau_max: float,
           seed: int = 0, search: tuple[str, ...] | None = None) -> Design:
    """The design of least `cost` with tau <= tau_max at every scenario,
    over `trials` Optuna trials from `start`, searching the gains named in
    `search` (keys of SEARCH; None: all)."""
    import optuna

    if start.variant != "bias" or start.law != "composite":
        raise ConfigError("design-gains designs the composite law with the bias observer "
                          f"(the gains name law {start.law!r}, observer {start.variant!r})")
    unknown = sorted(set(search or ()) - set(SEARCH))
    if unknown or search == ():
        raise ConfigError(f"--search: {', '.join(unknown) or 'nothing'}: expected some of "
                          f"{', '.join(SEARCH)}")
    box = {k: r for k, r in SEARCH.items() if search is None or k in search}
    for sc in scenarios:
        sensor_spec(sc)   # refuses what the prediction leaves out, before any work
    start_figs = figures(start, scenarios)

    def objective(trial):
        params = {k: trial.suggest_float(k, lo, hi, log=True) for k, (lo, hi) in box.items()}
        try:
            figs = figures(start.replace(**_changes(params)), scenarios)
        except ConfigError:
            figs = None
        if figs is None:
            trial.set_user_attr("tau_excess", math.inf)
            return INFEASIBLE
        excess = max(f["tau_s"] for f in figs) - tau_max
        trial.set_user_attr("tau_excess", excess)
        trial.set_user_attr("figures", figs)
        # a penalty rather than a constraint (CMA-ES takes none)
        return cost(figs) + PENALTY * max(excess, 0.0) / tau_max

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    first = {k: min(max(getattr(start, "rho_L" if k == "rho" else k), lo), hi)
             for k, (lo, hi) in box.items()}
    # Global, then local: TPE over the whole box for half the trials (from
    # the start gains), then CMA-ES in the gains' logarithms from the best
    # design so far (half an e-fold wide).
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=seed, multivariate=True))
    study.enqueue_trial(first)
    study.optimize(objective, n_trials=max(1, trials // 2))
    if trials > 1:
        study.sampler = optuna.samplers.CmaEsSampler(
            x0=study.best_trial.params, sigma0=0.5, seed=seed, warn_independent_sampling=False)
        study.optimize(objective, n_trials=trials - max(1, trials // 2))
    # The best design that keeps tau and passes the derived sign conditions
    # and the discrete-time bounds on Ts, as `wmrslip tune` checks them
    # (checked here in order of cost: they take longer than a prediction).
    fast = sorted((t for t in study.trials if t.value is not None
                   and t.user_attrs["tau_excess"] <= 0), key=lambda t: t.value)
    for t in fast:
        gains = start.replace(**_changes(t.params))
        if rejection(gains) is None:
            return Design(gains, t.value, t.user_attrs["figures"], trials,
                          cost(start_figs) if start_figs else math.inf)
    raise ConfigError(f"no design in {trials} trials has tau <= {tau_max:g} s at every "
                      "scenario and passes the gains' conditions; raise --tau-max or --trials")


__all__ = ["SEARCH", "TARGETS", "Design", "cost", "design", "figures"]
