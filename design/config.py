"""Gains files (TOML): load, validate, and flatten.

Validation is by a declared schema: unknown sections or keys, missing keys,
wrong types and out-of-range values are `ConfigError`s whose message names
the file and the key. Range checks here are the physical ones (a length is
positive, a period is positive); the sign conditions a gain must satisfy
for stability are derived by the verifier (`design.verify.check_gains`).
"""

import math
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from .step import LAWS, OBSERVERS, OMEGA_SOURCES, params_of

PAPER_GAINS = Path(__file__).resolve().parent.parent / "scenarios" / "gains_paper.toml"


class ConfigError(ValueError):
    """A configuration file is malformed; the message names the key."""


# Range checks for schema entries (shared with the scenario schema).
def finite(x):
    return math.isfinite(x)


def positive(x):
    return math.isfinite(x) and x > 0


def nonnegative(x):
    return math.isfinite(x) and x >= 0


# section -> key -> (kind, check, what the check requires)
GAINS_SCHEMA: dict[str, dict[str, tuple[str, Any, str]]] = {
    "robot": {
        "b": ("number", positive, "a positive wheel separation in m"),
        "r": ("number", positive, "a positive wheel radius in m"),
    },
    "control": {
        "k1": ("number", finite, "a finite number"),
        "k2": ("number", finite, "a finite number"),
        "k3": ("number", finite, "a finite number"),
    },
    "adaptation": {
        "law": ("choice", tuple(LAWS), "one of " + ", ".join(LAWS)),
        "rho_L": ("number", finite, "a finite number"),
        "rho_R": ("number", finite, "a finite number"),
        "gamma": ("number", finite, "a finite number"),
        "a_min": ("number", positive, "a positive lower bound on a_k (a_k >= 1 physically)"),
        "a_max": ("number", positive, "a positive upper bound on a_k"),
    },
    "observer": {
        "L": ("number", finite, "a finite number"),
        "variant": ("choice", tuple(OBSERVERS), "one of " + ", ".join(OBSERVERS)),
        "rho_b": ("number", finite, "a finite number (gyro-bias update gain, variant bias)"),
        "omega_source": ("choice", tuple(OMEGA_SOURCES), "one of " + ", ".join(OMEGA_SOURCES)),
        "epsilon": ("number", positive, "a positive degeneracy threshold on |zhat|"),
        "v_min": ("number", positive, "a positive minimum forward speed (Assumption 4)"),
        "v_max": ("number", positive, "a positive maximum forward speed"),
        "omega_max": ("number", nonnegative, "a non-negative maximum |omega|"),
    },
    "sampling": {
        "Ts": ("number", positive, "a positive sample period in s"),
        "wheel_limit": ("number", nonnegative, "a non-negative limit in rad/s (0: none)"),
    },
}


@dataclass(frozen=True)
class Gains:
    b: float
    r: float
    k1: float
    k2: float
    k3: float
    law: str
    rho_L: float
    rho_R: float
    gamma: float
    a_min: float
    a_max: float
    L: float
    variant: str
    rho_b: float
    omega_source: str
    epsilon: float
    v_min: float
    v_max: float
    omega_max: float
    Ts: float
    wheel_limit: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def step_params(self, observer: str | None = None) -> dict[str, float | int]:
        """The step's parameters (design.step.params_of(observer), in order;
        the gains' own variant by default) from these gains; the selectors as
        their integer codes."""
        codes = {"law": LAWS, "omega_source": OMEGA_SOURCES}
        return {s.name: codes[s.name][getattr(self, s.name)] if s.is_integer
                else float(getattr(self, s.name))
                for s in params_of(self.variant if observer is None else observer)}

    def replace(self, **changes) -> "Gains":
        d = self.as_dict()
        unknown = set(changes) - set(d)
        if unknown:
            raise ConfigError(f"unknown gain(s): {', '.join(sorted(unknown))}")
        d.update(changes)
        return validate_gains(_nest(d), "<override>")


def _nest(flat: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {sec: {k: flat[k] for k in keys} for sec, keys in GAINS_SCHEMA.items()}


def check_table(data: Any, schema: dict[str, tuple[str, Any, str]], where: str) -> dict:
    """Validate one TOML table against {key: (kind, check, requirement)}."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table")
    unknown = sorted(set(data) - set(schema))
    if unknown:
        raise ConfigError(f"{where}: unknown key '{unknown[0]}' (allowed: {', '.join(schema)})")
    out = {}
    for key, (kind, check, need) in schema.items():
        if key not in data:
            raise ConfigError(f"{where}: missing key '{key}' ({need})")
        val = data[key]
        if kind == "number":
            if isinstance(val, bool) or not isinstance(val, int | float):
                raise ConfigError(f"{where}.{key}: expected {need}, got {val!r}")
            val = float(val)
            if not check(val):
                raise ConfigError(f"{where}.{key}: expected {need}, got {val!r}")
        elif kind == "choice":
            if val not in check:
                raise ConfigError(f"{where}.{key}: expected {need}, got {val!r}")
        elif kind == "string":
            if not isinstance(val, str):
                raise ConfigError(f"{where}.{key}: expected {need}, got {val!r}")
        out[key] = val
    return out


def validate_gains(data: Any, source: str) -> Gains:
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a table of sections")
    unknown = sorted(set(data) - set(GAINS_SCHEMA))
    if unknown:
        raise ConfigError(f"{source}: unknown section [{unknown[0]}] "
                          f"(allowed: {', '.join(GAINS_SCHEMA)})")
    flat: dict[str, Any] = {}
    for sec, schema in GAINS_SCHEMA.items():
        if sec not in data:
            raise ConfigError(f"{source}: missing section [{sec}]")
        flat.update(check_table(data[sec], schema, f"{source}: [{sec}]"))
    if flat["a_min"] > flat["a_max"]:
        raise ConfigError(f"{source}: [adaptation].a_min: {flat['a_min']} exceeds "
                          f"a_max {flat['a_max']}")
    if flat["v_min"] > flat["v_max"]:
        raise ConfigError(f"{source}: [observer].v_min: {flat['v_min']} exceeds "
                          f"v_max {flat['v_max']}")
    return Gains(**flat)


def dump_gains(gains: Gains, header: str = "") -> str:
    """`gains` as a gains TOML file (the inverse of `load_gains`)."""
    lines = [f"# {line}" for line in header.splitlines()]
    flat = gains.as_dict()
    for sec, keys in GAINS_SCHEMA.items():
        lines += ["", f"[{sec}]"]
        for key in keys:
            val = flat[key]
            lines.append(f'{key} = "{val}"' if isinstance(val, str) else f"{key} = {val!r}")
    return "\n".join(lines).lstrip("\n") + "\n"


def read_toml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None


def load_gains(path: str | Path | None = None) -> Gains:
    """Load and validate a gains file; the paper's gains by default."""
    path = Path(path) if path is not None else PAPER_GAINS
    return validate_gains(read_toml(path), str(path))
