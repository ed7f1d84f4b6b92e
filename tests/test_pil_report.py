"""The report's PIL section comes from the result `make pil` saved, never
from a new emulator run, and refuses a result measured on other sources."""

import json

import pytest

from wmrslip.cli import main as cli
from wmrslip.config.base import ConfigError
from wmrslip.harness import pil_replay as hpil


@pytest.fixture
def no_run(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("the report must not run the PIL")

    monkeypatch.setattr(hpil, "replay", refuse)
    monkeypatch.setattr(hpil.pil, "run", refuse)
    monkeypatch.setattr(hpil.pil, "target_size", refuse)
    monkeypatch.setattr(hpil, "replay_ekf", refuse)
    monkeypatch.setattr(hpil.pil, "run_ekf", refuse)


def _saved(tmp_path, **changes):
    doc = {"sources": hpil.sources(), "skipped": [], "duration": None, "ok": True,
           "runs": [{"case": case, "law": law, "observer": "plain", "steps": 123456 + i,
                     "fixes": 99 + i, "mismatches": 0, "fields": [], "init_identical": True,
                     "loop_differs": 0, "text": 700 + i, "stack": 40}
                    for i, (case, (_, law, _)) in enumerate(hpil.CASES.items())]}
    doc.update(changes)
    path = tmp_path / "pil.json"
    path.write_text(json.dumps(doc))
    return path


def test_report_section_reads_the_saved_result(tmp_path, no_run):
    text = "\n".join(hpil.report_section(_saved(tmp_path)))
    for i, (case, (_, law, _)) in enumerate(hpil.CASES.items()):
        assert f"| {case} ({law}, plain) | {123456 + i} | {99 + i} | 0 | {700 + i} B / 40 B" \
            in text


def test_report_section_shows_the_ekf_row_and_its_libm(tmp_path, no_run):
    ekf = {"steps": 100500, "loop_steps": 100000, "mismatches": 0, "fields": [],
           "loop_differs": 0, "flags": {"FLAG_FIX_USED": 1001, "FLAG_FIX_GATED": 3,
                                        "FLAG_SWITCH": 34}, "refused": 3,
           "libm_calls": [303512, 303512], "libm_arguments_differing": 0,
           "libm_results_differing": 21167, "libm_ulp_max": 1, "own_libm_steps_differing": 9,
           "own_libm_max_difference": {"X": 2e-5, "Y": 1e-5, "theta": 3.2e-5, "u_L": 9e-5,
                                       "u_R": 1.1e-4, "b_g": 2e-5},
           "text": 5754, "stack": 264}
    text = "\n".join(hpil.report_section(_saved(tmp_path, ekf=ekf)))
    assert "| the EKF (wmr_ekf_step) | 100500 | 1001 used | 0 | 5754 B / 264 B" in text
    assert "then 500 samples of fixes moved 3 m and 3 refused inputs: in all 1001 fixes " \
        "used, 3 gated, 34 switch alarms" in text
    assert "in 21167 of them, by at most 1 ulp" in text
    assert "within 0.00011 of the host's in u_L, u_R and 3.2e-05 rad" in text
    # a result saved before the EKF was replayed has no EKF row
    assert "wmr_ekf_step" not in "\n".join(hpil.report_section(_saved(tmp_path)))


def test_ulp_distance_counts_the_floats_between_two_values():
    import numpy as np

    def ulps(a, b):
        bits = np.array([a, b], dtype=np.float32).view("<u4")
        return int(abs(hpil.pil._ordered(bits[:1]) - hpil.pil._ordered(bits[1:]))[0])

    one = np.float32(1.0)
    assert ulps(one, np.nextafter(one, np.float32(2))) == 1
    assert ulps(np.float32(-0.0), np.float32(0.0)) == 0
    tiny = np.float32(1e-45)  # the smallest subnormal: -tiny, -0, +0, tiny
    assert ulps(-tiny, tiny) == 2
    assert ulps(np.float32(-1.0), np.float32(1.0)) == 2 * 0x3F800000


def test_report_section_without_a_result_or_with_a_stale_one(tmp_path, no_run):
    assert "Not measured for this report" in "\n".join(hpil.report_section(None))
    stale = _saved(tmp_path, sources={case: "src-0" for case in hpil.CASES})
    text = "\n".join(hpil.report_section(stale))
    assert "measured on other sources" in text and "123456" not in text
    skipped = _saved(tmp_path, skipped=["qemu-system-arm"])
    assert "Skipped: missing Debian package(s) qemu-system-arm" in \
        "\n".join(hpil.report_section(skipped))


def test_report_section_refuses_a_malformed_result(tmp_path, no_run):
    bad = tmp_path / "pil.json"
    bad.write_text('{"runs": []}')
    with pytest.raises(ConfigError, match="cannot read PIL results"):
        hpil.report_section(bad)


@pytest.mark.emulator
def test_make_pil_save_round_trips_into_the_report(tmp_path, capsys):
    out = tmp_path / "pil.json"
    assert cli.main(["check", "pil", "--duration", "1.0", "--save", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["ok"] and [r["case"] for r in doc["runs"]] == list(hpil.CASES)
    assert all(r["steps"] > 0 and r["mismatches"] == 0 for r in doc["runs"])
    assert all(r["probes"] > 0 and r["probe_mismatches"] == 0 and r["probe_errors"] == []
               for r in doc["runs"])
    assert doc["ekf"]["steps"] > doc["ekf"]["loop_steps"] > 0 and doc["ekf"]["mismatches"] == 0
    text = "\n".join(hpil.report_section(out))
    assert all(f"| {r['case']} ({r['law']}, {r['observer']}) | {r['steps']} | {r['fixes']} | 0 |"
               in text for r in doc["runs"])
    assert f"| the EKF (wmr_ekf_step) | {doc['ekf']['steps']} |" in text
