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
from typing import Literal

import numpy as np

from pydantic import Field, model_validator

from wmrslip.design.config import Gains
from wmrslip.design.validation import (
    ConfigError,
    Count,
    Pair,
    StrictModel,
    Text,
    load_model,
    read_toml,
)
from wmrslip.design.verify import require_valid_gains

from . import metrics
from .scenario import Scenario, load_scenario
from .sim import run_c

OBJECTIVES = ("rms_over_run", "rms_last_10pct", "error_norm_final", "settling_time")
# The gains a candidate can change. Not: Ts, wheel_limit, law, omega_source
# (the scenario's [run] sets them, so every candidate would score the same),
# the geometry b, r (measured, not tuned), the bounds a_min, a_max, the
# speed box, epsilon and the envelope (declarations, not gains).
TUNABLE = ("k1", "k2", "k3", "rho_L", "rho_R", "gamma", "L")
# Limits (README "Limits"): the number of closed-loop runs a spec may ask for.
MAX_POINTS = 101
MAX_SWEEPS = 20
MAX_SCENARIOS = 32
MAX_RUNS = 20_000          # scenarios x (1 + parameters x points x sweeps)


def _range(name: str):
    return Field(default=None, description=f"[low, high] of {name}, 0 < low < high, "
                 "searched on a log grid")


class Parameters(StrictModel):
    """The gains to tune, each as [low, high]."""

    k1: Pair("[low, high] of k1") | None = _range("k1")
    k2: Pair("[low, high] of k2") | None = _range("k2")
    k3: Pair("[low, high] of k3") | None = _range("k3")
    rho_L: Pair("[low, high] of rho_L") | None = _range("rho_L")
    rho_R: Pair("[low, high] of rho_R") | None = _range("rho_R")
    gamma: Pair("[low, high] of gamma") | None = _range("gamma")
    L: Pair("[low, high] of L") | None = _range("L")

    @model_validator(mode="before")
    @classmethod
    def _tunable(cls, data):
        from wmrslip.design.config import GAINS_SECTIONS

        if isinstance(data, dict):
            gains = {k for keys in GAINS_SECTIONS.values() for k in keys}
            for key in data:
                if key in gains and key not in TUNABLE:
                    raise ValueError(f"{key}: not tunable (tunable: {', '.join(TUNABLE)}); "
                                     "Ts, wheel_limit, law and omega_source are the "
                                     "scenario's [run] settings")
        return data

    @model_validator(mode="after")
    def _ranges(self):
        given = self.ranges()
        if not given:
            raise ValueError("expected at least one gain = [low, high]")
        for key, (lo, hi) in given.items():
            if not 0 < lo < hi:
                raise ValueError(f"{key}: expected [low, high] with 0 < low < high, got "
                                 f"{[lo, hi]}")
        return self

    def ranges(self) -> dict[str, tuple[float, float]]:
        return {k: (float(v[0]), float(v[1])) for k in TUNABLE
                if (v := getattr(self, k)) is not None}


class Search(StrictModel):
    points: Count("grid points per gain", ge=3, le=MAX_POINTS)
    sweeps: Count("coordinate-descent passes", ge=1, le=MAX_SWEEPS)


class TuneSpecFile(StrictModel):
    """A tuning spec: scenarios, the metric to minimise, gain ranges, search."""

    name: Text("a name for the tuning run", max_length=200)
    scenarios: list[Text("scenario file, relative to the spec")] = Field(
        min_length=1, max_length=MAX_SCENARIOS)
    objective: Literal[OBJECTIVES]  # type: ignore[valid-type]
    parameters: Parameters
    search: Search

    @model_validator(mode="after")
    def _runs(self):
        n = len(self.scenarios) * (1 + len(self.parameters.ranges()) * self.search.points
                                   * self.search.sweeps)
        if n > MAX_RUNS:
            raise ValueError(f"[search]: {n} closed-loop runs (scenarios x parameters x points "
                             f"x sweeps), above the limit of {MAX_RUNS}")
        return self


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
    src = path.name
    data = read_toml(path)
    m = load_model(TuneSpecFile, data, src)
    ranges = m.parameters.ranges()
    ranges = {k: ranges[k] for k in data["parameters"]}  # the file's order
    scenarios = tuple(load_scenario(path.parent / f) for f in m.scenarios)
    return TuneSpec(m.name, src, scenarios, m.objective, ranges, m.search.points,
                    m.search.sweeps)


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
