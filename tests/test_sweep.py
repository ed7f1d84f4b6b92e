"""`wmrslip sweep`: determinism across worker counts and on a Dask cluster,
worst runs that replay, the spec's validation, the report files."""

import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from wmrslip.cli.main import main
from wmrslip.config.scenario import load_scenario
from wmrslip.config.sweep import load_sweep_spec
from wmrslip.harness import sweep
from wmrslip.harness.batch import run_of
from wmrslip.paths import SCENARIOS

SCEN = SCENARIOS

SPEC = f'''name = "small"
description = "test sweep"
scenarios = ["{SCEN / "paper_line.toml"}", "{SCEN / "paper_circle.toml"}"]
runs = 8
seed = 11
laws = ["composite", "derived"]
omega_sources = ["gyro"]
[initial]
dX = [-0.2, 0.2]
heading_guess_error = [-0.2, 0.2]
[slip]
by = "time"
switches = [0, 2]
at = [10.0, 90.0]
i = [0.0, 0.6]
[noise]
xy_std = [0.0, 0.002]
gyro_std = [0.0, 0.005]
gyro_bias = [-0.01, 0.01]
gyro_bias_walk = [0.0, 1e-4]
[run]
wheel_limit = [25.0, 35.0]
[report]
worst = 2
'''


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("sweep") / "spec.toml"
    p.write_text(SPEC)
    return p


def _json(capsys, *args) -> str:
    assert main(["sweep", *map(str, args), "--json", "--no-progress"]) == 0
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def serial(spec_file):
    spec, base = load_sweep_spec(spec_file)
    jobs = sweep.jobs_for(spec, base)
    return spec, jobs, sweep.execute(jobs, workers=1, progress=False)[0]


def test_same_json_for_one_and_two_workers(spec_file, capsys):
    one = _json(capsys, spec_file, "--workers", "1")
    two = _json(capsys, spec_file, "--workers", "2")
    assert one == two
    doc = json.loads(one)
    assert [(c["law"], c["omega_source"]) for c in doc["combinations"]] == [
        ("composite", "gyro"), ("derived", "gyro")]
    for c in doc["combinations"]:
        assert c["converged"] + c["bounded"] + c["diverged"] == c["runs"] == 8


def test_dask_cluster_gives_the_local_numbers(spec_file, capsys):
    from dask.distributed import LocalCluster

    local = _json(capsys, spec_file, "--workers", "1")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = _json(capsys, spec_file, "--scheduler", cluster.scheduler_address)
    assert remote == local


def test_runs_depend_on_seed_and_index_only(serial):
    spec, jobs, results = serial
    base = str(jobs[0].base_dir)
    a = sweep.draw_run(spec, 5, base, "composite", "gyro")
    assert a == sweep.draw_run(spec, 5, base, "composite", "gyro")
    assert a != sweep.draw_run(spec, 6, base, "composite", "gyro")
    other = spec.model_copy(update={"seed": 12})
    assert a != sweep.draw_run(other, 5, base, "composite", "gyro")
    # the same scenario i for every law (paired comparison)
    d = sweep.draw_run(spec, 5, base, "derived", "gyro")
    assert {k: v for k, v in asdict(a).items() if k != "params"} == {
        k: v for k, v in asdict(d).items() if k != "params"}


def test_observer_variants_compared_on_the_same_runs(tmp_path, capsys):
    """observers = [...]: one row per variant on the same draws; a worst run
    of the bias variant's row is a scenario file that runs that variant and
    replays its metrics. Under a 0.05 rad/s gyro bias the bias-estimating
    observer ends closer to the reference than the plain one (issue 11)."""
    spec_path = tmp_path / "obs.toml"
    spec_path.write_text(SPEC.replace('laws = ["composite", "derived"]', 'laws = ["composite"]\n'
                                      'observers = ["plain", "bias"]')
                         .replace("gyro_bias = [-0.01, 0.01]", "gyro_bias = 0.05")
                         .replace("runs = 8", "runs = 4"))
    out = tmp_path / "out"
    assert main(["sweep", str(spec_path), "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    doc = json.loads((out / "sweep.json").read_text())
    assert [c["observer"] for c in doc["combinations"]] == ["plain", "bias"]
    plain, bias = doc["combinations"]
    assert bias["percentiles"]["rms_over_run"]["p50"] < plain["percentiles"]["rms_over_run"]["p50"]
    spec, base = load_sweep_spec(spec_path)
    rec = bias["worst"][0]
    sc = load_scenario(out / rec["file"])
    assert sc.gains.variant == "bias" and "_bias_run" in rec["file"]
    assert run_of(sc) == sweep.draw_run(spec, rec["index"], str(base), "composite", "gyro",
                                        (("variant", "bias"),))
    assert main(["simulate", str(out / rec["file"]), "--json", "--no-compare"]) == 0
    assert json.dumps(json.loads(capsys.readouterr().out)["metrics"]) == json.dumps(
        rec["metrics"])


def test_mixed_observer_variants_need_observers(tmp_path, capsys):
    """A summary row is one variant: base scenarios of two variants must name
    the variants to compare."""
    (tmp_path / "bias_line.toml").write_text(
        (SCEN / "paper_line.toml").read_text().replace(
            'file = "gains_paper.toml"',
            f'file = "{SCEN / "gains_paper.toml"}"\noverrides = {{ variant = "bias" }}'))
    spec_path = tmp_path / "mixed.toml"
    spec_path.write_text(SPEC.replace(f'"{SCEN / "paper_line.toml"}"', '"bias_line.toml"'))
    assert main(["sweep", str(spec_path), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "observers" in err[0] and "bias, plain" in err[0], err


def test_worst_runs_replay_their_metrics(spec_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", str(spec_file), "--workers", "2", "--out", str(out),
                 "--no-progress"]) == 0
    capsys.readouterr()
    doc = json.loads((out / "sweep.json").read_text())
    spec, base = load_sweep_spec(spec_file)
    checked = 0
    for combo in doc["combinations"]:
        assert len(combo["worst"]) == 2
        for rec in combo["worst"]:
            path = out / rec["file"]
            # the file describes the very run of the sweep ...
            run = sweep.draw_run(spec, rec["index"], str(base), combo["law"],
                                 combo["omega_source"])
            assert run_of(load_scenario(path)) == run
            # ... and `simulate` on it prints the metrics written (write_worst's
            # replay, checked there against the sweep's own run on a worker),
            # every digit, and the record's summary of the sweep's own run
            assert main(["simulate", str(path), "--json", "--no-compare"]) == 0
            sim = json.loads(capsys.readouterr().out)
            m = sim["metrics"]
            assert json.dumps(m) == json.dumps(rec["metrics"])
            assert (m["rms_over_run"], m["settling_time"], m["error_norm_final"],
                    m["wheel"]["peak"]) == (rec["rms_over_run"], rec["settling_time"],
                                            rec["error_norm_final"], rec["wheel_peak"])
            assert sim["run"]["completed"] == (rec["class"] != "diverged")
            checked += 1
    assert checked == 4
    for f in ("summary.md", "sweep_hist.png", "sweep_ecdf.png"):
        assert (out / f).stat().st_size > 1000, f
    assert (out / "sweep_hist.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "summary.md").read_text()
    assert "| composite | gyro |" in md and "worst/" in md


def test_a_worst_run_that_does_not_replay_fails_the_sweep(spec_file, tmp_path, monkeypatch):
    """write_worst compares each replay with the sweep's own run: one figure
    off (here the final error) and the sweep stops, naming the run."""
    real = sweep.run_c

    def off_by_one_ulp(sc, *a, **k):
        res = real(sc, *a, **k)
        res.metrics["error_norm_final"] = math.nextafter(res.metrics["error_norm_final"], 1.0)
        return res

    monkeypatch.setattr(sweep, "run_c", off_by_one_ulp)
    spec, base = load_sweep_spec(spec_file)
    jobs = sweep.jobs_for(spec, base)
    results, _ = sweep.execute(jobs, progress=False)
    summary = sweep.summarise(spec, jobs, results)
    with pytest.raises(RuntimeError, match=r"worst run \d+ of sweep .* does not replay"):
        sweep.write_worst(spec, base, summary, tmp_path)


def test_noise_not_given_is_the_base_scenarios(tmp_path):
    """[noise] keys the spec leaves out keep the base scenario's values (as
    slip by = "scenario"); the keys it gives are drawn."""
    text = (SCEN / "paper_line.toml").read_text().replace(
        'file = "gains_paper.toml"', f'file = "{SCEN / "gains_paper.toml"}"')
    (tmp_path / "noisy.toml").write_text(
        text + "\n[noise]\nxy_std = 0.01\ngyro_std = 0.004\ngyro_bias = 0.002\n"
        "gyro_bias_walk = 1e-5\nseed = 3\n")
    (tmp_path / "spec.toml").write_text('name = "n"\nscenarios = ["noisy.toml"]\nruns = 2\n'
                                        '[slip]\nby = "scenario"\n[noise]\ngyro_std = 0.0\n')
    spec, base = load_sweep_spec(tmp_path / "spec.toml")
    run = sweep.draw_run(spec, 1, str(base), "composite", "gyro")
    assert (run.xy_std, run.gyro_std, run.gyro_bias, run.gyro_bias_walk) == (
        0.01, 0.0, 0.002, 1e-5)


def test_worst_runs_are_the_worst(serial):
    spec, jobs, results = serial
    summary = sweep.summarise(spec, jobs, results)
    rank = {"diverged": 0, "bounded": 1, "converged": 2}
    for combo in summary:
        worst = combo["worst"]
        rest = [r for r in combo["_records"] if r["index"] not in {w["index"] for w in worst}]
        for w in worst:
            for r in rest:
                assert (rank[w["class"]], -w["rms_over_run"]) <= (rank[r["class"]],
                                                                   -r["rms_over_run"])


def test_converged_asks_the_estimates_too(serial):
    """A run counts as converged only if its tracking settled and its slip
    estimates re-entered after every switch (and in the first segment);
    the shares and pooled re-entry figures follow from the records."""
    spec, jobs, results = serial
    for combo in sweep.summarise(spec, jobs, results):
        recs = combo["_records"]
        for r in recs:
            if r["class"] == "converged":
                assert r["tracking_settled"] and r["reentry_never"] == 0
                assert r["initial_reentered"]
            assert len(r["reentry_delays"]) == r["switches"] - r["reentry_never"]
        assert combo["share_converged"] <= combo["share_tracking_settled"]
        assert combo["converged"] == sum(r["tracking_settled"] and r["reentry_never"] == 0
                                         and r["initial_reentered"] for r in recs)
        sw, never = combo["switches"], combo["reentry_never"]
        assert sw == sum(r["switches"] for r in recs) and sw > 0
        assert combo["share_reentered"] == (sw - never) / sw
        assert combo["percentiles"]["reentry"]["count"] == sw


def test_a_sweep_without_variation_repeats_the_scenario(tmp_path, capsys):
    spec = tmp_path / "fixed.toml"
    spec.write_text(f'name = "fixed"\nscenarios = ["{SCEN / "paper_line.toml"}"]\nruns = 3\n'
                    'laws = ["composite"]\nomega_sources = ["gyro"]\n[slip]\nby = "scenario"\n')
    doc = json.loads(_json(capsys, spec, "--workers", "1"))
    (combo,) = doc["combinations"]
    assert main(["simulate", str(SCEN / "paper_line.toml"), "--law", "composite",
                 "--omega-source", "gyro", "--json", "--no-compare"]) == 0
    m = json.loads(capsys.readouterr().out)["metrics"]
    p = combo["percentiles"]
    assert p["rms_over_run"]["p50"] == p["rms_over_run"]["max"] == m["rms_over_run"]
    assert p["settling_time"]["max"] == m["settling_time"]


@pytest.mark.parametrize("edit,key", [
    (("runs = 8", "runs = 0"), "runs"),
    (("seed = 11", "seed = -1"), "seed"),
    (("i = [0.0, 0.6]", "i = [0.0, 1.0]"), "[slip].i"),
    (("dX = [-0.2, 0.2]", "dX = [0.2, -0.2]"), "[initial].dX"),
    (("dX = [-0.2, 0.2]", "dX = \"wide\""), "[initial].dX"),
    (('laws = ["composite", "derived"]', 'laws = ["magic"]'), "[laws][0]"),
    (("worst = 2", "worst = 2\nworse = 3"), "[report]: unknown key 'worse'"),
    (("switches = [0, 2]", "switches = [0, 1000]"), "[slip].switches"),
    (("xy_std = [0.0, 0.002]", "xy_std = [-1.0, 0.002]"), "[noise].xy_std"),
    (("wheel_limit = [25.0, 35.0]", "wheel_limit = inf"), "[run].wheel_limit"),
    # the name becomes part of the worst-run file names: no path in it
    (('name = "small"', 'name = "../../x"'), "name"),
    # ranges beyond a scenario's bounds: the worst-run files would not load
    (("wheel_limit = [25.0, 35.0]", "wheel_limit = 5e4"), "[run].wheel_limit"),
    (("xy_std = [0.0, 0.002]", "xy_std = [0.0, 2e3]"), "[noise].xy_std"),
    (("gyro_bias = [-0.01, 0.01]", "gyro_bias = [-2e3, 0.0]"), "[noise].gyro_bias"),
    (("i = [0.0, 0.6]", "i = [0.0, 0.995]"), "[slip].i"),  # a_k = 200 > SLIP_MAX
    (("dX = [-0.2, 0.2]", "dX = [-0.2, 150.0]"), "[initial].dX"),  # outside the envelope
    (("heading_guess_error = [-0.2, 0.2]", "heading_guess_error = [-2e3, 0.2]"),
     "[initial].heading_guess_error"),
    (('description = "test sweep"', f'description = "{"x" * 2001}"'), "description"),
    (('laws = ["composite", "derived"]', "laws = [" + ", ".join(['"fixed"'] * 9) + "]"), "laws"),
])
def test_invalid_spec_is_one_line_naming_the_key(tmp_path, capsys, monkeypatch, edit, key):
    bad = tmp_path / "bad.toml"
    assert edit[0] in SPEC
    bad.write_text(SPEC.replace(*edit))
    ran = []
    monkeypatch.setattr(sweep, "run_job", lambda job: ran.append(job))
    assert main(["sweep", str(bad), "--no-progress", "--out", str(tmp_path / "out")]) == 2
    assert not ran and not (tmp_path / "out").exists()  # refused before any run
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"bad.toml: {key}" in err, err


def test_json_is_strict(spec_file, tmp_path, capsys, monkeypatch):
    """A non-finite number (a metric of a run that blew up) is null plus a
    `_nonfinite` note, never the non-JSON `Infinity`, on stdout and in sweep.json."""
    real = sweep.summarise

    def summarise(*a):
        out = real(*a)
        out[0]["worst"][0]["rms_over_run"] = math.inf
        return out

    monkeypatch.setattr(sweep, "summarise", summarise)

    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))

    out = tmp_path / "out"
    assert main(["sweep", str(spec_file), "--workers", "1", "--json", "--no-progress",
                 "--out", str(out), "--runs", "2"]) == 0
    for doc in (strict(capsys.readouterr().out), strict((out / "sweep.json").read_text())):
        w = doc["combinations"][0]["worst"][0]
        assert w["rms_over_run"] is None and w["rms_over_run_nonfinite"] == "inf"


def test_worst_runs_at_the_bounds_replay(tmp_path, capsys):
    """Ranges up to what a scenario admits: every worst-run file loads."""
    spec = tmp_path / "edge.toml"
    spec.write_text(f'name = "edge"\nscenarios = ["{SCEN / "paper_line.toml"}"]\nruns = 3\n'
                    '[initial]\ndX = [-0.2, 98.0]\n[slip]\nswitches = 2\nat = [0.0, 5.0]\n'
                    'i = [0.0, 0.98]\n[noise]\nxy_std = [999.0, 1000.0]\n'
                    '[run]\nwheel_limit = [9999.0, 1e4]\n[report]\nworst = 3\n')
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--workers", "1", "--out", str(out), "--no-progress"]) == 0
    files = sorted((out / "worst").glob("*.toml"))
    assert len(files) == 3
    for f in files:
        assert main(["simulate", str(f), "--json", "--no-compare"]) == 0, capsys.readouterr()
    capsys.readouterr()


@pytest.mark.parametrize("args,key", [(["--runs", "0"], "--runs"),
                                      (["--workers", "0"], "--workers")])
def test_invalid_arguments_exit_2(spec_file, capsys, args, key):
    assert main(["sweep", str(spec_file), *args, "--no-progress"]) == 2
    assert key in capsys.readouterr().err


def test_unwritable_out_is_refused_before_work(spec_file, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("")
    assert main(["sweep", str(spec_file), "--out", str(f), "--no-progress"]) == 2
    assert "--out" in capsys.readouterr().err


def test_shipped_paper_sweep_loads():
    spec, base = load_sweep_spec(SCEN / "sweep_paper.toml")
    assert spec.runs >= 1000 and spec.slip.i[1] == 0.6 and spec.run.wheel_limit == (30.0, 30.0)
    for f in spec.scenarios:
        load_scenario(base / f)


@pytest.mark.parametrize("log", [False, True])
@pytest.mark.parametrize("x", [[30.0, 30.000000000000004], [30.0] * 3, [1e-3, 2e-3, 5.0]])
def test_histogram_bins_hold_every_run(x, log):
    """Peak wheel speeds all at the limit differ in the last bit: numpy
    cannot cut that range into 40 bins (the sweep of the tuned design
    crashed on it); the bins used hold every value."""
    from wmrslip.harness.plots import _hist_bins

    x = np.array(x)
    counts, edges = np.histogram(x, bins=_hist_bins(x, log))
    assert counts.sum() == len(x) and np.all(np.diff(edges) > 0)


def test_sweep_figures_with_every_peak_at_the_limit(tmp_path):
    from wmrslip.harness import plots

    recs = [{"settling_time": 1.0 + i, "rms_over_run": 0.1 * (i + 1), "reentry_max": None,
             "wheel_peak": 30.0 + (4e-15 if i % 2 else 0.0), "error_norm_final": 1e-4}
            for i in range(6)]
    combo = {"law": "composite", "omega_source": "gyro", "observer": "bias", "_records": recs}
    paths = plots.sweep_figures([combo], tmp_path, "t")
    assert [p.name for p in paths] == ["sweep_hist.png", "sweep_ecdf.png"]
    assert all(p.stat().st_size > 0 for p in paths)


def test_key_figures_of_a_sensor_sweep():
    """`wmrslip sweep --label`'s figures: a switch never re-entered makes a
    re-entry percentile infinite, not missing or zero; the steady figures are
    the pooled ones, not the per-run percentiles."""
    from wmrslip.cli.sweep import key_figures

    combo = {"share_reentered": 0.25, "share_diverged": 0.0, "outlier_bound_hits": 3,
             "share_tracking_settled": 0.75,
             "percentiles": {"reentry": {"p50": 1.5, "p95": None},
                             "rms_position_after_settling": {"p95": 0.012},
                             "outage_position_max": {"p95": 0.07},
                             "steady_slip_rms": {"p50": 0.002, "p95": 0.006},
                             "steady_wheel_std": {"p50": 0.2, "p95": None}},
             "steady": {"slip_rms": 0.004, "wheel_std": 0.3}}
    k = key_figures(combo, 12.0)
    assert k["reentry_p50_s"] == 1.5 and k["reentry_p95_s"] == float("inf")
    assert k["share_reentered"] == 0.25 and k["rms_position_p95_m"] == 0.012
    assert k["steady_slip_rms"] == 0.004 and k["wheel_std_rad_s"] == 0.3
    assert k["steady_slip_rms_p50"] == 0.002 and k["steady_slip_rms_p95"] == 0.006
    assert k["wheel_std_p50_rad_s"] == 0.2 and k["share_tracking_settled"] == 0.75
    assert k["outage_position_p95_m"] == 0.07 and k["outlier_bound_hits"] == 3
    # no outage after t_s in any run: not a figure (nan), not an unbounded one (inf)
    combo["percentiles"]["outage_position_max"]["p95"] = None
    assert math.isnan(key_figures(combo, 12.0)["outage_position_p95_m"])
