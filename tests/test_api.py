"""The public Python API and its types: `Gains` holds exactly the keys of a
gains file, `Variant` refuses what no build is, the API functions return
what the CLI prints with --json."""

import dataclasses
import json
import typing

import pytest

import wmrslip
from wmrslip.cli import main as cli
from wmrslip.config.base import ConfigError
from wmrslip.config.gains import GAINS_SECTIONS, Gains, GainsFile, _flat_type, load_gains
from wmrslip.paths import SCENARIOS


def test_gains_fields_are_the_gains_file_keys_in_order_with_their_types():
    keys = [k for sec in GAINS_SECTIONS.values() for k in sec]
    fields = dataclasses.fields(Gains)
    assert [f.name for f in fields] == keys
    hints = typing.get_type_hints(Gains)
    for sec, sec_keys in GAINS_SECTIONS.items():
        model = GainsFile.model_fields[sec].annotation
        for k in sec_keys:
            want = _flat_type(model.model_fields[k].annotation)
            got = typing.get_origin(hints[k]) or hints[k]
            assert got is want, k


def test_variant_refuses_what_no_build_is():
    assert wmrslip.Variant() == wmrslip.Variant("composite", "plain", "double")
    for bad in ({"law": "pid"}, {"observer": "ekf9"}, {"real": "half"}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            wmrslip.Variant(**bad)
    g = load_gains(SCENARIOS / "gains_tuned.toml")
    assert wmrslip.Variant.of(g, "float") == wmrslip.Variant(g.law, g.variant, "float")


def test_verify_returns_the_cli_document(capsys):
    v = wmrslip.verify()
    assert v.ok is True and v.doc["ok"] is True
    assert "claims" in str(v).lower()
    assert cli.main(["verify", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(v.doc))


def test_verify_of_a_missing_gains_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        wmrslip.verify(tmp_path / "nope.toml")


def test_generate_refuses_a_folder_of_someone_elses_files(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="refusing to write"):
        wmrslip.generate(tmp_path)
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_generate_writes_the_variant_asked_for(tmp_path):
    g = wmrslip.generate(tmp_path / "gen", SCENARIOS / "gains_tuned.toml",
                         variant=wmrslip.Variant("composite", "bias"))
    assert "double/wmr.c" in g.files and "manifest.json" in g.files
    header = (tmp_path / "gen" / "double" / "wmr.h").read_text()
    assert '#define WMR_LAW_NAME "composite"' in header and 'variant "bias"' in header


def test_unknown_api_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        wmrslip.nothing  # noqa: B018


def test_generate_refuses_a_build_whose_sampled_loop_is_unstable(tmp_path):
    """The paper's gains with the composite law: the sampled loop at the
    line's converged motion has a spectral radius above 1 (verify's
    sampled.schur_stable), so no such build is written."""
    with pytest.raises(ConfigError, match="not Schur stable"):
        wmrslip.generate(tmp_path / "gen", variant=wmrslip.Variant("composite"))
    assert not (tmp_path / "gen").exists()
