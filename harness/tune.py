"""`wmrslip tune SPEC.toml` on Optuna: gains tuned over sweep distributions.

Each trial draws gains (log-uniform in the spec's ranges) with Optuna's TPE
or CMA-ES sampler (one objective) or NSGA-II (several: a Pareto front), runs
the spec's sweeps with those gains on the batch engine, and returns the
objectives (shares converged, percentiles of settling time, RMS ||e||,
estimate re-entry, peak wheel speed). A candidate that violates the derived
sign conditions or the observer's sample-period bound is a pruned trial,
not a crash. The study lives in Optuna's storage: a SQLite file by default,
so an interrupted study resumes where it stopped and several processes or
machines can work on one study (`--storage URL`).
"""

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator
from wmrslip.design.config import WHEEL_MAX, Gains, load_gains
from wmrslip.design.step import LAWS, OBSERVERS, OMEGA_SOURCES
from wmrslip.design.validation import (
    ConfigError,
    Count,
    Number,
    Pair,
    StrictModel,
    Text,
    load_model,
    read_toml,
)

from . import sweep
from .scenario import load_scenario
from .sweep_spec import SweepSpec, load_sweep_spec

# The gains a candidate can change. Not: Ts, wheel_limit, law, omega_source
# (run settings), the observer variant (a design choice the spec fixes), the
# geometry b, r (measured, not tuned), the bounds a_min, a_max, the speed
# box, epsilon and the envelope (declarations, not gains). rho_b acts only
# in the bias-estimating observer (issue 11).
TUNABLE = ("k1", "k2", "k3", "rho_L", "rho_R", "gamma", "gamma_v", "L", "rho_b")
SHARE_METRICS = tuple(f"share_{c}" for c in sweep.CLASSES)
STAT_METRICS = tuple(f"{k}.{q}" for k in sweep.PERCENTILE_KEYS for q in ("p50", "p95", "max"))
# reentry_never: switches after which an estimate never re-entered the 2 % band
METRICS = SHARE_METRICS + STAT_METRICS + ("reentry_never",)
MAX_TRIALS = 100_000  # limits (README "Limits")
MAX_TUNE_RUNS = 100_000  # runs per sweep and trial


def _range(name: str):
    return Field(default=None, description=f"[low, high] of {name}, 0 < low < high, "
                 "sampled log-uniformly")


class Parameters(StrictModel):
    """The gains to tune, each as [low, high]."""

    k1: Pair("[low, high] of k1") | None = _range("k1")
    k2: Pair("[low, high] of k2") | None = _range("k2")
    k3: Pair("[low, high] of k3") | None = _range("k3")
    rho_L: Pair("[low, high] of rho_L") | None = _range("rho_L")
    rho_R: Pair("[low, high] of rho_R") | None = _range("rho_R")
    gamma: Pair("[low, high] of gamma") | None = _range("gamma")
    gamma_v: Pair("[low, high] of gamma_v") | None = _range("gamma_v")
    L: Pair("[low, high] of L") | None = _range("L")
    rho_b: Pair("[low, high] of rho_b") | None = _range("rho_b")

    @model_validator(mode="before")
    @classmethod
    def _tunable(cls, data):
        from wmrslip.design.config import GAINS_SECTIONS

        if isinstance(data, dict):
            gains = {k for keys in GAINS_SECTIONS.values() for k in keys}
            for key in data:
                if key in gains and key not in TUNABLE:
                    raise ValueError(f"{key}: not tunable (tunable: {', '.join(TUNABLE)}); "
                                     "Ts, wheel_limit, law and omega_source are run settings")
        return data

    @model_validator(mode="after")
    def _ranges(self):
        given = self.ranges()
        if not given:
            raise ValueError("no gain to tune: give at least one gain = [low, high]")
        for k, (lo, hi) in given.items():
            if not 0 < lo < hi:
                raise ValueError(f"{k}: expected 0 < low < high, got [{lo}, {hi}]")
        return self

    def ranges(self) -> dict[str, tuple[float, float]]:
        return {k: (float(v[0]), float(v[1])) for k in TUNABLE
                if (v := getattr(self, k)) is not None}


class Objective(StrictModel):
    sweep: Text("the [sweeps] entry the metric is measured on", max_length=64)
    metric: Literal[METRICS]  # type: ignore[valid-type]
    direction: Literal["minimize", "maximize"]


class Constraint(StrictModel):
    """A metric bound every kept candidate must meet (Optuna's constraints:
    infeasible trials rank behind feasible ones)."""
    sweep: Text("the [sweeps] entry the metric is measured on", max_length=64)
    metric: Literal[METRICS]  # type: ignore[valid-type]
    at_most: Number("upper bound of the metric", ge=-1e12, le=1e12) | None = None
    at_least: Number("lower bound of the metric", ge=-1e12, le=1e12) | None = None

    @model_validator(mode="after")
    def _one(self):
        if (self.at_most is None) == (self.at_least is None):
            raise ValueError("give exactly one of at_most, at_least")
        return self

    def violation(self, value: float) -> float:
        """<= 0 where the bound holds (Optuna's convention)."""
        return value - self.at_most if self.at_most is not None else self.at_least - value


class TuneSpecFile(StrictModel):
    """A tuning spec: gains to tune, sweeps to evaluate them on, objectives."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$",
                               description="study name (letters, digits, _ . -)")]
    description: Text("one line about the spec", max_length=2000) = ""
    gains: Text("the gains file the candidates change, relative to the spec")
    law: Literal[tuple(LAWS)] = "composite"  # type: ignore[valid-type]
    omega_source: Literal[tuple(OMEGA_SOURCES)] = "gyro"  # type: ignore[valid-type]
    observer: Literal[tuple(OBSERVERS)] = Field(  # type: ignore[valid-type]
        default="plain", description="heading-observer variant the candidates run and the "
        "tuned gains file names ([observer] variant)")
    wheel_limit: Number("wheel-speed limit written into the tuned gains (rad/s, 0: none)",
                        ge=0, le=WHEEL_MAX) | None = None
    sweeps: Annotated[dict[str, Text("a sweep spec file, relative to the spec")],
                      Field(min_length=1, max_length=8, description="name = sweep spec file")]
    runs: Annotated[dict[str, Count("runs per trial", ge=1, le=MAX_TUNE_RUNS)], Field(
        description="sweep name = runs per trial (default: the sweep's own)")] = {}
    trials: Count("finished trials the study is run to", ge=1, le=MAX_TRIALS) = 100
    seed: Count("sampler seed", ge=0, lt=2**32) = 0
    sampler: Literal["tpe", "cmaes", "nsga2"] | None = None
    enqueue: Annotated[list[Text("a gains file, relative to the spec")], Field(
        max_length=16, description="gains files whose tuned values are the study's first "
        "trials (a warm start: the current design is a candidate)")] = []
    parameters: Parameters
    objectives: Annotated[list[Objective], Field(min_length=1, max_length=4)]
    constraints: Annotated[list[Constraint], Field(max_length=16)] = []

    @model_validator(mode="after")
    def _consistent(self):
        for key in self.runs:
            if key not in self.sweeps:
                raise ValueError(f"runs.{key}: not one of the [sweeps] ({', '.join(self.sweeps)})")
        for kind in ("objectives", "constraints"):
            for i, o in enumerate(getattr(self, kind)):
                if o.sweep not in self.sweeps:
                    raise ValueError(f"{kind}[{i}].sweep: '{o.sweep}' is not one of the "
                                     f"[sweeps] ({', '.join(self.sweeps)})")
        if self.parameters.rho_b is not None and self.observer != "bias":
            raise ValueError(f"parameters.rho_b: acts only in observer = \"bias\" "
                             f"(this spec's observer is \"{self.observer}\")")
        if self.parameters.gamma_v is not None and self.law != "composite":
            raise ValueError(f"parameters.gamma_v: acts only in law = \"composite\" "
                             f"(this spec's law is \"{self.law}\")")
        if self.sampler == "cmaes" and len(self.objectives) > 1:
            raise ValueError("sampler: cmaes takes one objective (nsga2: several)")
        if self.sampler == "nsga2" and len(self.objectives) == 1:
            raise ValueError("sampler: nsga2 needs several objectives (tpe, cmaes: one)")
        return self


@dataclass(frozen=True)
class Tuning:
    spec: TuneSpecFile
    source: str
    base_dir: Path
    gains: Gains                       # the starting gains, law etc. set
    sweeps: dict[str, tuple[SweepSpec, Path]]

    def overrides(self, values: dict[str, float]) -> dict:
        """What a candidate changes in every scenario's gains: its values and
        the spec's observer variant."""
        return {**values, "variant": self.spec.observer}


def load_spec(path: str | Path) -> Tuning:
    """The spec, its gains and its sweeps (each loaded and checked)."""
    path = Path(path)
    spec = load_model(TuneSpecFile, read_toml(path), path.name)
    gains = load_gains(path.parent / spec.gains).replace(**run_settings(spec),
                                                         variant=spec.observer)
    sweeps = {}
    for key, file in spec.sweeps.items():
        s, base = load_sweep_spec(path.parent / file)
        # The spec's run settings win over the sweep's: candidates are scored
        # as the gains file they become will run.
        update = {"laws": [spec.law], "omega_sources": [spec.omega_source],
                  "observers": [spec.observer]}
        if spec.wheel_limit is not None:
            update["run"] = type(s.run).model_validate(
                {**s.run.model_dump(), "wheel_limit": spec.wheel_limit})
        if key in spec.runs:
            update["runs"] = spec.runs[key]
        s = s.model_copy(update=update)
        sweep.check_spec(s, base, f"{path.name}: sweeps.{key} ({file})")  # before any work
        sweeps[key] = (s, base)
    for i, file in enumerate(spec.enqueue):  # each loads, inside the ranges
        start = load_gains(path.parent / file)
        for k, (lo, hi) in spec.parameters.ranges().items():
            if not lo <= getattr(start, k) <= hi:
                raise ConfigError(f"{path.name}: enqueue[{i}]: {file}: {k} = "
                                  f"{getattr(start, k)} is outside parameters.{k} = "
                                  f"[{lo:g}, {hi:g}]")
    return Tuning(spec, path.name, path.parent, gains, sweeps)


def rejection(gains: Gains) -> str | None:
    """Why a candidate is refused (None: accepted): the derived sign
    conditions, then the discrete-time bounds on Ts (the observer's Euler
    contraction, the bias observer's when it is the variant tuned, the
    composite term's contraction at the wheel limit)."""
    from wmrslip.design.verify import check_gains, gains_claims

    errors = check_gains(gains)
    if errors:
        return errors[0]
    required = {"gains.sample_period", "gains.adaptation_sample_period"}
    if gains.variant == "bias":
        required.add("bias.gains.sample_period")
    for c in gains_claims(gains, "candidate"):
        if c.id in required and not c.holds:
            return f"{c.id}: {c.residual}"
    return None


def metric_value(combo: dict, metric: str) -> float:
    """One objective from a sweep's summary; a statistic that does not exist
    (no run settled, no switch) is +inf (the worst for a minimised metric)."""
    if metric in SHARE_METRICS or metric == "reentry_never":
        return float(combo[metric])
    key, q = metric.split(".")
    v = combo["percentiles"][key][q]
    return math.inf if v is None else float(v)


def evaluate(t: Tuning, values: dict[str, float], where) -> dict:
    """The sweeps of the spec with `values` applied: {sweep: summary combo}."""
    out = {}
    for key, (s, base) in t.sweeps.items():
        jobs = sweep.jobs_for(s, base, gains=values)  # (the sweep's observers: the spec's)
        results, _ = sweep.execute(jobs, progress=False, where=where)
        (combo,) = sweep.summarise(s, jobs, results)
        out[key] = {k: v for k, v in combo.items() if k not in ("_records", "worst")}
    return out


INFEASIBLE = 1e12  # a constraint value standing for "unbounded" (no re-entry at all)


def _sampler(t: Tuning):
    import optuna

    kind = t.spec.sampler or ("tpe" if len(t.spec.objectives) == 1 else "nsga2")
    # (the constraints reach the samplers through Trial.set_constraint)
    if kind == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=t.spec.seed)
    if kind == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=t.spec.seed)
    return optuna.samplers.TPESampler(seed=t.spec.seed, multivariate=True)


def feasible(t: Tuning, trial) -> bool:
    return all(c <= 0 for c in trial.user_attrs.get("constraints", [])) if t.spec.constraints \
        else True


def open_study(t: Tuning, storage: str):
    import optuna

    directions = [o.direction for o in t.spec.objectives]
    return optuna.create_study(study_name=t.spec.name, storage=storage,
                               sampler=_sampler(t), directions=directions, load_if_exists=True)


def finished(study) -> int:
    import optuna

    done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    return sum(tr.state in done for tr in study.get_trials(deepcopy=False))


def objective_fn(t: Tuning, where):
    import optuna

    def objective(trial):
        values = {g: trial.suggest_float(g, lo, hi, log=True)
                  for g, (lo, hi) in t.spec.parameters.ranges().items()}
        try:
            gains = t.gains.replace(**values)
        except ConfigError as exc:
            trial.set_user_attr("rejected", str(exc))
            raise optuna.TrialPruned(str(exc)) from None
        why = rejection(gains)
        if why is not None:
            trial.set_user_attr("rejected", why)
            raise optuna.TrialPruned(why)
        summary = evaluate(t, values, where)
        trial.set_user_attr("summary", summary)
        cons = [min(c.violation(metric_value(summary[c.sweep], c.metric)), INFEASIBLE)
                for c in t.spec.constraints]
        trial.set_user_attr("constraints", cons)
        for i, value in enumerate(cons):
            trial.set_constraint(f"c{i}", value)
        vals = [metric_value(summary[o.sweep], o.metric) for o in t.spec.objectives]
        return vals[0] if len(vals) == 1 else tuple(vals)

    return objective


def best_trials(t: Tuning, study) -> list:
    """The best trial (one objective) or the Pareto front, in trial order."""
    import optuna

    complete = [tr for tr in study.get_trials(deepcopy=False)
                if tr.state == optuna.trial.TrialState.COMPLETE]
    pool = [tr for tr in complete if feasible(t, tr)] or complete
    if not pool:
        return []
    sign = [1 if o.direction == "minimize" else -1 for o in t.spec.objectives]

    def dominates(a, b):
        x = [s * v for s, v in zip(sign, a.values, strict=True)]
        y = [s * v for s, v in zip(sign, b.values, strict=True)]
        return all(p <= q for p, q in zip(x, y, strict=True)) and x != y

    # the non-dominated trials among the feasible ones (all, if none is)
    front = [a for a in pool if not any(dominates(b, a) for b in pool)]
    return sorted(front, key=lambda tr: tr.number)


def chosen(t: Tuning, front: list):
    """The trial whose gains are written: the best, or on a Pareto front
    the best in the first objective (ties: the next objectives)."""
    sign = [1 if o.direction == "minimize" else -1 for o in t.spec.objectives]
    return min(front, key=lambda tr: (tuple(s * v for s, v in zip(sign, tr.values,
                                                                  strict=True)), tr.number))


def tune(t: Tuning, storage: str, where, progress: bool = True, trials: int | None = None):
    """Run the study until it has `trials` (default: the spec's) finished
    trials; returns the study. Ctrl-C stops it with every finished trial kept."""
    import optuna
    from tqdm import tqdm

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = open_study(t, storage)
    if t.spec.enqueue and not study.get_trials(deepcopy=False):  # a new study only
        for file in t.spec.enqueue:
            start = load_gains(t.base_dir / file)
            study.enqueue_trial({k: getattr(start, k) for k in t.spec.parameters.ranges()})
    total = trials or t.spec.trials
    remaining = max(0, total - finished(study))
    bar = tqdm(total=remaining, unit="trial", desc=f"tune {t.spec.name}",
               disable=not progress or None)

    def callback(study, trial):
        bar.update(1)
        if trial.number % 10:
            return
        front = best_trials(t, study)
        if front:
            best = chosen(t, front)
            bar.set_postfix_str("best " + ", ".join(f"{o.metric} {v:.4g}" for o, v in zip(
                t.spec.objectives, best.values, strict=True)))

    try:
        if remaining:
            # other processes on the same study count too: stop at `total`
            stop = optuna.study.MaxTrialsCallback(total, states=(
                optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED))
            study.optimize(objective_fn(t, where), n_trials=remaining,
                           callbacks=[stop, callback], catch=())
    finally:
        bar.close()
    return study


def tuned_gains(t: Tuning, trial) -> Gains:
    return t.gains.replace(**trial.params)


def trial_row(t: Tuning, tr) -> dict:
    return {"number": tr.number, "values": list(tr.values), "params": dict(tr.params),
            "summary": tr.user_attrs.get("summary")}


def document(t: Tuning, study) -> dict:
    import optuna

    states = [tr.state for tr in study.get_trials(deepcopy=False)]
    front = best_trials(t, study)
    doc = {"name": t.spec.name, "study": study.study_name,
           "objectives": [o.model_dump() for o in t.spec.objectives],
           "trials": {s.name.lower(): states.count(s) for s in (
               optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED,
               optuna.trial.TrialState.FAIL)},
           "start": {g: getattr(t.gains, g) for g in t.spec.parameters.ranges()},
           "best": trial_row(t, chosen(t, front)) if front else None,
           "pareto": [trial_row(t, tr) for tr in front] if len(t.spec.objectives) > 1 else []}
    return doc


def pareto_figure(t: Tuning, study, path: Path) -> Path | None:
    """Every completed trial and the Pareto front, one panel per pair of
    objectives; trials that break a constraint are marked apart, so a
    trade-off against the constraints shows too. A value that does not
    exist (inf: e.g. no settling in the window) is left out of its panel."""
    if len(t.spec.objectives) < 2:
        return None
    from itertools import combinations

    import optuna

    from .plots import _save, plt

    done = [tr for tr in study.get_trials(deepcopy=False)
            if tr.state == optuna.trial.TrialState.COMPLETE]
    front = {tr.number for tr in best_trials(t, study)}
    pairs = list(combinations(range(len(t.spec.objectives)), 2))
    cols = min(3, len(pairs))
    rows = -(-len(pairs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.3 * rows), squeeze=False)
    clip = lambda v: v if math.isfinite(v) else math.nan  # noqa: E731
    groups = (("constraint broken", [tr for tr in done if not feasible(t, tr)],
               dict(marker="x", color="0.6")),
              ("feasible", [tr for tr in done if feasible(t, tr) and tr.number not in front],
               dict(marker="o", color="C0")),
              ("Pareto front", [tr for tr in done if tr.number in front],
               dict(marker="o", color="C3")))
    for ax, (i, j) in zip(axes.ravel(), pairs, strict=False):  # spare panels stay empty
        for label, trs, style in groups:
            ax.scatter([clip(tr.values[i]) for tr in trs], [clip(tr.values[j]) for tr in trs],
                       s=12, label=f"{label} ({len(trs)})", **style)
        oi, oj = t.spec.objectives[i], t.spec.objectives[j]
        ax.set(xlabel=f"{oi.sweep}: {oi.metric} ({oi.direction})",
               ylabel=f"{oj.sweep}: {oj.metric} ({oj.direction})")
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(pairs):]:
        ax.axis("off")
    axes.ravel()[0].legend(fontsize=7)
    return _save(fig, path, f"tune {t.spec.name}: {len(done)} trials")


PAPER_SCENARIOS = ("paper_line", "paper_circle", "paper_s_curve")
SCEN = Path(__file__).resolve().parent.parent / "scenarios"


def scenario_table(t: Tuning, gains_by_label: dict[str, Gains]) -> list[dict]:
    """The paper's scenarios with the spec's law, omega source and wheel
    limit, for each set of gains: t_s, RMS, slowest re-entry, peak wheel."""
    from .sim import run_c

    rows = []
    for name in PAPER_SCENARIOS:
        sc = load_scenario_for(t, name)
        for label, g in gains_by_label.items():
            values = {k: getattr(g, k) for k in t.spec.parameters.ranges()}
            res = run_c(sc.with_gains(**t.overrides(values)), trace=False)
            m = res.metrics
            delays = [s["estimate_reentry_delay"] for s in m.get("switches", [])[1:]]
            rows.append({"scenario": name, "gains": label, "completed": res.completed,
                         "settling_time": m.get("settling_time"),
                         "rms_over_run": m.get("rms_over_run"),
                         "reentry_max": (None if not delays or None in delays else max(delays)),
                         "reentry_never": sum(d is None for d in delays),
                         "wheel_peak": m["wheel"]["peak"] if "wheel" in m else None})
    return rows


def run_settings(spec: TuneSpecFile) -> dict:
    """The run settings a tune spec fixes: law, omega source, wheel limit."""
    changes = {"law": spec.law, "omega_source": spec.omega_source}
    if spec.wheel_limit is not None:
        changes["wheel_limit"] = spec.wheel_limit
    return changes


def load_scenario_for(t: Tuning, name: str):
    return load_scenario(SCEN / f"{name}.toml").with_run(**run_settings(t.spec))


def generate_and_check(t: Tuning, gains: Gains, out: Path, start: Gains,
                       crosscheck_durations: tuple[float | None, float] = (None, 45.0)) -> dict:
    """--generate: the C regenerated with `gains` as wmr_params_default and
    held to every codegen check (codegen.checks: strict gcc and clang, nm,
    MISRA; both real types), the example built through its Makefile,
    `verify` and the crosscheck re-run with them, and the paper's scenarios
    before / after."""
    import shutil
    import subprocess

    from wmrslip.codegen.build import build_shared
    from wmrslip.codegen.checks import step_findings
    from wmrslip.codegen.render import render_all, write
    from wmrslip.design.verify import run_verification

    from .cmd_crosscheck import crosscheck

    write(render_all(gains), out)
    for real in ("double", "float"):
        build_shared([out / real / "wmr.c"], [out / real], name=f"wmr_{real}")
    codegen_failed = step_findings(out)
    example = None
    if shutil.which("make"):
        proc = subprocess.run(["make", "-s", "-C", str(out)], capture_output=True, text=True)
        example = proc.returncode == 0
    verification = run_verification(gains, t.source)
    tuned = {g: getattr(gains, g) for g in t.spec.parameters.ranges()}
    # the build the gains were tuned for (other laws with these gains are not
    # a design anyone flashes)
    cc = crosscheck(duration=crosscheck_durations[0], ct_duration=crosscheck_durations[1],
                    gains=tuned, laws=(t.spec.law,))
    failed = [f"{kind}: {r['scenario']}, {r['law']}" for kind in (
        "c_vs_python", "float_vs_double", "convergence") for r in cc[kind] if not r["ok"]]
    if not cc["plant"]["ok"]:
        failed.append("plant")
    return {"generated": str(out), "codegen_failed": codegen_failed, "example_built": example,
            "verify_ok": verification["ok"], "crosscheck_ok": cc["ok"],
            "crosscheck_failed": failed,
            "scenarios": scenario_table(t, {"start": start, "tuned": gains})}
