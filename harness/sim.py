"""The sampled closed loop: controller step, held wheel speeds, plant step.

One sample k (t_k = k Ts), identically in the C loop (csrc/sim_loop.c) and
in `run_python` (the design's Python evaluation):
  1. the gyro reads the true omega of the previous period (0 before t = 0:
     the robot starts at rest), plus noise;
  2. the true slip a_L, a_R for [t_k, t_k + Ts): from the time arrays, or
     from the sand patches at the robot's travelled distance at t_k;
  3. the step gets X, Y (+ noise) and the reference at t_k, returns the
     wheel speeds (15), held over the period (ZOH);
  4. the plant moves by one RK4 step of (4) (`design.plant`).
The run stops early, and says where, if the step returns an error status or
the robot leaves `divergence_bound` metres around the reference: a diverging
run is a result, not an exception.
"""

import ctypes
import math
from dataclasses import dataclass

import numpy as np

from wmrslip.codegen.ctypes_api import plant_structs, to_struct

from .scenario import Scenario, noise_arrays, reference_arrays, sand_slip, slip_arrays

# Columns the loop writes for each sample k (row k: the state at t_k, what the
# step computed from it, and the true slip/velocities over [t_k, t_k + Ts)).
# csrc/sim_loop.c reads their indices from the header clib prints from this list.
TRACE_COLUMNS = (
    "X", "Y", "theta", "distance", "X_meas", "Y_meas", "omega_gyro", "a_L", "a_R",
    "omega_L", "omega_R", "v_cmd", "omega_cmd", "e1_hat", "e2_hat", "sin_e3_hat", "cos_e3_hat",
    "cos_theta_hat", "sin_theta_hat", "a_hat_L", "a_hat_R", "prediction_error",
    "v_true", "omega_true", "status",
)
COL = {n: i for i, n in enumerate(TRACE_COLUMNS)}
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


def build_of(sc: Scenario) -> tuple[str, str]:
    """(law, observer variant) of the scenario's build (the gains' law and
    [observer] variant, which the scenario's [run] settings override)."""
    return sc.gains.law, sc.gains.variant


def reference_step(sc: Scenario):
    """The Python evaluation of the scenario's build."""
    from wmrslip.design.evaluate import compiled_step

    return compiled_step(*build_of(sc))


def initial_state(sc: Scenario) -> dict:
    """The state wmr_init starts from (in the Python evaluation; the C loop
    calls wmr_init itself): the observer state of (23) solved for the heading
    guess at the initial position, the estimates as given."""
    step = reference_step(sc)
    status, config = step.configure(step_params(sc))
    if status:
        raise ValueError(f"{sc.name}: invalid parameter {step.step.params[status - 1].name}")
    status, state = step.init(config, *init_args(sc))
    if status:
        raise ValueError(f"{sc.name}: wmr_init failed ({status})")
    return state


def loop_arrays(sc: Scenario) -> dict:
    """Everything the loop reads, precomputed: reference, slip, noise."""
    ref = reference_arrays(sc)
    n = len(ref["t"])
    slip = slip_arrays(sc, ref["t"])
    return {"ref": ref, "slip": slip, "noise": noise_arrays(sc, n), "n": n}


def _off_bound(sc, x, y, ref, k) -> bool:
    d = math.hypot(x - ref["x_ref"][k], y - ref["y_ref"][k])
    return not (d <= sc.run["divergence_bound"])  # also catches NaN


def run_python(sc: Scenario, arrays: dict | None = None) -> SimResult:
    """The loop with `design.evaluate` (slow; the crosscheck's reference)."""
    from wmrslip.design.evaluate import compiled_plant

    step, plant = reference_step(sc), compiled_plant()
    arrays = arrays or loop_arrays(sc)
    n = arrays["n"]
    # Plain Python floats: numpy scalars make every lambdified call slower.
    ref = {k: v.tolist() for k, v in arrays["ref"].items()}
    noise = {k: v.tolist() for k, v in arrays["noise"].items()}
    slip = None if arrays["slip"] is None else [a.tolist() for a in arrays["slip"]]
    _, config = step.configure(step_params(sc))
    pparams = plant_params(sc)
    state = initial_state(sc)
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
        aL, aR = (slip[0][k], slip[1][k]) if slip is not None else sand_slip(sc, x["distance"])
        inputs = {"X": x["X"] + noise["X"][k], "Y": x["Y"] + noise["Y"][k],
                  "x_ref": ref["x_ref"][k], "y_ref": ref["y_ref"][k],
                  "cos_theta_ref": ref["cos_theta_ref"][k],
                  "sin_theta_ref": ref["sin_theta_ref"][k],
                  "v_ref": ref["v_ref"][k], "omega_ref": ref["omega_ref"][k], "omega_gyro": gyro}
        status, out, state = step(inputs, state, config)
        row = trace[k]
        for c in ("X", "Y", "theta", "distance"):
            row[COL[c]] = x[c]
        row[COL["X_meas"]], row[COL["Y_meas"]] = inputs["X"], inputs["Y"]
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


def run_c(sc: Scenario, real: str = "double", arrays: dict | None = None) -> SimResult:
    """The loop in C (csrc/sim_loop.c) with the generated step: the fast path."""
    from . import clib

    lib = clib.load(*build_of(sc), real)
    arrays = arrays or loop_arrays(sc)
    ref, slip, noise, n = arrays["ref"], arrays["slip"], arrays["noise"], arrays["n"]
    config = lib.config_of(step_params(sc))
    pp = to_struct(plant_structs()["params"], plant_params(sc))
    X0, Y0, guess, aL0, aR0 = init_args(sc)
    setup = clib.SimSetup(X0=X0, Y0=Y0, theta0=sc.initial["theta"], heading_guess=guess,
                          a_hat_L0=aL0, a_hat_R0=aR0, divergence_bound=sc.run["divergence_bound"],
                          slip_by_position=int(slip is None))
    if slip is None:
        s = sc.slip
        setup.sand_spacing, setup.sand_length, setup.sand_offset = (
            s["spacing"], s["length"], s["offset"])
        setup.sand_a_L, setup.sand_a_R = s["a_L"], s["a_R"]
        slip = (np.ones(n), np.ones(n))
    R = np.ascontiguousarray(np.column_stack([ref[c] for c in clib.REF_COLUMNS]))
    N = np.ascontiguousarray(np.column_stack([noise[c] for c in clib.NOISE_COLUMNS]))
    trace = np.zeros((n, len(TRACE_COLUMNS)))
    stop, status = ctypes.c_int64(0), ctypes.c_int32(0)
    reason = lib.lib.wmr_sim_run(ctypes.byref(config), ctypes.byref(pp), ctypes.byref(setup), n, R,
                             np.ascontiguousarray(slip[0], dtype=float),
                             np.ascontiguousarray(slip[1], dtype=float), N, trace,
                             ctypes.byref(stop), ctypes.byref(status))
    return SimResult(sc, ref, trace[: stop.value], int(reason), int(stop.value), int(status.value))
