"""Processor in the loop: one build of the float step on an emulated
Cortex-M4F (qemu-system-arm -M mps2-an386), bit for bit against the host.

The replay program (pil_c/replay.c) is compiled twice from the same
sources: for the host (gcc, -std=c99 -O2) and for the target
(arm-none-eabi-gcc, -std=c99 -Os, Cortex-M4F hard float, our vector table
and linker script, newlib's libm/libc, semihosting for file I/O). Both read
the same parameters, initial values and input sequence and write every
step's outputs and state; the comparison is of the raw bytes. -std=c99 (not
gnu99) turns off the contraction of a*b + c into a fused multiply-add on
both, which would round once instead of twice and break bit-identity.
"""

import ctypes
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wmrslip import paths
from wmrslip.checks.size import CC as TARGET_CC
from wmrslip.checks.size import M4F, NO_ERRNO, measure
from wmrslip.checks.size import TARGET_FLAGS as SIZE_FLAGS
from wmrslip.codegen.build import build_executable
from wmrslip.codegen.ctypes_api import structs
from wmrslip.codegen.flags import BASE_FLAGS
from wmrslip.codegen.render import source_dir

HERE = paths.PIL_C
QEMU = "qemu-system-arm"
MACHINE = "mps2-an386"
TARGET_FLAGS = (*SIZE_FLAGS, NO_ERRNO)
HOST_FLAGS = tuple(f for f in BASE_FLAGS if f != "-fPIC")
# The Debian packages the target build and run need.
PACKAGES = {TARGET_CC: "gcc-arm-none-eabi", QEMU: "qemu-system-arm"}


def missing() -> list[str]:
    """Debian packages missing for a PIL run (newlib: its libm.a for the target)."""
    out = [pkg for tool, pkg in PACKAGES.items() if shutil.which(tool) is None]
    if shutil.which(TARGET_CC) is not None:
        libm = subprocess.run([TARGET_CC, *M4F, "-print-file-name=libm.a"], capture_output=True,
                              text=True).stdout.strip()
        if not Path(libm).is_absolute():
            out.append("libnewlib-arm-none-eabi")
    return out


def _build(kind: str, src: Path, extra_flags=()) -> Path:
    sources = [HERE / "replay.c", src / "wmr.c"]
    if kind == "host":
        sources.append(HERE / "io_host.c")
        cc, flags, extra = "gcc", HOST_FLAGS, ["-lm"]
    else:
        sources.append(HERE / "startup.c")
        cc, flags = TARGET_CC, (*TARGET_FLAGS, *extra_flags)
        extra = ["-nostartfiles", "--specs=nano.specs", f"-T{HERE / 'link.ld'}",
                 "-Wl,--gc-sections", "-lm", "-lc", "-lgcc"]
    return build_executable(sources, [src, HERE], f"pil_{kind}", cc, flags, extra,
                            depends=[HERE / "link.ld"])


@dataclass
class PilResult:
    law: str
    steps: int
    mismatches: int          # steps where any output or state field differs in its bits
    fields_differing: list   # names of the fields that differed at least once
    host_status: tuple
    target_status: tuple
    init_identical: bool     # wmr_init (cos/sin from each platform's libm) bit-identical
    host: np.ndarray         # the host replay's records (out, state) per step


def write_inputs(path: Path, law: str, params: dict, init: tuple, state0: dict,
                 inputs: np.ndarray) -> None:
    """The replay's input file: wmr_params, init arguments, the state to
    start from, n, the inputs (rows in wmr_inputs field order), all as the
    float build's types."""
    S = structs(law, "plain", "float")
    with path.open("wb") as fh:
        fh.write(bytes(S["params"](**params)))
        fh.write(np.asarray(init, dtype=np.float32).tobytes())
        fh.write(bytes(S["state"](**state0)))
        fh.write(np.int32(len(inputs)).tobytes())
        fh.write(np.ascontiguousarray(inputs, dtype=np.float32).tobytes())


def _records(law: str, data: bytes):
    """(statuses, init state bytes, records) of a replay's output file."""
    S = structs(law, "plain", "float")
    rec = np.dtype([("out", np.dtype([(n, "<f4" if n != "status" else "<i4")
                                      for n, _ in S["outputs"]._fields_])),
                    ("state", np.dtype([(n, "<f4") for n, _ in S["state"]._fields_]))])
    n_state = ctypes.sizeof(S["state"])
    head = tuple(np.frombuffer(data[:8], dtype="<i4").tolist())
    return head, data[8:8 + n_state], np.frombuffer(data[8 + n_state:], dtype=rec)


def run(law: str, params: dict, init: tuple, state0: dict, inputs: np.ndarray,
        timeout: float = 600, target_flags=()) -> PilResult:
    """Replay `inputs` from `state0` on the host and on the emulated target
    (built with `target_flags` added); compare."""
    src = source_dir(law, "plain", "float")
    host, target = _build("host", src), _build("target", src, target_flags)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_inputs(folder / "pil_in.bin", law, params, init, state0, inputs)
        subprocess.run([str(host)], cwd=folder, check=True, timeout=timeout)
        host_out = (folder / "pil_out.bin").read_bytes()
        (folder / "pil_out.bin").unlink()
        subprocess.run([QEMU, "-M", MACHINE, "-nographic", "-monitor", "none", "-serial", "none",
                        "-semihosting-config", "enable=on,target=native", "-kernel", str(target)],
                       cwd=folder, check=True, timeout=timeout, capture_output=True)
        target_out = (folder / "pil_out.bin").read_bytes()
    hs, hi, h = _records(law, host_out)
    ts, ti, t = _records(law, target_out)
    if len(h) != len(inputs) or len(t) != len(inputs):
        raise RuntimeError(f"replay wrote {len(h)} (host) / {len(t)} (target) of {len(inputs)} "
                           "steps")
    raw_h = h.view(np.uint8).reshape(len(h), -1)
    raw_t = t.view(np.uint8).reshape(len(t), -1)
    differ = np.any(raw_h != raw_t, axis=1)
    fields = [f"{g}.{n}" for g in ("out", "state") for n in h.dtype[g].names
              if np.any(h[g][n].view("<u4") != t[g][n].view("<u4"))]
    return PilResult(law, len(inputs), int(np.count_nonzero(differ)), fields, hs, ts, hi == ti, h)


def target_size(law: str) -> dict:
    """Text and stack of wmr_step in the target build's flags."""
    m = measure("float", law, errno=False)
    return m["functions"]["wmr_step"]
