"""Gains files (TOML): the typed model, load, validate, and flatten.

`GainsFile` is the file's pydantic model (strict types, unknown keys
forbidden, no inf/nan, bounded numbers; see design.validation); errors are
one-line `ConfigError`s naming the file and the key. Range checks here are
the physical ones and those derived from the generated real types
(`design.ranges`); the sign conditions a gain must satisfy for stability
are derived by the verifier (`design.verify.check_gains`), and the bound on
every intermediate of the step over the `[envelope]` by `design.ranges`.
"""

import typing
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import tomli_w
from pydantic import model_validator

from wmrslip import paths
from wmrslip.config.base import (
    ConfigError,
    Interval,
    Number,
    StrictModel,
    load_model,
    ordered,
    read_toml,
)
from wmrslip.program import ranges
from wmrslip.program.step import LAWS, OBSERVERS, OMEGA_SOURCES, params_of

__all__ = ["ConfigError", "Gains", "GainsFile", "GAINS_SECTIONS", "dump_gains",
           "load_gains", "read_toml", "validate_gains"]

# Explicit physical bounds (docs/configuration.md, "Limits"). Lengths from a 1 mm toy to a
# 100 m vehicle; a_k = 1/(1 - i_k) <= 100 is slip ratio i_k <= 0.99; gains
# beyond 1e6 (1/s or comparable) make Ts * gain >> 1 at any Ts this accepts.
LENGTH = {"ge": 1e-3, "le": 100.0}
GAIN = {"ge": -1e6, "le": 1e6}
SLIP_MAX = 100.0
SPEED_MAX = 100.0          # m/s
YAW_RATE_MAX = 1000.0      # rad/s
WHEEL_MAX = 1e4            # rad/s
TS_MAX = 1.0               # s
POSITION_MAX = 1e6         # m
# epsilon: the range derived from the generated real types (epsilon^2 a
# normal number of each, below the observer's operating |zhat| ~ 1 (27)),
# from the table wmr_configure enforces too.
EPSILON_MIN = ranges.admissible_all()["epsilon"].low
EPSILON_MAX = ranges.admissible_all()["epsilon"].high


class Robot(StrictModel):
    b: Number("wheel separation in m", **LENGTH)
    r: Number("wheel radius in m", **LENGTH)


class Control(StrictModel):  # (10)
    k1: Number("gain k1 of (10); sign condition derived by verify", **GAIN)
    k2: Number("gain k2 of (10); sign condition derived by verify", **GAIN)
    k3: Number("gain k3 of (10); sign condition derived by verify", **GAIN)


class Adaptation(StrictModel):  # (17), (20)
    law: Literal[tuple(LAWS)]  # type: ignore[valid-type]
    rho_L: Number("adaptation gain rho_1 of (17)", **GAIN)
    rho_R: Number("adaptation gain rho_2 of (17)", **GAIN)
    gamma: Number("composite-law weight of the gyro (yaw-rate) prediction error", **GAIN)
    # Optional, so that gains files written before it still load (0: the
    # yaw-rate error alone).
    gamma_v: Number("composite-law weight of the speed prediction error, s^2/m^2", **GAIN) = 0.0
    a_min: Number("lower bound on a_k = 1/(1 - i_k) (a_k >= 1 physically)", gt=0, le=SLIP_MAX)
    a_max: Number("upper bound on a_k", gt=0, le=SLIP_MAX)

    _order = ordered("a_min", "a_max")


class Observer(StrictModel):  # (23)
    L: Number("observer gain L of (23)", **GAIN)
    # Optional, so that gains files written before the bias variant still load.
    variant: Literal[tuple(OBSERVERS)] = "plain"  # type: ignore[valid-type]
    rho_b: Number("gyro-bias update gain of the observer variant bias, "
                  "rad/(s m); sign condition derived by verify", **GAIN) = 0.5
    omega_source: Literal[tuple(OMEGA_SOURCES)]  # type: ignore[valid-type]
    epsilon: Number("degeneracy threshold on |zhat|: epsilon^2 a normal float, below |zhat| ~ 1",
                    ge=EPSILON_MIN, lt=EPSILON_MAX)
    v_min: Number("minimum forward speed in m/s (Assumption 4)", gt=0, le=SPEED_MAX)
    v_max: Number("maximum forward speed in m/s", gt=0, le=SPEED_MAX)
    omega_max: Number("maximum |omega| in rad/s", ge=0, le=YAW_RATE_MAX)

    _order = ordered("v_min", "v_max")


class Sampling(StrictModel):
    Ts: Number("sample period in s", gt=0, le=TS_MAX)
    wheel_limit: Number("wheel-speed limit in rad/s (0: none)", ge=0, le=WHEEL_MAX)
    fix_gate: Number("m: a fix that would move the read position farther than this from the "
                     "prediction (fix_weight x its distance from it) moves it this far, not "
                     "all the way (0: no gate)", ge=0,
                     le=POSITION_MAX) = 0.0
    fix_weight: Number("share of the way from the prediction to a new fix the read position "
                       "moves (1: the fix as it is, the paper's design; below 1 a "
                       "constant-gain filter of the fixes)", gt=0, le=1) = 1.0


class Envelope(StrictModel):
    """The operating envelope the range analysis of the step covers (with
    [observer] v_min..v_max, omega_max)."""

    position: Interval("[low, high] of X, Y and the reference position, in m", strict=True,
                       ge=-POSITION_MAX, le=POSITION_MAX)
    reference_speed: Interval("[low, high] of the reference speed v_r in m/s", gt=0,
                              le=SPEED_MAX)


class GainsFile(StrictModel):
    """A gains file: robot geometry, gains, observer, sampling, envelope."""

    robot: Robot
    control: Control
    adaptation: Adaptation
    observer: Observer
    sampling: Sampling
    envelope: Envelope

    @model_validator(mode="after")
    def _envelope_in_speed_box(self):
        hi = self.envelope.reference_speed[1]
        if hi > self.observer.v_max:
            raise ValueError(f"[envelope].reference_speed: high {hi} exceeds [observer].v_max "
                             f"{self.observer.v_max}")
        return self


# section -> its keys, in file order
GAINS_SECTIONS: dict[str, tuple[str, ...]] = {
    sec: tuple(info.annotation.model_fields) for sec, info in GainsFile.model_fields.items()}


def _flat_type(annotation) -> type:
    """The Gains field type of a gains-file key: a selector is its name, an
    [low, high] interval a tuple, a number a float."""
    origin = typing.get_origin(annotation)
    return str if origin is Literal else tuple if origin is list else float


@dataclass(frozen=True)
class Gains:
    """A loaded gains file, flat and frozen: one field per key of its
    sections (GAINS_SECTIONS, in that order; a test holds the two equal).
    Built by `load_gains` / `validate_gains`, which check every value;
    `replace(**changes)` re-checks a changed copy."""

    # [robot]
    b: float                  # wheel separation, m
    r: float                  # wheel radius, m
    # [control]: the gains of (10)
    k1: float
    k2: float
    k3: float
    # [adaptation]: (17) and the update law compiled in
    law: str                  # one of program.step.LAWS
    rho_L: float
    rho_R: float
    gamma: float              # composite law: weight of the yaw-rate prediction error
    gamma_v: float            # composite law: weight of the speed prediction error, s^2/m^2
    a_min: float              # projection bounds on a_k = 1/(1 - i_k)
    a_max: float
    # [observer]: (23)-(30)
    L: float
    variant: str              # one of program.step.OBSERVERS
    rho_b: float              # gyro-bias update gain (variant "bias")
    omega_source: str         # "commanded" or "gyro"
    epsilon: float            # degeneracy threshold on |zhat|
    v_min: float              # the speed box the observer's bounds are derived over
    v_max: float
    omega_max: float
    # [sampling]
    Ts: float                 # s
    wheel_limit: float        # rad/s, 0: none
    fix_gate: float           # m, 0: none
    fix_weight: float         # in (0, 1], 1: the fix as it is
    # [envelope]
    position: tuple[float, float]
    reference_speed: tuple[float, float]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def step_params(self, observer: str | None = None) -> dict[str, float | int]:
        """The step's parameters (design.step.params_of(observer), in order;
        the gains' own variant by default) from these gains; the selector as
        its integer code (the law is chosen per build, not a parameter)."""
        return {s.name: OMEGA_SOURCES[getattr(self, s.name)] if s.is_integer
                else float(getattr(self, s.name))
                for s in params_of(self.variant if observer is None else observer)}

    def replace(self, **changes) -> "Gains":
        d = self.as_dict()
        unknown = set(changes) - set(d)
        if unknown:
            raise ConfigError(f"unknown gain(s): {', '.join(sorted(unknown))}")
        d.update(changes)
        return validate_gains(_nest(d), "")


def _nest(flat: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {sec: {k: list(flat[k]) if isinstance(flat[k], tuple) else flat[k] for k in keys}
            for sec, keys in GAINS_SECTIONS.items()}



def validate_gains(data: Any, source: str) -> Gains:
    model = load_model(GainsFile, data, source)
    flat = {k: tuple(v) if isinstance(v, list) else v
            for sec in GAINS_SECTIONS for k, v in getattr(model, sec).model_dump().items()}
    return Gains(**flat)


def dump_gains(gains: Gains, header: str = "") -> str:
    """`gains` as a gains TOML file (the inverse of `load_gains`)."""
    comment = "".join(f"# {line}\n" for line in header.splitlines())
    return comment + ("\n" if comment else "") + tomli_w.dumps(_nest(gains.as_dict()))


def load_gains(path: str | Path | None = None) -> Gains:
    """Load and validate a gains file; the paper's gains by default."""
    path = Path(path) if path is not None else paths.PAPER_GAINS
    return validate_gains(read_toml(path), str(path))
