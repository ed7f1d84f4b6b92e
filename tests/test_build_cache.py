"""The compile cache of codegen/build.py: keyed lookups that do not re-run
the compiler."""

import subprocess

from wmrslip.codegen import build
from wmrslip.codegen.build import GENERATED, cache_key


def test_cache_key_asks_the_compiler_its_version_once(monkeypatch):
    calls = []
    real_run = subprocess.run

    def run(cmd, *a, **k):
        calls.append(list(cmd))
        return real_run(cmd, *a, **k)

    monkeypatch.setattr(build.subprocess, "run", run)
    build._compiler_id.cache_clear()
    src = [GENERATED / "double" / "wmr.c"]
    keys = {cache_key(src, [GENERATED / "double"], "gcc", build.BASE_FLAGS) for _ in range(3)}
    assert len(keys) == 1
    assert calls == [["gcc", "--version"]]
