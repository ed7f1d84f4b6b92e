"""The typed configuration models and what is derived from the design: the
committed JSON Schemas are current, the epsilon and Ts bounds, tiny valid
gains, the limits, strict JSON, and the range analysis of the step."""

import dataclasses
import json
import math

import numpy as np
import pytest

from wmrslip.cli import main as cli
from wmrslip.cli.schema import KINDS, schema_text
from wmrslip.config.base import ConfigError, dumps, strict_json
from wmrslip.config.conditions import check_gains, sample_period_bound
from wmrslip.config.gains import EPSILON_MIN, load_gains
from wmrslip.config.scenario import MAX_SAMPLES, load_scenario
from wmrslip.paths import PAPER_GAINS, SCENARIOS, checkout
from wmrslip.program import ranges
from wmrslip.program.evaluate import compiled_step
from wmrslip.program.hoist import configure
from wmrslip.program.step import Variant, build_step
from wmrslip.verification import run_verification

ROOT = checkout()
SCEN = SCENARIOS
PAPER = PAPER_GAINS.read_text()


def _gains(tmp_path, *edits, name="g.toml"):
    text = PAPER
    for old, new in edits:
        assert old in text
        text = text.replace(old, new)
    p = tmp_path / name
    p.write_text(text)
    return p


def _scenario(tmp_path, *edits, gains=None):
    text = (SCEN / "paper_line.toml").read_text().replace(
        'file = "gains_paper.toml"', f'file = "{gains or SCEN / "gains_paper.toml"}"')
    for old, new in edits:
        assert old in text
        text = text.replace(old, new)
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("kind", KINDS)
def test_committed_schemas_are_current(kind):
    committed = (ROOT / "schemas" / f"{kind}.schema.json").read_text()
    assert committed == schema_text(kind), f"run `make schemas` ({kind})"
    schema = json.loads(committed)
    assert schema["additionalProperties"] is False and schema["required"]


def test_schema_command_prints_the_schema(capsys):
    assert cli.main(["schema", "scenario"]) == 0
    doc = json.loads(capsys.readouterr().out)
    slip = doc["properties"]["slip"]
    assert slip["discriminator"]["propertyName"] == "kind"  # the discriminated union


def test_epsilon_bound_is_the_float_normal_range():
    # epsilon^2 (the guard's comparison) is the smallest normal float, FLT_MIN = 2^-126
    assert EPSILON_MIN**2 == pytest.approx(2.0**-126, rel=1e-12)
    assert np.float32(EPSILON_MIN) ** 2 >= np.finfo(np.float32).tiny


def test_epsilon_just_below_the_bound_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"\[observer\]\.epsilon"):
        load_gains(_gains(tmp_path, ("epsilon = 1e-6 ", f"epsilon = {EPSILON_MIN * 0.99!r} ")))
    g = load_gains(_gains(tmp_path, ("epsilon = 1e-6 ", f"epsilon = {EPSILON_MIN * 1.01!r} ")))
    assert g.epsilon > EPSILON_MIN


def test_tiny_valid_gain_is_accepted(tmp_path, capsys):
    path = _gains(tmp_path, ("k1 = 2.0", "k1 = 1e-40"))
    g = load_gains(path)
    assert g.k1 == 1e-40 and check_gains(g) == []
    assert cli.main(["verify", "--gains", str(path)]) == 0
    capsys.readouterr()


def test_generate_refuses_ts_above_the_bound(tmp_path, capsys):
    bound = sample_period_bound(load_gains())
    path = _gains(tmp_path, ("Ts = 0.001 ", f"Ts = {bound * 1.01!r} "))
    out = tmp_path / "gen"
    assert cli.main(["generate", "--gains", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "g.toml" in err[0] and "[sampling] Ts" in err[0]
    assert not out.exists()
    path = _gains(tmp_path, ("Ts = 0.001 ", f"Ts = {bound * 0.99!r} "))
    assert cli.main(["generate", "--gains", str(path), "--out", str(out)]) == 0
    assert (out / "double" / "wmr.c").exists()


def test_simulate_refuses_ts_above_the_bound_unless_asked(tmp_path, capsys):
    sc = _scenario(tmp_path, ("Ts = 0.001 ", "Ts = 0.003 "), ("duration = 100.0", "duration = 1.0"))
    assert cli.main(["simulate", str(sc), "--no-compare"]) == 2
    assert "Ts = 0.003" in capsys.readouterr().err
    assert cli.main(["simulate", str(sc), "--no-compare", "--json", "--allow-unstable-ts"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["Ts"] == 0.003


def test_sample_limit_names_duration_and_ts(tmp_path):
    ok = _scenario(tmp_path, ("duration = 100.0", f"duration = {MAX_SAMPLES * 0.001!r}"))
    assert load_scenario(ok).samples == MAX_SAMPLES
    sc = load_scenario(SCEN / "paper_line.toml")
    with pytest.raises(ConfigError, match=r"\[run\]: duration 10000 s / Ts 0.001 s"):
        sc.with_run(duration=1e4)


def test_sign_error_is_reported_against_the_gains_file(tmp_path):
    gains = _gains(tmp_path, ("k2 = 6.0", "k2 = -6.0"), name="bad_gains.toml")
    with pytest.raises(ConfigError) as exc:
        load_scenario(_scenario(tmp_path, gains=gains))
    assert "bad_gains.toml" in str(exc.value) and "[control] k2" in str(exc.value)
    assert str(exc.value).startswith(str(gains))  # not the scenario


def test_strict_json():
    doc = {"a": math.inf, "b": [1.0, math.nan], "c": {"d": -math.inf}, "e": np.float64(2.5)}
    assert strict_json(doc) == {"a": None, "a_nonfinite": "inf", "b": [1.0, None],
                                "b_nonfinite": {"1": "nan"}, "c": {"d": None,
                                                                   "d_nonfinite": "-inf"},
                                "e": 2.5}
    json.loads(dumps(doc), parse_constant=lambda c: pytest.fail(f"non-strict {c}"))


def test_verify_json_is_strict(capsys):
    assert cli.main(["verify", "--json"]) == 0
    text = capsys.readouterr().out
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict {c}"))
    assert doc["range"]["ok"] == {"float": True, "double": True}


# -- range analysis -------------------------------------------------------------

def test_range_analysis_passes_the_papers_gains():
    res = ranges.analyse(configure(build_step(Variant(load_gains().law))), load_gains())
    assert res["problems"] == {"float": [], "double": []}
    for name, out in res["outputs"].items():
        assert math.isfinite(out["max_abs"]), name
    assert res["outputs"]["omega_L"]["headroom_decades"]["float"] > 20


def test_range_analysis_flags_a_configuration_built_to_overflow():
    # k2 = 1e36 is outside the gains model's bounds (which keep every valid
    # file below FLT_MAX); the analysis itself must still see the overflow.
    g = dataclasses.replace(load_gains(), k2=1e36)
    res = ranges.analyse(configure(build_step(Variant(g.law))), g)
    assert any("overflow" in p and "omega_cmd" in p for p in res["problems"]["float"])
    assert res["problems"]["double"] == []
    g = dataclasses.replace(load_gains(), k2=1e306)
    res = ranges.analyse(configure(build_step(Variant(g.law))), g)
    assert any("overflow" in p for p in res["problems"]["double"])


def test_range_analysis_checks_the_configured_constants_the_c_computes():
    # The C's wmr_configure computes Ts*rho_L/(2*k2) on its own, in the
    # real type: here 5e-47, below half float's smallest subnormal, so float
    # stores 0. No node of the unsplit step is that small (Ts, rho_L and 1/k2
    # are multiplied with the state in between), so only an analysis of the
    # configured program sees it.
    g = dataclasses.replace(load_gains(), Ts=1e-30, rho_L=1e-10, k2=1e6)
    fields = {str(f.expr): f.symbol.name for f in configure(build_step(Variant(g.law))).config}
    d = fields["Ts*rho_L/(2*k2)"]
    res = ranges.analyse(configure(build_step(Variant(g.law))), g)
    assert any(f"constant {d} = Ts*rho_L/(2*k2)" in p and "rounds to 0 in float" in p
               for p in res["problems"]["float"])
    assert not any("rounds to 0" in p for p in res["problems"]["double"])
    claims = {c["id"]: c for c in run_verification(g, "g")["claims"]}
    assert f"constant {d}" in claims["gains.range_float"]["residual"]


def test_verify_fails_a_valid_file_that_loses_the_adaptation(tmp_path, capsys):
    # rho_L = 1e-40 passes the sign conditions, but the Euler increment
    # Ts * rate_L is below half an ulp of a_hat_L >= a_min everywhere: the
    # estimate never moves.
    path = _gains(tmp_path, ("rho_L = 20.0", "rho_L = 1e-40"))
    assert check_gains(load_gains(path)) == []
    assert cli.main(["verify", "--gains", str(path)]) == 1
    err = capsys.readouterr().err
    assert "g.toml" in err and "in a_hat_L_euler" in err and "lost entirely" in err


def test_a_gain_that_rounds_to_zero_in_float_fails_float_only():
    res = run_verification(dataclasses.replace(load_gains(), k1=1e-46), "g")
    claims = {c["id"]: c for c in res["claims"]}
    assert not claims["gains.range_float"]["holds"] and "rounds to 0" in \
        claims["gains.range_float"]["residual"]
    assert claims["gains.range_double"]["holds"]


def test_range_bounds_contain_sampled_steps():
    """Independent check: the step evaluated at random points of the
    envelope stays inside the analysed bounds."""
    g = load_gains()
    res = ranges.analyse(configure(build_step(Variant(g.law))), g)
    step, params = compiled_step(Variant(g.law)), g.step_params()
    rng = np.random.default_rng(0)
    lo, hi = g.position
    for _ in range(300):
        X, Y, xr, yr = rng.uniform(lo, hi, 4)
        th = rng.uniform(-math.pi, math.pi)
        rad = rng.uniform(g.epsilon * 1.01, ranges.ZHAT_MAX / math.sqrt(2))
        z3, z4 = rad * math.cos(th), rad * math.sin(th)
        thr = rng.uniform(-math.pi, math.pi)
        inputs = {"X": X, "Y": Y, "x_ref": xr, "y_ref": yr, "cos_theta_ref": math.cos(thr),
                  "sin_theta_ref": math.sin(thr), "v_ref": rng.uniform(*g.reference_speed),
                  "omega_ref": rng.uniform(-g.omega_max, g.omega_max),
                  "omega_gyro": rng.uniform(-g.omega_max, g.omega_max),
                  "fix_valid": float(rng.random() < 0.5),
                  "fix_age": rng.uniform(0, ranges.FIX_AGE_MAX)}
        state = {"a_hat_L": rng.uniform(g.a_min, g.a_max), "a_hat_R": rng.uniform(g.a_min, g.a_max),
                 "alpha": z3 - g.L * X, "beta": z4 - g.L * Y,
                 "X_prev": rng.uniform(lo, hi), "Y_prev": rng.uniform(lo, hi),
                 "v_prev": rng.uniform(-g.v_max, g.v_max),
                 "omega_prev": rng.uniform(-g.omega_max, g.omega_max),
                 "cos_theta_hat_prev": math.cos(th), "sin_theta_hat_prev": math.sin(th)}
        status, outs, nxt = step.run(inputs, state, params)
        assert status >= 0
        values = {**outs, **{f"next_{k}": v for k, v in nxt.items()}}
        for name, b in res["outputs"].items():
            tol = 1e-9 * max(1.0, abs(b["max_abs"]))
            assert b["low"] - tol <= values[name] <= b["high"] + tol, name


def test_dump_gains_round_trips(tmp_path):
    from wmrslip.config.gains import dump_gains

    g = dataclasses.replace(load_gains(), k1=1e-40, law="composite", position=(-3.5, 7.25))
    path = tmp_path / "g.toml"
    path.write_text(dump_gains(g, "line one\nline two"))
    assert path.read_text().startswith("# line one\n# line two\n\n[robot]\n")
    assert load_gains(path) == g
