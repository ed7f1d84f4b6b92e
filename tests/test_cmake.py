"""The generated CMakeLists.txt as a drop-in: a parent project links
wmr::float and the EKF peer's wmr::ekf_float with add_subdirectory, the
examples are not built there; built on its own (top level) it builds the
examples."""

import shutil
import subprocess

import pytest

from wmrslip.paths import generated

GENERATED = generated()
pytestmark = pytest.mark.cmake

PARENT = """cmake_minimum_required(VERSION 3.13)
project(robot_firmware C)
add_subdirectory(third_party/wmr)
add_executable(app app.c)
target_link_libraries(app PRIVATE wmr::float wmr::ekf_float)
"""
APP = """#include "wmr.h"
#include "wmr_ekf.h"
int main(void)
{
    wmr_params p;
    wmr_config c;
    wmr_ekf_params ep;
    wmr_ekf_config ec;
    wmr_params_default(&p);
    wmr_ekf_params_default(&ep);
    return (wmr_configure(&p, &c) == WMR_OK && wmr_ekf_configure(&ep, &ec) == WMR_EKF_OK) ? 0 : 1;
}
"""


def _build(src, build):
    for cmd in (["cmake", "-S", str(src), "-B", str(build)], ["cmake", "--build", str(build)]):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr


def _copy(dst):
    shutil.copytree(GENERATED, dst, ignore=shutil.ignore_patterns("example_*", "build"))


def test_drop_in_from_a_parent_project(tmp_path):
    parent = tmp_path / "parent"
    _copy(parent / "third_party" / "wmr")
    (parent / "CMakeLists.txt").write_text(PARENT)
    (parent / "app.c").write_text(APP)
    _build(parent, tmp_path / "b")
    assert subprocess.run([str(tmp_path / "b" / "app")]).returncode == 0
    built = {p.name for p in (tmp_path / "b").rglob("example_*")}
    assert not built, built  # examples off below the top level


def test_top_level_builds_the_examples(tmp_path):
    _copy(tmp_path / "wmr")
    _build(tmp_path / "wmr", tmp_path / "b")
    assert (tmp_path / "b" / "example_float").is_file()
    assert (tmp_path / "b" / "example_double").is_file()
