"""The batch engine (csrc/batch.c): many closed-loop runs per call, in C.

A batch is one reference (the base scenario's, sampled on its grid) and a
list of `EngineRun`s, each with its own gains, initial pose, heading guess,
initial estimates, slip schedule and noise. The C code runs them one after
the other and returns, per run, the metrics of `harness/metrics.py`
computed as the run goes (and, if asked, the trace). `wmrslip simulate`
is a batch of one run (`harness/sim.py:run_c`); sweeps and tuning send
chunks of runs to worker processes (`harness/sweep.py`).

Noise is counter-based (splitmix64 of (seed, stream, sample)): a run's
noise depends on its seed only, never on which worker runs it or in which
order. Slip is a list of switch points by time (from a scenario's time or
random schedule) or by travelled distance, or periodic patches.
"""

import ctypes
import math
from dataclasses import dataclass, field

import numpy as np

from wmrslip.config.ekf import EkfTuning, engine_settings
from wmrslip.config.scenario import Scenario, slip_time_schedule
from wmrslip.harness import clib
from wmrslip.harness.engine_abi import (
    EKF_FIELDS,
    ESTIMATORS,
    PATCH_SEGMENTS,
    REF_COLUMNS,
    SEG_COLUMNS,
    SENSOR_FIELDS,
    SLIP_MODES,
    Config,
    MetricsStruct,
    RunStruct,
)
from wmrslip.harness.metrics import SettleSpec

DEFAULT_SPEC = SettleSpec()


@dataclass(frozen=True)
class EngineRun:
    """One closed-loop run besides the shared reference. `slip` is a tuple
    of (at, a_L, a_R) switch points (at: time in s or distance in m, from 0,
    increasing) for the modes time and distance, or the patch table
    (spacing, length, offset, a_L, a_R) for mode patches."""
    params: dict
    X0: float
    Y0: float
    theta0: float
    heading_guess: float
    a_hat_L0: float
    a_hat_R0: float
    divergence_bound: float
    slip_mode: str
    slip: tuple
    xy_std: float = 0.0
    gyro_std: float = 0.0
    gyro_bias: float = 0.0
    gyro_bias_walk: float = 0.0
    noise_seed: int = 0
    # the fix stream (scenario [sensors]; all 0: a fix of every sample, on time)
    fix_rate: float = 0.0
    fix_latency: float = 0.0
    fix_phase: float = 0.0
    outage_period: float = 0.0
    outage_length: float = 0.0
    outage_start: float = 0.0
    outlier_share: float = 0.0
    outlier_size: float = 0.0
    # what feeds the control law ([run] estimator) and the EKF's tuning ([ekf];
    # "sensor" variances resolved against this run's xy_std, gyro_std)
    estimator: str = "observer"
    ekf: dict = field(default_factory=lambda: EkfTuning().model_dump())
    tag: dict = field(default_factory=dict, compare=False)  # the caller's bookkeeping


def merge_schedules(sched_L, sched_R) -> tuple:
    """((t, a_L, a_R), ...) at the union of two [(t, a), ...] schedules' times."""
    times = sorted({t for t, _ in sched_L} | {t for t, _ in sched_R})
    value = lambda pairs, t: [a for ts, a in pairs if ts <= t][-1]  # noqa: E731
    return tuple((float(t), float(value(sched_L, t)), float(value(sched_R, t))) for t in times)


def run_of(sc: Scenario) -> EngineRun:
    """The run a scenario describes."""
    s = sc.slip
    if s["kind"] == "position":
        mode, slip = "patches", (s["spacing"], s["length"], s["offset"], s["a_L"], s["a_R"])
    elif s["kind"] == "distance":
        mode, slip = "distance", merge_schedules(s["a_L"], s["a_R"])
    else:
        mode, slip = "time", merge_schedules(*slip_time_schedule(sc))
    nz = sc.noise
    return EngineRun(params=sc.gains.step_params(), X0=sc.initial["X"], Y0=sc.initial["Y"],
               theta0=sc.initial["theta"], heading_guess=sc.heading_guess,
               a_hat_L0=sc.initial["a_hat_L"], a_hat_R0=sc.initial["a_hat_R"],
               divergence_bound=sc.run["divergence_bound"], slip_mode=mode, slip=slip,
               xy_std=nz["xy_std"], gyro_std=nz["gyro_std"],
               gyro_bias=nz.get("gyro_bias", 0.0), gyro_bias_walk=nz.get("gyro_bias_walk", 0.0),
               noise_seed=int(nz["seed"]), **{k: float(sc.sensors[k]) for k in SENSOR_FIELDS},
               estimator=sc.run["estimator"], ekf=dict(sc.ekf))


def _run_struct(run: EngineRun, first: int) -> RunStruct:
    st = RunStruct(X0=run.X0, Y0=run.Y0, theta0=run.theta0, heading_guess=run.heading_guess,
                   a_hat_L0=run.a_hat_L0, a_hat_R0=run.a_hat_R0,
                   divergence_bound=run.divergence_bound, xy_std=run.xy_std,
                   gyro_std=run.gyro_std, gyro_bias=run.gyro_bias,
                   gyro_bias_walk=run.gyro_bias_walk, noise_seed=run.noise_seed,
                   slip_mode=SLIP_MODES[run.slip_mode], slip_first=first,
                   **{k: getattr(run, k) for k in SENSOR_FIELDS},
                   estimator=ESTIMATORS[run.estimator],
                   **{f"ekf_{k}": v for k, v in
                      engine_settings(run.ekf, run.xy_std, run.gyro_std).items()
                      if k in EKF_FIELDS})
    if run.slip_mode == "patches":
        (st.sand_spacing, st.sand_length, st.sand_offset, st.sand_a_L,
         st.sand_a_R) = run.slip
    else:
        st.slip_count = len(run.slip)
    return st


def _opt(x: float):
    return None if math.isnan(x) else float(x)


def metrics_dict(m: MetricsStruct, seg: np.ndarray, wheel_limit: float,
                 heading: bool = True) -> dict:
    """The C metrics in the layout of `metrics.compute`."""
    out = {"completed": m.stop_reason == 0, "samples": int(m.samples)}
    if m.samples == 0:
        return out | {"rms_over_run": None, "settling_time": None}
    out.update({
        "error_norm_initial": m.error_norm_initial, "error_norm_final": m.error_norm_final,
        "error_norm_max": m.error_norm_max, "rms_over_run": m.rms_over_run,
        "rms_last_10pct": m.rms_last_10pct, "settling_time": _opt(m.settling_time),
        "settling_window_end": m.settling_window_end,
        "final_errors": {"e1": m.e1_final, "e2": m.e2_final, "e3": m.e3_final},
        "final_estimate_errors": {"a_L": m.a_L_error_final, "a_R": m.a_R_error_final},
    })
    kept = min(int(m.segments), len(seg))
    out["switches"] = [{"time": float(r[0]), "a_L": float(r[1]), "a_R": float(r[2]),
                        "peak_error_norm": float(r[3]), "estimate_reentry_delay": _opt(r[4]),
                        "steady_samples": int(r[5]), "steady_slip_rms": _opt(r[6]),
                        "steady_wheel_std": _opt(r[7]), "steady_position_rms": _opt(r[8])}
                       for r in seg[:kept]]
    if kept < m.segments:
        out["switches_total"] = int(m.segments)
    out["segments_not_reentered"] = int(m.segments_not_reentered)
    out["steady"] = {"samples": int(m.steady_samples), "slip_rms": _opt(m.steady_slip_rms),
                     "wheel_std": _opt(m.steady_wheel_std),
                     "position_rms": _opt(m.steady_position_rms)}
    out["rms_position_after_settling"] = _opt(m.rms_position_after_settling)
    out["fixes"] = {"delivered": int(m.fixes_delivered), "outliers": int(m.fixes_outliers),
                    "outlier_bound_hits": int(m.outlier_bound_hits),
                    "outage_position_max": _opt(m.outage_position_max)}
    out["wheel"] = {"peak": m.wheel_peak, "limit": float(wheel_limit),
                    "time_at_limit": m.time_at_limit}
    if heading:
        out["heading_error"] = {"initial": m.heading_initial, "max": m.heading_max,
                                "final": m.heading_final, "rms": m.heading_rms}
    return out


@dataclass
class BatchResult:
    run: EngineRun
    stop_reason: int
    stop_index: int
    last_status: int
    metrics: dict
    trace: np.ndarray | None = None


def reference_matrix(ref: dict) -> np.ndarray:
    return np.ascontiguousarray(np.column_stack([ref[c] for c in REF_COLUMNS]), dtype=float)


def _seg_capacity(runs, n: int) -> int:
    """Segments a run can have: one per schedule point plus the start (a
    switch point changes the slip once at most); patches are counted up to
    n (or PATCH_SEGMENTS in a batch of several runs)."""
    cap = 1
    for r in runs:
        cap = max(cap, len(r.slip) + 1 if r.slip_mode != "patches"
                  else (n if len(runs) == 1 else min(n, PATCH_SEGMENTS)))
    return cap


def run_batch(lib, ref: np.ndarray, Ts: float, runs: list[EngineRun], trace: bool = False,
              spec: SettleSpec = DEFAULT_SPEC, heading: bool = True) -> list[BatchResult]:
    """Run `runs` on the reference matrix `ref` (n, len(REF_COLUMNS)) with
    the loaded build `lib` (`clib.load(variant)`). `heading`
    False skips the heading-estimate error metrics (an atan2 per sample,
    13 % of a run): the metrics then have no "heading_error"."""
    n, count = len(ref), len(runs)
    cap = _seg_capacity(runs, n)
    cfg = Config(n=n, Ts=Ts, settle_rel=spec.rel, settle_floor=spec.floor,
                 estimate_band=spec.estimate_band, seg_capacity=cap,
                 heading_metrics=int(heading), **spec.samples(Ts))
    P = (lib.Params * count)()
    R = (RunStruct * count)()
    at, aL, aR = [], [], []
    for i, run in enumerate(runs):
        P[i] = lib.Params(**run.params)
        R[i] = _run_struct(run, len(at))
        if run.slip_mode != "patches":
            for p in run.slip:
                at.append(p[0])
                aL.append(p[1])
                aR.append(p[2])
    arr = lambda x: np.ascontiguousarray(x if len(x) else [0.0], dtype=float)  # noqa: E731
    M = (MetricsStruct * count)()
    seg = np.zeros((count, cap, len(SEG_COLUMNS)))
    tr = np.zeros((count, n, lib.lib.wmr_batch_columns())) if trace else None
    scratch = np.zeros(max(int(lib.lib.wmr_batch_scratch(ctypes.byref(cfg))), 1))
    clib.batch_call(lib, ctypes.byref(cfg), count, P, R, np.ascontiguousarray(ref), arr(at),
                    arr(aL), arr(aR), M, seg, tr, scratch)
    out = []
    for i, run in enumerate(runs):
        m = M[i]
        out.append(BatchResult(run, int(m.stop_reason), int(m.samples), int(m.last_status),
                               metrics_dict(m, seg[i], run.params["wheel_limit"], heading),
                               None if tr is None else tr[i, : m.samples]))
    return out


def fix_error(lib, run: EngineRun, k: int) -> tuple[float, float, bool]:
    """The error the engine adds to the fix describing sample k (its noise
    and, for a share of fixes, an outlier) and whether it is an outlier."""
    dx, dy = ctypes.c_double(), ctypes.c_double()
    out = lib.lib.wmr_batch_fix_error(ctypes.byref(_run_struct(run, 0)), k, ctypes.byref(dx),
                                      ctypes.byref(dy))
    return dx.value, dy.value, bool(out)


def noise_arrays(lib, run: EngineRun, Ts: float, n: int) -> dict[str, np.ndarray]:
    """The noise the engine adds in `run` (X, Y, gyro offset incl. bias)."""
    out = np.zeros((n, 3))
    lib.lib.wmr_batch_noise(ctypes.byref(_run_struct(run, 0)), Ts, n, out)
    return {"X": out[:, 0].copy(), "Y": out[:, 1].copy(), "gyro": out[:, 2].copy()}


__all__ = ["BatchResult", "EngineRun", "fix_error", "merge_schedules", "metrics_dict",
           "noise_arrays", "reference_matrix", "run_batch", "run_of"]
