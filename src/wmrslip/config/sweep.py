"""Sweep specs (TOML): a typed model (pydantic v2: strict types, no unknown
keys, finite numbers, limits) and its loader.

A spec names base scenarios (run i uses scenarios[i % len]) and the
distributions every run draws from. A distribution is a number (fixed) or
[low, high] (uniform). The model is a `design.validation.StrictModel`;
errors are its one-line `ConfigError` naming the file and the key.
"""

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    Field,
    TypeAdapter,
    ValidationError,
    WithJsonSchema,
    model_validator,
)

from wmrslip.config import scenario
from wmrslip.config.base import Name, StrictModel, Text, load_model, read_toml, short
from wmrslip.config.ekf import ESTIMATORS
from wmrslip.program.step import LAWS, OBSERVERS, OMEGA_SOURCES

# Run classes and the metrics whose percentiles every sweep summary gives.
CLASSES = ("converged", "bounded", "diverged")
PERCENTILE_KEYS = ("settling_time", "rms_over_run", "wheel_peak", "reentry_max",
                   "estimate_error_final", "steady_slip_rms", "steady_wheel_std",
                   "steady_position_rms", "rms_position_after_settling",
                   "outage_position_max")
# Percentiles over every switch of a sweep (pooled over runs), beside the per-run ones.
POOLED_KEYS = ("reentry",)
# Shares every sweep summary gives besides the classes'.
SHARES = ("tracking_settled", "reentered")
MAX_RUNS = 1_000_000       # runs per law and omega source
MAX_SWITCHES = 100         # slip switches per wheel and run
MAX_WORST = 100            # worst runs written per law and omega source


def _range(x: Any) -> tuple[float, float]:
    """A number (fixed) or [low, high], finite, low <= high."""
    num = lambda v: isinstance(v, int | float) and not isinstance(v, bool)  # noqa: E731
    if num(x):
        lo = hi = x
    elif isinstance(x, list) and len(x) == 2 and all(num(v) for v in x):
        lo, hi = x
    else:
        raise ValueError(f"expected a number or [low, high], got {short(x)}")
    try:
        lo, hi = float(lo), float(hi)
    except OverflowError:  # an integer beyond the range of a float
        raise ValueError(f"expected finite [low, high], got {short(x)}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ValueError(f"expected finite [low, high] with low <= high, got {short(x)}")
    return lo, hi


def _within(lo: float, hi: float, what: str, hi_open: bool = False):
    def check(r: tuple[float, float]) -> tuple[float, float]:
        top_ok = r[1] < hi if hi_open else r[1] <= hi
        if r[0] < lo or not top_ok:
            raise ValueError(f"{what}: expected values in [{lo:g}, {hi:g}"
                             f"{')' if hi_open else ']'}, got [{r[0]:g}, {r[1]:g}]")
        return r
    return AfterValidator(check)


def _scenario_bounds(model, key: str):
    """Both ends of the range obey the scenario model's own
    field `key` (a drawn run is a scenario file `simulate` loads: the worst
    runs written replay). The field's bounds, not a copy of them."""
    adapter = TypeAdapter(Annotated[float, *model.model_fields[key].metadata])

    def check(r: tuple[float, float]) -> tuple[float, float]:
        for v in r:
            try:
                adapter.validate_python(v, strict=True)
            except ValidationError as exc:
                raise ValueError(f"{exc.errors()[0]['msg']} (a scenario's "
                                 f"[{model.__name__.lower()}].{key}), got [{r[0]:g}, {r[1]:g}]"
                                 ) from None
        return r
    return AfterValidator(check)


_RANGE_SCHEMA = WithJsonSchema({
    "description": "a number (fixed) or [low, high] (uniform)",
    "anyOf": [{"type": "number"}, {"type": "array", "items": {"type": "number"},
                                   "minItems": 2, "maxItems": 2}]})
Range = Annotated[Any, AfterValidator(_range), _RANGE_SCHEMA]
Offset = Range
NonNeg = Annotated[Range, _within(0.0, math.inf, "a non-negative quantity")]


def _int_range(x: Any) -> tuple[int, int]:
    ok = lambda v: isinstance(v, int) and not isinstance(v, bool)  # noqa: E731
    if isinstance(x, list) and len(x) == 2 and all(ok(v) for v in x) and x[0] <= x[1]:
        lo, hi = x
    elif ok(x):
        lo = hi = x
    else:
        raise ValueError(f"expected a whole number or [low, high] of whole numbers, got {short(x)}")
    if not 0 <= lo <= hi <= MAX_SWITCHES:
        raise ValueError(f"expected counts in [0, {MAX_SWITCHES}], got {short(x)}")
    return lo, hi


class _Model(StrictModel):
    pass


class InitialDist(_Model):
    """Offsets added to the base scenario's initial pose and heading guess."""
    dX: Offset = 0.0
    dY: Offset = 0.0
    dtheta: Offset = 0.0
    heading_guess_error: Offset = 0.0


_SLIP = TypeAdapter(scenario.Slip)


def _slip_bound(r: tuple[float, float]) -> tuple[float, float]:
    """a_k = 1/(1 - i_k) (14) as the draw computes it, inside a scenario's
    slip bound (Slip: 1 <= a_k <= SLIP_MAX)."""
    try:
        _SLIP.validate_python(1.0 / (1.0 - r[1]), strict=True)
    except ValidationError as exc:
        raise ValueError(f"a_k = 1/(1 - i_k) = {1.0 / (1.0 - r[1]):.6g}: "
                         f"{exc.errors()[0]['msg']}, got i up to {r[1]:g}") from None
    return r


class SlipDist(_Model):
    """Per wheel: a number of switches, their times (s) or travelled
    distances (m), and the slip ratio i_k after each (a_k = 1/(1 - i_k), (14));
    by = "scenario" keeps the base scenario's slip."""
    by: Literal["time", "distance", "scenario"] = "time"
    switches: Annotated[Any, AfterValidator(_int_range), WithJsonSchema({
        "description": "switches per wheel: a whole number or [low, high]",
        "anyOf": [{"type": "integer"}, {"type": "array", "items": {"type": "integer"},
                                        "minItems": 2, "maxItems": 2}]})] = [0, 3]
    at: NonNeg = [10.0, 90.0]
    i: Annotated[Range, _within(0.0, 1.0, "slip ratios i_k (Assumption 1)", hi_open=True),
                 AfterValidator(_slip_bound)] = [0.0, 0.6]


class NoiseDist(_Model):
    """Each quantity drawn from its range; None (not given): the base
    scenario's (as slip by = "scenario"). Every run draws its noise seed."""
    xy_std: Annotated[NonNeg, _scenario_bounds(scenario.Noise, "xy_std")] | None = None
    gyro_std: Annotated[NonNeg, _scenario_bounds(scenario.Noise, "gyro_std")] | None = None
    gyro_bias: Annotated[Range, _scenario_bounds(scenario.Noise, "gyro_bias")] | None = None
    gyro_bias_walk: Annotated[NonNeg, _scenario_bounds(scenario.Noise,
                                                       "gyro_bias_walk")] | None = None


class SensorsDist(_Model):
    """The fix stream of each run (a scenario's [sensors]), each key drawn
    from its range; None (not given): the base scenario's."""
    fix_rate: Annotated[NonNeg, _scenario_bounds(scenario.Sensors, "fix_rate")] | None = None
    fix_latency: Annotated[NonNeg, _scenario_bounds(scenario.Sensors,
                                                    "fix_latency")] | None = None
    fix_phase: Annotated[NonNeg, _scenario_bounds(scenario.Sensors, "fix_phase")] | None = None
    outage_period: Annotated[NonNeg, _scenario_bounds(scenario.Sensors,
                                                      "outage_period")] | None = None
    outage_length: Annotated[NonNeg, _scenario_bounds(scenario.Sensors,
                                                      "outage_length")] | None = None
    outage_start: Annotated[NonNeg, _scenario_bounds(scenario.Sensors,
                                                     "outage_start")] | None = None
    outlier_share: Annotated[NonNeg, _scenario_bounds(scenario.Sensors,
                                                      "outlier_share")] | None = None
    outlier_size: Annotated[NonNeg, _scenario_bounds(scenario.Sensors,
                                                     "outlier_size")] | None = None

    @model_validator(mode="after")
    def _outages(self):
        # every draw a valid scenario: the longest outage below the shortest period
        if self.outage_length is not None and self.outage_period is not None:
            if not self.outage_length[1] < self.outage_period[0]:
                raise ValueError(f"outage_length: up to {self.outage_length[1]:g} s, not below "
                                 f"the shortest outage_period {self.outage_period[0]:g} s")
        return self


class RunDist(_Model):
    wheel_limit: Annotated[NonNeg, _scenario_bounds(scenario.RunSettings, "wheel_limit")] | None = (
        None)  # None: the base scenario's


class ReportSpec(_Model):
    worst: Annotated[int, Field(ge=0, le=MAX_WORST)] = 5
    converged_bound: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 0.05


class SweepSpec(_Model):
    name: Name("sweep name, part of the worst-run file names")
    description: Text("one line about the sweep", max_length=2000) = ""
    scenarios: Annotated[list[Text("a base scenario file, relative to the spec")],
                         Field(min_length=1, max_length=100)]
    runs: Annotated[int, Field(ge=1, le=MAX_RUNS)] = 1000
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 0
    laws: Annotated[list[Literal[tuple(LAWS)]], Field(min_length=1, max_length=len(LAWS))] = [
        "composite"]
    omega_sources: Annotated[list[Literal[tuple(OMEGA_SOURCES)]],
                             Field(min_length=1, max_length=len(OMEGA_SOURCES))] = ["gyro"]
    # None: each base scenario's own (its gains file's [observer] variant)
    observers: Annotated[list[Literal[tuple(OBSERVERS)]], Field(  # type: ignore[valid-type]
        min_length=1, max_length=len(OBSERVERS),
        description="heading-observer variants to compare (default: the base scenarios' "
        "own)")] | None = None
    estimators: Annotated[list[Literal[ESTIMATORS]], Field(  # type: ignore[valid-type]
        min_length=1, max_length=len(ESTIMATORS),
        description="what feeds the control law its estimates: \"observer\" (the heading "
        "observer (23) and the update law) and/or \"ekf\" (the generated EKF, tuned by each "
        "base scenario's [ekf]); every estimator runs the same draws")] = ["observer"]
    initial: InitialDist = InitialDist()
    slip: SlipDist = SlipDist()
    noise: NoiseDist = NoiseDist()
    sensors: SensorsDist = SensorsDist()
    run: RunDist = RunDist()
    report: ReportSpec = ReportSpec()


def validate_sweep_spec(data: Any, source: str) -> SweepSpec:
    return load_model(SweepSpec, data, source)


def load_sweep_spec(path: str | Path) -> tuple[SweepSpec, Path]:
    """The spec and the folder its scenario paths are relative to."""
    path = Path(path)
    return validate_sweep_spec(read_toml(path), path.name), path.parent
