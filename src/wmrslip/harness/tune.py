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

from wmrslip import paths
from wmrslip.checks.strict import step_findings
from wmrslip.codegen.build import build_shared
from wmrslip.codegen.render import render_all, write
from wmrslip.config.base import ConfigError, check_output, load_model, read_toml
from wmrslip.config.conditions import check_gains, sampled_failure
from wmrslip.config.gains import Gains, dump_gains, load_gains
from wmrslip.config.scenario import load_scenario
from wmrslip.config.sweep import SweepSpec, load_sweep_spec
from wmrslip.config.tune import MAX_TRIALS, SHARE_METRICS, TuneSpecFile
from wmrslip.harness import sweep
from wmrslip.harness.crosscheck import crosscheck, failures
from wmrslip.harness.plots import _save, plt
from wmrslip.harness.sim import run_c
from wmrslip.program import sampled
from wmrslip.program.step import REALS
from wmrslip.verification import gains_claims, run_verification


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


def rejection(gains: Gains, bounds=None) -> str | None:
    """Why a candidate is refused (None: accepted): the derived sign
    conditions, then the discrete-time bounds on Ts (the observer's Euler
    contraction, the bias observer's when it is the variant tuned, the
    composite term's contraction at the wheel limit), then the spec's
    margins of the sampled loop (`bounds`: its [sampled] section)."""
    errors = check_gains(gains)
    if errors:
        return errors[0]
    required = {"gains.sample_period", "gains.adaptation_sample_period"}
    if gains.variant == "bias":
        required.add("bias.gains.sample_period")
    for c in gains_claims(gains, "candidate"):
        if c.id in required and not c.holds:
            return f"{c.id}: {c.residual}"
    if bounds is not None:
        why = sampled.margin_failure(gains, bounds.period_ratio, bounds.radius)
        if why is not None:
            return f"sampled: {why}"
    return None


def metric_value(combo: dict, metric: str) -> float:
    """One objective from a sweep's summary; a statistic that does not exist
    (no run settled, no switch) is +inf (the worst for a minimised metric)."""
    if metric in SHARE_METRICS or metric == "reentry_never":
        # share_reentered of a sweep without a switch: none failed (vacuously 1)
        return 1.0 if combo[metric] is None else float(combo[metric])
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
        why = rejection(gains, t.spec.sampled)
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
SCEN = paths.SCENARIOS


def scenario_table(t: Tuning, gains_by_label: dict[str, Gains]) -> list[dict]:
    """The paper's scenarios with the spec's law, omega source and wheel
    limit, for each set of gains: t_s, RMS, slowest re-entry, peak wheel."""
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


CROSSCHECKED = ("paper_line", "paper_circle")


def generate_and_check(t: Tuning, gains: Gains, out: Path, start: Gains,
                       crosscheck_durations: tuple[float | None, float] = (None, 45.0)) -> dict:
    """--generate: the tuned design's sampled claim first (a design whose
    sampled loop is not Schur stable is refused before any file is
    written); then the C regenerated with `gains` as wmr_params_default and
    held to every codegen check (codegen.checks: strict gcc and clang, nm,
    MISRA; both real types), the example built through its Makefile,
    `verify` and the crosscheck re-run with them in the configuration the
    spec tunes for (the paper's line and circle with its law, observer
    variant, omega source and wheel limit), and the paper's scenarios
    before / after. `refused` names what failed: the sampled claim, verify's
    claims, the crosscheck's checks."""
    import shutil
    import subprocess

    why = sampled_failure(gains)
    if why is not None:
        return {"generated": None, "refused": [f"sampled.schur_stable: {why}"],
                "sampled_ok": False, "codegen_failed": [], "example_built": None,
                "verify_ok": False, "verify_failed": ["sampled.schur_stable"],
                "crosscheck_ok": False, "crosscheck_failed": ["not run"], "scenarios": []}
    write(render_all(gains), out)
    for real in REALS:
        build_shared([out / real / "wmr.c"], [out / real], name=f"wmr_{real}")
    codegen_failed = step_findings(out)
    example = None
    if shutil.which("make"):
        proc = subprocess.run(["make", "-s", "-C", str(out)], capture_output=True, text=True)
        example = proc.returncode == 0
    verification = run_verification(gains, t.source)
    verify_failed = [c["id"] for c in verification["claims"]
                     if c["origin"] == "design" and not c["holds"]]
    tuned = {g: getattr(gains, g) for g in t.spec.parameters.ranges()}
    # the configuration the spec tunes for (other laws with these gains are
    # not a design anyone flashes)
    shipped = [("tuned", load_scenario_for(t, name).with_gains(**t.overrides(tuned)))
               for name in CROSSCHECKED]
    cc = crosscheck(names=(), duration=crosscheck_durations[0],
                    ct_duration=crosscheck_durations[1], shipped=shipped)
    failed = failures(cc)
    refused = [f"verify: {c}" for c in verify_failed] + [f"crosscheck: {f}" for f in failed]
    return {"generated": str(out), "refused": refused, "sampled_ok": True,
            "codegen_failed": codegen_failed, "example_built": example,
            "verify_ok": verification["ok"], "verify_failed": verify_failed,
            "crosscheck_ok": cc["ok"], "crosscheck_failed": failed,
            "scenarios": scenario_table(t, {"start": start, "tuned": gains})}


def run_tuning(spec_path, trials=None, storage=None, out=None, gains_out=None, generate=None,
               workers=None, scheduler=None, progress=True) -> dict:
    """Tune a spec end to end: the study (resumed if its storage has one), the
    tuned gains file, with `generate` the regenerated and checked C. Returns
    the JSON document `wmrslip tune --json` prints; raises KeyboardInterrupt
    with the finished trials kept in the storage."""
    t = load_spec(spec_path)
    if trials is not None and not 1 <= trials <= MAX_TRIALS:
        raise ConfigError(f"--trials: expected 1 to {MAX_TRIALS}, got {trials}")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers: expected at least 1, got {workers}")
    out = Path(out) if out is not None else Path("out") / "tune" / t.spec.name
    check_output(out, "--out", directory=True)
    gains_out = gains_out or out / "gains.toml"
    check_output(gains_out, "--gains-out")
    check_output(generate, "--generate", directory=True)
    out.mkdir(parents=True, exist_ok=True)
    storage = storage or f"sqlite:///{(out / 'study.db').resolve()}"
    workers = workers or sweep.default_workers()
    with sweep.engine(workers, scheduler) as where:
        study = tune(t, storage, where, progress=progress, trials=trials)
    doc = document(t, study)
    doc["storage"] = storage
    front = best_trials(t, study)
    doc["source"] = str(t.source)
    if not front:
        return doc
    best = chosen(t, front)
    gains = tuned_gains(t, best)
    vals = ", ".join(f"{o.sweep} {o.metric} = {v:.6g}" for o, v in zip(
        t.spec.objectives, best.values, strict=True))
    gains_out.parent.mkdir(parents=True, exist_ok=True)
    gains_out.write_text(dump_gains(gains, f"Tuned by `wmrslip tune {t.source}` (Optuna study "
                                           f"{t.spec.name}, trial {best.number}: {vals})."))
    doc["gains_file"] = str(gains_out)
    doc["best_objectives"] = vals
    doc["front_size"] = len(front)
    fig = pareto_figure(t, study, out / "pareto.png")
    doc["pareto_figure"] = None if fig is None else str(fig)
    if generate is not None:
        doc["generate"] = generate_and_check(t, gains, generate, t.gains)
    return doc
