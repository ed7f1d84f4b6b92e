"""The compile cache of codegen/build.py: keyed lookups that do not re-run
the compiler."""

import subprocess

from wmrslip.codegen import build, flags
from wmrslip.codegen.build import cache_key
from wmrslip.paths import generated

GENERATED = generated()


def test_cache_key_asks_the_compiler_its_version_once(monkeypatch):
    calls = []
    real_run = subprocess.run

    def run(cmd, *a, **k):
        calls.append(list(cmd))
        return real_run(cmd, *a, **k)

    monkeypatch.setattr(build.subprocess, "run", run)
    build._compiler_id.cache_clear()
    src = [GENERATED / "double" / "wmr.c"]
    keys = {cache_key(src, [GENERATED / "double"], "gcc", flags.BASE_FLAGS) for _ in range(3)}
    assert len(keys) == 1
    assert calls == [["gcc", "--version"]]


def test_build_executable_is_cached_and_never_leaves_a_partial_program(tmp_path):
    src = tmp_path / "hello.c"
    src.write_text("#include <stdio.h>\nint main(void) { puts(\"hi\"); return 0; }\n")
    cache = tmp_path / "cache"
    exe = build.build_executable([src], name="hello", flags=("-std=c99",), ldflags=(),
                                 cache=cache)
    assert subprocess.run([str(exe)], capture_output=True, text=True).stdout == "hi\n"
    mtime = exe.stat().st_mtime_ns
    assert build.build_executable([src], name="hello", flags=("-std=c99",), ldflags=(),
                                  cache=cache) == exe
    assert exe.stat().st_mtime_ns == mtime
    assert sorted(p.name for p in exe.parent.iterdir()) == ["hello"]  # no temporaries left
    # A compiler that writes part of its output and then fails: the cached
    # name must not exist afterwards (else the next lookup returns a broken
    # program), and nothing else is left in the cache folder.
    cc = tmp_path / "badcc"
    cc.write_text('#!/bin/sh\n[ "$1" = --version ] && { echo badcc 1; exit 0; }\n'
                  'while [ "$1" != "-o" ]; do shift; done\n'
                  'echo partial > "$2"\necho "badcc: broken" >&2\nexit 1\n')
    cc.chmod(0o755)
    build._compiler_id.cache_clear()
    try:
        build.build_executable([src], name="hello", cc=str(cc), flags=(), ldflags=(),
                               cache=cache)
    except RuntimeError as exc:
        assert "badcc: broken" in str(exc)
    else:
        raise AssertionError("a failed compile must raise")
    folders = [d for d in cache.iterdir() if d != exe.parent]
    assert len(folders) == 1 and list(folders[0].iterdir()) == []
