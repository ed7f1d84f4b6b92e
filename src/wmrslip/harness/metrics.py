"""Metrics of one closed-loop run (Section VI-A, Table 1/2), from its trace.

Definitions (also in docs/simulation.md):
- Tracking error e = (e1, e2, e3) is (8) evaluated with the TRUE pose (the
  plant's theta, not the observer's estimate), e3 wrapped to (-pi, pi].
- ||e|| = sqrt((e1^2 + e2^2 + e3^2) / 3), the paper's "RMS value".
- rms_over_run: the root mean square of ||e|| over the whole run.
- Convergence time t_s: the first time after which ||e|| stays at or below
  max(rel * ||e||(0), floor) until the end of the settling window. The
  window ends at the first slip switch (time schedules) or the end of the
  run; defaults rel = 0.03, floor = 1e-3. The paper's "within +-3 % of the
  final value" has no meaning when the final value is 0; this is the
  reading "3 % of the initial error". None if ||e|| never settles.
- After each slip switch (any sample where a_L or a_R changes): the peak
  ||e|| until the next switch, and the re-entry time: the first time after
  which |ahat_k - a_k| <= 2 % of a_k for both wheels until the next switch
  (None: never within that interval, i.e. an estimate is outside its band
  at the interval's last sample). The interval from the start to the first
  switch counts as a slip segment too (its "switch" is the start, from the
  initial estimates): `segments_not_reentered` counts the segments, that
  one included, whose estimates never re-entered.
- Converged (`converged`): the tracking settled (t_s exists), the final
  ||e|| is within the bound, AND the slip estimates re-entered their band
  in every slip segment. A run whose tracking settles while its estimator
  has failed is "tracking settled" (`tracking_settled`), not converged.
- Steady windows ("steady" = the last 10 s before each switch): the window
  of a slip segment is its last `steady` = 10 s, none of it within
  `steady_after` = 5 s of the segment's start, beginning on a multiple of
  `block` = 0.1 s (the C engine sums by blocks). Per window and pooled over
  the run's windows: the RMS of the relative slip-estimate errors (ahat_k -
  a_k)/a_k over both wheels, the larger of the two wheels' standard
  deviations of the commanded wheel speed (about each window's own mean;
  pooled: the within-window variances pooled), and the RMS distance of the
  robot to the reference. rms_position_after_settling: the RMS distance to
  the reference from the first block boundary at or after t_s to the end
  (None if the run did not settle).
- Wheel speeds: peak |omega_L|, |omega_R|; time at the limit = number of
  samples whose status carries FLAG_LIMITED times Ts.
- The fix stream ("fixes"): fixes delivered, outliers among them; outlier
  episodes (the samples within 1 s after an outlier fix's arrival,
  overlapping ones merged) in which a wheel's estimate, strictly inside
  (a_min, a_max) at the episode's first sample, sat at a_min or a_max more
  than the band from its true value at a later sample before that wheel's
  true slip changed ("no estimate driven to a bound by an outlier":
  outlier_bound_hits = 0; an estimate already at a bound, correctly at
  a_min before a switch for one, or one that a slip switch moved, was not
  driven there by the outlier); and the largest distance to the
  reference during an outage, over outages beginning at or after t_s
  (None: no such outage).
- Heading-estimate error: atan2(sin theta_hat, cos theta_hat) - theta,
  wrapped; its initial, peak, final and RMS absolute values.
"""

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
import sympy as sp

from wmrslip.design.model import tracking_error_definition
from wmrslip.design.symbols import X, X_r, Y, Y_r, theta, theta_r
from wmrslip.program.step import STATUS


@dataclass(frozen=True)
class SettleSpec:
    rel: float = 0.03      # fraction of the initial ||e||
    floor: float = 1e-3    # absolute floor of the band
    estimate_band: float = 0.02  # relative band for the slip estimates
    steady: float = 10.0   # s: a segment's steady window is its last `steady` seconds ...
    steady_after: float = 5.0  # s: ... none of it within `steady_after` of its start
    block: float = 0.1     # s: windows begin on a multiple of this (the C sums by blocks)

    def samples(self, Ts: float) -> dict[str, int]:
        """The windows in samples of Ts (one rule for C and Python)."""
        n = lambda x: max(int(math.floor(x / Ts + 0.5)), 1)  # noqa: E731
        return {"block": n(self.block), "steady_len": n(self.steady),
                "steady_after": n(self.steady_after)}


def steady_from(start: int, end: int, w: dict[str, int]) -> int:
    """First sample of the steady window of the segment [start, end): its
    last steady_len samples, none within steady_after of its start, from a
    block boundary (the window is empty if that is not before `end`)."""
    first = max(start + w["steady_after"], end - w["steady_len"])
    return -(-first // w["block"]) * w["block"]


def wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


@cache
def _error_fn():
    """(8) as a numpy function of (X_r, Y_r, X, Y, theta); e3 handled by wrap."""
    args = sp.symbols("xr yr x y th", real=True)
    e = tracking_error_definition()[:2, 0]
    e = e.subs({X_r: args[0], Y_r: args[1], X: args[2], Y: args[3], theta: args[4]})
    e = e.subs(theta_r, 0)  # (8)'s first two rows do not involve theta_r
    return sp.lambdify(args, list(e), modules="numpy")


def tracking_errors(x_ref, y_ref, theta_ref, X_, Y_, theta_):
    e1, e2 = _error_fn()(x_ref, y_ref, X_, Y_, theta_)
    return np.asarray(e1, float), np.asarray(e2, float), wrap(np.asarray(theta_ref) - theta_)


def error_norm(e1, e2, e3):
    """The paper's ||e|| (Section VI-A)."""
    return np.sqrt((e1**2 + e2**2 + e3**2) / 3)


def settling_time(t, y, spec: SettleSpec = SettleSpec(), end: float | None = None):
    """First time after which y <= max(rel * y[0], floor) up to `end`; None if never."""
    t, y = np.asarray(t), np.asarray(y)
    if len(t) == 0:
        return None
    mask = t < end if end is not None else np.ones_like(t, bool)
    t, y = t[mask], y[mask]
    band = max(spec.rel * y[0], spec.floor)
    outside = np.nonzero(~(y <= band))[0]
    if len(outside) == 0:
        return float(t[0])
    last = outside[-1]
    return float(t[last + 1]) if last + 1 < len(t) else None


def reentry_time(t, est, true, band):
    """First time after which |est - true| <= band * |true| to the end; None if never."""
    inside = np.all(np.abs(est - true) <= band * np.abs(true), axis=0)
    out = np.nonzero(~inside)[0]
    if len(out) == 0:
        return float(t[0])
    return float(t[out[-1] + 1]) if out[-1] + 1 < len(t) else None


def switch_indices(a_L, a_R):
    """Samples at which the true slip changes."""
    a_L, a_R = np.asarray(a_L), np.asarray(a_R)
    return [int(i) + 1 for i in np.nonzero((np.diff(a_L) != 0) | (np.diff(a_R) != 0))[0]]


def _f(x):
    return None if x is None else float(x)


def in_outage(sensors: dict, t: float) -> bool:
    """t in an outage of the scenario's [sensors] (csrc/batch.c's rule)."""
    return (sensors["outage_period"] > 0 and t >= sensors["outage_start"]
            and math.fmod(t - sensors["outage_start"], sensors["outage_period"])
            < sensors["outage_length"])


def fix_metrics(res, spec: SettleSpec, est, true, d2, settling_time) -> dict:
    """The fix stream's metrics of a trace (the "fixes" object)."""
    sc = res.scenario
    valid = res.col("fix_valid") != 0
    outlier = valid & (res.col("fix_outlier") != 0)
    g, Ts = sc.gains, sc.gains.Ts
    low = (est <= g.a_min) & (true > g.a_min * (1 + spec.estimate_band))
    high = (est >= g.a_max) & (true < g.a_max * (1 - spec.estimate_band))
    wrong = low | high  # (wheel, sample)
    inside = (est > g.a_min) & (est < g.a_max)
    window = int(math.floor(1.0 / Ts + 0.5))
    hits, n = 0, len(valid)
    arrivals = np.nonzero(outlier)[0].tolist()
    i = 0
    while i < len(arrivals):  # one merged episode per loop
        start = end = arrivals[i]
        while i < len(arrivals) and arrivals[i] <= end:
            end = arrivals[i] + window
            i += 1
        stop = min(end, n - 1) + 1
        for w in range(len(est)):  # a wheel counts until its true slip changes
            if not inside[w, start]:
                continue
            moved = np.nonzero(true[w, start + 1:stop] != true[w, start])[0]
            last = start + 1 + moved[0] if len(moved) else stop
            if np.any(wrong[w, start + 1:last]):
                hits += 1
                break
    worst = None
    if settling_time is not None and sc.sensors["outage_period"] > 0:
        k0 = int(round(settling_time / Ts))
        inside = np.array([in_outage(sc.sensors, j * Ts) for j in range(n)], dtype=bool)
        starts = [j for j in range(n) if inside[j] and (j == 0 or not inside[j - 1])]
        for s0 in starts:
            s1 = s0
            while s1 < n and inside[s1]:
                s1 += 1
            if s0 >= k0:
                m = float(np.max(d2[s0:s1]))
                worst = m if worst is None else max(worst, m)
    return {"delivered": int(np.count_nonzero(valid)), "outliers": int(np.count_nonzero(outlier)),
            "outlier_bound_hits": hits,
            "outage_position_max": None if worst is None else math.sqrt(worst)}


def compute(res, spec: SettleSpec = SettleSpec()) -> dict:
    """All metrics of a `harness.sim.SimResult` (the `metrics` object of the JSON)."""
    sc = res.scenario
    t = res.t
    n = len(t)
    out = {"completed": res.completed, "samples": n}
    if n == 0:
        return out | {"rms_over_run": None, "settling_time": None}
    e1, e2, e3 = tracking_errors(res.col("x_ref"), res.col("y_ref"), res.col("theta_ref"),
                                 res.col("X"), res.col("Y"), res.col("theta"))
    en = error_norm(e1, e2, e3)
    a_L, a_R = res.col("a_L"), res.col("a_R")
    sw = switch_indices(a_L, a_R)
    first_switch = float(t[sw[0]]) if sw else None
    tail = t >= t[-1] - 0.1 * (t[-1] - t[0])  # last 10 % of the run
    out.update({
        "error_norm_initial": float(en[0]),
        "error_norm_final": float(en[-1]),
        "error_norm_max": float(np.max(en)),
        "rms_over_run": float(np.sqrt(np.mean(en**2))),
        "rms_last_10pct": float(np.sqrt(np.mean(en[tail] ** 2))),
        "settling_time": _f(settling_time(t, en, spec, first_switch)),
        "settling_window_end": first_switch if first_switch is not None else float(t[-1]),
        "final_errors": {"e1": float(e1[-1]), "e2": float(e2[-1]), "e3": float(e3[-1])},
        "final_estimate_errors": {
            "a_L": float(res.col("a_hat_L")[-1] - a_L[-1]),
            "a_R": float(res.col("a_hat_R")[-1] - a_R[-1])},
    })
    switches = []
    bounds = [0, *sw, n]  # segment 0: from the start to the first switch
    est = np.vstack([res.col("a_hat_L"), res.col("a_hat_R")])
    true = np.vstack([a_L, a_R])
    rel = (est - true) / true
    w_cmd = np.vstack([res.col("omega_L"), res.col("omega_R")])
    d2 = (res.col("x_ref") - res.col("X")) ** 2 + (res.col("y_ref") - res.col("Y")) ** 2
    win = spec.samples(sc.gains.Ts)
    pooled = {"n": 0, "slip": 0.0, "pos": 0.0, "m2": np.zeros(2)}
    for i, j in zip(bounds[:-1], bounds[1:], strict=True):
        re = reentry_time(t[i:j], est[:, i:j], true[:, i:j], spec.estimate_band)
        row = {"time": float(t[i]), "a_L": float(a_L[i]), "a_R": float(a_R[i]),
               "peak_error_norm": float(np.max(en[i:j])),
               "estimate_reentry_delay": None if re is None else re - float(t[i])}
        w0 = steady_from(i, j, win)
        if w0 < j:
            m2 = np.var(w_cmd[:, w0:j], axis=1) * (j - w0)
            row.update(steady_samples=j - w0,
                       steady_slip_rms=float(np.sqrt(np.mean(rel[:, w0:j] ** 2))),
                       steady_wheel_std=float(np.sqrt(np.max(m2) / (j - w0))),
                       steady_position_rms=float(np.sqrt(np.mean(d2[w0:j]))))
            pooled["n"] += j - w0
            pooled["slip"] += float(np.sum(rel[:, w0:j] ** 2))
            pooled["pos"] += float(np.sum(d2[w0:j]))
            pooled["m2"] += m2
        else:
            row.update(steady_samples=0, steady_slip_rms=None, steady_wheel_std=None,
                       steady_position_rms=None)
        switches.append(row)
    out["switches"] = switches
    out["segments_not_reentered"] = sum(s["estimate_reentry_delay"] is None for s in switches)
    N = pooled["n"]
    out["steady"] = {"samples": N,
                     "slip_rms": float(np.sqrt(pooled["slip"] / (2 * N))) if N else None,
                     "wheel_std": float(np.sqrt(np.max(pooled["m2"]) / N)) if N else None,
                     "position_rms": float(np.sqrt(pooled["pos"] / N)) if N else None}
    ts = out["settling_time"]
    if ts is None:
        out["rms_position_after_settling"] = None
    else:
        k0 = int(round(ts / sc.gains.Ts))
        k0 = -(-k0 // win["block"]) * win["block"]
        out["rms_position_after_settling"] = (float(np.sqrt(np.mean(d2[k0:]))) if k0 < n
                                              else None)
    out["fixes"] = fix_metrics(res, spec, est, true, d2, out["settling_time"])
    wheels = np.abs(np.vstack([res.col("omega_L"), res.col("omega_R")]))
    limited = (res.col("status").astype(int) & STATUS["FLAG_LIMITED"]) != 0
    out["wheel"] = {"peak": float(np.max(wheels)), "limit": float(sc.gains.wheel_limit),
                    "time_at_limit": float(np.count_nonzero(limited) * sc.gains.Ts)}
    he = np.abs(wrap(np.arctan2(res.col("sin_theta_hat"), res.col("cos_theta_hat"))
                     - res.col("theta")))
    out["heading_error"] = {"initial": float(he[0]), "max": float(np.max(he)),
                            "final": float(he[-1]), "rms": float(np.sqrt(np.mean(he**2)))}
    return out


def tracking_settled(m: dict, bound: float) -> bool:
    """The tracking of a completed run settled (t_s exists) and its final
    ||e|| <= `bound`: what says nothing about the slip estimates."""
    return m["settling_time"] is not None and m["error_norm_final"] <= bound


def converged(m: dict, bound: float) -> bool:
    """A completed run converged: its tracking settled (`tracking_settled`)
    and its slip estimates re-entered their band in every slip segment (the
    one rule of `verdict` and of the sweep classes)."""
    return tracking_settled(m, bound) and m["segments_not_reentered"] == 0


def verdict(res, m: dict, bounded: float = 0.05) -> str:
    """Plain label for the comparison tables: diverged (stopped early);
    converged (t_s exists, the final ||e|| <= `bounded`, the slip estimates
    re-entered in every segment); tracking settled but the estimates did
    not re-enter; converged, then lost; bounded but not settled within the
    settling window; never converged."""
    if not res.completed:
        return f"diverged at t = {res.stop_index * res.scenario.gains.Ts:.3f} s"
    if converged(m, bounded):
        return "converged"
    if tracking_settled(m, bounded):
        failed = m["segments_not_reentered"]
        total = m.get("switches_total", len(m["switches"]))
        return (f"tracking settled; slip estimates not re-entered in {failed} of {total} "
                "slip segments")
    final_ok = m["error_norm_final"] <= bounded
    if m["settling_time"] is not None:
        return f"converged, then lost (final ‖e‖ > {bounded:g})"
    if final_ok:
        return f"bounded (final ‖e‖ <= {bounded:g}), not settled in the window"
    return "never converged"
