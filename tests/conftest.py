"""Shared fixtures and markers.

Markers for the tests that need a tool from Debian's packages (`make setup`
installs them with apt-get): `cross` (arm-none-eabi-gcc with newlib),
`emulator` (qemu-system-arm and the cross toolchain), `clang`, `cppcheck`,
`cmake`. A test so marked is skipped, with the package named, where the
tool is missing; `make test` on a set-up machine runs every one.
"""

import shutil

import pytest

from wmrslip import paths
from wmrslip.config.scenario import load_scenario

TOOLS = {"cross": ("arm-none-eabi-gcc",), "emulator": ("qemu-system-arm", "arm-none-eabi-gcc"),
         "clang": ("clang",), "cppcheck": ("cppcheck",), "cmake": ("cmake",)}


def pytest_configure(config):
    for marker, tools in TOOLS.items():
        config.addinivalue_line("markers", f"{marker}: needs {', '.join(tools)}")


def pytest_collection_modifyitems(config, items):
    for item in items:
        for marker, tools in TOOLS.items():
            missing = [t for t in tools if shutil.which(t) is None]
            if item.get_closest_marker(marker) and missing:
                item.add_marker(pytest.mark.skip(reason=f"needs {', '.join(missing)} "
                                                 "(make setup installs it)"))


@pytest.fixture(scope="session")
def scenarios_dir():
    """The shipped configuration folder (package data)."""
    return paths.SCENARIOS


@pytest.fixture
def scenario():
    """Load a shipped scenario by name, with run settings changed:
    `scenario("paper_line", duration=2.0, law="composite")`."""
    def load(name: str, **run):
        sc = load_scenario(paths.SCENARIOS / f"{name}.toml")
        return sc.with_run(**run) if run else sc
    return load
