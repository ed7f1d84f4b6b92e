"""The fix stream of a run (scenario [sensors]) in Python, as csrc/batch.c
produces it: the Python loop's (`sim.run_python`) and the tests' reference.

Fix j describes the pose at sample d_j, the first sample at or after
fix_phase + j / fix_rate (every sample for fix_rate 0), unless that instant
falls in an outage; it arrives lag samples later (lag: the smallest whole
number of samples at or above fix_latency), with the error the engine draws
for sample d_j (`batch.fix_error`: white noise, and for a share of the fixes
an outlier). Between fixes the position the step reads is the last one
delivered (the start before the first)."""

import math
from collections import deque

from wmrslip.harness import batch


def first_sample_at(t: float, Ts: float) -> int:
    return math.ceil(t / Ts - 1e-9)


def in_outage(run: batch.EngineRun, t: float) -> bool:
    return (run.outage_period > 0 and t >= run.outage_start
            and math.fmod(t - run.outage_start, run.outage_period) < run.outage_length)


def enabled(run: batch.EngineRun) -> bool:
    """Anything beyond a fix of every sample, on time (the engine's plain path)."""
    return any(x > 0 for x in (run.fix_rate, run.fix_latency, run.fix_phase, run.outage_period,
                               run.outlier_share))


class FixStream:
    """`next(k, X, Y)` at every sample k with the true position: (valid,
    X_fix, Y_fix, age, outlier) as the engine passes them to the step."""

    def __init__(self, lib, run: batch.EngineRun, Ts: float):
        self.lib, self.run, self.Ts = lib, run, Ts
        self.lag = first_sample_at(run.fix_latency, Ts)
        self.j = 0
        self.next_desc = self._desc(0)
        self.queue: deque = deque()
        self.X, self.Y = run.X0, run.Y0

    def _desc(self, j: int) -> int:
        r = self.run
        if r.fix_rate > 0:
            return first_sample_at(r.fix_phase + j / r.fix_rate, self.Ts)
        return first_sample_at(r.fix_phase, self.Ts) + j

    def next(self, k: int, X: float, Y: float):
        if k == self.next_desc:
            if not in_outage(self.run, k * self.Ts):
                dx, dy, outlier = batch.fix_error(self.lib, self.run, k)
                self.queue.append((X + dx, Y + dy, k + self.lag, outlier))
            self.j += 1
            self.next_desc = self._desc(self.j)
        if self.queue and self.queue[0][2] == k:
            self.X, self.Y, _, outlier = self.queue.popleft()
            return True, self.X, self.Y, self.lag * self.Ts, outlier
        return False, self.X, self.Y, 0.0, False


__all__ = ["FixStream", "enabled", "first_sample_at", "in_outage"]
