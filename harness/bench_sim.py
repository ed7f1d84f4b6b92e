"""`python -m wmrslip.harness.bench_sim`: wall time of one paper scenario (100 s at
Ts = 1 ms) with the C step in the C loop (median of 5), and of the Python
loop with the design's evaluation (one run of 10 s, scaled to 100 s)."""

import statistics
import time
from pathlib import Path

from .scenario import load_scenario
from .sim import run_c, run_python

SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "paper_line.toml"


def main() -> None:
    sc = load_scenario(SCENARIO)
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
    print(f"bench_sim: {sc.name}, {sc.samples} samples (Ts = {sc.gains.Ts * 1e3:g} ms, "
          f"{sc.run['duration']:g} s)")
    print(f"  C loop + C step (median of 5): {c:.3f} s  [target <= 1 s: "
          f"{'met' if c <= 1.0 else 'MISSED'}]")
    print(f"  Python loop + design.evaluate:  {py:.1f} s (10 s run, scaled)  = {py / c:.0f}x")


if __name__ == "__main__":
    main()
