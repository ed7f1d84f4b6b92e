"""`wmrslip tune` on Optuna (harness/tune.py): spec validation, pruned candidates,
SQLite storage with resume after an interrupt, two processes on one study,
determinism for a seed, the regenerated C of `--generate`."""

import contextlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace

import optuna
import pytest

from wmrslip.cli.main import main
from wmrslip.config.gains import ConfigError
from wmrslip.harness import sweep
from wmrslip.harness import tune as tuning
from wmrslip.paths import SCENARIOS

SCEN = SCENARIOS

SWEEP = f'''name = "nominal"
scenarios = ["{SCEN / "paper_line.toml"}", "{SCEN / "paper_circle.toml"}"]
runs = 2
[slip]
by = "scenario"
[run]
wheel_limit = 30.0
'''

SPEC = f'''name = "t1"
gains = "{SCEN / "gains_paper.toml"}"
wheel_limit = 30.0
trials = 4
seed = 1
[sweeps]
nominal = "sw.toml"
[parameters]
k1 = [0.5, 20.0]
gamma = [0.05, 0.4]
[[objectives]]
sweep = "nominal"
metric = "settling_time.max"
direction = "minimize"
'''


def _files(tmp_path, spec=SPEC) -> Path:
    (tmp_path / "sw.toml").write_text(SWEEP)
    p = tmp_path / "spec.toml"
    p.write_text(spec)
    return p


def _storage(path: Path) -> str:
    return f"sqlite:///{path}"


def _tune(spec_path, db, trials=None):
    t = tuning.load_spec(spec_path)
    with sweep.engine(1) as where:
        return t, tuning.tune(t, _storage(db), where, progress=False, trials=trials)


def test_spec_run_settings_win_over_the_sweeps(tmp_path):
    """Candidates are scored as the tuned gains file will run: the spec's
    wheel limit, law, omega source and observer replace the sweep's own."""
    spec = _files(tmp_path, SPEC.replace("wheel_limit = 30.0", "wheel_limit = 12.5"))
    both = 'runs = 2\nobservers = ["plain", "bias"]'
    (tmp_path / "sw.toml").write_text(SWEEP.replace("wheel_limit = 30.0", "wheel_limit = 0.0")
                                      .replace("runs = 2", both))
    t = tuning.load_spec(spec)
    (s, _), = t.sweeps.values()
    assert s.run.wheel_limit == (12.5, 12.5)  # a range of one value
    assert (s.laws, s.omega_sources, s.observers) == ([t.spec.law], [t.spec.omega_source],
                                                       [t.spec.observer])
    assert t.gains.wheel_limit == 12.5


def test_spec_observer_reaches_the_scoring_sweeps_and_the_gains(tmp_path):
    """observer = "bias": candidates are scored with the bias-estimating
    observer and the tuned gains file names it. Under a 0.05 rad/s gyro bias
    the plain observer keeps an e2 offset of centimetres (issue 11) and the
    bias variant removes it, so the two specs score the same gains apart."""
    biased = SWEEP.replace("[run]", "[noise]\ngyro_bias = 0.05\n[run]")
    values = {"k1": 1.0, "gamma": 1.0}
    scored = {}
    for observer in ("plain", "bias"):
        spec = _files(tmp_path, SPEC.replace("seed = 1", f'seed = 1\nobserver = "{observer}"'))
        (tmp_path / "sw.toml").write_text(biased)
        t = tuning.load_spec(spec)
        assert t.gains.variant == observer
        assert tuning.tuned_gains(t, SimpleNamespace(params=values)).variant == observer
        with sweep.engine(1) as where:
            scored[observer] = tuning.evaluate(t, values, where)["nominal"]
    rms = {o: scored[o]["percentiles"]["rms_over_run"]["max"] for o in scored}
    assert rms["bias"] < rms["plain"], rms


@pytest.mark.parametrize("edit,key", [
    (("trials = 4", "trials = 0"), "trials"),
    (("k1 = [0.5, 20.0]", "k1 = [0.0, 20.0]"), "k1"),
    (("k1 = [0.5, 20.0]", "b = [0.1, 1.0]"), "b: not tunable"),
    (('metric = "settling_time.max"', 'metric = "speed"'), "metric"),
    (('sweep = "nominal"', 'sweep = "robust"'), "objectives[0].sweep"),
    (("seed = 1", "seed = 1\nseeds = 2"), "seeds"),
    (('nominal = "sw.toml"', 'nominal = "missing.toml"'), "missing.toml"),
    (("k1 = [0.5, 20.0]", "rho_b = [0.1, 1.0]"), "parameters.rho_b: acts only in observer"),
    (("seed = 1", 'seed = 1\nobserver = "kalman"'), "observer"),
    (("seed = 1", "seed = 1\n[sampled]\nperiod_ratio = 2.0"), "[sampled].period_ratio"),
    (("seed = 1", "seed = 1\n[sampled]\nradius = 1.0"), "[sampled].radius"),
    (("seed = 1", "seed = 1\n[sampled]\n"), "give period_ratio, radius or both"),
])
def test_invalid_spec_is_one_line_naming_the_key(tmp_path, capsys, edit, key):
    assert edit[0] in SPEC
    spec = _files(tmp_path, SPEC.replace(*edit))
    with pytest.raises(ConfigError) as exc:
        tuning.load_spec(spec)
    assert "\n" not in str(exc.value) and key in str(exc.value), str(exc.value)
    assert main(["tune", str(spec), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and ("spec.toml" in err[0] or "missing" in key)


def test_cli_writes_valid_gains_and_resumes(tmp_path, capsys):
    from wmrslip.config.conditions import check_gains
    from wmrslip.config.gains import load_gains

    spec, out = _files(tmp_path), tmp_path / "o"
    argv = ["tune", str(spec), "--out", str(out), "--workers", "1", "--no-progress", "--json"]
    assert main([*argv, "--trials", "2"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["trials"]["complete"] == 2
    assert main(argv) == 0  # the spec's 4: resumes with two more
    doc = json.loads(capsys.readouterr().out)
    assert doc["trials"]["complete"] == 4 and doc["best"]["values"][0] <= first["best"][
        "values"][0]
    g = load_gains(out / "gains.toml")
    assert check_gains(g) == [] and g.law == "composite" and g.wheel_limit == 30.0
    assert g.k1 == doc["best"]["params"]["k1"]


def test_rejected_candidates_are_pruned_trials(tmp_path):
    # L this large breaks the observer's Euler contraction bound at Ts = 1 ms
    spec = SPEC.replace("gamma = [0.05, 0.4]", "L = [2000.0, 5000.0]")
    t, study = _tune(_files(tmp_path, spec), tmp_path / "s.db")
    states = [tr.state for tr in study.trials]
    assert states == [optuna.trial.TrialState.PRUNED] * 4
    assert all("T_s" in tr.user_attrs["rejected"] or "Ts" in tr.user_attrs["rejected"]
               for tr in study.trials)
    assert tuning.best_trials(t, study) == []


def test_candidates_whose_composite_term_chatters_are_pruned(tmp_path):
    # at 30 rad/s the paper's rho_L = rho_R = 20 give mu = 2.25 gamma
    # (gains.adaptation_sample_period): gamma >= 1/2.25 breaks it; SPEC's
    # gamma range [0.05, 0.4] stays below
    spec = SPEC.replace("gamma = [0.05, 0.4]", "gamma = [0.5, 5.0]")
    _, study = _tune(_files(tmp_path, spec), tmp_path / "s.db")
    assert [tr.state for tr in study.trials] == [optuna.trial.TrialState.PRUNED] * 4
    assert all(tr.user_attrs["rejected"].startswith("gains.adaptation_sample_period: mu = ")
               for tr in study.trials)


def test_candidates_without_the_sampled_margin_are_pruned(tmp_path):
    """[sampled] period_ratio: a candidate whose sampled loop reaches radius
    1 below T_s / period_ratio is a pruned trial naming it (here no
    candidate keeps a margin of 1000: Ts* >= 1 s)."""
    spec = SPEC.replace("seed = 1", "seed = 1\n[sampled]\nperiod_ratio = 0.001")
    _, study = _tune(_files(tmp_path, spec), tmp_path / "s.db")
    assert [tr.state for tr in study.trials] == [optuna.trial.TrialState.PRUNED] * 4
    assert all(tr.user_attrs["rejected"].startswith("sampled: sampled radius ")
               and "Ts* < T_s / 0.001" in tr.user_attrs["rejected"] for tr in study.trials)


def test_generate_refuses_a_design_whose_sampled_claim_fails(tmp_path):
    """tune --generate holds the tuned design to the sampled claim before it
    writes anything, and names it."""
    from wmrslip.cli.tune import generate_status

    t = tuning.load_spec(_files(tmp_path))
    fast = t.gains.replace(rho_L=400.0, rho_R=400.0, gamma=0.5, k1=2.0)
    rep = tuning.generate_and_check(t, fast, tmp_path / "gen", t.gains)
    assert rep["generated"] is None and not (tmp_path / "gen").exists()
    assert rep["refused"][0].startswith("sampled.schur_stable: the sampled loop is not Schur")
    assert generate_status(rep) == 1


def test_enqueued_gains_are_the_first_trial(tmp_path):
    """enqueue = [gains file]: a warm start; the new study's trial 0 runs
    exactly the file's tuned values (here the paper's k1 = 2, gamma = 0.5
    would break the adaptation bound: gamma is taken inside the range)."""
    g = (SCEN / "gains_paper.toml").read_text().replace("gamma = 0.5 ", "gamma = 0.25")
    (tmp_path / "start.toml").write_text(g)
    spec = SPEC.replace("seed = 1", 'seed = 1\nenqueue = ["start.toml"]')
    _, study = _tune(_files(tmp_path, spec), tmp_path / "s.db", trials=2)
    assert study.trials[0].params == {"k1": 2.0, "gamma": 0.25}
    assert study.trials[1].params != study.trials[0].params


def test_enqueued_gains_outside_the_ranges_are_refused(tmp_path, capsys):
    spec = _files(tmp_path, SPEC.replace("seed = 1", f'seed = 1\nenqueue = '
                                         f'["{SCEN / "gains_paper.toml"}"]'))
    assert main(["tune", str(spec), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "enqueue[0]" in err[0] and "gamma = 0.5" in err[0], err


def test_deterministic_for_a_seed(tmp_path):
    spec = _files(tmp_path)
    _, a = _tune(spec, tmp_path / "a.db")
    _, b = _tune(spec, tmp_path / "b.db")
    assert [(tr.params, tr.values) for tr in a.trials] == [(tr.params, tr.values)
                                                           for tr in b.trials]
    assert len({tr.values[0] for tr in a.trials}) > 1  # the gains matter


def test_resume_keeps_finished_trials(tmp_path):
    spec, db = _files(tmp_path), tmp_path / "s.db"
    _, first = _tune(spec, db, trials=2)
    kept = [(tr.number, tr.params, tr.values) for tr in first.trials]
    _, again = _tune(spec, db)  # the spec's 4: two more
    assert len(again.trials) == 4
    assert [(tr.number, tr.params, tr.values) for tr in again.trials[:2]] == kept


# The worker stands for `wmrslip tune` in a terminal, where Ctrl-C raises
# KeyboardInterrupt. A shell without job control starts background commands
# with SIGINT ignored, and Python then installs no handler: restore it.
SCRIPT = textwrap.dedent("""
    import signal
    import sys
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from wmrslip.harness import sweep, tune
    t = tune.load_spec(sys.argv[1])
    with sweep.engine(1) as where:
        tune.tune(t, sys.argv[2], where, progress=False, trials=int(sys.argv[3]))
""")


def _finished(db) -> int:
    """Finished trials in the study file, read without Optuna: opening an
    RDBStorage runs its schema set-up, which writes and would contend for the
    lock with the worker being watched."""
    try:
        with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as con:
            (n,) = con.execute(
                "SELECT count(*) FROM trials WHERE state IN ('COMPLETE', 'PRUNED')").fetchone()
    except sqlite3.OperationalError:  # file there, schema not yet
        return 0
    return n


def test_interrupted_study_resumes(tmp_path):
    spec, db = _files(tmp_path), tmp_path / "s.db"
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(spec), _storage(db), "1000"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and (not db.exists() or _finished(db) < 2):
        time.sleep(0.2)
    assert proc.poll() is None, proc.stderr.read().decode()
    proc.send_signal(signal.SIGINT)  # Ctrl-C
    proc.wait(timeout=60)
    done = _finished(db)
    assert 2 <= done < 1000
    before = {tr.number: tr.params for tr in optuna.load_study(
        study_name="t1", storage=_storage(db)).trials if tr.state.is_finished()}
    _, study = _tune(spec, db, trials=done + 2)
    assert tuning.finished(study) == done + 2
    for tr in study.trials:
        if tr.number in before:
            assert tr.params == before[tr.number]


def test_two_processes_share_one_sqlite_study(tmp_path):
    spec, db = _files(tmp_path), tmp_path / "s.db"
    _tune(spec, db, trials=1)  # create the study (its schema) once
    env = dict(os.environ)
    procs = [subprocess.Popen([sys.executable, "-c", SCRIPT, str(spec), _storage(db), "8"],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for _ in range(2)]
    for p in procs:
        assert p.wait(timeout=300) == 0, p.stderr.read().decode()
    study = optuna.load_study(study_name="t1", storage=_storage(db))
    states = [tr.state for tr in study.trials]
    assert optuna.trial.TrialState.FAIL not in states
    assert tuning.finished(study) >= 8
    numbers = [tr.number for tr in study.trials]
    assert numbers == list(range(len(numbers)))  # one sequence, nothing lost


def test_generate_carries_the_tuned_gains(tmp_path):
    from wmrslip.codegen.render import differences, render_all

    # Around the shipped tuned design (the paper's gains fail the sampled
    # claim, so --generate would refuse them before writing a file), with its
    # bias observer and the sampled margin required of every candidate.
    spec = _files(tmp_path, SPEC.replace("gains_paper.toml", "gains_tuned.toml")
                  .replace("k1 = [0.5, 20.0]", "k1 = [25.0, 40.0]")
                  .replace("gamma = [0.05, 0.4]", "gamma = [0.04, 0.1]")
                  .replace("seed = 1", 'seed = 1\nobserver = "bias"')
                  + "[sampled]\nperiod_ratio = 0.5\n")
    t, study = _tune(spec, tmp_path / "s.db")
    best = tuning.chosen(t, tuning.best_trials(t, study))
    gains = tuning.tuned_gains(t, best)
    out = tmp_path / "gen"
    rep = tuning.generate_and_check(t, gains, out, t.gains, crosscheck_durations=(2.0, 3.0))
    text = (out / "double" / "wmr.c").read_text()
    assert f"p->k1 = {gains.k1!r};" in text and f"p->gamma = {gains.gamma!r};" in text
    assert "p->wheel_limit = 30.0;" in text
    assert differences(render_all(gains), out) == []  # regeneration is byte-identical
    assert rep["refused"] == [] or all(not f.startswith("verify") for f in rep["refused"])
    assert rep["sampled_ok"] and rep["verify_ok"] and rep["example_built"] is not False
    assert rep["codegen_failed"] == []  # strict gcc/clang, nm, MISRA (codegen.checks)
    # C against the design's evaluation with the tuned gains (the short
    # continuous-time comparison used here does not resolve the circle's
    # transient, so only these are required in this test)
    assert not [f for f in rep["crosscheck_failed"] if f.startswith("c_vs_python")]
    labels = {(r["scenario"], r["gains"]) for r in rep["scenarios"]}
    assert ("paper_line", "tuned") in labels and ("paper_s_curve", "start") in labels


def test_constraints_rank_infeasible_trials_behind(tmp_path):
    # a bound between the trials' own settling times (the median of the same
    # seed's study without it; the sampler does not see constraints, so the
    # trials repeat): the kept trial meets it
    _, free = _tune(_files(tmp_path), tmp_path / "free.db", trials=6)
    bound = sorted(tr.values[0] for tr in free.trials)[2] + 1e-9
    spec = SPEC + ('[[constraints]]\nsweep = "nominal"\nmetric = "settling_time.max"\n'
                   f"at_most = {bound!r}\n")
    t, study = _tune(_files(tmp_path, spec), tmp_path / "s.db", trials=6)
    assert [tr.params for tr in study.trials] == [tr.params for tr in free.trials]
    cons = [tr.user_attrs["constraints"][0] for tr in study.trials]
    assert cons == [tr.values[0] - bound for tr in study.trials]
    assert any(c <= 0 for c in cons) and any(c > 0 for c in cons)  # both kinds occur
    best = tuning.chosen(t, tuning.best_trials(t, study))
    assert best.user_attrs["constraints"][0] <= 0


def test_pareto_figure_has_a_panel_per_pair_of_objectives(tmp_path):
    """Three objectives: three pairs, one row of three panels (PNG size)."""
    import struct

    extra = "".join(f'[[objectives]]\nsweep = "nominal"\nmetric = "{m}"\ndirection = "minimize"\n'
                    for m in ("rms_over_run.max", "wheel_peak.max"))
    spec = _files(tmp_path, SPEC.replace("seed = 1", 'seed = 1\nsampler = "nsga2"') + extra)
    t, study = _tune(spec, tmp_path / "s.db", trials=3)
    png = tuning.pareto_figure(t, study, tmp_path / "p.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", png[16:24])
    assert (width, height) == (round(3 * 5.2 * 90), round(4.3 * 90))


@pytest.mark.parametrize("broken", [None, "codegen_failed", "example_built", "verify_ok",
                                    "crosscheck_ok"])
def test_generate_exit_status_names_firmware_readiness(broken):
    """`tune --generate` exits 1 when any of its checks fails, 0 when all pass
    (an example that could not be built for want of make is not a failure)."""
    from wmrslip.cli.tune import generate_status

    ok = {"codegen_failed": [], "example_built": None, "verify_ok": True, "crosscheck_ok": True}
    bad = {"codegen_failed": ["double/wmr.c, gcc: warning"], "example_built": False,
           "verify_ok": False, "crosscheck_ok": False}
    g = ok if broken is None else {**ok, broken: bad[broken]}
    assert generate_status(g) == (0 if broken is None else 1)
