"""Every build (update law x real type) passes the checks the committed
generated/ does: strict gcc and clang, only libm undefined and no writable
data (nm), the C closed loop against the Python one; and the ctypes
structs are the header's, field by field."""

import re
import shutil
import subprocess

import pytest

from wmrslip.checks import strict as checks
from wmrslip.codegen.ctypes_api import structs
from wmrslip.codegen.render import source_dir
from wmrslip.config.scenario import load_scenario
from wmrslip.harness import crosscheck
from wmrslip.paths import SCENARIOS
from wmrslip.program.step import LAWS, Variant

SCEN = SCENARIOS
BUILDS = [(law, real) for law in LAWS for real in ("double", "float")]
IDS = [f"{a}-{b}" for a, b in BUILDS]
COMPILERS = [pytest.param(cc, marks=pytest.mark.skipif(shutil.which(cc) is None,
                                                        reason=f"{cc} not installed"))
             for cc in ("gcc", "clang")]


@pytest.mark.parametrize("cc", COMPILERS)
@pytest.mark.parametrize("law,real", BUILDS, ids=IDS)
def test_strict_compile_and_symbols(cc, law, real, tmp_path):
    src = source_dir(Variant(law, "plain", real))
    obj = tmp_path / "wmr.o"
    assert checks.compile_strict(cc, src / "wmr.c", [src], obj) == ""
    assert checks.symbol_findings(obj) == []
    rows = [line.split() for line in subprocess.run(
        ["nm", str(obj)], capture_output=True, text=True, check=True).stdout.splitlines()]
    exported = {r[2] for r in rows if len(r) == 3 and r[1] == "T"}
    assert exported == {"wmr_params_default", "wmr_configure", "wmr_init", "wmr_shift_origin",
                        "wmr_step", "wmr_heading", "wmr_e3"}


@pytest.mark.parametrize("law", list(LAWS))
def test_c_loop_matches_python_loop(law):
    sc = load_scenario(SCEN / "paper_circle.toml").with_run(duration=2.0, law=law)
    r = crosscheck.c_vs_python(sc)
    assert r["ok"] and r["same_stop"], r


def _header_structs(text):
    """{struct name: [(field, C type)]} of the typedef structs in a header."""
    out = {}
    for body, name in re.findall(r"typedef struct \{\n(.*?)\} (\w+);", text, re.S):
        out[name] = [tuple(reversed(m)) for m in re.findall(r"^\s*(\w+) (\w+);", body, re.M)]
    return out


@pytest.mark.parametrize("law,real", BUILDS, ids=IDS)
def test_ctypes_structs_are_the_headers(law, real):
    header = _header_structs((source_dir(Variant(law, "plain", real)) / "wmr.h").read_text())
    ctype = {"wmr_real": {"double": "c_double", "float": "c_float"}[real], "int32_t": "c_int"}
    for key, cls in structs(Variant(law, "plain", real)).items():
        fields = [(n, t.__name__) for n, t in cls._fields_]
        assert [(n, ctype[t]) for n, t in header[f"wmr_{key}"]] == fields, key
