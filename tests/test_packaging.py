"""The installed wheel works outside the repository: built from the source
tree, installed into a fresh virtual environment, and run from an empty
folder (the CLI's user loop and the Python API). The third-party
dependencies come from the development environment through a path entry,
so the test needs no network; `wmrslip` itself is only the wheel's."""

import json
import os
import subprocess
import sys
import sysconfig
import textwrap
import tomllib
import zipfile
from pathlib import Path

import pytest

from wmrslip.paths import checkout

REPO = checkout()


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(out), str(REPO)], check=True, capture_output=True)
    (whl,) = out.glob("wmrslip-*.whl")
    return whl


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> dict:
    """A fresh venv holding the wheel; an empty working folder; a fresh HOME
    (so the build cache is the user cache, not the checkout's)."""
    root = tmp_path_factory.mktemp("venv")
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    # without PYTHONPATH: a source tree on it would count as installed already
    clean = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q",
                    "--no-deps", str(wheel)], check=True, capture_output=True, env=clean)
    purelib = subprocess.run([str(py), "-c", "import sysconfig; "
                              "print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    # the dependencies, not wmrslip: a plain path entry does not run the
    # development environment's editable-install hook
    (Path(purelib) / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    work = root / "work"
    work.mkdir()
    home = root / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("WMRSLIP_CACHE", "PYTHONPATH")}
    env.update(HOME=str(home), XDG_CACHE_HOME=str(home / ".cache"))
    return {"py": py, "cli": venv / "bin" / "wmrslip", "work": work, "env": env, "home": home}


def _run(installed, *cmd, **kw):
    return subprocess.run([str(c) for c in cmd], cwd=installed["work"], env=installed["env"],
                          capture_output=True, text=True, timeout=900, **kw)


def test_wheel_has_one_top_level_package_and_its_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {n.split("/")[0] for n in names if ".dist-info" not in n.split("/")[0]} == {"wmrslip"}
    for need in ("wmrslip/scenarios/gains_paper.toml", "wmrslip/scenarios/paper_line.toml",
                 "wmrslip/codegen/templates/wmr.c.j2", "wmrslip/harness/csrc/batch.c",
                 "wmrslip/checks/csrc/pil/replay.c", "wmrslip/checks/csrc/pil/ekf_unit.c",
                 "wmrslip/checks/csrc/pil/pil_libm.h", "wmrslip/checks/csrc/bench/timing.h",
                 "wmrslip/checks/csrc/fuzz_target.c", "wmrslip/schemas/gains.schema.json",
                 "wmrslip/schemas/replay.schema.json", "wmrslip/scenarios/replay_husky.toml",
                 "wmrslip/data/logs/husky_gps_first200s.bag", "wmrslip/data/logs/README.md",
                 "wmrslip/py.typed"):
        assert need in names, need


def test_installed_package_is_the_wheel(installed):
    out = _run(installed, installed["py"], "-c", "import wmrslip; print(wmrslip.__file__)")
    assert out.returncode == 0, out.stderr
    assert str(REPO) not in out.stdout and "site-packages" in out.stdout


def test_cli_user_loop_outside_the_repo(installed):
    cli, work = installed["cli"], installed["work"]
    r = _run(installed, cli, "verify")
    assert r.returncode == 0, r.stderr
    assert "claims" in r.stdout.lower()
    r = _run(installed, cli, "generate", "--out", "gen")
    assert r.returncode == 0, r.stderr
    assert (work / "gen" / "double" / "wmr.c").read_text() == \
        (REPO / "generated" / "double" / "wmr.c").read_text()
    scenario = installed_scenario(installed, "paper_line.toml")
    r = _run(installed, cli, "simulate", scenario, "--json", "--no-compare")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["run"]["completed"] and doc["verdict"].startswith("converged")
    spec = installed_scenario(installed, "sweep_paper.toml")
    r = _run(installed, cli, "sweep", spec, "--runs", "4", "--workers", "1", "--json",
             "--no-progress")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["runs"] == 4
    # nothing was written into the working folder but what was asked for,
    # and the build cache is the user's
    assert sorted(p.name for p in work.iterdir()) == ["gen"]
    assert any((installed["home"] / ".cache" / "wmrslip").iterdir())


def installed_scenario(installed, name: str) -> str:
    r = _run(installed, installed["py"], "-c",
             f"from wmrslip import paths; print(paths.SCENARIOS / {name!r})")
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_python_api_outside_the_repo(installed):
    script = textwrap.dedent("""
        import json, wmrslip
        from wmrslip import paths
        v = wmrslip.verify()
        g = wmrslip.generate("api_gen", paths.SCENARIOS / "gains_tuned.toml",
                             variant=wmrslip.Variant("composite", "bias"))
        s = wmrslip.simulate(paths.SCENARIOS / "paper_circle_tuned.toml", compare=False)
        print(json.dumps({"ok": v.ok, "files": sorted(g.files), "law": g.variant.law,
                          "verdict": s.doc["verdict"].split(",")[0], "samples": len(s.result.t)}))
    """)
    r = _run(installed, installed["py"], "-c", script)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    step = [f"{real}/{f}" for real in ("double", "float")
            for f in ("wmr.c", "wmr.h", "wmr_ekf.c", "wmr_ekf.h")]
    files = sorted(step + [".gitignore", "CMakeLists.txt", "Makefile", "main.c",
                           "manifest.json", "wmr_plant.c", "wmr_plant.h"])
    assert doc == {"ok": True, "files": files, "law": "composite", "verdict": "converged",
                   "samples": doc["samples"]} and doc["samples"] > 1000
    header = (installed["work"] / "api_gen" / "double" / "wmr.h").read_text()
    assert '#define WMR_LAW_NAME "composite"' in header


def test_replay_of_the_shipped_log_outside_the_repo(installed):
    """The Husky sample and its configuration ship with the wheel: replay
    it with the defaults from an empty folder, through the CLI and the API."""
    log = _run(installed, installed["py"], "-c",
               "from wmrslip import paths; print(paths.HUSKY_LOG)").stdout.strip()
    assert str(REPO) not in log
    r = _run(installed, installed["cli"], "replay", log, "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    robot = tomllib.loads((REPO / "scenarios" / "replay_husky.toml").read_text())["robot"]
    assert doc["slip_observable"] and doc["config"]["b_m"] == robot["b"]
    assert doc["config"]["odometry_b_m"] == robot["odometry_b"]
    r = _run(installed, installed["py"], "-c", "import wmrslip; from wmrslip import paths; "
             "print(wmrslip.replay(paths.HUSKY_LOG).doc['stream']['samples'])")
    assert r.returncode == 0, r.stderr
    assert int(r.stdout.strip()) == doc["stream"]["samples"]
