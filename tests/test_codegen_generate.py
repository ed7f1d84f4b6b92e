"""Regeneration is byte-identical to the committed generated/ and the CLI's
--check notices any difference."""

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import jinja2
import pytest

from wmrslip.codegen.context import design_hash
from wmrslip.codegen.render import FILES, environment, render_all
from wmrslip.config.gains import load_gains
from wmrslip.program.ranges import admissible
from wmrslip.program.step import Variant

REPO = Path(__file__).resolve().parent.parent
GENERATED = REPO / "generated"


@pytest.fixture(scope="module")
def files():
    return render_all(load_gains())


def cli(*args):
    return subprocess.run([sys.executable, "-m", "wmrslip.cli", "generate", *args],
                          capture_output=True, text=True, cwd=REPO)


def test_regeneration_is_byte_identical(files):
    for rel, text in files.items():
        assert (GENERATED / rel).read_bytes() == text.encode(), f"{rel} is stale: make generate"


def test_generate_into_tmp_then_check(tmp_path):
    out = tmp_path / "gen"
    assert cli("--out", str(out)).returncode == 0
    for rel in render_all(load_gains()):
        assert (out / rel).read_bytes() == (GENERATED / rel).read_bytes()
    assert cli("--check", str(out)).returncode == 0


def test_check_fails_on_a_changed_or_missing_file(tmp_path):
    out = tmp_path / "gen"
    shutil.copytree(GENERATED, out)
    wmr_c = out / "double" / "wmr.c"
    text = wmr_c.read_text()
    assert "wmr_error(in, s, WMR_ERR_OBSERVER)" in text
    wmr_c.write_text(text.replace("wmr_error(in, s, WMR_ERR_OBSERVER)", "0"))
    proc = cli("--check", str(out))
    assert proc.returncode == 1 and "differs: double/wmr.c" in proc.stderr
    wmr_c.unlink()
    proc = cli("--check", str(out))
    assert proc.returncode == 1 and "missing: double/wmr.c" in proc.stderr


def test_check_reports_extra_files_and_out_removes_only_what_it_wrote(tmp_path):
    out = tmp_path / "gen"
    shutil.copytree(GENERATED, out)
    # a file an earlier generate wrote (its manifest lists it) that is no longer generated
    (out / "old").mkdir()
    (out / "old" / "wmr_old.c").write_text("/* from an earlier layout */\n")
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["files"]["old/wmr_old.c"] = "0" * 64
    (out / "manifest.json").write_text(json.dumps(manifest))
    # the user's own files, which the manifest does not list
    (out / "notes.txt").write_text("x\n")
    (out / "sub").mkdir()
    (out / "sub" / "mine.c").write_text("int mine;\n")
    proc = cli("--check", str(out))
    assert proc.returncode == 1
    assert "extra: old/wmr_old.c" in proc.stderr and "extra: notes.txt" in proc.stderr
    (out / "example_double").write_text("binary\n")  # a build product the .gitignore names
    proc = cli("--out", str(out))
    assert proc.returncode == 0 and "removed 1 stale: old/wmr_old.c" in proc.stdout
    assert not (out / "old").exists()
    assert (out / "notes.txt").read_text() == "x\n"
    assert (out / "sub" / "mine.c").read_text() == "int mine;\n"
    assert (out / "example_double").exists()
    (out / "notes.txt").unlink()
    shutil.rmtree(out / "sub")
    assert cli("--check", str(out)).returncode == 0


def test_out_refuses_a_non_empty_folder_without_a_manifest(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("x\n")
    proc = cli("--out", str(out))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "no generated manifest.json" in proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    # a manifest that is not one is no manifest either
    (out / "manifest.json").write_text("not json\n")
    assert cli("--out", str(out)).returncode == 2
    assert (out / "notes.txt").exists()
    # an empty folder is fine
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli("--out", str(empty)).returncode == 0


def test_one_law_per_build_and_paper_printed_only_by_name(tmp_path):
    # the paper's gains with the composite law: a sampled loop that is not
    # Schur stable is refused; the tuned gains' composite build is not
    refused = cli("--out", str(tmp_path / "c"), "--law", "composite")
    assert refused.returncode == 2 and "not Schur stable" in refused.stderr
    assert cli("--out", str(tmp_path / "c"), "--law", "composite", "--gains",
               str(REPO / "scenarios" / "gains_tuned.toml")).returncode == 0
    h = (tmp_path / "c" / "double" / "wmr.h").read_text()
    c = (tmp_path / "c" / "double" / "wmr.c").read_text()
    params_struct = h.split("wmr_params;")[0].rsplit("typedef struct {", 1)[1]
    assert '#define WMR_LAW_NAME "composite"' in h and " law;" not in params_struct
    assert "->law" not in c and "WMR_LAW_" not in c
    # the default build is the gains file's law, never the printed (20) by default
    default = (GENERATED / "double" / "wmr.h").read_text()
    assert f'#define WMR_LAW_NAME "{load_gains().law}"' in default
    text = (REPO / "scenarios" / "gains_paper.toml").read_text()
    gains = tmp_path / "printed.toml"
    gains.write_text(re.sub(r'law = "\w+"', 'law = "paper_printed"', text))
    proc = cli("--out", str(tmp_path / "p"), "--gains", str(gains))
    assert proc.returncode == 2 and "--law paper_printed" in proc.stderr
    assert cli("--out", str(tmp_path / "p"), "--gains", str(gains), "--law",
               "paper_printed").returncode == 0


def test_bad_gains_file_is_a_config_error(tmp_path):
    bad = tmp_path / "g.toml"
    bad.write_text("[robot]\nb = -1\n")
    proc = cli("--out", str(tmp_path / "x"), "--gains", str(bad))
    assert proc.returncode == 2 and "robot" in proc.stderr


def test_gains_reach_params_default(tmp_path):
    text = (REPO / "scenarios" / "gains_paper.toml").read_text()
    gains = tmp_path / "g.toml"
    gains.write_text(text.replace("k1 = 2.0", "k1 = 2.5"))
    assert cli("--out", str(tmp_path / "x"), "--gains", str(gains)).returncode == 0
    assert "p->k1 = 2.5;" in (tmp_path / "x" / "double" / "wmr.c").read_text()
    assert "p->k1 = 2.5F;" in (tmp_path / "x" / "float" / "wmr.c").read_text()


def test_preamble_and_no_machine_specifics(files):
    h = design_hash(Variant(load_gains().law))
    for rel, text in files.items():
        if rel == "manifest.json":
            continue
        head = "\n".join(text.splitlines()[:4])
        template = next(t for t, p, _ in FILES if p == rel)
        assert "Generated by wmrslip" in head and "do not edit" in head
        assert template in head and h in head
    for rel, text in files.items():
        assert str(REPO) not in text and "/home/" not in text and "/tmp" not in text
        assert not re.search(r"20\d\d-\d\d-\d\d", text), rel  # no timestamps
        assert "sympy" not in text.lower() or rel == "manifest.json"


def test_total_ops_and_deterministic_temporaries(files):
    for rel in ("double/wmr.c", "float/wmr.c", "wmr_plant.c"):
        text = files[rel]
        assert re.search(r"Total ops: \d+", text)
        tmps = [int(n) for n in re.findall(r"const \w+ _tmp(\d+) =", text)]
        assert tmps and sorted(tmps) == list(range(len(tmps)))  # each once, none skipped


def test_float_variant_differs_only_in_real_type(files):
    d, f = files["double/wmr.h"], files["float/wmr.h"]
    # The API differs only in wmr_real, its largest finite value and the
    # parameter ranges derived from it.
    ranged = {real: admissible(real) for real in ("double", "float")}
    for name, r in ranged["double"].items():
        for end, x in (("MIN", r.low), ("MAX", r.high)):
            fx = getattr(ranged["float"][name], end.replace("MIN", "low").replace("MAX", "high"))
            d = d.replace(f"#define WMR_{name.upper()}_{end} ({x!r})",
                          f"#define WMR_{name.upper()}_{end} ({fx!r}F)")
    assert (d.replace("typedef double wmr_real;", "typedef float wmr_real;")
            .replace("#define WMR_REAL_MAX DBL_MAX", "#define WMR_REAL_MAX FLT_MAX")) == f
    # Every intermediate is wmr_real: the sources differ only in literals'
    # F suffixes and libm's f suffixes.
    c, cd = files["float/wmr.c"], files["double/wmr.c"]
    assert "double" not in c and "float" not in cd.replace("float.h", "")
    assert "sqrtf(" in c and "sqrt(" not in c.replace("sqrtf(", "")
    assert re.search(r"\d\.\d+F\b", c) and not re.search(r"\d\.\d+(?![\dFe])", c)
    unsuffixed = re.sub(r"(\d[\d.]*(?:e[-+]?\d+)?)F\b", r"\1", c)
    unsuffixed = re.sub(r"\b(sqrt|fabs|cos|sin|atan2)f\(", r"\1(", unsuffixed)
    assert unsuffixed == cd


def test_manifest_is_sorted_and_hashes_files(files):
    manifest = json.loads(files["manifest.json"])
    assert files["manifest.json"] == json.dumps(manifest, sort_keys=True, indent=1) + "\n"
    assert manifest["design_hash"] == design_hash(Variant(load_gains().law))
    assert set(manifest["files"]) == set(files) - {"manifest.json"}
    assert {"context_hash", "gains_hash", "context"} <= set(manifest)


def test_templates_are_strict():
    env = environment()
    assert env.undefined is jinja2.StrictUndefined
    assert env.trim_blocks and env.lstrip_blocks and env.keep_trailing_newline
    with pytest.raises(jinja2.UndefinedError):
        env.from_string("{{ missing }}").render()
    for t in (REPO / "codegen" / "templates").glob("*.j2"):
        tags = re.findall(r"{%-?\s*(\w+)", t.read_text())
        assert set(tags) <= {"for", "endfor", "include"}, t.name  # no logic beyond loops


def test_the_split_runs_once_per_build_not_per_real_type(monkeypatch):
    from wmrslip.codegen import context
    from wmrslip.codegen.ctypes_api import structs
    from wmrslip.program import hoist as split
    from wmrslip.program.evaluate import compiled_step

    calls = []
    real_configure = split.configure
    monkeypatch.setattr(split, "configure", lambda step: calls.append(step.law)
                        or real_configure(step))
    for cached in (split.configured, context._lowered, compiled_step, structs):
        cached.cache_clear()
    ctx = context.render_context(load_gains(), Variant("derived"))
    assert set(ctx["variants"]) == {"double", "float"}
    compiled_step(Variant("derived"))
    structs(Variant("derived", "plain", "double"))
    structs(Variant("derived", "plain", "float"))
    assert calls == ["derived"]


def test_printer_prints_a_flag_only_when_declared():
    """A 0/1 flag prints as (x != 0) only when declared one; a symbol that is
    neither real nor integer is an error (it was printed as a flag, which
    turned wmr_heading into an atan2 of two 0/1 values)."""
    import sympy as sp

    from wmrslip.codegen.printer import printer

    pr = printer("double", {"x": "out->x"}, flags={"f"})
    assert pr.doprint(sp.atan2(sp.Symbol("x", real=True), sp.Symbol("f"))) == \
        "atan2(out->x, (f != 0))"
    with pytest.raises(ValueError, match="neither real"):
        pr.doprint(sp.Symbol("x"))
