"""Scenario files (TOML): load, validate, and turn into sampled arrays.

A scenario is everything one closed-loop run needs besides the controller
code: the reference (integrated from (5)), the true slip schedule, optional
measurement noise, the initial pose and observer/estimate initial values,
the gains (a gains file relative to the scenario, plus overrides), and the
run settings (Ts, duration, wheel limit, observer omega source, law).

The file's model is `ScenarioFile` (pydantic, strict; design.validation):
unknown keys, missing keys, wrong types and out-of-range values are one-line
`ConfigError`s naming the file and the key. Limits (docs/configuration.md, "Limits") are
checked on load, before any work: the sample count, the density of a random
slip schedule, initial estimates inside [a_min, a_max], and the sign
conditions and the sample-period bound of the gains.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from wmrslip.config.base import (
    ConfigError,
    Count,
    Number,
    StrictModel,
    Text,
    load_model,
    ordered,
    read_toml,
)
from wmrslip.config.conditions import require_valid_gains
from wmrslip.config.ekf import ESTIMATORS, EkfTuning
from wmrslip.config.gains import (
    SLIP_MAX,
    SPEED_MAX,
    TS_MAX,
    WHEEL_MAX,
    YAW_RATE_MAX,
    Gains,
    load_gains,
)
from wmrslip.program.step import LAWS, OMEGA_SOURCES

# Limits (docs/configuration.md, "Limits"). A run keeps ~35 float64 columns per sample in
# memory (trace + reference), 2e6 samples ~ 0.6 GB.
MAX_SAMPLES = 2_000_000
MAX_SWITCHES = 100_000           # expected switches of a random slip schedule, per wheel
MAX_SCHEDULE = 10_000            # [time, a] pairs of a time schedule
MAX_DURATION = 1e6               # s
POSITION = {"ge": -1e6, "le": 1e6}
ANGLE = {"ge": -1e3, "le": 1e3}  # rad; headings are used through sin/cos
SEED_MAX = 2**63 - 1
# Gains keys a scenario sets in [run] (one source of truth), not in overrides.
RUN_KEYS = ("Ts", "wheel_limit", "omega_source", "law")

Slip = Annotated[float, Field(description="a_k = 1/(1 - i_k) >= 1 (14), Assumption 1",
                              ge=1, le=SLIP_MAX)]
TimePoint = Annotated[list[Annotated[float, Field(ge=0)]], Field(min_length=2, max_length=2)]
Schedule = Annotated[list[TimePoint], Field(
    description="[[time, a_k], ...]: times from 0, increasing; a_k >= 1", min_length=1,
    max_length=MAX_SCHEDULE)]


class Reference(StrictModel):
    kind: Literal["line", "circle", "s_curve"]
    x0: Number("initial X_r in m", **POSITION)
    y0: Number("initial Y_r in m", **POSITION)
    theta0: Number("initial theta_r in rad", **ANGLE)
    v_r: Number("reference speed in m/s (Theorem 2 needs v_r != 0)", gt=0, le=SPEED_MAX)
    omega_r: Number("mean reference yaw rate in rad/s", ge=-YAW_RATE_MAX, le=YAW_RATE_MAX)
    omega_amplitude: Number("yaw-rate amplitude in rad/s", ge=0, le=YAW_RATE_MAX)
    omega_period: Number("yaw-rate period in s (0: constant omega_r)", ge=0, le=MAX_DURATION)

    @model_validator(mode="after")
    def _both(self):
        if (self.omega_amplitude > 0) != (self.omega_period > 0):
            raise ValueError("omega_amplitude and omega_period must both be zero or both "
                             "positive")
        return self


class Initial(StrictModel):
    X: Number("initial X in m", **POSITION)
    Y: Number("initial Y in m", **POSITION)
    theta: Number("initial heading in rad", **ANGLE)
    heading_guess: Literal["reference"] | Number("observer's initial heading in rad",
                                                 **ANGLE) = "reference"
    a_hat_L: Number("initial estimate of a_L, inside the gains' [a_min, a_max]", gt=0,
                    le=SLIP_MAX)
    a_hat_R: Number("initial estimate of a_R, inside the gains' [a_min, a_max]", gt=0,
                    le=SLIP_MAX)


class TimeSlip(StrictModel):
    kind: Literal["time"]
    a_L: Schedule
    a_R: Schedule

    @model_validator(mode="after")
    def _schedules(self):
        for side in ("a_L", "a_R"):
            prev = None
            for i, (t, a) in enumerate(getattr(self, side)):
                if (i == 0 and t != 0) or (prev is not None and t <= prev):
                    raise ValueError(f"{side}[{i}]: times must start at 0 and increase, "
                                     f"got {t!r}")
                if a < 1:
                    raise ValueError(f"{side}[{i}]: slip parameter must be >= 1, got {a!r}")
                if a > SLIP_MAX:
                    raise ValueError(f"{side}[{i}]: slip parameter must be <= {SLIP_MAX:g}")
                prev = t
        return self


class DistanceSlip(TimeSlip):
    """Switches at the robot's travelled distance (m) instead of time (the
    worst runs of a sweep with slip by distance)."""
    kind: Literal["distance"]


class PositionSlip(StrictModel):
    kind: Literal["position"]
    spacing: Number("distance between patch starts in m", gt=0, le=1e6)
    length: Number("patch length in m, below spacing", gt=0, le=1e6)
    offset: Number("distance to the first patch in m", ge=0, le=1e6)
    a_L: Slip
    a_R: Slip

    @model_validator(mode="after")
    def _fits(self):
        if self.length >= self.spacing:
            raise ValueError(f"length {self.length} must be below spacing {self.spacing}")
        return self


class RandomSlip(StrictModel):
    kind: Literal["random"]
    seed: Count("random seed", ge=0, le=SEED_MAX)
    mean_interval: Number("mean time between switches in s", gt=0, le=MAX_DURATION)
    low: Slip
    high: Slip

    _order = ordered("low", "high")


SLIP_KINDS = ("time", "distance", "position", "random")
SlipTable = Annotated[TimeSlip | DistanceSlip | PositionSlip | RandomSlip,
                      Field(discriminator="kind")]


class _SlipOnly(StrictModel):
    slip: SlipTable


class Noise(StrictModel):
    xy_std: Number("std of each position fix's X, Y noise in m", ge=0, le=1e3) = 0.0
    gyro_std: Number("std of the gyro noise in rad/s", ge=0, le=1e3) = 0.0
    gyro_bias: Number("constant gyro bias in rad/s", ge=-1e3, le=1e3) = 0.0
    gyro_bias_walk: Number("random walk of the gyro bias in rad/s/sqrt(s)", ge=0,
                           le=1e3) = 0.0
    seed: Count("random seed", ge=0, le=SEED_MAX) = 0


# Fixes produced and not yet delivered that the batch engine holds (its MAX_PENDING).
MAX_PENDING_FIXES = 64
MAX_LATENCY = 10.0              # s


class Sensors(StrictModel):
    """The position fixes the robot receives (Assumption 3's RFID / GPS):
    at their own rate, each describing the pose `fix_latency` before it
    arrives, none during outages, a share with a large error. The defaults
    (all 0) are a fix of every sample, on time: the paper's setting. Each
    fix's white noise is [noise] xy_std."""
    fix_rate: Number("fixes per second, Hz (0: one every sample; at most 1/Ts)", ge=0,
                     le=1e6) = 0.0
    fix_latency: Number("s: a fix describes the pose this long before it arrives (rounded "
                        "up to whole samples)", ge=0, le=MAX_LATENCY) = 0.0
    fix_phase: Number("s: the instant the first fix describes", ge=0, le=MAX_DURATION) = 0.0
    outage_period: Number("s between outage starts (0: no outage)", ge=0,
                          le=MAX_DURATION) = 0.0
    outage_length: Number("s of each outage (no fix describes an instant in one), below "
                          "outage_period", ge=0, le=MAX_DURATION) = 0.0
    outage_start: Number("s: the first outage's start", ge=0, le=MAX_DURATION) = 0.0
    outlier_share: Number("share of fixes carrying an outlier", ge=0, le=1) = 0.0
    outlier_size: Number("m: an outlier's error, in a uniform direction", ge=0,
                         le=1e3) = 0.0

    @model_validator(mode="after")
    def _outages(self):
        if self.outage_period > 0 and not self.outage_length < self.outage_period:
            raise ValueError(f"outage_length: {self.outage_length:g} s must be below "
                             f"outage_period {self.outage_period:g} s")
        if self.outage_period == 0 and self.outage_length > 0:
            raise ValueError("outage_length: an outage needs outage_period > 0")
        return self


def _check_sensors(sensors: dict, Ts: float) -> None:
    """What the sample period bounds: at most one fix per sample, and the
    fixes in flight (latency x rate) within what the engine holds."""
    rate = sensors["fix_rate"]
    if rate * Ts > 1.0 + 1e-12:
        raise ValueError(f"[sensors].fix_rate: {rate:g} Hz is more than one fix per sample "
                         f"(1/Ts = {1 / Ts:g} Hz)")
    lag = math.ceil(sensors["fix_latency"] / Ts - 1e-9)
    spacing = max(math.floor(1.0 / (rate * Ts) + 1e-9), 1) if rate > 0 else 1
    if lag // spacing + 1 > MAX_PENDING_FIXES:
        raise ValueError(f"[sensors].fix_latency: {sensors['fix_latency']:g} s puts "
                         f"{lag // spacing + 1} fixes in flight at once, above the "
                         f"{MAX_PENDING_FIXES} the engine holds")


class GainsRef(StrictModel):
    file: Text("gains file, relative to the scenario")
    overrides: dict[str, float | str] = Field(
        default_factory=dict, description="gain values replacing the gains file's (not the "
        "run settings " + ", ".join(RUN_KEYS) + ", which [run] sets)")

    @model_validator(mode="after")
    def _not_run_keys(self):
        bad = [k for k in self.overrides if k in RUN_KEYS]
        if bad:
            raise ValueError(f"overrides.{bad[0]}: a run setting; set it in [run]")
        return self


class RunSettings(StrictModel):
    duration: Number("duration in s", gt=0, le=MAX_DURATION)
    Ts: Number("sample period in s", gt=0, le=TS_MAX)
    wheel_limit: Number("wheel-speed limit in rad/s (0: none)", ge=0, le=WHEEL_MAX)
    omega_source: Literal[tuple(OMEGA_SOURCES)]  # type: ignore[valid-type]
    law: Literal[tuple(LAWS)]  # type: ignore[valid-type]
    estimator: Literal[ESTIMATORS] = Field(  # type: ignore[valid-type]
        "observer", description="what feeds the control law (8), (10), (15) its heading and "
        "slip estimates: \"observer\", the heading observer (23) and the update law; "
        "\"ekf\", the generated extended Kalman filter tuned by [ekf]")
    divergence_bound: Number("distance from the reference in m beyond which a run counts "
                             "as diverged", gt=0, le=1e6) = 50.0

    @model_validator(mode="after")
    def _samples(self):
        if self.duration < self.Ts:
            raise ValueError("duration: shorter than one sample period")
        n = self.duration / self.Ts
        if n > MAX_SAMPLES:
            raise ValueError(f"duration {self.duration:g} s / Ts {self.Ts:g} s = {n:.4g} "
                             f"samples, above the limit of {MAX_SAMPLES}")
        return self


class ScenarioFile(StrictModel):
    """A scenario: reference, slip, noise, initial values, gains, run settings."""

    name: Text("scenario name", max_length=200)
    description: Text("one line about the scenario", max_length=2000) = ""
    reference: Reference
    initial: Initial
    slip: SlipTable
    noise: Noise = Noise()
    sensors: Sensors = Sensors()
    gains: GainsRef
    run: RunSettings
    ekf: EkfTuning = EkfTuning()
    # (the random slip's switch density is checked in _assemble, on load and
    # on every with_* change)


def _check_density(slip: dict, duration: float) -> None:
    if slip["kind"] == "random" and duration / slip["mean_interval"] > MAX_SWITCHES:
        raise ValueError(f"[slip].mean_interval: {slip['mean_interval']:g} s over a "
                         f"{duration:g} s run is {duration / slip['mean_interval']:.3g} "
                         f"expected switches, above the limit of {MAX_SWITCHES}")


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    source: str
    reference: dict[str, Any]
    initial: dict[str, Any]
    slip: dict[str, Any]
    noise: dict[str, Any]
    sensors: dict[str, Any]
    gains: Gains
    run: dict[str, Any]
    extra: dict[str, Any] = field(default_factory=dict)
    ekf: dict[str, Any] = field(default_factory=lambda: EkfTuning().model_dump())

    @property
    def samples(self) -> int:
        return int(round(self.run["duration"] / self.run["Ts"]))

    @property
    def heading_guess(self) -> float:
        """The observer's initial heading. Default "reference": theta_r(0),
        what an operator who set the robot down on the path would know;
        the true heading (Assumption 3) is not measurable."""
        g = self.initial["heading_guess"]
        return self.reference["theta0"] if g == "reference" else float(g)

    def with_run(self, **changes) -> "Scenario":
        """A copy with run settings changed (law, omega_source, Ts, duration...)."""
        for k in changes:
            if k not in self.run:
                raise ConfigError(f"{self.source}: unknown run setting '{k}'")
        run = load_model(RunSettings, {**self.run, **changes}, f"{self.source}: [run]")
        return _assemble(self, run=run.model_dump())

    def with_slip(self, slip: dict) -> "Scenario":
        checked = load_model(_SlipOnly, {"slip": slip}, self.source, tags=SLIP_KINDS).slip
        return _assemble(self, slip=_slip_dict(checked))

    def with_initial(self, **changes) -> "Scenario":
        initial = load_model(Initial, {**self.initial, **changes}, f"{self.source}: [initial]")
        return _assemble(self, initial=initial.model_dump())

    def with_noise(self, **changes) -> "Scenario":
        noise = load_model(Noise, {**self.noise, **changes}, f"{self.source}: [noise]")
        return _assemble(self, noise=noise.model_dump())

    def with_sensors(self, **changes) -> "Scenario":
        sensors = load_model(Sensors, {**self.sensors, **changes}, f"{self.source}: [sensors]")
        return _assemble(self, sensors=sensors.model_dump())

    def with_gains(self, **changes) -> "Scenario":
        return _assemble(self, gains=self.gains.replace(**changes))


def _slip_dict(slip) -> dict:
    d = slip.model_dump()
    if d["kind"] in ("time", "distance"):  # schedules as tuples of (at, a) pairs
        for side in ("a_L", "a_R"):
            d[side] = tuple((float(t), float(a)) for t, a in d[side])
    return d


def _assemble(sc: Scenario, **parts) -> Scenario:
    d = {k: getattr(sc, k) for k in Scenario.__dataclass_fields__}
    d.update(parts)
    # The run settings always win over the gains file (one source of truth).
    r = d["run"]
    d["gains"] = d["gains"].replace(Ts=r["Ts"], wheel_limit=r["wheel_limit"],
                                    omega_source=r["omega_source"], law=r["law"])
    g, ini = d["gains"], d["initial"]
    for side in ("L", "R"):
        a = ini[f"a_hat_{side}"]
        if not g.a_min <= a <= g.a_max:
            raise ConfigError(f"{sc.source}: [initial].a_hat_{side}: {a} is outside the gains' "
                              f"[a_min, a_max] = [{g.a_min}, {g.a_max}]")
    _check_envelope(sc.source, d["reference"], ini, g)
    try:
        _check_density(d["slip"], r["duration"])
        _check_sensors(d["sensors"], r["Ts"])
    except ValueError as exc:
        raise ConfigError(f"{sc.source}: {exc}") from None
    return Scenario(**d)


def _check_envelope(source: str, ref: dict, ini: dict, g: Gains) -> None:
    """The run starts inside the gains' declared envelope (the range
    analysis of the step covers only that): initial positions, v_r, and the
    reference yaw rate inside the speed box."""
    lo, hi = g.position
    for sec, key, val in (("reference", "x0", ref["x0"]), ("reference", "y0", ref["y0"]),
                          ("initial", "X", ini["X"]), ("initial", "Y", ini["Y"])):
        if not lo <= val <= hi:
            raise ConfigError(f"{source}: [{sec}].{key}: {val} is outside the gains' "
                              f"[envelope].position [{lo}, {hi}]")
    vlo, vhi = g.reference_speed
    if not vlo <= ref["v_r"] <= vhi:
        raise ConfigError(f"{source}: [reference].v_r: {ref['v_r']} is outside the gains' "
                          f"[envelope].reference_speed [{vlo}, {vhi}]")
    peak = abs(ref["omega_r"]) + ref["omega_amplitude"]
    if peak > g.omega_max:
        raise ConfigError(f"{source}: [reference].omega_r: |omega_r| + omega_amplitude = "
                          f"{peak} exceeds the gains' [observer].omega_max {g.omega_max}")


def validate_scenario(data: Any, source: str, base_dir: Path,
                      allow_unstable_ts: bool = False) -> Scenario:
    """The scenario in `data`; `allow_unstable_ts` admits a Ts above the
    observer's contraction bound (to study the instability on purpose)."""
    model = load_model(ScenarioFile, data, source, tags=SLIP_KINDS)
    gains_path = base_dir / model.gains.file
    gains = load_gains(gains_path)
    # The gains file on its own first: its errors are its own.
    require_valid_gains(gains, str(gains_path), sample_period=False)
    try:
        gains = gains.replace(**model.gains.overrides)
    except ConfigError as exc:
        raise ConfigError(f"{source}: [gains.overrides]: {exc}") from None
    proto = Scenario(model.name, model.description, source, model.reference.model_dump(),
                     model.initial.model_dump(), _slip_dict(model.slip),
                     model.noise.model_dump(), model.sensors.model_dump(), gains,
                     model.run.model_dump(), ekf=model.ekf.model_dump())
    sc = _assemble(proto)
    require_valid_gains(sc.gains, f"{source}: [gains.overrides] or [run]",
                        sample_period=not allow_unstable_ts)
    return sc


def load_scenario(path: str | Path, allow_unstable_ts: bool = False) -> Scenario:
    path = Path(path)
    return validate_scenario(read_toml(path), path.name, path.parent, allow_unstable_ts)


# -- sampled arrays -------------------------------------------------------------

def time_grid(sc: Scenario) -> np.ndarray:
    return np.arange(sc.samples) * sc.run["Ts"]


def omega_r_of(ref: dict, t):
    """The reference yaw rate: constant, or for an S-curve omega_r + A sin(2 pi t / P)."""
    w = ref["omega_r"] + 0 * np.asarray(t, dtype=float)
    if ref["omega_period"] > 0:
        w = w + ref["omega_amplitude"] * np.sin(2 * np.pi * np.asarray(t) / ref["omega_period"])
    return w


def theta_r_of(ref: dict, t):
    """(5): theta_r = theta_r(0) + integral of omega_r (closed form)."""
    t = np.asarray(t, dtype=float)
    th = ref["theta0"] + ref["omega_r"] * t
    if ref["omega_period"] > 0:
        P, A = ref["omega_period"], ref["omega_amplitude"]
        th = th + A * P / (2 * np.pi) * (1 - np.cos(2 * np.pi * t / P))
    return th


def reference_arrays(sc: Scenario, t: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """(5) integrated on the sample grid from the stated v_r, omega_r(t).

    X_r, Y_r are cumulative Simpson sums of v_r cos/sin theta_r over each
    period (error ~ Ts^5 per period, below 1e-15 m at Ts = 1 ms): the
    reference follows the paper's stated velocities, not its printed
    trajectory equations, which disagree with them."""
    ref = sc.reference
    t = time_grid(sc) if t is None else t
    h = np.diff(t)
    th = theta_r_of(ref, t)
    th_mid = theta_r_of(ref, t[:-1] + h / 2)
    out = {"t": t, "theta_ref": th}
    for name, fn, start in (("x_ref", np.cos, ref["x0"]), ("y_ref", np.sin, ref["y0"])):
        f = ref["v_r"] * fn(th)
        inc = h / 6 * (f[:-1] + 4 * ref["v_r"] * fn(th_mid) + f[1:])
        out[name] = start + np.concatenate(([0.0], np.cumsum(inc)))
    out["cos_theta_ref"] = np.cos(th)
    out["sin_theta_ref"] = np.sin(th)
    out["v_ref"] = ref["v_r"] + 0 * t
    out["omega_ref"] = omega_r_of(ref, t)
    return out


def slip_time_schedule(sc: Scenario) -> tuple[tuple, tuple] | None:
    """((t, a_L)...), ((t, a_R)...) for time and random schedules; None for
    position and distance schedules."""
    s = sc.slip
    if s["kind"] == "time":
        return s["a_L"], s["a_R"]
    if s["kind"] == "random":
        rng = np.random.default_rng(int(s["seed"]))
        sched = []
        for _ in range(2):
            t, pairs = 0.0, [(0.0, 1.0)]
            while True:
                t += float(rng.exponential(s["mean_interval"]))
                if t >= sc.run["duration"]:
                    break
                pairs.append((t, float(rng.uniform(s["low"], s["high"]))))
            sched.append(tuple(pairs))
        return tuple(sched)
    return None
