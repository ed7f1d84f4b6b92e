"""A short libFuzzer run of wmr_step under ASan+UBSan (make fuzz runs longer),
and a check that the fuzz target does catch a broken contract."""

import shutil
import subprocess

import pytest

from wmrslip.codegen import fuzz
from wmrslip.codegen.build import GENERATED

pytestmark = pytest.mark.skipif(shutil.which("clang") is None, reason="clang not installed")


@pytest.mark.parametrize("real", ["double", "float"])
def test_short_fuzz_run(real):
    assert fuzz.run(real, runs=30_000, max_time=20) == 30_000


def test_fuzz_target_catches_nonzero_error_outputs(tmp_path):
    gen = tmp_path / "gen"
    shutil.copytree(GENERATED / "double", gen / "double")
    wmr_c = gen / "double" / "wmr.c"
    text = wmr_c.read_text()
    assert "        out->omega_L = 0.0;\n" in text
    wmr_c.write_text(text.replace("        out->omega_L = 0.0;\n", "        out->omega_L = 1.0;\n"))
    with pytest.raises(subprocess.CalledProcessError):
        fuzz.run("double", runs=30_000, max_time=20, generated=gen)
