"""`wmrslip bench --only verify`: how long `wmrslip verify` takes, cold (an
empty build cache: every claim proved, the step built) and warm (the same
cache again: the results read back), each a fresh process; medians of a few
repeats. Target: cold within 10 s on a 2-core machine."""

import os
import statistics
import subprocess
import sys
import tempfile
import time

from wmrslip import figures

TARGET_S = 10.0


def _seconds(env: dict) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "wmrslip.cli", "verify"], env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def report(repeats: int = 3) -> int:
    cold, warm = [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as cache:
            # its own cache; and its figure lines are not this run's to record
            env = {k: v for k, v in os.environ.items() if k != figures.ENV}
            env["WMRSLIP_CACHE"] = cache
            cold.append(_seconds(env))
            warm.append(_seconds(env))
    c = statistics.median(cold)
    print(f"bench_verify: `wmrslip verify`, {repeats} cold and warm runs, medians")
    print(f"verify_cold_s={c:.2f}")
    print(f"verify_warm_s={statistics.median(warm):.2f}")
    print(f"verify_target_met={int(c <= TARGET_S)}")
    return 0
