"""Gyro bias in the closed loop: runs with a biased gyro, the
bias estimate and heading error read back from the trace, the table of
offset against bias for each law and observer variant, and the goal runs.

The simulated gyro (the batch engine, csrc/batch.c) reads the true omega of
the previous period plus the scenario's `[noise] gyro_bias` (rad/s), its
random walk (`gyro_bias_walk`, rad/s/sqrt(s)) and white noise (`gyro_std`).
The true bias per sample is the engine's gyro offset with the white noise
off (its streams are counter-based: the walk does not depend on gyro_std).
The bias-estimating variant's estimate is not a step output; it is
recovered exactly from the trace: the step's prediction error is
omega_gyro - b_hat - omega_prev, and omega_prev is the previous sample's
applied omega.
"""

import math

import numpy as np

from wmrslip.config.scenario import Scenario
from wmrslip.config.sweep import load_sweep_spec
from wmrslip.harness import batch, clib, metrics, sweep
from wmrslip.harness.sim import build_of, run_c
from wmrslip.harness.tables import fmt, markdown_table
from wmrslip.program.step import Variant

# A MEMS gyro as calibrated firmware sees it (choice; docs/design/gyro-bias.md):
# white noise of 5e-3 rad/s per 1 ms sample (noise density 1.6e-4
# rad/s/sqrt(Hz), 0.009 deg/s/sqrt(Hz)) and a bias random walk of 5e-5
# rad/s/sqrt(s); the bias itself up to 0.05 rad/s (uncalibrated).
MEMS_GYRO_STD = 5e-3
MEMS_BIAS_WALK = 5e-5
BIASES = (0.0, 0.005, 0.02, 0.05)
GOAL_BIAS = 0.05
GOAL_TOL = 1e-3
SEED = 11


def with_bias(sc: Scenario, bias: float, walk: float = 0.0) -> Scenario:
    """The scenario with its gyro biased: `[noise] gyro_bias`, `gyro_bias_walk`."""
    return sc.with_noise(gyro_bias=bias, gyro_bias_walk=walk)


def bias_series(sc: Scenario, real: str = "double") -> np.ndarray:
    """The true gyro bias at each sample of `sc`'s run (constant plus walk)."""
    quiet = sc.with_noise(gyro_std=0.0, xy_std=0.0)
    return batch.noise_arrays(clib.load(build_of(quiet, real)), batch.run_of(quiet),
                              sc.gains.Ts, sc.samples)["gyro"]


def bias_estimate(res) -> np.ndarray:
    """b_hat per sample (the estimate used at sample k), from the trace:
    omega_gyro - prediction_error - omega_applied(k-1); 0 for the plain variant."""
    w_prev = np.concatenate(([0.0], res.col("omega_cmd")[:-1]))
    return res.col("omega_gyro") - res.col("prediction_error") - w_prev


def heading_error(res) -> np.ndarray:
    """thetahat - theta, wrapped to (-pi, pi]."""
    d = np.arctan2(res.col("sin_theta_hat"), res.col("cos_theta_hat")) - res.col("theta")
    return np.arctan2(np.sin(d), np.cos(d))


def configure(sc: Scenario, build: Variant, gyro_std: float = 0.0,
              seed: int = SEED) -> Scenario:
    """The scenario with the law and the gyro-fed observer of `build`, and
    white gyro noise of `gyro_std`."""
    sc = sc.with_run(law=build.law, omega_source="gyro").with_gains(variant=build.observer)
    return sc.with_noise(gyro_std=gyro_std, seed=seed)


def run(sc: Scenario, bias: float, walk: float = 0.0, real: str = "double") -> dict:
    """One run with a biased gyro; its figures at the end of the run."""
    sc = with_bias(sc, bias, walk)
    res = run_c(sc, real)
    truth = bias_series(sc, real)
    m = metrics.compute(res)
    n = len(res.t)
    out = {"scenario": sc.name, "law": sc.gains.law, "observer": sc.gains.variant,
           "bias": bias, "walk": walk, "gyro_std": sc.noise["gyro_std"],
           "completed": res.completed, "verdict": metrics.verdict(res, m)}
    if n == 0:
        return out
    b_hat = bias_estimate(res)
    head = heading_error(res)
    fe, fa = m.get("final_errors", {}), m.get("final_estimate_errors", {})
    tail = res.t >= res.t[-1] - 10.0
    # The S-curve's sand switches the slip every 2-4 s, and its run ends at
    # most 2 s after a switch (1 ms to 2 s, depending on the gains): the
    # estimates at the end of the last complete slip interval (the sample
    # before the last switch) say whether they converge between switches,
    # which the final value cannot.
    a_true = {k: res.col(f"a_{k}") for k in "LR"}
    switches = metrics.switch_indices(a_true["L"], a_true["R"])
    if switches:
        i = switches[-1] - 1
        out.update({"since_last_switch": float(res.t[-1] - res.t[switches[-1]]),
                    **{f"last_interval_a_{k}_error": float(res.col(f"a_hat_{k}")[i]
                                                           - a_true[k][i]) for k in "LR"}})
    v_fed = float(np.mean(res.col("v_cmd")[tail]))
    out.update({
        "final_e2": fe.get("e2"), "final_a_L_error": fa.get("a_L"),
        "final_a_R_error": fa.get("a_R"),
        "final_heading_error": float(head[-1]),
        "mean_heading_error_last_10s": float(np.mean(head[tail])),
        "final_bias_estimate": float(b_hat[-1]),
        "final_bias_error": float(b_hat[-1] - truth[n - 1]),
        "max_abs_e2_last_10s": float(np.max(np.abs(
            metrics.tracking_errors(res.col("x_ref"), res.col("y_ref"), res.col("theta_ref"),
                                    res.col("X"), res.col("Y"), res.col("theta"))[1][tail]))),
        # bias.observer.heading_offset: the plain observer fed v_o settles at
        # atan(beta / (L v_o)) (constant speed and bias)
        "closed_form_heading_offset": math.atan2(bias, sc.gains.L * v_fed),
        "v_fed_last_10s": v_fed,
    })
    return out


def offset_table(scenarios, laws=("derived", "composite"), variants=("plain", "bias"),
                 biases=BIASES) -> list[dict]:
    """Final offsets against the bias, per law and observer variant (no noise)."""
    return [run(configure(sc, Variant(law, variant)), b) for sc in scenarios for law in laws
            for variant in variants for b in biases]


def goal_runs(scenarios, variants=("plain", "bias")) -> list[dict]:
    """The gyro-bias goal: composite law, bias 0.05 rad/s plus MEMS noise; and,
    as the baseline, the plain observer without bias or noise."""
    out = []
    for sc in scenarios:
        base = run(configure(sc, Variant("composite", "plain")), 0.0)
        out.append(base | {"observer": "plain, no bias, no noise (baseline)"})
        out += [run(configure(sc, Variant("composite", variant), MEMS_GYRO_STD), GOAL_BIAS,
                    MEMS_BIAS_WALK) for variant in variants]
    return out


def goal_met(r: dict) -> bool:
    return bool(r.get("completed") and abs(r["final_e2"]) < GOAL_TOL
                and abs(r["final_a_L_error"]) < GOAL_TOL and abs(r["final_a_R_error"]) < GOAL_TOL
                and abs(r["final_bias_error"]) < GOAL_TOL)


def _g(x):
    return fmt(x, ".2e")


def offset_markdown(rows) -> str:
    header = ["scenario", "law", "observer", "bias (rad/s)", "final e2 (m)",
              "final ahat_L - a_L", "final ahat_R - a_R", "heading error (rad)",
              "closed form atan(b/(L v_o))", "bias estimate error (rad/s)"]
    body = []
    for r in rows:
        cf = r.get("closed_form_heading_offset") if r["observer"] == "plain" else 0.0
        if r["observer"] == "plain":  # no estimate: the error is -bias
            r = dict(r, final_bias_error=None)
        body.append([r["scenario"], r["law"], r["observer"], f"{r['bias']:g}",
                     *(_g(r.get(k)) for k in ("final_e2", "final_a_L_error", "final_a_R_error",
                                             "mean_heading_error_last_10s")),
                     _g(cf), _g(r.get("final_bias_error"))])
    return "\n".join(markdown_table(header, body))


def last_interval_met(r: dict) -> bool | None:
    """The slip estimates within GOAL_TOL at the end of the last complete
    slip interval (None: the run has no switch)."""
    if "last_interval_a_L_error" not in r:
        return None
    return bool(abs(r["last_interval_a_L_error"]) < GOAL_TOL
                and abs(r["last_interval_a_R_error"]) < GOAL_TOL)


def goal_markdown(rows) -> str:
    header = ["scenario", "observer", "final e2 (m)", "final ahat_L - a_L",
              "final ahat_R - a_R", "bias estimate error (rad/s)", f"goal (< {GOAL_TOL:g} each)",
              "last switch before the end (s)", "ahat - a at the end of the last full "
              "slip interval (L / R)"]
    body = []
    for r in rows:
        met = "met" if goal_met(r) else "not met"
        if r["observer"] != "bias":
            r = dict(r, final_bias_error=None)
        last = last_interval_met(r)
        body.append([r["scenario"], r["observer"],
                     *(_g(r.get(k)) for k in ("final_e2", "final_a_L_error", "final_a_R_error",
                                             "final_bias_error")), met,
                     fmt(r.get("since_last_switch"), ".3g"),
                     "-" if last is None else
                     f"{_g(r['last_interval_a_L_error'])} / {_g(r['last_interval_a_R_error'])}"
                     f" ({'<' if last else '>='} {GOAL_TOL:g})"])
    return "\n".join(markdown_table(header, body))


PAPER_SCENARIOS = ("paper_line", "paper_circle", "paper_s_curve")


def report_section(scenarios, tuned=()) -> list[str]:
    """The report's gyro-bias section: the offset table (paper's gains) and
    the goal runs with the paper's gains and with the `tuned` design."""
    table = offset_table([sc for sc in scenarios if sc.name in ("paper_line", "paper_circle")])
    goal = goal_runs([*scenarios, *tuned])
    return ["## Gyro bias", "",
            "Gyro-fed observer; the gyro reads the true yaw rate plus a constant bias. "
            "`plain` is (23) as in the paper, `bias` the bias-estimating variant "
            "(`[observer] variant = \"bias\"`, rho_b from the gains). Final values at the end "
            "of the run; the heading error is averaged over the last 10 s; the closed form "
            "is `bias.observer.heading_offset` with the commanded speed v_o the observer is "
            "fed (the sampled step adds the Euler lag omega Ts/2).", "",
            offset_markdown(table), "",
            f"Goal: bias {GOAL_BIAS} rad/s plus MEMS noise (white {MEMS_GYRO_STD} rad/s per "
            f"sample, bias random walk {MEMS_BIAS_WALK} rad/s/sqrt(s)), composite law, "
            "the paper's gains and (`_tuned`) the tuned design. The S-curve's sand switches "
            "the slip every 2-4 s, and where its run ends, 1 ms to 2 s after a switch, "
            "depends on how far the robot has travelled (50.5 m is the last patch's end: "
            "the tuned design's robot stops 1.5 mm short of it, 2.0 s after entering it), "
            "so its final estimates may have had no time to converge; the last two columns "
            "compare the estimates at the end of the last complete slip interval, which do "
            "not depend on where the run ends.", "",
            goal_markdown(goal), ""]


# -- the sweep (the batch engine) with a bias distribution -----------------------

SWEEP_CASES = (("plain", "no bias", (0.0, 0.0), (0.0, 0.0)),
               ("plain", "calibrated", (-0.005, 0.005), (0.0, 1e-4)),
               ("plain", "uncalibrated", (-0.05, 0.05), (0.0, 1e-4)),
               ("bias", "no bias", (0.0, 0.0), (0.0, 0.0)),
               ("bias", "calibrated", (-0.005, 0.005), (0.0, 1e-4)),
               ("bias", "uncalibrated", (-0.05, 0.05), (0.0, 1e-4)))


def sweep_shares(spec_path, runs: int | None = None, workers: int = 1,
                 cases=SWEEP_CASES) -> list[dict]:
    """Share of converged runs of a sweep spec (composite law, gyro) per
    observer variant and gyro-bias distribution (uniform bias, random walk);
    every other distribution as the spec draws it, the same runs for each case."""
    spec, base = load_sweep_spec(spec_path)
    out = []
    for variant, label, bias, walk in cases:
        s = spec.model_copy(update={
            "laws": ["composite"], "omega_sources": ["gyro"], "observers": [variant],
            "runs": runs or spec.runs,
            "noise": spec.noise.model_copy(update={"gyro_bias": list(bias),
                                                   "gyro_bias_walk": list(walk)})})
        jobs = sweep.jobs_for(s, base)
        results, _ = sweep.execute(jobs, workers=workers, progress=False)
        (row,) = sweep.summarise(s, jobs, results)
        ts = row["percentiles"].get("settling_time", {})
        out.append({"observer": variant, "bias": label, "gyro_bias": list(bias),
                    "gyro_bias_walk": list(walk), "runs": row["runs"],
                    "share_converged": row["share_converged"],
                    "share_tracking_settled": row["share_tracking_settled"],
                    "share_reentered": row["share_reentered"],
                    "share_bounded": row["share_bounded"], "share_diverged": row["share_diverged"],
                    "settling_time_p50": ts.get("p50")})
    return out


def report(spec, runs: int | None = None, workers: int = 1) -> int:
    """The sweep shares of every observer variant and gyro-bias case as
    key=value lines."""
    for r in sweep_shares(spec, runs, workers):
        key = f"{r['observer']}_{r['bias'].replace(' ', '_')}"
        reentered = r["share_reentered"]
        print(f"share_converged_{key}={r['share_converged']:.3f} "
              f"share_tracking_settled_{key}={r['share_tracking_settled']:.3f} "
              f"share_reentered_{key}={'-' if reentered is None else format(reentered, '.3f')} "
              f"settling_time_p50_{key}={r['settling_time_p50']:.3f} runs={r['runs']}")
    return 0

