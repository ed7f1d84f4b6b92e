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


def _saved(tmp_path, **changes):
    doc = {"sources": hpil.sources(), "skipped": [], "duration": None, "ok": True,
           "runs": [{"law": law, "steps": 123456 + i, "mismatches": 0, "fields": [],
                     "init_identical": True, "loop_differs": 0, "text": 700 + i, "stack": 40}
                    for i, law in enumerate(hpil.LAWS)]}
    doc.update(changes)
    path = tmp_path / "pil.json"
    path.write_text(json.dumps(doc))
    return path


def test_report_section_reads_the_saved_result(tmp_path, no_run):
    text = "\n".join(hpil.report_section(_saved(tmp_path)))
    for i, law in enumerate(hpil.LAWS):
        assert f"| {law} | {123456 + i} | 0 | {700 + i} B / 40 B" in text


def test_report_section_without_a_result_or_with_a_stale_one(tmp_path, no_run):
    assert "Not measured for this report" in "\n".join(hpil.report_section(None))
    stale = _saved(tmp_path, sources={law: "src-0" for law in hpil.LAWS})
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
    assert doc["ok"] and [r["law"] for r in doc["runs"]] == list(hpil.LAWS)
    assert all(r["steps"] > 0 and r["mismatches"] == 0 for r in doc["runs"])
    assert all(r["probes"] > 0 and r["probe_mismatches"] == 0 and r["probe_errors"] == []
               for r in doc["runs"])
    text = "\n".join(hpil.report_section(out))
    assert all(f"| {r['law']} | {r['steps']} | 0 |" in text for r in doc["runs"])
