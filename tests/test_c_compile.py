"""gcc and clang compile every generated .c with the strict warning set; the
step's objects need only libm and hold no writable data. The committed
generated/ and, rendered the same way, the bias-estimating observer's build
(issue 11) are both checked."""

import shutil
import subprocess

import pytest

from wmrslip.checks import strict as checks
from wmrslip.codegen.render import render_all, write
from wmrslip.config.gains import load_gains
from wmrslip.paths import generated
from wmrslip.program.step import Variant

GENERATED = generated()
TREES = ("generated", "bias")
# (source, include dirs), compiled in both trees. test_builds checks every
# law's plain-observer build; the step is compiled here too so that the bias
# variant's wmr.c gets the strict flags and the nm check.
UNITS = [("double/wmr.c", ["double"]), ("float/wmr.c", ["float"]), ("wmr_plant.c", ["."]),
         ("main.c", ["double", "."]), ("main.c", ["float", "."])]
COMPILERS = [pytest.param(cc, marks=pytest.mark.skipif(shutil.which(cc) is None,
                                                        reason=f"{cc} not installed"))
             for cc in ("gcc", "clang")]


@pytest.fixture(scope="module", params=TREES)
def tree(request, tmp_path_factory):
    """The folder of generated files: the committed one, or the composite
    law's build with the bias observer rendered into a temporary folder."""
    if request.param == "generated":
        return GENERATED
    out = tmp_path_factory.mktemp("bias")
    write(render_all(load_gains(), Variant("composite", "bias")), out)
    return out


def compile_unit(cc, src, includes, obj, tree=GENERATED):
    assert checks.compile_strict(cc, tree / src, [tree / i for i in includes], obj) == ""


@pytest.mark.parametrize("cc", COMPILERS)
@pytest.mark.parametrize("src,includes", UNITS, ids=[f"{s}-{i[0]}" for s, i in UNITS])
def test_compiles_clean(cc, src, includes, tmp_path, tree):
    compile_unit(cc, src, includes, tmp_path / "x.o", tree)


@pytest.mark.parametrize("cc", COMPILERS)
@pytest.mark.parametrize("src,includes", UNITS[:3], ids=[s for s, _ in UNITS[:3]])
def test_only_libm_and_no_writable_data(cc, src, includes, tmp_path, tree):
    obj = tmp_path / "x.o"
    compile_unit(cc, src, includes, obj, tree)
    out = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, check=True)
    assert out.stdout.split(), "expected at least sin/cos from libm"
    assert checks.symbol_findings(obj) == []


def test_symbol_check_catches_writable_data_and_foreign_symbols(tmp_path):
    """The nm rules do fail: a static counter (writable data), a call outside
    libm and an export without the wmr_ prefix are each named."""
    src = tmp_path / "bad.c"
    src.write_text("#include <stdio.h>\nstatic int calls;\n"
                   "int wmr_count(void) { calls++; return puts(\"x\") + calls; }\n"
                   "int helper(void) { return 1; }\n")
    obj = tmp_path / "bad.o"
    subprocess.run(["gcc", "-c", str(src), "-o", str(obj)], check=True)
    found = " | ".join(checks.symbol_findings(obj))
    assert "writable data calls" in found and "undefined symbol puts" in found
    assert "exported helper" in found and "wmr_count" not in found


def test_step_findings_of_a_clean_and_a_broken_folder(tmp_path):
    """step_findings (what tune --generate runs) passes the committed step
    and names the unit and the compiler of a warning."""
    assert checks.step_findings(GENERATED) == []
    out = tmp_path / "gen"
    shutil.copytree(GENERATED, out, ignore=shutil.ignore_patterns("example_*"))
    c = out / "double" / "wmr.c"
    c.write_text(c.read_text() + "\nint wmr_unused_fn(int x) { int y; return x; }\n")
    found = checks.step_findings(out)
    assert found and all(f.startswith("double/wmr.c") for f in found), found
    assert any(", gcc: " in f for f in found)


@pytest.mark.parametrize("real", ["double", "float"])
def test_committed_step_is_a_checked_build(real):
    from wmrslip.codegen.render import source_dir

    src = source_dir(Variant(load_gains().law, "plain", real))
    for name in ("wmr.h", "wmr.c"):
        assert (GENERATED / real / name).read_bytes() == (src / name).read_bytes(), name


def test_example_builds_and_runs(tmp_path, tree):
    out = tmp_path / "gen"
    shutil.copytree(tree, out, ignore=shutil.ignore_patterns("example_*"))
    subprocess.run(["make", "-s", "-C", str(out)], check=True, capture_output=True)
    for variant in ("double", "float"):
        csv = subprocess.run([str(out / f"example_{variant}")], capture_output=True, text=True,
                             check=True).stdout.splitlines()
        header = csv[0].split(",")
        last = dict(zip(header, map(float, csv[-1].split(",")), strict=True))
        # The paper's straight line: after 20 s the robot tracks the reference.
        assert abs(last["X"] - last["X_r"]) < 0.2 and abs(last["Y"] - last["Y_r"]) < 0.2
        assert len(csv) == 202


@pytest.mark.cross
def test_cortex_m4f_build_has_no_data_or_bss():
    from wmrslip.checks.size import measure

    for law, observer in (("derived", "plain"), ("composite", "plain"), ("composite", "bias")):
        m = measure(Variant(law, observer, "float"))
        assert m["data"] == 0 and m["bss"] == 0
        step = m["functions"]["wmr_step"]
        assert 0 < step["text"] < m["text"] < 8192 and 0 < step["stack"] < 512
