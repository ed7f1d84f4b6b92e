"""`wmrslip sweep SPEC.toml`: Monte Carlo runs of the closed loop drawn from
a sweep spec, on the batch engine, on all local cores (a Dask LocalCluster)
or an existing Dask cluster (`--scheduler tcp://HOST:PORT`). Reports, per
law and omega source, the share of runs that converge, stay bounded or
diverge, percentiles of the metrics, histograms and ECDFs, and writes the
worst runs as replayable scenario files. `--json` is byte-identical for a
spec and seed whatever the worker count."""

import argparse
import time
from pathlib import Path

from wmrslip.design.config import ConfigError
from wmrslip.design.validation import check_output, dumps

from . import sweep
from .sweep_spec import MAX_RUNS, load_sweep_spec
from .tables import fmt as _fmt
from .tables import markdown_table


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="sweep spec TOML file")
    p.add_argument("--runs", type=int, help="runs per law and omega source (default: the spec's)")
    p.add_argument("--seed", type=int, help="seed (default: the spec's)")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: all local cores)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask cluster, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--out", type=Path, help="write the summary, figures and worst runs here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _prepare(args):
    spec, base_dir = load_sweep_spec(args.spec)
    update = {}
    if args.runs is not None:
        if not 1 <= args.runs <= MAX_RUNS:
            raise ConfigError(f"--runs: expected 1 to {MAX_RUNS}, got {args.runs}")
        update["runs"] = args.runs
    if args.seed is not None:
        if not 0 <= args.seed < 2**63:
            raise ConfigError(f"--seed: expected 0 <= seed < 2^63, got {args.seed}")
        update["seed"] = args.seed
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers: expected at least 1, got {args.workers}")
    spec = spec.model_copy(update=update)
    sweep.check_spec(spec, base_dir, Path(args.spec).name)  # errors before any work
    check_output(args.out, "--out", directory=True)
    return spec, base_dir


def document(spec, summary) -> dict:
    return {"name": spec.name, "description": spec.description, "runs": spec.runs,
            "seed": spec.seed, "scenarios": list(spec.scenarios),
            "converged_bound": spec.report.converged_bound,
            "combinations": [{**{k: v for k, v in c.items() if k not in ("_records", "worst")},
                              "worst": [{k: v for k, v in r.items() if k != "_metrics"}
                                        for r in c["worst"]]} for c in summary]}


def markdown(doc, figures=()) -> str:
    lines = [f"# Sweep {doc['name']}", "", doc["description"], "",
             f"{doc['runs']} runs per law, omega source and observer, seed {doc['seed']}, "
             "base scenarios "
             f"{', '.join(doc['scenarios'])}. Converged: settled before the first slip switch and "
             f"final ‖e‖ <= {doc['converged_bound']:g}; bounded: completed otherwise; diverged: "
             "left the divergence bound or a step error.", ""]
    rows = []
    for c in doc["combinations"]:
        pc = c["percentiles"]
        trio = lambda k, pc=pc: " / ".join(_fmt(pc[k][q]) for q in ("p50", "p95", "max"))  # noqa: E731
        rows.append([c["law"], c["omega_source"], c["observer"]]
                    + [f"{c[f'share_{k}']:.1%}" for k in ("converged", "bounded", "diverged")]
                    + [trio(k) for k in ("settling_time", "rms_over_run", "wheel_peak",
                                         "reentry_max", "estimate_error_final")]
                    + [f"{c['reentry_never']} of {c['switches']}"])
    lines += markdown_table(["law", "observer omega", "observer", "converged", "bounded",
                             "diverged",
                             "t_s p50 / p95 / max (s)", "RMS ‖e‖ p50 / p95 / max",
                             "peak wheel p50 / p95 / max (rad/s)",
                             "estimate re-entry p50 / p95 / max (s)",
                             "final slip-estimate error p50 / p95 / max",
                             "switches never re-entered"], rows) + [""]
    for f in figures:
        lines += [f"![{Path(f).stem}]({Path(f).name})", ""]
    for c in doc["combinations"]:
        if not c["worst"]:
            continue
        lines += [f"## Worst runs: {c['law']} law, observer {c['observer']} fed omega "
                  f"{c['omega_source']}", ""]
        lines += markdown_table(
            ["run", "base", "class", "t_s (s)", "RMS ‖e‖", "final ‖e‖", "peak wheel", "file"],
            [[r["index"], r["scenario"], r["class"]]
             + [_fmt(r[k]) for k in ("settling_time", "rms_over_run", "error_norm_final",
                                     "wheel_peak")] + [r.get("file", "-")]
             for r in c["worst"]]) + [""]
    return "\n".join(lines)


def sweep_command(args) -> tuple[dict, float]:
    spec, base_dir = _prepare(args)
    jobs = sweep.jobs_for(spec, base_dir)
    t0 = time.perf_counter()
    workers = args.workers or sweep.default_workers()
    results, _ = sweep.execute(jobs, workers, args.scheduler, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    summary = sweep.summarise(spec, jobs, results)
    figures = []
    if args.out is not None:
        from .plots import sweep_figures

        sweep.write_worst(spec, base_dir, summary, args.out)
        figures = sweep_figures(summary, args.out, f"sweep {spec.name}")
    doc = document(spec, summary)
    if args.out is not None:
        (args.out / "sweep.json").write_text(dumps(doc, indent=2) + "\n")
        (args.out / "summary.md").write_text(markdown(doc, figures) + "\n")
    return doc, wall


def run(args) -> int:
    doc, wall = sweep_command(args)
    if args.json:
        print(dumps(doc, indent=2))
        return 0
    total = doc["runs"] * len(doc["combinations"])
    print(f"sweep {doc['name']}: {total} runs in {wall:.1f} s wall "
          f"({total / wall * 60:.0f} runs/min)")
    print(markdown(doc).split("\n## ")[0])
    if args.out is not None:
        print(f"  summary: {args.out / 'summary.md'}")
    return 0
