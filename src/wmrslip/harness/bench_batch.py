"""`python -m wmrslip.harness.bench_sim` (part of `make bench`): throughput
of the batch engine and the cost of one run.

- batch_runs_per_min: closed-loop runs of paper length (100 s at Ts = 1 ms)
  per minute on all local cores (a Dask LocalCluster of one process per
  core, started and warmed up before the clock starts), over the paper's
  three scenarios as configured except the recommended design (composite
  law, gyro-fed observer); target >= 10,000 on a 2-core machine.
  Their metrics are a sweep's: every figure but the heading-estimate error,
  which no sweep record reads (sweep.Job.heading_metrics);
  batch_runs_per_min_all_metrics is the same runs with it (an atan2 per
  sample), side by side.
- batch_runs_per_min_sweep_paper: the same over scenarios/sweep_paper.toml's
  distribution (slip switches, initial errors, noise, gyro bias, wheel limit).
- one run through `simulate`'s path (trace kept) and the Python loop with
  the design's evaluation (10 s run, scaled), medians.
"""

import statistics
import time
from dataclasses import replace

from wmrslip import paths
from wmrslip.config.scenario import load_scenario
from wmrslip.config.sweep import load_sweep_spec
from wmrslip.harness import sweep
from wmrslip.harness.sim import run_c, run_python

SCEN = paths.SCENARIOS
PAPER_RUNS = 4000
SWEEP_RUNS = 1000  # per law and omega source; one pair


def _rate(spec, base_dir, where, heading: bool = False) -> tuple[float, float, int]:
    """(runs per minute of wall time, CPU ms per run in the workers, runs)."""
    jobs = [replace(j, heading_metrics=heading) for j in sweep.jobs_for(spec, base_dir)]
    t0 = time.perf_counter()
    _, cpu = sweep.execute(jobs, progress=False, where=where)
    wall = time.perf_counter() - t0
    n = sum(len(j.indices) for j in jobs)
    return n / wall * 60, cpu / n * 1e3, n


def report() -> int:
    """Batch-engine throughput and one simulate run; key=value lines."""
    spec, base_dir = load_sweep_spec(SCEN / "sweep_paper.toml")
    one_pair = {"laws": ["composite"], "omega_sources": ["gyro"]}
    paper = spec.model_copy(update={**one_pair, "runs": PAPER_RUNS,
                                    "slip": spec.slip.model_copy(update={"by": "scenario"}),
                                    "initial": type(spec.initial)(), "noise": type(spec.noise)(),
                                    "run": type(spec.run)()})
    dist = spec.model_copy(update={**one_pair, "runs": SWEEP_RUNS})
    workers = sweep.default_workers()
    with sweep.engine(workers) as where:
        sweep.execute(sweep.jobs_for(paper.model_copy(update={"runs": 4 * sweep.CHUNK}),
                                     base_dir), progress=False, where=where)  # warm up
        paper_rate, paper_cpu, n_paper = _rate(paper, base_dir, where)
        all_rate, all_cpu, _ = _rate(paper, base_dir, where, heading=True)
        dist_rate, dist_cpu, n_dist = _rate(dist, base_dir, where)
    print(f"bench_sim: batch engine on {workers} worker processes; runs of 100 s at Ts = 1 ms")
    print(f"batch_runs_per_min={paper_rate:.0f}")
    print(f"batch_cpu_ms_per_run={paper_cpu:.2f}")
    # What the cores would do if this benchmark had them to itself (the
    # wall-time figure above drops when other work shares the machine).
    print(f"batch_runs_per_min_cpu_bound={workers * 60e3 / paper_cpu:.0f}")
    print(f"batch_runs_per_min_all_metrics={all_rate:.0f}")
    print(f"batch_cpu_ms_per_run_all_metrics={all_cpu:.2f}")
    print(f"batch_runs_per_min_sweep_paper={dist_rate:.0f}")
    print(f"batch_cpu_ms_per_run_sweep_paper={dist_cpu:.2f}")
    print(f"batch_target_met={int(paper_rate >= 10_000)}")
    print(f"  ({n_paper} runs of the paper's scenarios, composite law, gyro; {n_dist} runs of "
          "sweep_paper's distribution; target >= 10000 runs/min)")

    sc = load_scenario(SCEN / "paper_line.toml")
    run_c(sc)  # build and load the library once
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        run_c(sc)
        times.append(time.perf_counter() - t0)
    c = statistics.median(times)
    short = sc.with_run(duration=10.0)
    run_python(short.with_run(duration=0.01))  # lambdify once
    t0 = time.perf_counter()
    run_python(short)
    py = (time.perf_counter() - t0) * sc.run["duration"] / short.run["duration"]
    print(f"simulate_run_s={c:.4f}")
    print(f"python_loop_run_s={py:.1f}")
    print(f"  {sc.name}, {sc.samples} samples: one run with its trace through the batch engine "
          f"(median of 5) vs the Python loop with design.evaluate (10 s run, scaled): "
          f"{py / c:.0f}x")
    return 0

