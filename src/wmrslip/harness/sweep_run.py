"""A sweep from spec to summary: the spec and its overrides checked before
any work, the runs on the batch engine (local cores or a Dask cluster), the
per-combination summary as a JSON document and as Markdown."""

import time
from dataclasses import dataclass
from pathlib import Path

from wmrslip.config.base import ConfigError, check_output, dumps
from wmrslip.config.sweep import MAX_RUNS, load_sweep_spec
from wmrslip.harness import sweep
from wmrslip.harness.plots import sweep_figures
from wmrslip.harness.tables import fmt as _fmt
from wmrslip.harness.tables import markdown_table


@dataclass
class SweepRun:
    """What `run_sweep` returns: `doc` is the JSON document `wmrslip sweep
    --json` prints; `wall_s` the wall time of the runs."""
    doc: dict
    wall_s: float


def prepare(path, runs=None, seed=None, workers=None, out=None):
    """The spec with its overrides, every input checked before any work."""
    spec, base_dir = load_sweep_spec(path)
    update = {}
    if runs is not None:
        if not 1 <= runs <= MAX_RUNS:
            raise ConfigError(f"--runs: expected 1 to {MAX_RUNS}, got {runs}")
        update["runs"] = runs
    if seed is not None:
        if not 0 <= seed < 2**63:
            raise ConfigError(f"--seed: expected 0 <= seed < 2^63, got {seed}")
        update["seed"] = seed
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers: expected at least 1, got {workers}")
    spec = spec.model_copy(update=update)
    sweep.check_spec(spec, base_dir, Path(path).name)  # errors before any work
    check_output(out, "--out", directory=True)
    return spec, base_dir


def document(spec, summary) -> dict:
    return {"name": spec.name, "description": spec.description, "runs": spec.runs,
            "seed": spec.seed, "scenarios": list(spec.scenarios),
            "converged_bound": spec.report.converged_bound,
            "combinations": [{**{k: v for k, v in c.items() if k not in ("_records", "worst")},
                              "worst": [{k: v for k, v in r.items() if k != "_metrics"}
                                        for r in c["worst"]]} for c in summary]}


def reentry_text(c: dict) -> str:
    """`share (re-entered of switches)`: how many switches the estimates recovered from."""
    if not c["switches"]:
        return "no switch"
    return (f"{c['share_reentered']:.1%} ({c['switches'] - c['reentry_never']} of "
            f"{c['switches']})")


def estimates_from(c: dict) -> str:
    """The table's "estimates" cell: the observer variant, or the EKF."""
    return "EKF" if c.get("estimator", "observer") == "ekf" else f"observer {c['observer']}"


def markdown(doc, figures=()) -> str:
    lines = [f"# Sweep {doc['name']}", "", doc["description"], "",
             f"{doc['runs']} runs per law, omega source, observer and estimator, seed "
             f"{doc['seed']}, "
             "base scenarios "
             f"{', '.join(doc['scenarios'])}. Converged: the tracking settled before the first "
             f"slip switch, final ‖e‖ <= {doc['converged_bound']:g}, and the slip estimates "
             "re-entered their 2 % band in every slip segment (the first, from the start, "
             "included); tracking settled: the first two whatever the estimates did; bounded: "
             "completed otherwise; diverged: left the divergence bound or a step error. "
             "Re-entry p50 / p95: over every switch of the sweep, one never re-entered "
             "counting as infinitely late (\"never\").", ""]
    rows = []
    for c in doc["combinations"]:
        pc = c["percentiles"]
        trio = lambda k, pc=pc: " / ".join(_fmt(pc[k][q]) for q in ("p50", "p95", "max"))  # noqa: E731
        duo = " / ".join("never" if pc["reentry"][q] is None else _fmt(pc["reentry"][q])
                         for q in ("p50", "p95")) if c["switches"] else "-"
        rows.append([c["law"], c["omega_source"], estimates_from(c)]
                    + [f"{c[f'share_{k}']:.1%}" for k in ("converged", "tracking_settled",
                                                           "bounded", "diverged")]
                    + [reentry_text(c), duo]
                    + [trio(k) for k in ("settling_time", "rms_over_run", "wheel_peak",
                                         "estimate_error_final")])
    lines += markdown_table(["law", "observer omega", "estimates", "converged",
                             "tracking settled", "bounded", "diverged",
                             "switches re-entered", "re-entry p50 / p95 (s)",
                             "t_s p50 / p95 / max (s)", "RMS ‖e‖ p50 / p95 / max",
                             "peak wheel p50 / p95 / max (rad/s)",
                             "final slip-estimate error p50 / p95 / max"], rows) + [""]
    lines += ["Steady state: the last 10 s before each switch (and before the end), none of "
              "it within 5 s after the previous switch; pooled over every run's windows, then "
              "p50 / p95 over the runs. Tracking after settling: from t_s to the end.", ""]
    rows = []
    for c in doc["combinations"]:
        pc, st = c["percentiles"], c["steady"]
        pct = lambda k, scale=1.0, pc=pc: " / ".join(  # noqa: E731
            _fmt(None if pc[k][q] is None else scale * pc[k][q]) for q in ("p50", "p95"))
        pool = lambda k, scale=1.0, st=st: _fmt(  # noqa: E731
            None if st[k] is None else scale * st[k])
        rows.append([c["law"], c["omega_source"], estimates_from(c),
                     f"{pool('slip_rms', 100)}; {pct('steady_slip_rms', 100)}",
                     f"{pool('wheel_std')}; {pct('steady_wheel_std')}",
                     f"{pool('position_rms', 100)}; {pct('steady_position_rms', 100)}",
                     pct("rms_position_after_settling", 100)])
    lines += markdown_table(["law", "observer omega", "estimates",
                             "slip-estimate RMS (%): pooled; p50 / p95",
                             "wheel-speed std (rad/s): pooled; p50 / p95",
                             "distance to the reference RMS (cm): pooled; p50 / p95",
                             "RMS position error after settling (cm) p50 / p95"], rows) + [""]
    for f in figures:
        lines += [f"![{Path(f).stem}]({Path(f).name})", ""]
    for c in doc["combinations"]:
        if not c["worst"]:
            continue
        lines += [f"## Worst runs: {c['law']} law, {estimates_from(c)}"
                  + ("" if c.get("estimator") == "ekf" else f" fed omega {c['omega_source']}"),
                  ""]
        lines += markdown_table(
            ["run", "base", "class", "t_s (s)", "RMS ‖e‖", "final ‖e‖", "peak wheel", "file"],
            [[r["index"], r["scenario"], r["class"]]
             + [_fmt(r[k]) for k in ("settling_time", "rms_over_run", "error_norm_final",
                                     "wheel_peak")] + [r.get("file", "-")]
             for r in c["worst"]]) + [""]
    return "\n".join(lines)


def run_sweep(path, runs=None, seed=None, workers=None, scheduler=None, out=None,
              progress=True) -> SweepRun:
    """Run a sweep spec (overrides as `wmrslip sweep`'s options); with `out`,
    write the summary, figures and replayable worst runs there."""
    spec, base_dir = prepare(path, runs, seed, workers, out)
    out = Path(out) if out is not None else None
    jobs = sweep.jobs_for(spec, base_dir)
    t0 = time.perf_counter()
    results, _ = sweep.execute(jobs, workers or sweep.default_workers(), scheduler,
                               progress=progress)
    wall = time.perf_counter() - t0
    summary = sweep.summarise(spec, jobs, results)
    figures = []
    if out is not None:
        sweep.write_worst(spec, base_dir, summary, out)
        figures = sweep_figures(summary, out, f"sweep {spec.name}")
    doc = document(spec, summary)
    if out is not None:
        (out / "sweep.json").write_text(dumps(doc, indent=2) + "\n")
        (out / "summary.md").write_text(markdown(doc, figures) + "\n")
    return SweepRun(doc, wall)


