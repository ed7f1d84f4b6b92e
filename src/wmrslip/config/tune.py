"""Tuning specs (TOML): the gains to tune and their ranges, the sweeps
that score a candidate, the objectives and constraints (`wmrslip tune`)."""

from typing import Annotated, Literal

from pydantic import Field, model_validator

from wmrslip.config.base import Count, Number, Pair, StrictModel, Text
from wmrslip.config.gains import GAINS_SECTIONS, WHEEL_MAX
from wmrslip.config.sweep import CLASSES, PERCENTILE_KEYS, POOLED_KEYS, SHARES
from wmrslip.program.step import LAWS, OBSERVERS, OMEGA_SOURCES

# The gains a candidate can change. Not: Ts, wheel_limit, law, omega_source
# (run settings), the observer variant (a design choice the spec fixes), the
# geometry b, r (measured, not tuned), the bounds a_min, a_max, the speed
# box, epsilon and the envelope (declarations, not gains). rho_b acts only
# in the bias-estimating observer.
TUNABLE = ("k1", "k2", "k3", "rho_L", "rho_R", "gamma", "gamma_v", "L", "rho_b")
SHARE_METRICS = tuple(f"share_{c}" for c in CLASSES + SHARES)
STAT_METRICS = tuple(f"{k}.{q}" for k in PERCENTILE_KEYS + POOLED_KEYS
                     for q in ("p50", "p95", "max"))
# reentry_never: switches after which an estimate never re-entered the 2 % band
METRICS = SHARE_METRICS + STAT_METRICS + ("reentry_never",)
MAX_TRIALS = 100_000  # limits (docs/configuration.md, "Limits")
MAX_TUNE_RUNS = 100_000  # runs per sweep and trial


def _range(name: str):
    return Field(default=None, description=f"[low, high] of {name}, 0 < low < high, "
                 "sampled log-uniformly")


class Parameters(StrictModel):
    """The gains to tune, each as [low, high]."""

    k1: Pair("[low, high] of k1") | None = _range("k1")
    k2: Pair("[low, high] of k2") | None = _range("k2")
    k3: Pair("[low, high] of k3") | None = _range("k3")
    rho_L: Pair("[low, high] of rho_L") | None = _range("rho_L")
    rho_R: Pair("[low, high] of rho_R") | None = _range("rho_R")
    gamma: Pair("[low, high] of gamma") | None = _range("gamma")
    gamma_v: Pair("[low, high] of gamma_v") | None = _range("gamma_v")
    L: Pair("[low, high] of L") | None = _range("L")
    rho_b: Pair("[low, high] of rho_b") | None = _range("rho_b")

    @model_validator(mode="before")
    @classmethod
    def _tunable(cls, data):
        if isinstance(data, dict):
            gains = {k for keys in GAINS_SECTIONS.values() for k in keys}
            for key in data:
                if key in gains and key not in TUNABLE:
                    raise ValueError(f"{key}: not tunable (tunable: {', '.join(TUNABLE)}); "
                                     "Ts, wheel_limit, law and omega_source are run settings")
        return data

    @model_validator(mode="after")
    def _ranges(self):
        given = self.ranges()
        if not given:
            raise ValueError("no gain to tune: give at least one gain = [low, high]")
        for k, (lo, hi) in given.items():
            if not 0 < lo < hi:
                raise ValueError(f"{k}: expected 0 < low < high, got [{lo}, {hi}]")
        return self

    def ranges(self) -> dict[str, tuple[float, float]]:
        return {k: (float(v[0]), float(v[1])) for k in TUNABLE
                if (v := getattr(self, k)) is not None}


class Objective(StrictModel):
    sweep: Text("the [sweeps] entry the metric is measured on", max_length=64)
    metric: Literal[METRICS]  # type: ignore[valid-type]
    direction: Literal["minimize", "maximize"]


class Constraint(StrictModel):
    """A metric bound every kept candidate must meet (Optuna's constraints:
    infeasible trials rank behind feasible ones)."""
    sweep: Text("the [sweeps] entry the metric is measured on", max_length=64)
    metric: Literal[METRICS]  # type: ignore[valid-type]
    at_most: Number("upper bound of the metric", ge=-1e12, le=1e12) | None = None
    at_least: Number("lower bound of the metric", ge=-1e12, le=1e12) | None = None

    @model_validator(mode="after")
    def _one(self):
        if (self.at_most is None) == (self.at_least is None):
            raise ValueError("give exactly one of at_most, at_least")
        return self

    def violation(self, value: float) -> float:
        """<= 0 where the bound holds (Optuna's convention)."""
        return value - self.at_most if self.at_most is not None else self.at_least - value


class SampledBounds(StrictModel):
    """Margins of the sampled loop every candidate must keep (else it is a
    pruned trial): at the converged motion of every line and circle of the
    gains' envelope (program.sampled), the spectral radius of the sampled
    loop's Jacobian."""

    period_ratio: Number("largest T_s / Ts* admitted: the radius must stay below 1 up to "
                         "T_s / period_ratio (0.5: Ts* >= 2 T_s)", gt=0, le=1) | None = None
    radius: Number("largest spectral radius admitted at T_s (slow modes put it near 1: "
                   "1 - T_s x the slowest rate)", gt=0, lt=1) | None = None

    @model_validator(mode="after")
    def _some(self):
        if self.period_ratio is None and self.radius is None:
            raise ValueError("give period_ratio, radius or both")
        return self


class TuneSpecFile(StrictModel):
    """A tuning spec: gains to tune, sweeps to evaluate them on, objectives."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$",
                               description="study name (letters, digits, _ . -)")]
    description: Text("one line about the spec", max_length=2000) = ""
    gains: Text("the gains file the candidates change, relative to the spec")
    law: Literal[tuple(LAWS)] = "composite"  # type: ignore[valid-type]
    omega_source: Literal[tuple(OMEGA_SOURCES)] = "gyro"  # type: ignore[valid-type]
    observer: Literal[tuple(OBSERVERS)] = Field(  # type: ignore[valid-type]
        default="plain", description="heading-observer variant the candidates run and the "
        "tuned gains file names ([observer] variant)")
    wheel_limit: Number("wheel-speed limit written into the tuned gains (rad/s, 0: none)",
                        ge=0, le=WHEEL_MAX) | None = None
    sweeps: Annotated[dict[str, Text("a sweep spec file, relative to the spec")],
                      Field(min_length=1, max_length=8, description="name = sweep spec file")]
    runs: Annotated[dict[str, Count("runs per trial", ge=1, le=MAX_TUNE_RUNS)], Field(
        description="sweep name = runs per trial (default: the sweep's own)")] = {}
    trials: Count("finished trials the study is run to", ge=1, le=MAX_TRIALS) = 100
    seed: Count("sampler seed", ge=0, lt=2**32) = 0
    sampler: Literal["tpe", "cmaes", "nsga2"] | None = None
    enqueue: Annotated[list[Text("a gains file, relative to the spec")], Field(
        max_length=16, description="gains files whose tuned values are the study's first "
        "trials (a warm start: the current design is a candidate)")] = []
    parameters: Parameters
    objectives: Annotated[list[Objective], Field(min_length=1, max_length=4)]
    constraints: Annotated[list[Constraint], Field(max_length=16)] = []
    sampled: SampledBounds | None = Field(
        default=None, description="margins of the sampled loop's stability a candidate must "
        "keep (a pruned trial otherwise)")

    @model_validator(mode="after")
    def _consistent(self):
        for key in self.runs:
            if key not in self.sweeps:
                raise ValueError(f"runs.{key}: not one of the [sweeps] ({', '.join(self.sweeps)})")
        for kind in ("objectives", "constraints"):
            for i, o in enumerate(getattr(self, kind)):
                if o.sweep not in self.sweeps:
                    raise ValueError(f"{kind}[{i}].sweep: '{o.sweep}' is not one of the "
                                     f"[sweeps] ({', '.join(self.sweeps)})")
        if self.parameters.rho_b is not None and self.observer != "bias":
            raise ValueError(f"parameters.rho_b: acts only in observer = \"bias\" "
                             f"(this spec's observer is \"{self.observer}\")")
        if self.parameters.gamma_v is not None and self.law != "composite":
            raise ValueError(f"parameters.gamma_v: acts only in law = \"composite\" "
                             f"(this spec's law is \"{self.law}\")")
        if self.sampler == "cmaes" and len(self.objectives) > 1:
            raise ValueError("sampler: cmaes takes one objective (nsga2: several)")
        if self.sampler == "nsga2" and len(self.objectives) == 1:
            raise ValueError("sampler: nsga2 needs several objectives (tpe, cmaes: one)")
        return self


