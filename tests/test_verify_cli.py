"""`wmrslip verify`: exit status, JSON schema, and bad gains files."""

import json
import subprocess
import sys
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
    # the paper's gains fail the sampled claim (an erratum, origin "paper"), yet the
    # design's own claims hold, so verify exits 0; each point's certified bound is
    # no smaller than its floating-point radius
    (schur,) = [c for c in out["claims"] if c["id"] == "sampled.schur_stable"]
    assert schur["origin"] == "paper" and schur["holds"] is False
    points = out["sampled"]["analysis"]["points"]
    assert points and all(p["radius_upper"] >= p["radius"] > 1.0 for p in points if p["feasible"])
    assert set(out["update_laws"]) == {"derived", "composite"}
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


TWO_PROCESSES = """
import json, os, sys
from wmrslip import verification as v
from wmrslip.config.gains import load_gains
from wmrslip.paths import PAPER_GAINS
gains, forked, real_pool = load_gains(PAPER_GAINS), [], v._fork_pool
def pool():
    p = real_pool()
    forked.append(p is not None)
    return p
v._fork_pool = pool
os.environ["WMRSLIP_CACHE"] = sys.argv[1] + "/two"
two = v._run_verification(gains, "gains")
v._fork_pool = lambda: None
os.environ["WMRSLIP_CACHE"] = sys.argv[1] + "/one"
one = v._run_verification(gains, "gains")
print(json.dumps({"forked": forked, "two": two, "one": one}, default=str))
"""


def test_the_second_process_changes_nothing(tmp_path):
    """verify runs the symbolic claims in a forked second process when they
    are not on disk: the same claims, in the same order, and the same
    sampled figures as with everything in one process. In a fresh
    interpreter: verify forks only a process without other threads, and
    this one may have some."""
    proc = subprocess.run([sys.executable, "-c", TWO_PROCESSES, str(tmp_path)],
                          capture_output=True, text=True, check=True)
    doc = json.loads(proc.stdout)
    two, one = doc["two"], doc["one"]
    assert doc["forked"] == [True]
    assert [c["id"] for c in two["claims"]] == [c["id"] for c in one["claims"]]
    assert two["claims"] == one["claims"] and two["sampled"] == one["sampled"]
    assert len(one["claims"]) > 50
