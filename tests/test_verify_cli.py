"""`wmrslip verify`: exit status, JSON schema, and bad gains files."""

import json
from pathlib import Path

import pytest

from wmrslip.cli.main import main
from wmrslip.paths import PAPER_GAINS

PAPER = PAPER_GAINS.read_text()


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "gains.toml"
    p.write_text(text)
    return p


def test_json_schema_and_exit_zero(capsys):
    assert main(["verify", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"ok", "claims", "range", "sampled", "update_laws"} and out["ok"] is True
    for c in out["claims"]:
        assert set(c) == {"id", "paper_eq", "origin", "holds", "statement", "residual"}
        assert c["origin"] in ("design", "paper")
        assert isinstance(c["holds"], bool)
        assert (c["residual"] == "0") == c["holds"]
    assert any(c["origin"] == "paper" and not c["holds"] for c in out["claims"])


def test_human_report_lists_laws_and_summary(capsys):
    assert main(["verify"]) == 0
    text = capsys.readouterr().out
    assert "ERRATUM" in text and "d(ahat_L)/dt" in text and "summary:" in text


@pytest.mark.parametrize("edit, key", [
    (("k1 = 2.0", "k1 = -2.0"), "[control] k1"),
    (("k2 = 6.0", "k2 = -6.0"), "[control] k2"),
    (("rho_R = 20.0", "rho_R = -1.0"), "[adaptation] rho_R"),
    (("L = 1.2", "L = -1.2"), "[observer] L"),
])
def test_negative_gain_fails_naming_the_key(tmp_path, capsys, edit, key):
    path = _write(tmp_path, PAPER.replace(*edit))
    assert main(["verify", "--gains", str(path)]) == 1
    err = capsys.readouterr().err
    assert key in err


def test_too_long_sample_period_fails(tmp_path, capsys):
    path = _write(tmp_path, PAPER.replace("Ts = 0.001", "Ts = 0.05"))
    assert main(["verify", "--gains", str(path)]) == 1
    assert "[sampling] Ts" in capsys.readouterr().err


@pytest.mark.parametrize("text, needle", [
    ("[robot\nb = 1\n", "malformed TOML"),
    (PAPER.replace("k3 = 3.0", "k3 = \"three\""), "k3"),
    (PAPER.replace("k3 = 3.0", "k3 = 3.0\nk4 = 1.0"), "unknown key 'k4'"),
    (PAPER.replace("k3 = 3.0\n", ""), "missing key 'k3'"),
    (PAPER.replace("b = 0.5", "b = -0.5"), "[robot].b"),
    (PAPER.replace("b = 0.5", "b = nan"), "[robot].b"),
    (PAPER.replace("law = \"derived\"", "law = \"magic\""), "law"),
    (PAPER.replace("a_max = 5.0", "a_max = 0.5"), "a_min"),
    (PAPER + "\n[extra]\nx = 1\n", "unknown section [extra]"),
    (PAPER.replace("[sampling]", "[sampling_]"), "section"),
])
def test_malformed_gains_file(tmp_path, capsys, text, needle):
    path = _write(tmp_path, text)
    assert main(["verify", "--gains", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in err[0]


def test_missing_file(capsys):
    assert main(["verify", "--gains", "no/such/file.toml"]) == 2
    assert "no such file" in capsys.readouterr().err
