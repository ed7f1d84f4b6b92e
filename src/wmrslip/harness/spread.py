"""The predicted steady-state spread of a scenario's loop under its
sensors (`program.noise`) and the same spread measured on runs of the C
batch engine: the Monte Carlo that confirms (or refutes) the linearised
loop's periodic Lyapunov equation.

The scenario is run at its converged motion: started on the reference
with exact estimates and heading, the slip held at its first value, so
the whole run (after `settle` s) is steady state; each seed draws new
noise. The measured std of each quantity is that of the pooled time
series of all seeds (each seed's mean removed: the prediction is of the
spread about the motion)."""

from dataclasses import dataclass

import numpy as np

from wmrslip.config.base import ConfigError
from wmrslip.config.scenario import Scenario
from wmrslip.harness import sim
from wmrslip.harness.engine_abi import COL
from wmrslip.harness.sensors import first_sample_at
from wmrslip.program import noise


def sensor_spec(sc: Scenario) -> noise.SensorSpec:
    """The white-noise part of the scenario's sensors, in samples of its Ts;
    ConfigError where the scenario has what the prediction leaves out."""
    Ts, s, n = sc.run["Ts"], sc.sensors, sc.noise
    left_out = {"outages": s["outage_period"] > 0, "outliers": s["outlier_share"] > 0,
                "a gyro bias walk": n["gyro_bias_walk"] > 0, "a gyro bias": n["gyro_bias"] != 0}
    named = [k for k, on in left_out.items() if on]
    if named:
        raise ConfigError(f"{sc.source}: the predicted spread is for white noise; this "
                          f"scenario has {', '.join(named)}")
    ref = sc.reference
    if ref["kind"] not in ("line", "circle") or ref.get("omega_amplitude", 0.0) != 0.0:
        raise ConfigError(f"{sc.source}: [reference] the predicted spread needs a line or a "
                          f"circle (constant v_r, omega_r), not {ref['kind']!r}")
    every = 1 if s["fix_rate"] == 0 else max(1, round(1 / (s["fix_rate"] * Ts)))
    return noise.SensorSpec(n["xy_std"], every, first_sample_at(s["fix_latency"], Ts),
                            n["gyro_std"])


def first_slip(sc: Scenario) -> tuple[float, float]:
    slip = sc.slip
    if slip["kind"] != "time":
        raise ConfigError(f"{sc.source}: [slip] the predicted spread holds the slip of a "
                          f"\"time\" schedule at its first value, not kind {slip['kind']!r}")
    return slip["a_L"][0][1], slip["a_R"][0][1]


def linearised(sc: Scenario) -> noise.Linearised:
    """The scenario's loop under its sensors' fix schedule, linearised about
    its converged motion at the first slip of its schedule."""
    ref = sc.reference
    return noise.linearise(sc.gains, ref["v_r"], ref["omega_r"], sensor_spec(sc), first_slip(sc))


def predicted(sc: Scenario) -> noise.Spread:
    return noise.spread_of(linearised(sc), sensor_spec(sc))


def steady(sc: Scenario) -> Scenario:
    """The scenario at its converged motion: on the reference, exact
    estimates, the first slip held for the whole run."""
    ref, (aL, aR) = sc.reference, first_slip(sc)
    return (sc.with_slip({"kind": "time", "a_L": [[0.0, aL]], "a_R": [[0.0, aR]]})
              .with_initial(X=ref["x0"], Y=ref["y0"], theta=ref["theta0"],
                            heading_guess=ref["theta0"], a_hat_L=aL, a_hat_R=aR))


def _series(res: sim.SimResult) -> dict[str, np.ndarray]:
    tr, ref = res.trace, res.ref
    n = len(tr)
    c, s = np.cos(ref["theta_ref"][:n]), np.sin(ref["theta_ref"][:n])
    dX, dY = tr[:, COL["X"]] - ref["x_ref"][:n], tr[:, COL["Y"]] - ref["y_ref"][:n]
    th = tr[:, COL["theta"]]
    return {"along_track": c * dX + s * dY, "cross_track": -s * dX + c * dY,
            "heading": np.angle(np.exp(1j * (th - ref["theta_ref"][:n]))),
            "heading_estimate": (tr[:, COL["sin_theta_hat"]] * np.cos(th)
                                 - tr[:, COL["cos_theta_hat"]] * np.sin(th)),
            **{k: tr[:, COL[k]] for k in ("a_hat_L", "a_hat_R", "omega_L", "omega_R")}}


@dataclass(frozen=True)
class Measured:
    std: dict
    mean: dict


def measured(sc: Scenario, seeds: int, settle: float) -> Measured:
    """The spread of `steady(sc)` over `seeds` runs (noise seeds 1..seeds),
    each after its first `settle` s."""
    base = steady(sc)
    skip = int(round(settle / sc.run["Ts"]))
    pooled: dict[str, list] = {}
    means: dict[str, list] = {}
    for seed in range(1, seeds + 1):
        res = sim.run_c(base.with_noise(seed=seed))
        if not res.completed:
            raise ConfigError(f"{sc.source}: the steady run with seed {seed} stopped at sample "
                              f"{res.stop_index} (reason {res.stop_reason})")
        for k, x in _series(res).items():
            x = x[skip:]
            pooled.setdefault(k, []).append(x - x.mean())
            means.setdefault(k, []).append(x.mean())
    std = {k: float(np.std(np.concatenate(v))) for k, v in pooled.items()}
    return Measured(std, {k: float(np.mean(v)) for k, v in means.items()})


__all__ = ["Measured", "first_slip", "linearised", "measured", "predicted", "sensor_spec",
           "steady"]
