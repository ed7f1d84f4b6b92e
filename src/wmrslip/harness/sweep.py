"""Monte Carlo sweeps on the batch engine: draw runs from a sweep spec, run
them in chunks on local processes or a Dask cluster, summarise per law.

Run i of a sweep draws everything it varies from its own generator, NumPy's
Philox keyed by (seed, i), and its noise from the engine's counter-based
generator with a seed drawn there: run i is the same on any worker, in any
order, so the summary does not depend on how the work was split. Every
(law, omega source, observer variant) combination runs the same scenarios
(paired comparison).

Classes: converged (`metrics.converged`, `metrics.verdict`'s "converged":
the tracking settled in the window before the first switch, final ||e|| <=
converged_bound, and the slip estimates re-entered their band in every slip
segment), bounded (completed otherwise), diverged (stopped early: left the
divergence bound or a step error). Beside them: the share whose tracking
settled whatever the estimates did, the share of switches after which the
estimates re-entered, and the re-entry time of every switch (p50 / p95).
"""

import math
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import cache, lru_cache
from pathlib import Path

import numpy as np

from wmrslip.config.base import ConfigError
from wmrslip.config.conditions import require_valid_gains
from wmrslip.config.gains import read_toml
from wmrslip.config.scenario import load_scenario, reference_arrays
from wmrslip.config.sweep import CLASSES, PERCENTILE_KEYS, SweepSpec
from wmrslip.harness import batch, clib, metrics
from wmrslip.harness.engine_abi import SENSOR_FIELDS
from wmrslip.harness.sim import build_of, run_c

CHUNK = 25  # runs per task: a few tenths of a second of work each


@dataclass(frozen=True)
class Job:
    """One task: what a worker needs to rebuild and run its runs."""
    spec: SweepSpec
    base_dir: str
    law: str
    omega_source: str
    indices: tuple[int, ...]
    gains: tuple[tuple[str, float], ...] = ()  # gain overrides (a tuning candidate,
    #                                             the spec's observer variant)
    # The heading-estimate error metrics (13 % of a run): no record reads
    # them; write_worst replays the worst runs, which have them.
    heading_metrics: bool = False
    estimator: str = "observer"  # what feeds the control law ([run] estimator)


@lru_cache(maxsize=256)
def _base(base_dir: str, file: str, law: str, omega_source: str,
          gains: tuple[tuple[str, float], ...] = (), estimator: str = "observer"):
    sc = load_scenario(Path(base_dir) / file).with_run(law=law, omega_source=omega_source,
                                                       estimator=estimator)
    if gains:
        sc = sc.with_gains(**dict(gains))
    return sc, batch.run_of(sc)


@cache
def _reference(base_dir: str, file: str):
    sc = load_scenario(Path(base_dir) / file)
    return batch.reference_matrix(reference_arrays(sc)), sc.gains.Ts


def _schedule(g, s) -> tuple:
    """One wheel's [(at, a)...]: from (0, 1) (no slip), then s.switches
    switches at sorted uniform `at` with a_k = 1/(1 - i_k) (14)."""
    m = int(g.integers(s.switches[0], s.switches[1], endpoint=True))
    at = np.sort(g.uniform(s.at[0], s.at[1], m))
    a = 1.0 / (1.0 - np.clip(g.uniform(s.i[0], s.i[1], m), s.i[0], s.i[1]))
    pairs, last = [(0.0, 1.0)], 0.0
    for t, v in zip(at.tolist(), a.tolist(), strict=True):
        if t > last:  # strictly increasing from 0 (a tie has probability 0)
            pairs.append((t, v))
            last = t
    return tuple(pairs)


NOISE_KEYS = ("xy_std", "gyro_std", "gyro_bias", "gyro_bias_walk")


def draw_run(spec: SweepSpec, index: int, base_dir: str, law: str, omega_source: str,
             gains: tuple[tuple[str, float], ...] = (), estimator: str = "observer"):
    """Run `index` of the sweep for one law and omega source (and gains and
    estimator): the same draws whichever the estimator (paired comparison)."""
    file = spec.scenarios[index % len(spec.scenarios)]
    sc, base = _base(base_dir, file, law, omega_source, gains, estimator)
    g = np.random.Generator(np.random.Philox(key=(spec.seed << 64) | index))
    # lo == hi gives lo; the clip keeps a draw that rounds past hi inside [lo, hi]
    # (what check_spec checked)
    u = lambda r: min(max(float(g.uniform(r[0], r[1])), r[0]), r[1])  # noqa: E731
    ini, nz, sl = spec.initial, spec.noise, spec.slip
    changes = {"X0": base.X0 + u(ini.dX), "Y0": base.Y0 + u(ini.dY),
               "theta0": base.theta0 + u(ini.dtheta),
               "heading_guess": base.heading_guess + u(ini.heading_guess_error)}
    for k in NOISE_KEYS:  # not given: the base scenario's (drawn anyway: the same stream)
        r = getattr(nz, k)
        v = u(r if r is not None else (0.0, 0.0))
        changes[k] = v if r is not None else getattr(base, k)
    wl = u(spec.run.wheel_limit) if spec.run.wheel_limit is not None else None
    changes["noise_seed"] = int(g.integers(0, 2**53))
    schedules = None
    if sl.by != "scenario":
        schedules = (_schedule(g, sl), _schedule(g, sl))
        changes.update(slip_mode=sl.by, slip=batch.merge_schedules(*schedules))
    if wl is not None:
        changes["params"] = dict(base.params, wheel_limit=wl)
    # the fix stream last: sweeps without [sensors] draw what they drew before
    for k in SENSOR_FIELDS:
        if (r := getattr(spec.sensors, k)) is not None:
            changes[k] = u(r)
    tag = {"index": index, "scenario": file, "schedules": schedules}
    return replace(base, **changes, tag=tag)


INITIAL_KEYS = {"dX": "X", "dY": "Y", "dtheta": "theta", "heading_guess_error": "heading_guess"}


def _check_sensor_ranges(spec: SweepSpec, sc, file: str, source: str) -> None:
    """The fix streams a spec draws keep each base scenario valid: the
    largest rate and latency against its Ts, an outage shorter than its period."""
    given = {k: getattr(spec.sensors, k) for k in SENSOR_FIELDS
             if getattr(spec.sensors, k) is not None}
    if not given:
        return
    worst = {**sc.sensors, **{k: r[1] for k, r in given.items()}}
    if "outage_period" in given:  # the shortest period with the longest outage
        worst["outage_period"] = given["outage_period"][0]
    try:
        sc.with_sensors(**worst)
    except ConfigError as exc:
        raise ConfigError(f"{source}: [sensors]: its ranges make an invalid run of {file}: "
                          f"{exc}") from None


def check_spec(spec: SweepSpec, base_dir: Path, source: str) -> None:
    """Before any run: every base scenario loads, its gains pass for every
    law and omega source of the spec, and both ends of each initial offset
    keep it a valid scenario (inside the gains' envelope and the model's
    bounds), so every drawn run is a scenario file `simulate` loads (the
    spec's absolute ranges are bounded by the scenario model in sweep_spec).
    The constraints are per quantity, so the ends of each range suffice.
    Without `observers` the base scenarios must share one observer variant
    (a summary row is one variant)."""
    scenarios = {file: load_scenario(base_dir / file) for file in spec.scenarios}
    own = {sc.gains.variant for sc in scenarios.values()}
    if spec.observers is None and len(own) > 1:
        raise ConfigError(f"{source}: observers: the base scenarios use the observer variants "
                          f"{', '.join(sorted(own))}; name the variants to compare in observers")
    for file, sc in scenarios.items():
        for law in spec.laws:
            for src in spec.omega_sources:
                for obs in spec.observers or [sc.gains.variant]:
                    require_valid_gains(
                        sc.with_run(law=law, omega_source=src).with_gains(variant=obs).gains,
                        f"{source}: {file} with law {law}, omega source {src}, observer {obs}")
        _check_sensor_ranges(spec, sc, file, source)
        base = {"X": sc.initial["X"], "Y": sc.initial["Y"], "theta": sc.initial["theta"],
                "heading_guess": sc.heading_guess}
        for key, field in INITIAL_KEYS.items():
            for v in getattr(spec.initial, key):
                try:
                    sc.with_initial(**{field: base[field] + v})
                except ConfigError as exc:
                    raise ConfigError(f"{source}: [initial].{key}: an offset of {v:g} makes "
                                      f"an invalid run of {file}: {exc}") from None


def classify(res: batch.BatchResult, bound: float) -> str:
    if res.stop_reason != 0:
        return "diverged"
    return "converged" if metrics.converged(res.metrics, bound) else "bounded"


def record(res: batch.BatchResult, bound: float, Ts: float) -> dict:
    """What the summary keeps of one run. Switches are the slip segments
    after the first (the first begins at the start); each switch's
    re-entry delay is kept for the sweep's pooled percentiles."""
    m = res.metrics
    segs = m.get("switches", [])
    delays = [s["estimate_reentry_delay"] for s in segs[1:]]
    finite = [d for d in delays if d is not None]
    total = m.get("switches_total", len(segs))  # segments, counted beyond the table
    failed = m.get("segments_not_reentered", 0)
    first_failed = bool(segs) and segs[0]["estimate_reentry_delay"] is None
    return {"index": res.run.tag["index"], "scenario": res.run.tag["scenario"],
            "class": classify(res, bound),
            "tracking_settled": res.stop_reason == 0 and metrics.tracking_settled(m, bound),
            "stop_time": None if res.stop_reason == 0 else res.stop_index * Ts,
            "settling_time": m.get("settling_time"), "rms_over_run": m.get("rms_over_run"),
            "error_norm_final": m.get("error_norm_final"),
            "wheel_peak": m["wheel"]["peak"] if "wheel" in m else None,
            "switches": max(total - 1, 0), "reentry_max": max(finite) if finite else None,
            # the gyro-bias goal: both slip estimates within 1e-3 by the end of the run
            "estimate_error_final": (max(abs(e) for e in m["final_estimate_errors"].values())
                                     if "final_estimate_errors" in m else None),
            "reentry_never": failed - int(first_failed),
            "initial_reentered": not first_failed,
            "reentry_delays": finite,
            # steady: the last 10 s before each switch (metrics.SettleSpec)
            **{f"steady_{k}": m["steady"][k] if "steady" in m else None
               for k in ("samples", "slip_rms", "wheel_std", "position_rms")},
            "rms_position_after_settling": m.get("rms_position_after_settling"),
            # the outage/outlier goal: the largest distance to the reference in an
            # outage after t_s, and the outlier episodes that drove an estimate to a bound
            "outage_position_max": m["fixes"]["outage_position_max"] if "fixes" in m else None,
            "outlier_bound_hits": m["fixes"]["outlier_bound_hits"] if "fixes" in m else 0}


def run_job(job: Job) -> tuple[list[dict], float]:
    """A worker's task: the job's runs through the batch engine, grouped by
    base scenario (one reference per call). Returns the records and the
    CPU seconds the worker spent on them. The job's own `worst` records keep
    the run's metrics (`_metrics`): the sweep's worst runs are among them
    (the same total order), and write_worst checks its replays against them."""
    cpu0 = time.process_time()
    lib = None
    out, full = {}, {}
    by_file: dict[str, list] = {}
    for i in job.indices:
        run = draw_run(job.spec, i, job.base_dir, job.law, job.omega_source, job.gains,
                       job.estimator)
        by_file.setdefault(run.tag["scenario"], []).append(run)
    for file, runs in by_file.items():
        if lib is None:  # the build of the job's law (and the scenario's observer)
            lib = clib.load(build_of(_base(job.base_dir, file, job.law, job.omega_source,
                                           job.gains)[0]))
        ref, Ts = _reference(job.base_dir, file)
        for res in batch.run_batch(lib, ref, Ts, runs, heading=job.heading_metrics):
            out[res.run.tag["index"]] = record(res, job.spec.report.converged_bound, Ts)
            full[res.run.tag["index"]] = res.metrics
    recs = [out[i] for i in job.indices]
    for r in sorted(recs, key=_severity)[: job.spec.report.worst]:
        r["_metrics"] = full[r["index"]]
    return recs, time.process_time() - cpu0


def overrides(spec: SweepSpec, gains: dict | None = None) -> list[tuple]:
    """The gains overrides of each observer variant the spec compares (one
    entry, `gains` alone, when it names none: the base scenarios' own)."""
    variants = spec.observers or [None]
    return [tuple(sorted({**(gains or {}), **({"variant": v} if v else {})}.items()))
            for v in variants]


def jobs_for(spec: SweepSpec, base_dir: Path, gains: dict | None = None) -> list[Job]:
    return [Job(spec, str(base_dir), law, src, tuple(range(lo, min(lo + CHUNK, spec.runs))), g,
                estimator=est)
            for est in spec.estimators for law in spec.laws for src in spec.omega_sources
            for g in overrides(spec, gains) for lo in range(0, spec.runs, CHUNK)]


def observer_of(job: Job) -> str:
    """The observer variant a job's runs use (all its base scenarios': check_spec)."""
    return _base(job.base_dir, job.spec.scenarios[0], job.law, job.omega_source,
                 job.gains)[0].gains.variant


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


class _Serial:
    """The jobs in this process, in order."""

    def map(self, jobs):
        for i, job in enumerate(jobs):
            yield i, run_job(job)


class _Dask:
    """The jobs on a Dask cluster, yielded as they finish."""

    def __init__(self, client):
        self.client = client

    def map(self, jobs):
        from dask.distributed import as_completed

        futures = self.client.map(run_job, jobs, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            yield index[fut.key], fut.result()


@contextmanager
def engine(workers: int = 1, scheduler: str | None = None):
    """Where jobs run: an existing Dask cluster (`scheduler` address), a
    LocalCluster of `workers` processes on loopback, or this process when
    workers == 1. The same `run_job` on each."""
    if scheduler is None and workers <= 1:
        yield _Serial()
        return
    from dask.distributed import Client, LocalCluster

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None)
    client = Client(scheduler if scheduler is not None else cluster)
    try:
        yield _Dask(client)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def execute(jobs: list[Job], workers: int = 1, scheduler: str | None = None,
            progress: bool = True, where=None) -> tuple[list[list[dict]], float]:
    """Every job's records, in job order (whatever order they finish in), on
    `where` (an `engine`) or on a new engine(workers, scheduler); and the
    workers' CPU seconds."""
    from tqdm import tqdm

    if where is None:
        with engine(workers, scheduler) as eng:
            return execute(jobs, progress=progress, where=eng)
    total = sum(len(j.indices) for j in jobs)
    results: dict[int, list[dict]] = {}
    cpu = 0.0
    with tqdm(total=total, unit="run", desc="sweep", disable=not progress or None,
              smoothing=0.1) as bar:
        for i, (recs, seconds) in where.map(jobs):
            results[i] = recs
            cpu += seconds
            bar.update(len(jobs[i].indices))
    return [results[i] for i in range(len(jobs))], cpu


def _percentiles(values) -> dict:
    x = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if len(x) == 0:
        return {"count": 0, "p50": None, "p95": None, "max": None}
    return {"count": int(len(x)), "p50": float(np.percentile(x, 50)),
            "p95": float(np.percentile(x, 95)), "max": float(np.max(x))}


def reentry_percentiles(recs) -> dict:
    """The re-entry time of every switch of the sweep, pooled over runs, a
    switch never re-entered counting as infinitely late: a percentile that
    falls on one is None ("never"). `count`: the switches (not only the
    re-entered ones), so a percentile cannot hide the failures. The
    percentiles are order statistics (no interpolation across a never)."""
    times = sorted(d for r in recs for d in r["reentry_delays"])
    total = sum(r["switches"] for r in recs)
    if total == 0:
        return {"count": 0, "p50": None, "p95": None, "max": None}

    def q(p):  # the ceil(p n)-th smallest (the nearest-rank definition)
        rank = max(math.ceil(p * total), 1)
        return float(times[rank - 1]) if rank <= len(times) else None
    return {"count": total, "p50": q(0.5), "p95": q(0.95),
            "max": q(1.0) if len(times) == total else None}


def pooled_steady(recs) -> dict:
    """The steady windows of every run pooled: RMS of the relative
    slip-estimate errors, the wheel-speed standard deviation (within-window
    variances pooled) and the RMS distance to the reference."""
    n = sum(r["steady_samples"] or 0 for r in recs)
    if n == 0:
        return {"samples": 0, "slip_rms": None, "wheel_std": None, "position_rms": None}
    pool = lambda k: math.sqrt(sum(r["steady_samples"] * r[k] ** 2  # noqa: E731
                                   for r in recs if r["steady_samples"]) / n)
    return {"samples": n, "slip_rms": pool("steady_slip_rms"),
            "wheel_std": pool("steady_wheel_std"), "position_rms": pool("steady_position_rms")}


def _severity(r: dict):
    rms = r["rms_over_run"]
    return (CLASSES.index(r["class"]) * -1, -(rms if rms is not None else math.inf), r["index"])


def summarise(spec: SweepSpec, jobs: list[Job], results: list[list[dict]]) -> list[dict]:
    """Per (law, omega source, observer, estimator): shares, percentiles,
    worst runs (records)."""
    groups: dict[tuple[str, str, str, str], list[dict]] = {}
    for job, recs in zip(jobs, results, strict=True):
        groups.setdefault((job.law, job.omega_source, observer_of(job), job.estimator),
                          []).extend(recs)
    out = []
    for (law, src, obs, est), recs in groups.items():
        recs.sort(key=lambda r: r["index"])
        n = len(recs)
        counts = {c: sum(r["class"] == c for r in recs) for c in CLASSES}
        worst = sorted(recs, key=_severity)[: spec.report.worst]
        chosen = {r["index"] for r in worst}
        for r in recs:
            if r["index"] not in chosen:
                r.pop("_metrics", None)
        switches = sum(r["switches"] for r in recs)
        never = sum(r["reentry_never"] for r in recs)
        settled = sum(r["tracking_settled"] for r in recs)
        out.append({"law": law, "omega_source": src, "observer": obs, "estimator": est,
                    "runs": n, **counts,
                    **{f"share_{c}": counts[c] / n for c in CLASSES},
                    "tracking_settled": settled, "share_tracking_settled": settled / n,
                    "percentiles": {**{k: _percentiles(r[k] for r in recs)
                                       for k in PERCENTILE_KEYS},
                                    "reentry": reentry_percentiles(recs)},
                    "switches": switches, "reentry_never": never,
                    "share_reentered": (switches - never) / switches if switches else None,
                    "initial_not_reentered": sum(not r["initial_reentered"] for r in recs),
                    "outlier_bound_hits": sum(r["outlier_bound_hits"] for r in recs),
                    "steady": pooled_steady(recs),
                    "worst": worst, "_records": recs})
    return out


def first_by_estimator(summary: list[dict]) -> dict[str, dict]:
    """The first combination of each estimator ("observer", "ekf") of a
    summary: the rows a sweep that runs both compares (the same draws)."""
    rows: dict[str, dict] = {}
    for combo in summary:
        rows.setdefault(combo.get("estimator", "observer"), combo)
    return rows


# -- replayable worst runs -------------------------------------------------------

def scenario_document(spec: SweepSpec, base_dir: Path, run: batch.EngineRun, law: str,
                      omega_source: str, observer: str, out_dir: Path, title: str) -> dict:
    """The run as a scenario file's content (base scenario's file with the
    run's draws filled in); `simulate` on it replays the run exactly."""
    file = run.tag["scenario"]
    raw = read_toml(Path(base_dir) / file)
    doc = {k: v for k, v in raw.items()}
    variant = f"_{observer}" if spec.observers else ""  # the spec compares variants
    estimator = f"_{run.estimator}" if len(spec.estimators) > 1 else ""
    doc["name"] = f"{spec.name}_{law}_{omega_source}{variant}{estimator}_run{run.tag['index']}"
    doc["description"] = title
    doc["initial"] = {**raw["initial"], "X": run.X0, "Y": run.Y0, "theta": run.theta0,
                      "heading_guess": run.heading_guess, "a_hat_L": run.a_hat_L0,
                      "a_hat_R": run.a_hat_R0}
    if run.tag["schedules"] is not None:
        sL, sR = run.tag["schedules"]
        doc["slip"] = {"kind": run.slip_mode, "a_L": [list(p) for p in sL],
                       "a_R": [list(p) for p in sR]}
    doc["noise"] = {"xy_std": run.xy_std, "gyro_std": run.gyro_std, "gyro_bias": run.gyro_bias,
                    "gyro_bias_walk": run.gyro_bias_walk, "seed": run.noise_seed}
    doc["sensors"] = {k: getattr(run, k) for k in SENSOR_FIELDS}
    gains_file = (Path(base_dir) / file).parent / raw["gains"]["file"]
    doc["gains"] = {**raw["gains"], "file": os.path.relpath(gains_file.resolve(),
                                                            out_dir.resolve())}
    if spec.observers:
        doc["gains"]["overrides"] = {**raw["gains"].get("overrides", {}), "variant": observer}
    doc["run"] = {**raw["run"], "law": law, "omega_source": omega_source,
                  "estimator": run.estimator, "wheel_limit": float(run.params["wheel_limit"])}
    return doc


def write_worst(spec: SweepSpec, base_dir: Path, summary: list[dict], out_dir: Path) -> None:
    """Each combination's worst runs as scenario files under out_dir/worst,
    each replayed as `simulate` runs it: its metrics (the heading error's
    too) go into the summary, and every figure the sweep's own run gave
    (kept by run_job) must come out again, or the sweep fails."""
    import tomli_w

    folder = out_dir / "worst"
    folder.mkdir(parents=True, exist_ok=True)
    for combo in summary:
        law, src, obs = combo["law"], combo["omega_source"], combo["observer"]
        est = combo["estimator"]
        gains = (("variant", obs),) if spec.observers else ()
        for rank, rec in enumerate(combo["worst"], 1):
            run = draw_run(spec, rec["index"], str(base_dir), law, src, gains, est)
            fed = ("the EKF's estimates" if est == "ekf"
                   else f"observer {obs} fed omega {src}")
            title = (f"Worst run {rank} of sweep {spec.name} ({law} law, {fed}): run "
                     f"{rec['index']}, seed {spec.seed}, {rec['class']}. "
                     "Replay: wmrslip simulate FILE")
            doc = scenario_document(spec, base_dir, run, law, src, obs, folder, title)
            path = folder / f"{doc['name']}.toml"
            path.write_text(f"# {title}\n" + tomli_w.dumps(doc))
            rec["file"] = str(Path("worst") / path.name)
            own, replayed = rec.pop("_metrics"), run_c(load_scenario(path), trace=False).metrics
            if any(replayed.get(k) != v for k, v in own.items()):
                raise RuntimeError(f"worst run {rec['index']} of sweep {spec.name} does not "
                                   f"replay from {path.name}")
            rec["metrics"] = replayed
