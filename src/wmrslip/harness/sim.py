"""The sampled closed loop: controller step, held wheel speeds, plant step.

One sample k (t_k = k Ts), identically in the C batch engine
(csrc/batch.c, `run_c`) and in `run_python` (the design's Python evaluation):
  1. the gyro reads the true omega of the previous period (0 before t = 0:
     the robot starts at rest), plus its bias and noise;
  2. the true slip a_L, a_R for [t_k, t_k + Ts): from the switch points by
     time, by the robot's travelled distance at t_k, or the sand patches;
  3. the step gets the position fix (X, Y + noise; with [sensors], the
     fix stream of harness/sensors.py: whether a fix arrived, its age, the
     last fix otherwise) and the reference at t_k, returns the wheel speeds
     (15), held over the period (ZOH);
  4. the plant moves by the closed-form solution of (4) over the period
     (`design.plant`).
The run stops early, and says where, if the step returns an error status or
the robot leaves `divergence_bound` metres around the reference: a diverging
run is a result, not an exception.
"""

import math
from dataclasses import dataclass

import numpy as np

from wmrslip.config.scenario import Scenario, reference_arrays
from wmrslip.harness import batch, clib, sensors
from wmrslip.harness.engine_abi import COL, TRACE_COLUMNS
from wmrslip.program.evaluate import compiled_plant, compiled_step
from wmrslip.program.step import Variant

# Step outputs copied into the trace: (trace column, step output).
STEP_TO_TRACE = (("omega_L", "omega_L"), ("omega_R", "omega_R"), ("v_cmd", "v"),
                 ("omega_cmd", "omega"), ("e1_hat", "e1"), ("e2_hat", "e2"),
                 ("sin_e3_hat", "sin_e3"), ("cos_e3_hat", "cos_e3"),
                 ("cos_theta_hat", "cos_theta_hat"), ("sin_theta_hat", "sin_theta_hat"),
                 ("a_hat_L", "a_hat_L"), ("a_hat_R", "a_hat_R"),
                 ("prediction_error", "prediction_error"))
STOP_REASONS = {0: "completed", 1: "step error", 2: "left the divergence bound"}


@dataclass
class SimResult:
    scenario: Scenario
    ref: dict[str, np.ndarray]  # reference arrays on the full grid
    trace: np.ndarray            # (n_valid, len(TRACE_COLUMNS))
    stop_reason: int             # key of STOP_REASONS
    stop_index: int              # first sample not completed (== samples if completed)
    last_status: int             # the step's status at stop_index (or at the end)
    wall_time: float = 0.0
    metrics: dict | None = None  # computed by the C engine as the run went (run_c)

    @property
    def completed(self) -> bool:
        return self.stop_reason == 0

    def col(self, name: str) -> np.ndarray:
        if name in COL:
            return self.trace[:, COL[name]]
        return self.ref[name][: len(self.trace)]

    @property
    def t(self) -> np.ndarray:
        return self.ref["t"][: len(self.trace)]


def step_params(sc: Scenario) -> dict:
    """The C step's parameter struct from the scenario's gains."""
    return sc.gains.step_params(sc.gains.variant)


def plant_params(sc: Scenario) -> dict:
    """The simulated robot's parameters: the controller's geometry and period."""
    return {"b": sc.gains.b, "r": sc.gains.r, "h": sc.gains.Ts}


def init_args(sc: Scenario) -> tuple:
    """wmr_init's arguments: initial position, heading guess, estimates."""
    return (sc.initial["X"], sc.initial["Y"], sc.heading_guess, sc.initial["a_hat_L"],
            sc.initial["a_hat_R"])


def build_of(sc: Scenario, real: str = "double") -> Variant:
    """The scenario's build: the gains' law and [observer] variant (which the
    scenario's [run] settings override), in `real`."""
    return Variant.of(sc.gains, real)


def reference_step(sc: Scenario):
    """The Python evaluation of the scenario's build."""
    return compiled_step(build_of(sc))


def reference_config(sc: Scenario) -> dict:
    """wmr_configure of the scenario's gains, in the Python evaluation."""
    step = reference_step(sc)
    status, config = step.configure(sc.gains.step_params())
    if status:
        raise ValueError(f"{sc.name}: invalid parameter {step.step.params[status - 1].name}")
    return config


def initial_state(sc: Scenario, config: dict | None = None) -> dict:
    """The state wmr_init starts from (in the Python evaluation; the C loop
    calls wmr_init itself): the observer state of (23) solved for the heading
    guess at the initial position, the estimates as given. `config`: the
    scenario's reference_config, when the caller has it already."""
    step = reference_step(sc)
    config = reference_config(sc) if config is None else config
    status, state = step.init(config, *init_args(sc))
    if status:
        raise ValueError(f"{sc.name}: wmr_init failed ({status})")
    return state


def loop_arrays(sc: Scenario, real: str = "double") -> dict:
    """Everything the loop reads besides the state: the reference, the run
    (its slip schedule) and the noise the engine adds (from the C generator)."""
    ref = reference_arrays(sc)
    n = len(ref["t"])
    run = batch.run_of(sc)
    return {"ref": ref, "run": run, "noise": batch.noise_arrays(clib.load(build_of(sc, real)),
                                                                 run, sc.gains.Ts, n), "n": n}


def _off_bound(sc, x, y, ref, k) -> bool:
    d = math.hypot(x - ref["x_ref"][k], y - ref["y_ref"][k])
    return not (d <= sc.run["divergence_bound"])  # also catches NaN


class _Slip:
    """The slip of a `batch.EngineRun` sample by sample, as csrc/batch.c applies it."""

    def __init__(self, run: batch.EngineRun, Ts: float):
        self.run, self.tol, self.Ts, self.next, self.a = run, 1e-9 * Ts, Ts, 0, (1.0, 1.0)

    def at(self, k: int, distance: float) -> tuple[float, float]:
        r = self.run
        if r.slip_mode == "patches":
            spacing, length, offset, aL, aR = r.slip
            d = distance - offset
            return (aL, aR) if d >= 0 and math.fmod(d, spacing) < length else (1.0, 1.0)
        where = k * self.Ts + self.tol if r.slip_mode == "time" else distance
        while self.next < len(r.slip) and r.slip[self.next][0] <= where:
            self.a = r.slip[self.next][1:]
            self.next += 1
        return self.a


def run_python(sc: Scenario, arrays: dict | None = None) -> SimResult:
    """The loop with `design.evaluate` (slow; the crosscheck's reference)."""
    step, plant = reference_step(sc), compiled_plant()
    arrays = arrays or loop_arrays(sc)
    n = arrays["n"]
    # Plain Python floats: numpy scalars make every lambdified call slower.
    ref = {k: v.tolist() for k, v in arrays["ref"].items()}
    noise = {k: v.tolist() for k, v in arrays["noise"].items()}
    slip = _Slip(arrays["run"], sc.gains.Ts)
    fixes = (sensors.FixStream(clib.load(build_of(sc)), arrays["run"], sc.gains.Ts)
             if sensors.enabled(arrays["run"]) else None)
    config = reference_config(sc)  # configured once: initial_state reuses it
    pparams = plant_params(sc)
    state = initial_state(sc, config)
    x = {"X": sc.initial["X"], "Y": sc.initial["Y"], "theta": sc.initial["theta"],
         "distance": 0.0}
    trace = np.zeros((n, len(TRACE_COLUMNS)))
    omega_true_prev = 0.0
    reason, status, k = 0, 0, 0
    for k in range(n):
        if _off_bound(sc, x["X"], x["Y"], ref, k):
            reason = 2
            break
        gyro = omega_true_prev + noise["gyro"][k]
        aL, aR = slip.at(k, x["distance"])
        if fixes is None:
            valid, fx, fy, age, outlier = (True, x["X"] + noise["X"][k], x["Y"] + noise["Y"][k],
                                           0.0, False)
        else:
            valid, fx, fy, age, outlier = fixes.next(k, x["X"], x["Y"])
        inputs = {"X": fx, "Y": fy,
                  "x_ref": ref["x_ref"][k], "y_ref": ref["y_ref"][k],
                  "cos_theta_ref": ref["cos_theta_ref"][k],
                  "sin_theta_ref": ref["sin_theta_ref"][k],
                  "v_ref": ref["v_ref"][k], "omega_ref": ref["omega_ref"][k], "omega_gyro": gyro,
                  "fix_valid": 1.0 if valid else 0.0, "fix_age": age}
        status, out, state = step(inputs, state, config)
        row = trace[k]
        for c in ("X", "Y", "theta", "distance"):
            row[COL[c]] = x[c]
        row[COL["X_meas"]], row[COL["Y_meas"]] = inputs["X"], inputs["Y"]
        row[COL["fix_valid"]], row[COL["fix_age"]], row[COL["fix_outlier"]] = valid, age, outlier
        row[COL["omega_gyro"]], row[COL["a_L"]], row[COL["a_R"]] = gyro, aL, aR
        for c, o in STEP_TO_TRACE:
            row[COL[c]] = out[o]
        row[COL["status"]] = status
        if status < 0:
            reason = 1
            break
        _, y, x = plant({"omega_L": out["omega_L"], "omega_R": out["omega_R"],
                         "a_L": aL, "a_R": aR}, x, pparams)
        row[COL["v_true"]], row[COL["omega_true"]] = y["v"], y["omega"]
        omega_true_prev = y["omega"]
    else:
        k = n
    return SimResult(sc, arrays["ref"], trace[:k], reason, k, int(status))


def run_c(sc: Scenario, real: str = "double", arrays: dict | None = None,
          trace: bool = True) -> SimResult:
    """One run through the C batch engine (the generated step and plant in
    C, metrics computed in C): the path of `simulate`, sweeps and tuning."""
    lib = clib.load(build_of(sc, real))  # checks batch.c's columns against TRACE_COLUMNS
    ref = arrays["ref"] if arrays else reference_arrays(sc)
    (res,) = batch.run_batch(lib, batch.reference_matrix(ref), sc.gains.Ts, [batch.run_of(sc)],
                             trace=trace)
    tr = res.trace if trace else np.zeros((0, len(TRACE_COLUMNS)))
    return SimResult(sc, ref, tr, res.stop_reason, res.stop_index, res.last_status,
                     metrics=res.metrics)
