"""One closed-loop run with the C step in the loop: its metrics, figures,
trace, and the comparison table of laws x omega sources (a diverging
combination is a row saying so, not an exception)."""

import csv
import time
from dataclasses import dataclass
from pathlib import Path

from wmrslip.config.scenario import load_scenario
from wmrslip.harness import metrics
from wmrslip.harness.plots import run_figure
from wmrslip.harness.sim import STOP_REASONS, SimResult, run_c
from wmrslip.harness.tables import fmt, markdown_table
from wmrslip.program.step import OMEGA_SOURCES

# Comparison rows: (label, law); each with both omega sources.
COMPARISON_LAWS = (("derived adaptive law", "derived"),
                   ("paper's (20) as printed", "paper_printed"),
                   ("non-adaptive (10), estimates fixed", "fixed"),
                   ("composite (gyro-aided prediction errors)", "composite"))


@dataclass
class Simulation:
    """What `simulate` returns: `doc` is the JSON document `wmrslip simulate
    --json` prints (metrics, verdict, comparison rows, figure paths);
    `result` the run itself (trace columns, status per sample)."""
    doc: dict
    result: SimResult

def run_summary(res) -> dict:
    sc = res.scenario
    return {"completed": res.completed, "stop_reason": STOP_REASONS[res.stop_reason],
            "stop_time": None if res.completed else res.stop_index * sc.gains.Ts,
            "last_status": res.last_status, "wall_time_s": res.wall_time}


def timed_run(sc, real="double", trace=True):
    """One run through the batch engine; its metrics were computed in C."""
    t0 = time.perf_counter()
    res = run_c(sc, real, trace=trace)
    res.wall_time = time.perf_counter() - t0
    return res


def comparison(sc, real="double") -> list[dict]:
    """Each law with each omega source (plain observer), each law with the
    gyro-fed bias-estimating observer, and the law fed by the EKF (the
    scenario's [ekf]; its commands are every law's: the composite build)."""
    rows = []
    cases = [(label, law, src, "plain", "observer") for label, law in COMPARISON_LAWS
             for src in OMEGA_SOURCES]
    cases += [(label, law, "gyro", "bias", "observer") for label, law in COMPARISON_LAWS]
    cases += [("(10), (15) fed by the EKF", "composite", "gyro", "bias", "ekf")]
    for label, law, src, variant, est in cases:
        res = timed_run(sc.with_run(law=law, omega_source=src, estimator=est)
                        .with_gains(variant=variant), real, trace=False)
        m = res.metrics
        fe = m.get("final_errors", {})
        fa = m.get("final_estimate_errors", {})
        rows.append({"label": label, "law": law, "omega_source": src,
                     "observer": variant if est == "observer" else "EKF", "estimator": est,
                     "verdict": metrics.verdict(res, m), "completed": res.completed,
                     "rms_over_run": m.get("rms_over_run"),
                     "settling_time": m.get("settling_time"),
                     "error_norm_final": m.get("error_norm_final"),
                     "final_e2": fe.get("e2"), "final_estimate_error_L": fa.get("a_L"),
                     "final_estimate_error_R": fa.get("a_R")})
    return rows


def comparison_markdown(rows) -> str:
    header = ["law", "observer omega", "observer", "result", "RMS ‖e‖", "t_s (s)", "final ‖e‖",
              "final e2 (m)", "final ahat_L - a_L", "final ahat_R - a_R"]
    return "\n".join(markdown_table(header, [
        [r["label"], r["omega_source"], r["observer"], r["verdict"]]
        + [fmt(r[k]) for k in ("rms_over_run", "settling_time", "error_norm_final", "final_e2",
                                "final_estimate_error_L", "final_estimate_error_R")]
        for r in rows]))


TRACE_CSV_COLUMNS = ("t", "X", "Y", "theta", "x_ref", "y_ref", "theta_ref", "cos_theta_hat",
                     "sin_theta_hat", "a_hat_L", "a_hat_R", "a_L", "a_R", "omega_L", "omega_R",
                     "e1", "e2", "e3", "e1_hat", "e2_hat", "sin_e3_hat", "status")


def write_trace(res, path: Path) -> None:
    """The time series with a header row; e1..e3 are (8) with the true pose."""
    e = metrics.tracking_errors(res.col("x_ref"), res.col("y_ref"), res.col("theta_ref"),
                                res.col("X"), res.col("Y"), res.col("theta"))
    cols = {"t": res.t, "e1": e[0], "e2": e[1], "e3": e[2]}
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRACE_CSV_COLUMNS)
        data = [cols[c] if c in cols else res.col(c) for c in TRACE_CSV_COLUMNS]
        for row in zip(*data, strict=True):
            w.writerow([f"{x:.10g}" for x in row])


def simulate(scenario, law=None, omega_source=None, real="double", out=None, compare=True,
             allow_unstable_ts=False, observer=None, estimator=None) -> Simulation:
    """Run a scenario (a file path or a loaded `Scenario`), optionally with
    its law, omega source, observer variant or estimator overridden;
    figures into `out`."""
    sc = (load_scenario(scenario, allow_unstable_ts) if isinstance(scenario, (str, Path))
          else scenario)
    changes = {k: v for k, v in (("law", law), ("omega_source", omega_source),
                                 ("estimator", estimator)) if v}
    if changes:
        sc = sc.with_run(**changes)
    if observer:
        sc = sc.with_gains(variant=observer)
    res = timed_run(sc, real)
    m = res.metrics
    doc = {"scenario": sc.name, "source": sc.source, "law": sc.gains.law,
           "omega_source": sc.gains.omega_source, "observer": sc.gains.variant,
           "estimator": sc.run["estimator"], "real": real,
           "Ts": sc.gains.Ts,
           "duration": sc.run["duration"], "wheel_limit": sc.gains.wheel_limit,
           "heading_guess": sc.heading_guess, "run": run_summary(res),
           "verdict": metrics.verdict(res, m), "metrics": m,
           "comparison": comparison(sc, real) if compare else [], "plots": []}
    if out is not None:
        p = run_figure(res, Path(out) / f"{sc.name}.png",
                       f"{sc.name}: law {sc.gains.law}, observer omega {sc.gains.omega_source}")
        doc["plots"].append(str(p))
    return Simulation(doc, res)


