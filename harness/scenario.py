"""Scenario files (TOML): load, validate, and turn into sampled arrays.

A scenario is everything one closed-loop run needs besides the controller
code: the reference (integrated from (5)), the true slip schedule, optional
measurement noise, the initial pose and observer/estimate initial values,
the gains (a gains file relative to the scenario, plus overrides), and the
run settings (Ts, duration, wheel limit, observer omega source, law).

Validation reuses `design.config.check_table`: unknown keys, missing keys,
wrong types and out-of-range values are `ConfigError`s naming the key.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wmrslip.design.config import (
    ConfigError,
    Gains,
    check_table,
    finite,
    load_gains,
    nonnegative,
    positive,
    read_toml,
)
from wmrslip.design.step import LAWS, OMEGA_SOURCES
from wmrslip.design.verify import require_valid_gains


def _slip_value(x):  # (14): a_k = 1/(1 - i_k) with i_k in [0, 1) (Assumption 1)
    return math.isfinite(x) and x >= 1


def _integer(x):
    return math.isfinite(x) and x == int(x) and x >= 0


REFERENCE_SCHEMA = {
    "kind": ("choice", ("line", "circle", "s_curve"), "one of line, circle, s_curve"),
    "x0": ("number", finite, "a finite initial X_r in m"),
    "y0": ("number", finite, "a finite initial Y_r in m"),
    "theta0": ("number", finite, "a finite initial theta_r in rad"),
    "v_r": ("number", positive, "a positive reference speed in m/s (Theorem 2 needs v_r != 0)"),
    "omega_r": ("number", finite, "a finite mean reference yaw rate in rad/s"),
    "omega_amplitude": ("number", nonnegative, "a non-negative amplitude in rad/s"),
    "omega_period": ("number", nonnegative, "a non-negative period in s (0: constant omega_r)"),
}
INITIAL_SCHEMA = {
    "X": ("number", finite, "a finite initial X in m"),
    "Y": ("number", finite, "a finite initial Y in m"),
    "theta": ("number", finite, "a finite initial heading in rad"),
    "heading_guess": ("heading", None, 'a number in rad or "reference"'),
    "a_hat_L": ("number", positive, "a positive initial estimate of a_L"),
    "a_hat_R": ("number", positive, "a positive initial estimate of a_R"),
}
SLIP_KINDS = ("time", "distance", "position", "random")
SLIP_SCHEMAS = {
    "time": {
        "kind": ("choice", SLIP_KINDS, "one of " + ", ".join(SLIP_KINDS)),
        "a_L": ("schedule", None, "a list of [time, a_L] pairs, times increasing from 0"),
        "a_R": ("schedule", None, "a list of [time, a_R] pairs, times increasing from 0"),
    },
    "distance": {  # switches at the robot's travelled distance (sweeps' worst runs)
        "kind": ("choice", SLIP_KINDS, "one of " + ", ".join(SLIP_KINDS)),
        "a_L": ("schedule", None, "a list of [distance, a_L] pairs, distances increasing "
                "from 0"),
        "a_R": ("schedule", None, "a list of [distance, a_R] pairs, distances increasing "
                "from 0"),
    },
    "position": {
        "kind": ("choice", SLIP_KINDS, "one of " + ", ".join(SLIP_KINDS)),
        "spacing": ("number", positive, "a positive distance between patch starts in m"),
        "length": ("number", positive, "a positive patch length in m"),
        "offset": ("number", nonnegative, "a non-negative distance to the first patch in m"),
        "a_L": ("number", _slip_value, "a_L on a patch, >= 1"),
        "a_R": ("number", _slip_value, "a_R on a patch, >= 1"),
    },
    "random": {
        "kind": ("choice", SLIP_KINDS, "one of " + ", ".join(SLIP_KINDS)),
        "seed": ("number", _integer, "a non-negative integer seed"),
        "mean_interval": ("number", positive, "a positive mean time between switches in s"),
        "low": ("number", _slip_value, "the lowest a_k, >= 1"),
        "high": ("number", _slip_value, "the highest a_k, >= low"),
    },
}
NOISE_SCHEMA = {
    "xy_std": ("number", nonnegative, "a non-negative std of the X, Y noise in m"),
    "gyro_std": ("number", nonnegative, "a non-negative std of the gyro noise in rad/s"),
    "gyro_bias": ("number", finite, "a finite constant gyro bias in rad/s"),
    "gyro_bias_walk": ("number", nonnegative, "a non-negative bias random walk in "
                       "rad/s/sqrt(s)"),
    "seed": ("number", lambda x: _integer(x) and x < 2**53,
             "a non-negative integer seed below 2^53 (exact in a double)"),
}
GAINS_REF_SCHEMA = {
    "file": ("string", None, "a gains file path, relative to the scenario"),
    "overrides": ("table", None, "a table of gain values"),
}
RUN_SCHEMA = {
    "duration": ("number", positive, "a positive duration in s"),
    "Ts": ("number", positive, "a positive sample period in s"),
    "wheel_limit": ("number", nonnegative, "a non-negative limit in rad/s (0: none)"),
    "omega_source": ("choice", tuple(OMEGA_SOURCES), "one of " + ", ".join(OMEGA_SOURCES)),
    "law": ("choice", tuple(LAWS), "one of " + ", ".join(LAWS)),
    "divergence_bound": ("number", positive, "a positive distance from the reference in m "
                         "beyond which a run counts as diverged"),
}
SECTIONS = {"name": None, "description": None, "reference": REFERENCE_SCHEMA,
            "initial": INITIAL_SCHEMA, "slip": None, "noise": NOISE_SCHEMA,
            "gains": GAINS_REF_SCHEMA, "run": RUN_SCHEMA}
OPTIONAL = {"description": "", "noise": {"xy_std": 0.0, "gyro_std": 0.0, "seed": 0}}
DEFAULTS = {"initial": {"heading_guess": "reference"}, "gains": {"overrides": {}},
            "run": {"divergence_bound": 50.0},
            "noise": {"gyro_bias": 0.0, "gyro_bias_walk": 0.0}}


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    source: str
    reference: dict[str, Any]
    initial: dict[str, Any]
    slip: dict[str, Any]
    noise: dict[str, Any]
    gains: Gains
    run: dict[str, Any]
    extra: dict[str, Any] = field(default_factory=dict)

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
        run = dict(self.run)
        for k, val in changes.items():
            if k not in run:
                raise ConfigError(f"{self.source}: unknown run setting '{k}'")
            run[k] = val
        checked = check_table(run, RUN_SCHEMA, f"{self.source}: [run]")
        return _assemble(self, run=checked)

    def with_slip(self, slip: dict) -> "Scenario":
        return _assemble(self, slip=_check_slip(slip, f"{self.source}: [slip]"))

    def with_initial(self, **changes) -> "Scenario":
        initial = dict(self.initial, **changes)
        return _assemble(self, initial=_check_with_extras(initial, INITIAL_SCHEMA,
                                                          f"{self.source}: [initial]"))

    def with_noise(self, **changes) -> "Scenario":
        noise = dict(self.noise, **changes)
        return _assemble(self, noise=check_table(noise, NOISE_SCHEMA, f"{self.source}: [noise]"))

    def with_gains(self, **changes) -> "Scenario":
        return _assemble(self, gains=self.gains.replace(**changes))


def _assemble(sc: Scenario, **parts) -> Scenario:
    d = {k: getattr(sc, k) for k in Scenario.__dataclass_fields__}
    d.update(parts)
    # The run settings always win over the gains file (one source of truth).
    r = d["run"]
    d["gains"] = d["gains"].replace(Ts=r["Ts"], wheel_limit=r["wheel_limit"],
                                    omega_source=r["omega_source"], law=r["law"])
    return Scenario(**d)


def _check_schedule(val, where: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(val, list) or not val:
        raise ConfigError(f"{where}: expected a non-empty list of [time, value] pairs")
    out = []
    for i, pair in enumerate(val):
        ok = (isinstance(pair, list) and len(pair) == 2
              and all(isinstance(x, int | float) and not isinstance(x, bool) for x in pair))
        if not ok or not all(math.isfinite(float(x)) for x in pair):
            raise ConfigError(f"{where}[{i}]: expected [time, value], got {pair!r}")
        t, a = float(pair[0]), float(pair[1])
        if not _slip_value(a):
            raise ConfigError(f"{where}[{i}]: slip parameter must be >= 1, got {a!r}")
        if (i == 0 and t != 0) or (i > 0 and t <= out[-1][0]):
            raise ConfigError(f"{where}[{i}]: times must start at 0 and increase, got {t!r}")
        out.append((t, a))
    return tuple(out)


def _check_with_extras(data, schema, where):
    """check_table for number/choice/string keys; the other kinds here."""
    plain = {k: s for k, s in schema.items() if s[0] in ("number", "choice", "string")}
    extras = {k: s for k, s in schema.items() if k not in plain}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table")
    out = check_table({k: v for k, v in data.items() if k not in extras},
                      plain, where)
    for key, (kind, _, need) in extras.items():
        if key not in data:
            raise ConfigError(f"{where}: missing key '{key}' ({need})")
        val = data[key]
        if kind == "schedule":
            val = _check_schedule(val, f"{where}.{key}")
        elif kind == "heading":
            if not (val == "reference" or (isinstance(val, int | float)
                                           and not isinstance(val, bool)
                                           and math.isfinite(val))):
                raise ConfigError(f"{where}.{key}: expected {need}, got {val!r}")
        elif kind == "table" and not isinstance(val, dict):
            raise ConfigError(f"{where}.{key}: expected {need}, got {val!r}")
        out[key] = val
    return out


def _check_slip(data, where):
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table")
    kind = data.get("kind")
    if kind not in SLIP_SCHEMAS:
        raise ConfigError(f"{where}.kind: expected one of {', '.join(SLIP_KINDS)}, got {kind!r}")
    out = _check_with_extras(data, SLIP_SCHEMAS[kind], where)
    if kind == "random" and out["high"] < out["low"]:
        raise ConfigError(f"{where}.high: {out['high']} is below low {out['low']}")
    if kind == "position" and out["length"] >= out["spacing"]:
        raise ConfigError(f"{where}.length: {out['length']} must be below spacing "
                          f"{out['spacing']}")
    return out


def validate_scenario(data: Any, source: str, base_dir: Path) -> Scenario:
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a table of sections")
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ConfigError(f"{source}: unknown section or key '{unknown[0]}' "
                          f"(allowed: {', '.join(SECTIONS)})")
    data = {**OPTIONAL, **data}
    for sec in SECTIONS:
        if sec not in data:
            raise ConfigError(f"{source}: missing section [{sec}]" if sec != "name"
                              else f"{source}: missing key 'name'")
    for key in ("name", "description"):
        if not isinstance(data[key], str):
            raise ConfigError(f"{source}.{key}: expected a string, got {data[key]!r}")
    parts = {}
    for sec in ("reference", "initial", "noise", "gains", "run"):
        table = data[sec]
        if isinstance(table, dict):
            table = {**DEFAULTS.get(sec, {}), **table}
        parts[sec] = _check_with_extras(table, SECTIONS[sec], f"{source}: [{sec}]")
    ref = parts["reference"]
    if (ref["omega_amplitude"] > 0) != (ref["omega_period"] > 0):
        raise ConfigError(f"{source}: [reference].omega_period: amplitude and period must "
                          "both be zero or both positive")
    slip = _check_slip(data["slip"], f"{source}: [slip]")
    gains_path = base_dir / parts["gains"]["file"]
    gains = load_gains(gains_path)
    try:
        gains = gains.replace(**parts["gains"]["overrides"])
    except ConfigError as exc:
        raise ConfigError(f"{source}: [gains.overrides]: {exc}") from None
    run = parts["run"]
    if run["duration"] < run["Ts"]:
        raise ConfigError(f"{source}: [run].duration: shorter than one sample period")
    sc = _assemble(Scenario(data["name"], data["description"], source, ref, parts["initial"],
                            slip, parts["noise"], gains, run))
    require_valid_gains(sc.gains, source)
    return sc


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    return validate_scenario(read_toml(path), path.name, path.parent)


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
