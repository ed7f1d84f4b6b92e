"""`wmrslip tune`: spec validation, the search, and the tuned gains file."""

import json
from pathlib import Path

import pytest

from wmrslip.design.config import ConfigError, dump_gains, load_gains
from wmrslip.design.verify import check_gains
from wmrslip.harness.cli import main
from wmrslip.harness.tune import load_spec, objective, tune

SCEN = Path(__file__).resolve().parent.parent / "scenarios"

SPEC = f'''name = "t"
scenarios = ["{SCEN / "circle_constant_slip.toml"}"]
objective = "rms_over_run"
[parameters]
gamma = [0.2, 5.0]
[search]
points = 3
sweeps = 1
'''


def _spec(tmp_path, text=SPEC):
    p = tmp_path / "spec.toml"
    p.write_text(text)
    return p


def test_dump_gains_round_trips(tmp_path):
    g = load_gains().replace(gamma=1.25, law="composite", wheel_limit=30.0)
    p = tmp_path / "g.toml"
    p.write_text(dump_gains(g, "header\nline two"))
    assert load_gains(p) == g
    assert p.read_text().startswith("# header\n# line two\n")


def test_search_never_worsens_and_output_is_valid(tmp_path, capsys):
    spec = load_spec(_spec(tmp_path))
    res = tune(spec)
    assert res["best"]["objective"] <= res["start"]["objective"]
    # the reported best is what the objective gives for those values
    assert objective(spec, res["best"]["values"]) == res["best"]["objective"]
    out = tmp_path / "tuned.toml"
    gen = tmp_path / "gen"
    assert main(["tune", str(_spec(tmp_path)), "--json", "--gains-out", str(out),
                 "--generate", str(gen)]) == 0
    doc = json.loads(capsys.readouterr().out)
    tuned = load_gains(out)
    assert tuned.gamma == pytest.approx(doc["best"]["values"]["gamma"])
    assert check_gains(tuned) == []
    assert f"p->gamma = {tuned.gamma!r}" in (gen / "double" / "wmr.c").read_text()


def test_candidates_violating_the_conditions_are_infinite(tmp_path):
    spec = load_spec(_spec(tmp_path))
    assert objective(spec, {"k1": -1.0}) == float("inf")


@pytest.mark.parametrize("edit, needle", [
    (("gamma = [0.2, 5.0]", "gamma = [5.0, 0.2]"), "0 < low < high"),
    (("gamma = [0.2, 5.0]", "gamma = [0.0, 5.0]"), "0 < low < high"),
    (("gamma = [0.2, 5.0]", "law = [1, 2]"), "law: not tunable"),
    (("gamma = [0.2, 5.0]", "Ts = [0.001, 0.002]"), "Ts: not tunable"),
    (("gamma = [0.2, 5.0]", "wheel_limit = [1, 30]"), "wheel_limit: not tunable"),
    (("gamma = [0.2, 5.0]", "zeta = [1, 2]"), "unknown key 'zeta'"),
    (('objective = "rms_over_run"', 'objective = "beauty"'), "objective"),
    (("points = 3", "points = 2"), "points"),
    (("sweeps = 1", "sweeps = 1\nextra = 2"), "unknown key 'extra'"),
    (('name = "t"', 'name = "t"\nfoo = 1'), "unknown key 'foo'"),
    (("[search]\npoints = 3\nsweeps = 1\n", ""), "missing section [search]"),
])
def test_bad_spec(tmp_path, edit, needle):
    with pytest.raises(ConfigError) as exc:
        load_spec(_spec(tmp_path, SPEC.replace(*edit)))
    assert needle in str(exc.value)


def test_bad_spec_cli_is_one_line(tmp_path, capsys):
    assert main(["tune", str(_spec(tmp_path, SPEC.replace("points = 3", "points = 1.5")))]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "points" in err[0]
