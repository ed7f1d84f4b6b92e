"""Gain tuning: coordinate descent on log-spaced grids, each candidate
simulated with the generated C step in the loop.

A tuning spec (TOML) names scenarios, the metric to minimise (summed over
them; a run that diverges or leaves the metric undefined counts as +inf),
and for each gain to tune its [low, high] range. Every candidate must pass
the derived sign conditions (`design.verify.require_valid_gains`), so a
tuned gains file is always one `wmrslip verify` accepts.
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wmrslip.design.config import GAINS_SCHEMA, ConfigError, Gains, check_table, positive, read_toml
from wmrslip.design.verify import require_valid_gains

from . import metrics
from .scenario import Scenario, load_scenario
from .sim import run_c

OBJECTIVES = ("rms_over_run", "rms_last_10pct", "error_norm_final", "settling_time")
NUMERIC_GAINS = tuple(k for keys in GAINS_SCHEMA.values() for k, (kind, _, _) in keys.items()
                      if kind == "number")

SPEC_SCHEMA = {
    "name": ("string", None, "a name for the tuning run"),
    "scenarios": ("list", None, "a list of scenario files, relative to the spec"),
    "objective": ("choice", OBJECTIVES, "one of " + ", ".join(OBJECTIVES)),
}
SEARCH_SCHEMA = {
    "points": ("number", lambda x: positive(x) and x >= 3 and x == int(x),
               "a whole number of grid points >= 3"),
    "sweeps": ("number", lambda x: positive(x) and x == int(x), "a positive whole number"),
}


@dataclass(frozen=True)
class TuneSpec:
    name: str
    source: str
    scenarios: tuple[Scenario, ...]
    objective: str
    ranges: dict[str, tuple[float, float]]
    points: int
    sweeps: int


def load_spec(path: str | Path) -> TuneSpec:
    path = Path(path)
    data = read_toml(path)
    src = path.name
    top = {k: v for k, v in data.items() if k not in ("parameters", "search")}
    unknown = sorted(set(data) - {*SPEC_SCHEMA, "parameters", "search"})
    if unknown:
        raise ConfigError(f"{src}: unknown key '{unknown[0]}'")
    for key in ("parameters", "search"):
        if key not in data:
            raise ConfigError(f"{src}: missing table [{key}]")
    lists = {k: v for k, v in top.items() if SPEC_SCHEMA.get(k, ("",))[0] == "list"}
    head = check_table({k: v for k, v in top.items() if k not in lists},
                       {k: s for k, s in SPEC_SCHEMA.items() if s[0] != "list"}, src)
    files = top.get("scenarios")
    if not isinstance(files, list) or not files or not all(isinstance(f, str) for f in files):
        raise ConfigError(f"{src}.scenarios: expected a non-empty list of scenario files")
    search = check_table(data["search"], SEARCH_SCHEMA, f"{src}: [search]")
    ranges = {}
    if not isinstance(data["parameters"], dict) or not data["parameters"]:
        raise ConfigError(f"{src}: [parameters]: expected at least one gain = [low, high]")
    for gain, rng in data["parameters"].items():
        where = f"{src}: [parameters].{gain}"
        if gain not in NUMERIC_GAINS:
            raise ConfigError(f"{where}: not a numeric gain (allowed: {', '.join(NUMERIC_GAINS)})")
        ok = (isinstance(rng, list) and len(rng) == 2
              and all(isinstance(x, int | float) and not isinstance(x, bool) for x in rng))
        if not ok or not (0 < rng[0] < rng[1] and math.isfinite(rng[1])):
            raise ConfigError(f"{where}: expected [low, high] with 0 < low < high, got {rng!r}")
        ranges[gain] = (float(rng[0]), float(rng[1]))
    scenarios = tuple(load_scenario(path.parent / f) for f in files)
    return TuneSpec(head["name"], src, scenarios, head["objective"], ranges,
                    int(search["points"]), int(search["sweeps"]))


def objective(spec: TuneSpec, values: dict[str, float]) -> float:
    """Sum of the spec's metric over its scenarios with `values` applied."""
    total = 0.0
    for sc in spec.scenarios:
        try:
            require_valid_gains(sc.gains.replace(**values), sc.source)
        except ConfigError:
            return math.inf
        res = run_c(sc.with_gains(**values))
        m = metrics.compute(res)
        val = m.get(spec.objective)
        if not res.completed or val is None or not math.isfinite(val):
            return math.inf
        total += val
    return total


def tune(spec: TuneSpec) -> dict:
    """Coordinate descent: for each gain in turn, the best point of its log
    grid with the others fixed; `sweeps` passes. Starts from the first
    scenario's gains (clipped into the ranges)."""
    base = spec.scenarios[0].gains
    best = {g: float(np.clip(getattr(base, g), lo, hi)) for g, (lo, hi) in spec.ranges.items()}
    start = {g: getattr(base, g) for g in spec.ranges}
    history = [{"sweep": 0, "values": dict(start), "objective": objective(spec, start)}]
    best_val = objective(spec, best)
    for sweep in range(1, spec.sweeps + 1):
        for gain, (lo, hi) in spec.ranges.items():
            for x in np.geomspace(lo, hi, spec.points):
                trial = {**best, gain: float(x)}
                val = objective(spec, trial)
                if val < best_val:
                    best, best_val = trial, val
        history.append({"sweep": sweep, "values": dict(best), "objective": best_val})
    return {"name": spec.name, "objective": spec.objective, "start": history[0],
            "best": {"values": best, "objective": best_val}, "history": history}


def tuned_gains(spec: TuneSpec, result: dict) -> Gains:
    gains = spec.scenarios[0].gains.replace(**result["best"]["values"])
    return require_valid_gains(gains, spec.source)
