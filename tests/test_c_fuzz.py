"""A short libFuzzer run of wmr_step under ASan+UBSan (make fuzz runs longer),
and a check that the fuzz target does catch a broken contract."""

import shutil
import subprocess

import pytest

from wmrslip.checks import fuzz
from wmrslip.codegen import ekf_lib
from wmrslip.codegen.render import source_dir
from wmrslip.program.step import LAWS, OBSERVERS, Variant

pytestmark = pytest.mark.clang


@pytest.mark.parametrize("observer", list(OBSERVERS))
@pytest.mark.parametrize("law", list(LAWS))
@pytest.mark.parametrize("real", ["double", "float"])
def test_short_fuzz_run(law, real, observer):
    assert fuzz.run(Variant(law, observer, real), runs=20_000, max_time=20) == 20_000


def _broken(tmp_path, old, new):
    src = tmp_path / "src"
    shutil.copytree(source_dir(Variant("composite", "plain", "double")), src)
    wmr_c = src / "wmr.c"
    text = wmr_c.read_text()
    assert text.count(old) == 1  # one mutation that compiles: a build error is no catch
    wmr_c.write_text(text.replace(old, new))
    return src


def test_fuzz_target_catches_nonzero_error_outputs(tmp_path):
    src = _broken(tmp_path, "        out->omega_L = 0.0;\n", "        out->omega_L = 1.0;\n")
    with pytest.raises(subprocess.CalledProcessError):
        fuzz.run(Variant("composite", "plain", "double"), runs=30_000, max_time=20, src=src)


def test_fuzz_target_catches_an_unreported_non_finite_input(tmp_path):
    # Without its input check the cold path would call a NaN input an
    # observer or output error.
    check = "        status = WMR_ERR_INPUT;\n    } else if (!isfinite(state_residue)) {\n"
    src = _broken(tmp_path, check, check.replace("WMR_ERR_INPUT", "otherwise"))
    with pytest.raises(subprocess.CalledProcessError):
        fuzz.run(Variant("composite", "plain", "double"), runs=30_000, max_time=20, src=src)


def test_fuzz_target_catches_a_wheel_command_beyond_the_limit(tmp_path):
    # A limited wheel 1 % beyond wheel_limit (the old factor limit/peak went
    # up to 2x beyond where it was subnormal): the limit must hold exactly.
    line = "        const wmr_real out_omega_L = omega_L_per_peak*wheel_gain;\n"
    src = _broken(tmp_path, line, line.replace("*wheel_gain;", "*wheel_gain*1.01;"))
    with pytest.raises(subprocess.CalledProcessError):
        fuzz.run(Variant("composite", "plain", "double"), runs=30_000, max_time=20, src=src)


def test_fuzz_target_catches_a_shift_that_misreports_the_state(tmp_path):
    # wmr_shift_origin calling a non-finite state an overflow (as it did)
    check = "    } else if (!isfinite(state)) {\n        status = WMR_ERR_STATE;\n"
    src = _broken(tmp_path, check, check.replace("WMR_ERR_STATE", "WMR_ERR_OUTPUT"))
    with pytest.raises(subprocess.CalledProcessError):
        fuzz.run(Variant("composite", "plain", "double"), runs=30_000, max_time=20, src=src)


@pytest.mark.parametrize("real", ["double", "float"])
def test_short_fuzz_run_of_the_ekf(real):
    assert fuzz.run_ekf(real, runs=20_000, max_time=20) == 20_000


def _broken_ekf(tmp_path, old, new):
    src = tmp_path / "src"
    shutil.copytree(ekf_lib.source_dir("double"), src)
    c_file = src / "wmr_ekf.c"
    text = c_file.read_text()
    assert text.count(old) == 1
    c_file.write_text(text.replace(old, new))
    return src


def test_ekf_fuzz_target_catches_nonzero_error_outputs(tmp_path):
    src = _broken_ekf(tmp_path, "        out->innovation_gyro = 0.0;\n",
                      "        out->innovation_gyro = 1.0;\n")
    with pytest.raises(subprocess.CalledProcessError):
        fuzz.run_ekf("double", runs=100_000, max_time=30, src=src)


def test_ekf_fuzz_target_catches_a_covariance_no_longer_positive_definite(tmp_path):
    # the fix update's X-Y covariance off by one: P stays symmetric with
    # positive variances (the step's own guard passes) but is not definite
    src = _broken_ekf(tmp_path, "s->P01 = fix_Pn_01;", "s->P01 = fix_Pn_01 + 1.0;")
    with pytest.raises(subprocess.CalledProcessError):
        fuzz.run_ekf("double", runs=100_000, max_time=30, src=src)
