"""One Markdown report with its figures (`wmrslip report`).

Sections: the verifier's results with the paper's errata; the three
scenarios' metrics next to the paper's Table 1/Table 2; the comparison
tables (laws x observer omega source); the composite law against the
derived law on a curved reference; the gyro bias's offsets per law
and observer variant and the goal runs; the crosscheck; figures.
Where this toolkit's numbers differ from the paper's, both are shown."""

import json
import time
from pathlib import Path

import numpy as np

from wmrslip import paths
from wmrslip.config.base import ConfigError, check_output, read_text
from wmrslip.config.gains import load_gains
from wmrslip.config.scenario import load_scenario
from wmrslip.harness import bias, metrics, sweep
from wmrslip.harness.crosscheck import crosscheck
from wmrslip.harness.crosscheck import markdown as crosscheck_markdown
from wmrslip.harness.pil_replay import report_section as pil_report_section
from wmrslip.harness.plots import compare_figure, run_figure
from wmrslip.harness.simulate import comparison, comparison_markdown, timed_run
from wmrslip.harness.sweep_run import markdown as sweep_markdown
from wmrslip.harness.tables import fmt
from wmrslip.verification import run_verification

SCEN = paths.SCENARIOS
# Section VI: Table 1 (simulation) and Table 2 (experiment, this paper's method).
PAPER_TABLE = {"paper_line": (0.030, 2.234), "paper_circle": (0.030, 4.132),
               "paper_s_curve": (0.030, 0.613)}
CURVED = "circle_constant_slip"


# The summary table's designs: (label, scenario suffix, run changes).
DESIGNS = (("paper's design as printed ((20), observer fed the commanded omega)", "",
            {"law": "paper_printed", "omega_source": "commanded"}),
           ("derived law (paper's gains, as configured)", "", {"law": "derived"}),
           ("composite law, paper's gains (gyro, 30 rad/s)", "",
            {"law": "composite", "omega_source": "gyro", "wheel_limit": 30.0}),
           ("composite law, tuned gains (gyro-fed bias observer, 30 rad/s)", "_tuned", {}))
# Sweeps the report shows if `make sweep` / `make sweep-tuned` / `make
# sweep-gnss` wrote them: every law and omega source with the paper's gains,
# the tuned design, then the GNSS design beside the EKF-fed law (one row each).
SWEEPS = ("sweep_paper", "sweep_paper_tuned", "sweep_gnss", "sweep_fine")


def summary_section() -> list[str]:
    """One table: each design on each paper scenario, beside Table 1 / 2."""
    head = "| design | " + " | ".join(f"{n} t_s (s) [paper {PAPER_TABLE[n][1]:g}]"
                                     for n in PAPER_TABLE) + " |"
    lines = ["## Summary", "",
             "Settling time t_s of ||e|| (the first time after which ||e|| stays below "
             "max(3 % of ||e||(0), 1e-3) until the first slip switch; the S-curve reaches its "
             "first sand patch after 1.8-2 s, which ends its window) and the run's verdict, "
             "beside the paper's Table 1 (line, circle) and Table 2 (S-curve). What the S-curve "
             "column compares: the paper gives neither the S-curve's equation nor its initial "
             "pose, nor defines its 'convergence time'; ours starts 0.50 in ||e|| from the "
             "reference (position (-0.5, -0.3) m against (0, 0), heading 0 against -0.64 rad, "
             "the observer's guess the reference heading), and t_s is the time it enters and "
             "stays in 3 % of that before the first patch. The tuning study's trade-off for it "
             "is in 'Tuning' below.", "",
             head,
             "|---|" + "---|" * len(PAPER_TABLE)]
    for label, suffix, changes in DESIGNS:
        cells = []
        for name in PAPER_TABLE:
            path = SCEN / f"{name}{suffix}.toml"
            if not path.is_file():
                cells.append("-")
                continue
            sc = load_scenario(path)
            res = timed_run(sc.with_run(**changes) if changes else sc, trace=False)
            m = res.metrics
            cells.append(f"{fmt(m.get('settling_time'))} ({metrics.verdict(res, m)})")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines + [""]


def estimator_comparison(combos: list[dict]) -> list[str]:
    """Which estimator wins each headline figure of a sweep that runs both
    on the same draws (the first observer-fed and EKF-fed rows); [] if it
    runs one."""
    rows = sweep.first_by_estimator(combos)
    if set(rows) != {"observer", "ekf"}:
        return []
    o, e = rows["observer"], rows["ekf"]
    figures = (("switches re-entered", lambda c: c["share_reentered"], max),
               ("steady slip RMS", lambda c: c["steady"]["slip_rms"], min),
               ("steady wheel-speed std", lambda c: c["steady"]["wheel_std"], min),
               ("position RMS after settling p95",
                lambda c: c["percentiles"]["rms_position_after_settling"]["p95"], min),
               ("tracking settled", lambda c: c["share_tracking_settled"], max),
               ("diverged", lambda c: c["share_diverged"], min))
    wins = {"observer": [], "EKF": [], "tied or not measured": []}
    for name, get, best in figures:
        a, b = get(o), get(e)
        side = ("tied or not measured" if a is None or b is None or a == b else
                "observer" if best(a, b) == a else "EKF")
        wins[side].append(name)
    said = "; ".join(f"{k}: {', '.join(v)}" for k, v in wins.items() if v)
    return [f"Observer against EKF on the same draws, the better of each figure: {said}. "
            "Why: the EKF's switch detector follows a slip switch within a second, where "
            "the observer's fixed-gain adaptation, slowed to keep fix noise out of the "
            "wheel speeds, is slow to re-enter; the EKF-fed loop has no proof (docs: "
            "Limits, \"The law fed by the EKF\").", ""]


def sweep_section(out: Path) -> list[str]:
    """The robustness sweeps (`make sweep`, `make sweep-tuned`, `make
    sweep-gnss`, `make sweep-fine`), where written."""


    lines = []
    for name in SWEEPS:
        doc_path = Path(out).parent / name / "sweep.json"
        if not doc_path.is_file():
            lines += [f"## Sweep {name}", "", f"Not run (`make` writes {doc_path}).", ""]
            continue
        doc = json.loads(doc_path.read_text())
        md = sweep_markdown(doc).replace("# Sweep", "## Sweep", 1)
        figs = [f"![{name} {k}](../{name}/sweep_{k}.png)" for k in ("hist", "ecdf")]
        lines += [md.split("\n## Worst")[0], ""]
        lines += estimator_comparison(doc["combinations"])
        lines += [*figs, ""]
    pareto = Path(out).parent / "tune" / "gains_tuned" / "pareto.png"
    if pareto.is_file():  # `make tune` wrote the study of the tuned gains
        lines += ["## Tuning (`make tune`)", "", "Trials of scenarios/tune_paper.toml and its "
                  "Pareto front, a panel per pair of objectives, the trials that break a "
                  "constraint marked; the gains written are the front's best in the "
                  "objectives' order.", "",
                  "![pareto](../tune/gains_tuned/pareto.png)", ""]
    return lines


def verification_section() -> list[str]:
    res = run_verification(load_gains(), "gains_paper.toml")
    lines = ["## Verification (`wmrslip verify`)", "",
             f"Overall: **{'OK' if res['ok'] else 'DESIGN FAILS'}** (design claims must hold; "
             "paper claims that fail are errata).", "",
             "| id | paper eq. | origin | holds | statement |", "|---|---|---|---|---|"]
    for c in res["claims"]:
        mark = "yes" if c["holds"] else ("**erratum**" if c["origin"] == "paper" else "**FAILS**")
        lines.append(f"| {c['id']} | {c['paper_eq'] or '-'} | {c['origin']} | {mark} | "
                     f"{c['statement']} |")
    errata = [c for c in res["claims"] if c["origin"] == "paper" and not c["holds"]]
    lines += ["", f"Errata found: {', '.join(c['paper_eq'] for c in errata) or 'none'}.", ""]
    return lines


def scenario_section(out: Path) -> tuple[list[str], dict]:
    lines = ["## The paper's scenarios", "",
             "Metrics of the scenario as configured (derived adaptive law, observer fed the "
             "commanded omega, C step in the loop). RMS ||e|| here is the root mean square of "
             "the paper's ||e|| over the run; t_s is the first time after which ||e|| stays "
             "below max(3 % of ||e||(0), 1e-3) until the first slip switch. The paper "
             "does not say what its single 'RMS value' 0.030 is (it equals its 3 % band).", "",
             "| scenario | result | paper RMS | RMS ‖e‖ over run | RMS last 10 % | final ‖e‖ "
             "| paper t_s (s) | t_s (s) | peak wheel (rad/s) | time at limit (s) | heading err. "
             "final (rad) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    tables, runs = [], {}
    for name, (p_rms, p_ts) in PAPER_TABLE.items():
        sc = load_scenario(SCEN / f"{name}.toml")
        res = timed_run(sc)
        m = res.metrics
        runs[name] = res
        fig = run_figure(res, out / f"{name}.png", f"{name}: {sc.gains.law} law")
        lines.append(f"| {name} | {metrics.verdict(res, m)} | {p_rms:.3f} | "
                     f"{fmt(m.get('rms_over_run'))} | {fmt(m.get('rms_last_10pct'))} | "
                     f"{fmt(m.get('error_norm_final'))} | {p_ts:.3f} | "
                     f"{fmt(m.get('settling_time'))} | {fmt(m['wheel']['peak'])} | "
                     f"{fmt(m['wheel']['time_at_limit'])} | "
                     f"{fmt(m['heading_error']['final'])} |")
        sw = [f"t = {s['time']:g} s: peak ||e|| {s['peak_error_norm']:.3g}, estimates within "
              f"2 % after {fmt(s['estimate_reentry_delay'])} s" for s in m["switches"][1:9]]
        tables += [f"### {name}", "", sc.description, "", f"![{name}]({fig.name})", ""]
        if sw:
            tables += ["Slip switches: " + "; ".join(sw) + ("; ..." if len(m["switches"]) > 9
                                                            else "") + ".", ""]
        tables += ["Comparison (each row a full run; '-' = not reached):", "",
                   comparison_markdown(comparison(sc)), ""]
    return lines + [""] + tables, runs


def curved_section(out: Path) -> list[str]:
    sc = load_scenario(SCEN / f"{CURVED}.toml")
    # The derived law with the gyro-fed observer isolates the LaSalle offset
    # (e1, e3 -> 0, e2 and the estimates stay wrong); fed the commanded omega,
    # the observer is also wrong whenever the estimates are (slip mismatch).
    runs = {"derived, observer omega commanded": timed_run(sc.with_run(law="derived")),
            "derived, observer omega gyro": timed_run(sc.with_run(law="derived",
                                                                  omega_source="gyro")),
            "composite, omega commanded": timed_run(sc.with_run(law="composite"))}
    fig = compare_figure(runs, out / f"{CURVED}_compare.png",
                         "circle, constant slip a_L = 1.3, a_R = 1.1")
    figs = [run_figure(r, out / f"{CURVED}_{i}.png", f"{CURVED}: {lab}")
            for i, (lab, r) in enumerate(runs.items())]
    lines = ["## Curved reference: the paper's design keeps an offset, the composite law "
             "removes it", "", sc.description + f" (gamma = {sc.gains.gamma:g}).", "",
             "| law | mean |e2| over the last half (m) | final e2 (m) | final ahat_L - a_L "
             "| final ahat_R - a_R | e2 and estimate errors below 1e-3 from |",
             "|---|---|---|---|---|---|"]
    for lab, r in runs.items():
        _, e2, _ = metrics.tracking_errors(r.col("x_ref"), r.col("y_ref"), r.col("theta_ref"),
                                           r.col("X"), r.col("Y"), r.col("theta"))
        est = np.maximum(np.abs(r.col("a_hat_L") - r.col("a_L")),
                         np.abs(r.col("a_hat_R") - r.col("a_R")))
        bad = np.nonzero(~((np.abs(e2) < 1e-3) & (est < 1e-3)))[0]
        since = (r.t[bad[-1] + 1] if len(bad) and bad[-1] + 1 < len(r.t)
                 else (0.0 if not len(bad) else None))
        half = r.t >= r.t[-1] / 2
        lines.append(f"| {lab} | {np.mean(np.abs(e2[half])):.3g} | {e2[-1]:.3g} | "
                     f"{r.col('a_hat_L')[-1] - r.col('a_L')[-1]:.3g} | "
                     f"{r.col('a_hat_R')[-1] - r.col('a_R')[-1]:.3g} | "
                     f"{'never' if since is None else f't = {since:.2f} s'} |")
    lines += ["", f"![comparison]({fig.name})", ""] + [f"![{f.stem}]({f.name})" for f in figs]
    return lines + [""]


def write_report(out: Path, crosscheck_file: Path | None = None, pil_file: Path | None = None,
                 crosscheck_duration: float | None = None) -> Path:
    """Write `out`/report.md and its figures. The saved crosscheck results
    (`wmrslip crosscheck --save`) are read and checked before any work;
    without them the crosscheck runs here."""
    check_output(out, "--out", directory=True)
    cc = None
    if crosscheck_file is not None:
        try:
            cc = json.loads(read_text(crosscheck_file, 64 << 20))
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{crosscheck_file}: cannot read crosscheck results: {exc}") from None
        if not isinstance(cc, dict) or not isinstance(cc.get("ok"), bool):
            raise ConfigError(f"{crosscheck_file}: not the JSON `wmrslip crosscheck --save` "
                              "writes (no boolean 'ok')")
    pil_section = pil_report_section(pil_file)  # a malformed PIL file fails here, before work
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    parts = ["# wmrslip report", "",
             "Generated by `wmrslip report`. The references follow the paper's STATED "
             "velocities (v_r, omega_r) and initial reference poses; its printed trajectory "
             "equations disagree with them (x = 2 cos t has v_r = 2 m/s; X = Y = t has "
             "v_r = sqrt 2 m/s).", ""]
    parts += summary_section()
    parts += sweep_section(out)
    parts += verification_section()
    scen, _ = scenario_section(out)
    parts += scen
    parts += curved_section(out)
    parts += bias.report_section(
        [load_scenario(SCEN / f"{n}.toml") for n in bias.PAPER_SCENARIOS],
        [load_scenario(p) for n in bias.PAPER_SCENARIOS
         if (p := SCEN / f"{n}_tuned.toml").is_file()])
    if cc is None:
        cc = crosscheck(duration=crosscheck_duration)
    parts += ["## Cross-check (`wmrslip crosscheck`)", "",
              f"Overall: **{'PASS' if cc['ok'] else 'FAIL'}**.", "", crosscheck_markdown(cc), ""]
    parts += pil_section
    parts += [f"_Report built in {time.perf_counter() - t0:.1f} s._", ""]
    path = out / "report.md"
    path.write_text("\n".join(parts))
    return path
