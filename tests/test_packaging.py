"""Installing the project puts one import package, wmrslip, into the user's
environment: the folders design/, codegen/, harness/ ship as wmrslip.design,
wmrslip.codegen, wmrslip.harness (pyproject.toml's package-dir mapping)."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(out), str(REPO)], check=True, capture_output=True)
    (whl,) = out.glob("wmrslip-*.whl")
    return whl


def test_wheel_has_one_top_level_package(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"wmrslip"}


def test_wheel_carries_the_subpackages_and_their_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for sub in ("design", "codegen", "harness"):
        assert f"wmrslip/{sub}/__init__.py" in names
    assert any(n.startswith("wmrslip/codegen/templates/") and n.endswith(".j2") for n in names)
    assert any(n.startswith("wmrslip/harness/csrc/") and n.endswith(".c") for n in names)
