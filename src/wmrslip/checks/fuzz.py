"""`make fuzz`: a bounded libFuzzer run of wmr_configure + wmr_step, each
update law and observer variant in double and float, and of the EKF peer's
wmr_ekf_configure + wmr_ekf_step in both, under AddressSanitizer +
UndefinedBehaviorSanitizer (any UB aborts). The targets, checks/csrc/
fuzz_target.c and fuzz_ekf_target.c, state the contracts they check."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

from wmrslip import paths
from wmrslip.codegen import ekf_lib
from wmrslip.codegen.build import CACHE, build_executable
from wmrslip.codegen.render import source_dir
from wmrslip.program.step import LAWS, OBSERVERS, Variant

TARGET = paths.FUZZ_TARGET
EKF_TARGET = paths.FUZZ_EKF_TARGET
FLAGS = ("-std=c99", "-g", "-O1", "-fsanitize=fuzzer,address,undefined",
         "-fno-sanitize-recover=all", "-fsanitize=float-cast-overflow")


def build(variant: Variant, cc: str = "clang", src: Path | None = None) -> Path:
    """The fuzzer of one build (`src`: a folder with wmr.h/wmr.c instead)."""
    src = src if src is not None else source_dir(variant)
    return build_executable([TARGET, src / "wmr.c"], [src], f"wmr_fuzz_{variant.name}", cc, FLAGS)


def build_ekf(real: str, cc: str = "clang", src: Path | None = None) -> Path:
    """The EKF peer's fuzzer (`src`: a folder with wmr_ekf.h/wmr_ekf.c instead)."""
    src = src if src is not None else ekf_lib.source_dir(real)
    return build_executable([EKF_TARGET, src / "wmr_ekf.c"], [src], f"wmr_ekf_fuzz_{real}", cc,
                            FLAGS)


def run(variant: Variant, runs: int, max_time: int, seed: int = 1,
        src: Path | None = None) -> int:
    """Executions run; raises CalledProcessError on a crash or contract failure."""
    return _fuzz(build(variant, src=src), runs, max_time, seed)


def run_ekf(real: str, runs: int, max_time: int, seed: int = 1, src: Path | None = None) -> int:
    """The same for the EKF peer."""
    return _fuzz(build_ekf(real, src=src), runs, max_time, seed)


def _fuzz(exe: Path, runs: int, max_time: int, seed: int) -> int:
    artifacts = CACHE / "fuzz-artifacts"  # crash inputs land here, not in the cwd
    artifacts.mkdir(parents=True, exist_ok=True)
    cmd = [str(exe), f"-runs={runs}", f"-max_total_time={max_time}", f"-seed={seed}",
           # inputs up to max_len from the first run: the target needs one
           # byte plus its params, inputs and state (~300 bytes in double),
           # and libFuzzer would otherwise grow its inputs slowly towards it
           "-max_len=512", "-len_control=0", "-print_final_stats=1",
           f"-artifact_prefix={artifacts}/"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-4000:])
        raise subprocess.CalledProcessError(proc.returncode, cmd)
    m = re.search(r"stat::number_of_executed_units:\s*(\d+)", proc.stderr)
    return int(m.group(1)) if m else -1


def report(runs: int = 1_000_000, max_time: int = 30, reals=None, laws=None,
           observers=None) -> int:
    """Fuzz every build asked for (default: all); one line per build."""
    if shutil.which("clang") is None:
        print("fuzz: skipped, clang (with libFuzzer) is not installed")
        return 0
    for obs in observers or list(OBSERVERS):
        for law in laws or list(LAWS):
            for real in reals or ["double", "float"]:
                name = f"{law} {real}" + ("" if obs == "plain" else f" observer {obs}")
                try:
                    n = run(Variant(law, obs, real), runs, max_time)
                except subprocess.CalledProcessError:
                    print(f"fuzz {name}: FAILED (see the sanitizer report above)")
                    return 1
                print(f"fuzz {name}: executions={n} crashes=0 (ASan+UBSan, contract checks)")
    for real in reals or ["double", "float"]:
        try:
            n = run_ekf(real, runs, max_time)
        except subprocess.CalledProcessError:
            print(f"fuzz ekf {real}: FAILED (see the sanitizer report above)")
            return 1
        print(f"fuzz ekf {real}: executions={n} crashes=0 (ASan+UBSan, contract checks)")
    return 0

