"""The batch engine (csrc/batch.c): its metrics against harness/metrics.py on
the same trace, `simulate` as a batch of one run, slip by time and by
distance, counter-based noise, several runs per call equal to one each."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from wmrslip.cli.main import main
from wmrslip.config.scenario import load_scenario, reference_arrays
from wmrslip.harness import batch, clib, engine_abi, metrics
from wmrslip.harness.engine_abi import COL
from wmrslip.harness.sim import run_c, run_python
from wmrslip.paths import SCENARIOS
from wmrslip.program.step import Variant

SCEN = SCENARIOS
# Sums (RMS) are accumulated in order in C and pairwise by NumPy: they agree
# to rounding; every time, peak, final value and count agrees exactly.
SUM_KEYS = {"rms_over_run", "rms_last_10pct", "rms", "steady_slip_rms", "steady_wheel_std",
            "steady_position_rms", "slip_rms", "wheel_std", "position_rms",
            "rms_position_after_settling"}
REL = 1e-12


def _sc(name="paper_line", **run):
    sc = load_scenario(SCEN / f"{name}.toml")
    return sc.with_run(**run) if run else sc


def _compare(c, py, path="metrics"):
    assert type(c) is type(py) or (c is None) == (py is None), (path, c, py)
    if isinstance(py, dict):
        assert set(c) == set(py), (path, set(c) ^ set(py))
        for k in py:
            _compare(c[k], py[k], f"{path}.{k}")
    elif isinstance(py, list):
        assert len(c) == len(py), (path, len(c), len(py))
        for i, (a, b) in enumerate(zip(c, py, strict=True)):
            _compare(a, b, f"{path}[{i}]")
    elif isinstance(py, float) and path.rsplit(".", 1)[-1] in SUM_KEYS:
        assert c == pytest.approx(py, rel=REL, abs=1e-300), path
    elif isinstance(py, float):
        # ||e|| and the heading error: same formula, libm vs NumPy's rounding.
        assert c == pytest.approx(py, rel=1e-14, abs=1e-15), path
    else:
        assert c == py, path


@pytest.mark.parametrize("name,law,src,settles", [("paper_line", "composite", "gyro", True),
                                                  ("paper_circle", "derived", "commanded", False),
                                                  ("paper_s_curve", "composite", "gyro", False)])
def test_c_metrics_equal_the_python_definitions(name, law, src, settles):
    res = run_c(_sc(name, law=law, omega_source=src))
    ref = metrics.compute(res)
    _compare(res.metrics, ref)
    # The settling time is a real event (or its absence), not a default.
    assert (ref["settling_time"] is not None) == settles
    assert not settles or ref["settling_time"] > 0.5
    assert len(ref["switches"]) > 1
    if law == "derived":  # Theorem 2's invariant set: the estimates can settle off
        assert ref["segments_not_reentered"] > 0


def test_segments_not_reentered_are_counted_beyond_the_table(monkeypatch):
    """The C engine counts the segments whose estimates never re-entered
    even where the segment table is full (periodic patches in a batch)."""
    sc = _sc("paper_s_curve", law="derived", omega_source="commanded", duration=60.0)
    lib = clib.load(Variant("derived", "plain", "double"))
    ref = batch.reference_matrix(reference_arrays(sc))
    run = batch.run_of(sc)
    (whole,) = batch.run_batch(lib, ref, sc.gains.Ts, [run])
    monkeypatch.setattr(batch, "PATCH_SEGMENTS", 3)
    cut = batch.run_batch(lib, ref, sc.gains.Ts, [run, run])[0].metrics
    segs = whole.metrics["switches"]
    assert len(segs) > 3 and len(cut["switches"]) == 3 and cut["switches_total"] == len(segs)
    never = sum(s["estimate_reentry_delay"] is None for s in segs)
    assert never > 3  # more than the table holds: counted, not read from it
    assert cut["segments_not_reentered"] == whole.metrics["segments_not_reentered"] == never


def test_c_metrics_on_a_diverging_and_a_failing_run():
    res = run_c(_sc("paper_circle", law="paper_printed"))
    assert res.stop_reason == 2
    _compare(res.metrics, metrics.compute(res))
    sc = _sc(duration=1.0)  # epsilon above |zhat| = 1 (the loader refuses it: bypassed)
    failing = run_c(replace(sc, gains=replace(sc.gains, epsilon=2.0)))
    assert failing.stop_reason == 1 and failing.metrics == metrics.compute(failing)


def test_batch_of_many_equals_runs_one_by_one():
    sc = _sc(law="composite", omega_source="gyro", duration=5.0)
    lib = clib.load(Variant("composite", "plain", "double"))
    ref = batch.reference_matrix(reference_arrays(sc))
    base = batch.run_of(sc)
    runs = [replace(base, X0=base.X0 + 0.1 * i, xy_std=1e-3 * i, gyro_std=1e-3,
                         gyro_bias=0.01, gyro_bias_walk=1e-3, noise_seed=i) for i in range(5)]
    together = batch.run_batch(lib, ref, sc.gains.Ts, runs)
    for i, run in enumerate(runs):
        (alone,) = batch.run_batch(lib, ref, sc.gains.Ts, [run])
        assert alone.metrics == together[i].metrics
    assert len({json.dumps(r.metrics) for r in together}) == len(runs)


def test_simulate_json_matches_batch(capsys):
    sc = _sc("paper_s_curve", law="composite", omega_source="gyro")
    (res,) = batch.run_batch(clib.load(Variant("composite")),
                             batch.reference_matrix(reference_arrays(sc)), sc.gains.Ts,
                             [batch.run_of(sc)])
    assert main(["simulate", str(SCEN / "paper_s_curve.toml"), "--law", "composite",
                 "--omega-source", "gyro", "--json", "--no-compare"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert json.dumps(doc["metrics"]) == json.dumps(res.metrics)


def test_time_switch_applies_from_the_first_sample_at_or_after_it():
    sc = _sc(duration=75.0)
    res = run_c(sc)
    t = res.t
    for when, aL, aR in ((0.0, 1, 1), (29.999, 1, 1), (30.0, 1.5, 1), (45.0, 1.5, 2),
                         (60.0, 1, 2), (70.0, 1, 1)):
        k = int(round(when / sc.gains.Ts))
        assert t[k] == pytest.approx(when)
        assert (res.trace[k, COL["a_L"]], res.trace[k, COL["a_R"]]) == (aL, aR), when


def test_distance_schedule_switches_at_the_travelled_distance():
    sc = _sc(duration=20.0, law="composite", omega_source="gyro").with_slip(
        {"kind": "distance", "a_L": [[0.0, 1.0], [3.0, 1.4]], "a_R": [[0.0, 1.0], [5.0, 1.2]]})
    res = run_c(sc)
    d, aL, aR = (res.trace[:, COL[c]] for c in ("distance", "a_L", "a_R"))
    assert np.all(aL == np.where(d >= 3.0, 1.4, 1.0))
    assert np.all(aR == np.where(d >= 5.0, 1.2, 1.0))
    assert d[-1] > 5.0
    # the Python loop applies the same schedule (the crosscheck's reference)
    py = run_python(sc.with_run(duration=8.0))
    c8 = run_c(sc.with_run(duration=8.0))
    assert np.array_equal(py.trace[:, COL["a_L"]], c8.trace[:, COL["a_L"]])
    assert np.max(np.abs(py.trace[:, COL["X"]] - c8.trace[:, COL["X"]])) < 1e-9


def _noise(seed, n=200_000, **kw):
    run = replace(batch.run_of(_sc()), noise_seed=seed, **kw)
    return batch.noise_arrays(clib.load(Variant("composite")), run, 1e-3, n)


def test_noise_is_standard_normal_and_seeded():
    z = _noise(7, xy_std=1.0, gyro_std=1.0)
    for name in ("X", "Y", "gyro"):
        x = z[name]
        # mean 0 and variance 1 within 5 standard errors; normal tails
        assert abs(np.mean(x)) < 5 / np.sqrt(len(x))
        assert abs(np.var(x) - 1) < 5 * np.sqrt(2 / len(x))
        assert 0.0455 * 0.9 < np.mean(np.abs(x) > 2) < 0.0455 * 1.1
    # Kolmogorov-Smirnov distance to the normal CDF (the 99.9 % bound at
    # n = 2e5 is 0.0044), and the ziggurat's tail beyond its R = 3.44
    x = np.sort(np.concatenate([z[k] for k in ("X", "Y", "gyro")]))
    cdf = 0.5 * (1 + np.vectorize(math.erf)(x / math.sqrt(2)))
    n = len(x)
    assert np.max(np.abs(cdf - np.arange(1, n + 1) / n)) < 1.95 / math.sqrt(n)
    tail = np.mean(np.abs(x) > 3.6)  # 2 (1 - Phi(3.6)) = 3.18e-4
    assert 3.18e-4 * 0.75 < tail < 3.18e-4 * 1.25
    assert abs(np.corrcoef(z["X"], z["Y"])[0, 1]) < 0.01
    assert abs(np.corrcoef(z["X"][1:], z["X"][:-1])[0, 1]) < 0.01
    again = _noise(7, xy_std=1.0, gyro_std=1.0)
    assert all(np.array_equal(z[k], again[k]) for k in z)
    other = _noise(8, xy_std=1.0, gyro_std=1.0)
    assert abs(np.corrcoef(z["X"], other["X"])[0, 1]) < 0.01


def test_noise_sample_k_depends_on_k_only():
    """Counter-based: a shorter run has the same first samples."""
    long, short = _noise(3, xy_std=0.5, n=5000), _noise(3, xy_std=0.5, n=100)
    assert np.array_equal(long["X"][:100], short["X"])


def test_gyro_bias_and_random_walk():
    const = _noise(1, n=1000, gyro_bias=0.05)
    assert np.all(const["gyro"] == 0.05) and np.all(const["X"] == 0.0)
    walk = 0.01
    runs = np.array([_noise(s, n=10_000, gyro_bias_walk=walk)["gyro"][-1] for s in range(300)])
    # bias(t) - bias(0) ~ N(0, walk^2 t): t = 10 s (9999 increments of 1 ms)
    assert np.std(runs) == pytest.approx(walk * np.sqrt(9.999), rel=0.15)


def test_gyro_bias_enters_the_loop():
    sc = _sc("paper_circle", law="composite", omega_source="gyro", duration=60.0)
    clean = run_c(sc)
    biased = run_c(sc.with_noise(gyro_bias=0.05))
    # at rest before t = 0: the first gyro reading is the bias alone
    assert clean.trace[0, COL["omega_gyro"]] == 0.0
    assert biased.trace[0, COL["omega_gyro"]] == 0.05
    # the plain observer keeps an offset under bias (issue 11 measures it)
    e2 = {k: abs(r.metrics["final_errors"]["e2"]) for k, r in (("clean", clean),
                                                               ("biased", biased))}
    assert e2["biased"] > 10 * e2["clean"], e2


def test_batch_structs_match_c_field_by_field():
    """batch.c's offsetof tables against the ctypes mirrors, and its trace
    column names against engine_abi.TRACE_COLUMNS: a swap of two same-size fields
    keeps every size equal but is caught."""
    import ctypes

    from wmrslip.harness.engine_abi import TRACE_COLUMNS

    c = clib.load(Variant("composite")).lib
    for which, cls in enumerate(engine_abi.LAYOUT):
        assert engine_abi.layout_mismatch(c, which, cls) is None
    f = list(engine_abi.RunStruct._fields_)
    f[0], f[1] = f[1], f[0]
    swapped = type("RunStruct", (ctypes.Structure,), {"_fields_": f})
    assert ctypes.sizeof(swapped) == ctypes.sizeof(engine_abi.RunStruct)
    assert "RunStruct field 0" in engine_abi.layout_mismatch(c, 1, swapped)
    assert tuple(c.wmr_batch_column(i).decode()
                 for i in range(c.wmr_batch_columns())) == TRACE_COLUMNS
    assert c.wmr_batch_layout(3).__bool__() is False and c.wmr_batch_column(99) is None


def test_heading_metrics_off_changes_nothing_else():
    """A sweep's runs skip the heading-estimate error (batch.run_batch
    heading=False): every other metric is the same, to the last bit, and
    the heading error is absent rather than made up."""
    sc = _sc("paper_circle", law="composite", omega_source="gyro", duration=20.0)
    lib = clib.load(Variant("composite", "plain", "double"))
    ref = batch.reference_matrix(reference_arrays(sc))
    run = replace(batch.run_of(sc), xy_std=1e-3, gyro_std=1e-3, noise_seed=3)
    (full,) = batch.run_batch(lib, ref, sc.gains.Ts, [run])
    (lean,) = batch.run_batch(lib, ref, sc.gains.Ts, [run], heading=False)
    assert "heading_error" not in lean.metrics
    assert full.metrics["heading_error"]["max"] > 0
    assert json.dumps(lean.metrics) == json.dumps(
        {k: v for k, v in full.metrics.items() if k != "heading_error"})
