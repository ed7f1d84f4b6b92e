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
from wmrslip.codegen import ekf_lib
from wmrslip.codegen.build import build_executable
from wmrslip.codegen.ctypes_api import structs
from wmrslip.codegen.flags import BASE_FLAGS
from wmrslip.codegen.render import source_dir
from wmrslip.program.step import Variant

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


def _build(kind: str, sources: list[Path], include: list[Path], name: str, extra_flags=(),
           depends=()) -> Path:
    """The replay program `name` from `sources` (beside the platform's I/O):
    for the host or for the target (with `extra_flags` added)."""
    if kind == "host":
        sources = [*sources, HERE / "io_host.c"]
        cc, flags, extra = "gcc", HOST_FLAGS, ["-lm"]
    else:
        sources = [*sources, HERE / "startup.c"]
        cc, flags = TARGET_CC, (*TARGET_FLAGS, *extra_flags)
        extra = ["-nostartfiles", "--specs=nano.specs", f"-T{HERE / 'link.ld'}",
                 "-Wl,--gc-sections", "-lm", "-lc", "-lgcc"]
    return build_executable(sources, [*include, HERE], f"{name}_{kind}", cc, flags, extra,
                            depends=[HERE / "link.ld", *depends])


def _run_target(program: Path, folder: Path, timeout: float) -> None:
    """Run a replay program on the emulated target, in `folder` (semihosting's files)."""
    subprocess.run([QEMU, "-M", MACHINE, "-nographic", "-monitor", "none", "-serial", "none",
                    "-semihosting-config", "enable=on,target=native", "-kernel", str(program)],
                   cwd=folder, check=True, timeout=timeout, capture_output=True)


@dataclass
class PilResult:
    law: str
    steps: int
    mismatches: int          # steps where any output or state field differs in its bits
    fields_differing: list   # names of the fields that differed at least once
    host_status: tuple
    target_status: tuple
    init_identical: bool     # wmr_init (cos/sin from each platform's libm) bit-identical
    host: np.ndarray         # the host replay's records (out, state, angles) per step
    target: np.ndarray       # the target's records
    defaults_identical: bool  # wmr_params_default bit-identical
    host_probes: np.ndarray  # the probes' results (PROBE_RESULT) on the host
    target_probes: np.ndarray
    probe_mismatches: int    # probes whose statuses, shifted state or step differ in bits


def _layout(cls) -> np.dtype:
    """The numpy layout of a float build's ctypes struct (every field 4
    bytes, int32_t or float: no padding)."""
    return np.dtype([(n, "<i4" if t is ctypes.c_int32 else "<f4") for n, t in cls._fields_])


def differences(host: np.ndarray, target: np.ndarray, groups) -> tuple[np.ndarray, list[str]]:
    """(per record: whether its `groups` differ in any bit; the
    "group.field" names that differ at least once) of two runs' records."""
    def raw(a):
        return np.concatenate([np.ascontiguousarray(a[g]).view(np.uint8).reshape(len(a), -1)
                               for g in groups], axis=1)

    def parts(a, g):  # a struct group field by field, an array group whole
        names = a.dtype[g].names
        return [(f"{g}.{n}", a[g][n]) for n in names] if names else [(g, a[g])]

    if not len(host):
        return np.zeros(0, dtype=bool), []
    fields = [name for g in groups
              for (name, x), (_, y) in zip(parts(host, g), parts(target, g), strict=True)
              if np.any(x.view("<u4") != y.view("<u4"))]
    return np.any(raw(host) != raw(target), axis=1), fields


def _dtypes(variant: Variant) -> dict[str, np.dtype]:
    """numpy layouts of the float build's structs and of replay.c's records."""
    S = structs(variant.with_real("float"))
    out, state, inputs, params = (_layout(S[k]) for k in ("outputs", "state", "inputs",
                                                            "params"))
    return {
        "params": params, "state": state,
        # replay.c: one step's record, a probe, a probe's result
        "record": np.dtype([("out", out), ("state", state), ("angles", "<f4", (2,))]),
        "probe": np.dtype([("state", state), ("in", inputs), ("shift", "<f4", (2,)),
                           ("init", "<f4", (3,))]),
        "probe_result": np.dtype([("status", "<i4", (3,)), ("init", state),
                                  ("shifted", state), ("out", out), ("stepped", state),
                                  ("angles", "<f4", (2,))]),
    }


def probe_array(variant: Variant, n: int) -> np.ndarray:
    """An empty array of n probes (replay.c's layout): fill in state, in,
    shift (dX, dY) and init (X0, Y0, heading guess)."""
    return np.zeros(n, dtype=_dtypes(variant)["probe"])


def write_inputs(path: Path, variant: Variant, params: dict, init: tuple, state0: dict,
                 inputs: np.ndarray, probes: np.ndarray | None = None) -> None:
    """The replay's input file: wmr_params, init arguments, the state to
    start from, n, the inputs (rows in wmr_inputs field order), m, the
    probes, all as the float build's types."""
    S = structs(variant.with_real("float"))
    probes = probe_array(variant, 0) if probes is None else probes
    with path.open("wb") as fh:
        fh.write(bytes(S["params"](**params)))
        fh.write(np.asarray(init, dtype=np.float32).tobytes())
        fh.write(bytes(S["state"](**state0)))
        fh.write(np.int32(len(inputs)).tobytes())
        fh.write(np.ascontiguousarray(inputs, dtype=np.float32).tobytes())
        fh.write(np.int32(len(probes)).tobytes())
        fh.write(np.ascontiguousarray(probes, dtype=_dtypes(variant)["probe"]).tobytes())


def _records(variant: Variant, data: bytes, n: int):
    """(statuses, init state bytes, default params bytes, n step records,
    probe results) of a replay's output file."""
    S = structs(variant.with_real("float"))
    t = _dtypes(variant)
    n_state, n_params = ctypes.sizeof(S["state"]), ctypes.sizeof(S["params"])
    head = tuple(np.frombuffer(data[:8], dtype="<i4").tolist())
    init_state, defaults = data[8:8 + n_state], data[8 + n_state:8 + n_state + n_params]
    at = 8 + n_state + n_params
    steps = min(n, (len(data) - at) // t["record"].itemsize)
    end = at + steps * t["record"].itemsize
    records = np.frombuffer(data[at:end], dtype=t["record"])
    probes = np.frombuffer(data[end:], dtype=t["probe_result"])
    return head, init_state, defaults, records, probes


def run(variant: Variant, params: dict, init: tuple, state0: dict, inputs: np.ndarray,
        timeout: float = 600, target_flags=(), probes: np.ndarray | None = None) -> PilResult:
    """Replay `inputs` from `state0`, then the `probes`, on the host and on
    the emulated target (built with `target_flags` added); compare."""
    src = source_dir(variant.with_real("float"))
    sources = [HERE / "replay.c", src / "wmr.c"]
    host = _build("host", sources, [src], "pil")
    target = _build("target", sources, [src], "pil", target_flags)
    probes = probe_array(variant, 0) if probes is None else probes
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_inputs(folder / "pil_in.bin", variant, params, init, state0, inputs, probes)
        subprocess.run([str(host)], cwd=folder, check=True, timeout=timeout)
        host_out = (folder / "pil_out.bin").read_bytes()
        (folder / "pil_out.bin").unlink()
        _run_target(target, folder, timeout)
        target_out = (folder / "pil_out.bin").read_bytes()
    hs, hi, hd, h, hp = _records(variant, host_out, len(inputs))
    ts, ti, td, t, tp = _records(variant, target_out, len(inputs))
    if len(h) != len(inputs) or len(t) != len(inputs):
        raise RuntimeError(f"replay wrote {len(h)} (host) / {len(t)} (target) of {len(inputs)} "
                           "steps")
    if len(hp) != len(probes) or len(tp) != len(probes):
        raise RuntimeError(f"replay wrote {len(hp)} (host) / {len(tp)} (target) of "
                           f"{len(probes)} probes")

    # the angles call atan2f, the platform's libm: compared by value, not here
    differ, fields = differences(h, t, ("out", "state"))
    probe_differ, _ = differences(hp, tp, ("status", "shifted", "out", "stepped"))
    return PilResult(variant.law, len(inputs), int(np.count_nonzero(differ)), fields, hs, ts,
                     hi == ti, h, t, hd == td, hp, tp, int(np.count_nonzero(probe_differ)))


def target_size(variant: Variant) -> dict:
    """Text and stack of wmr_step in the target build's flags."""
    m = measure(variant.with_real("float"), errno=False)
    return m["functions"]["wmr_step"]


# -- the EKF: replay_ekf.c, its sinf/cosf through pil_libm.c ------------------------------

EKF_SOURCES = ("replay_ekf.c", "pil_libm.c", "ekf_unit.c")
LIBM_CHUNK = 64  # pil_libm.c's records per read
LIBM_RECORD = np.dtype([("fn", "<u4"), ("arg", "<u4"), ("result", "<u4")])
LIBM_PAD = 0xFFFFFFFF  # the function of the records that pad the host's file to whole chunks


def ekf_dtypes() -> dict[str, np.dtype]:
    """numpy layouts of the float EKF's structs (every field 4 bytes: no padding)."""
    S = ekf_lib.structs("float")
    return {"params": _layout(S["params"]), "state": _layout(S["state"]),
            "inputs": _layout(S["inputs"]),
            "record": np.dtype([("out", _layout(S["outputs"])), ("state", _layout(S["state"]))])}


@dataclass
class EkfPilResult:
    steps: int
    mismatches: int          # steps where any output or state field differs in its bits
    fields_differing: list   # names of the fields that differed at least once
    configure_status: tuple  # wmr_ekf_configure on (host, target)
    defaults_identical: bool  # wmr_ekf_params_default bit-identical
    host: np.ndarray         # the host replay's records (out, state) per step
    target: np.ndarray
    libm_calls: tuple        # sinf/cosf calls on (host, target)
    libm_arguments_differing: int  # target calls whose function or argument was not the host's
    libm_results_differing: int    # calls where newlib's result is not glibc's
    libm_ulp_max: int        # the largest of those differences, in units in the last place
    own_libm: np.ndarray     # the target's records with its own sinf/cosf (no replay)


def _ordered(bits: np.ndarray) -> np.ndarray:
    """float32 bit patterns as integers in the order of their values."""
    b = bits.astype(np.int64)
    return np.where(b & 0x80000000, 0x80000000 - b, b)


def run_ekf(params: dict, state0: dict, inputs: np.ndarray, timeout: float = 600,
            target_flags=()) -> EkfPilResult:
    """Replay `inputs` (ekf_dtypes()["inputs"]) through the float EKF from
    `state0`, on the host (recording its sinf/cosf) and on the emulated
    target (given the host's sinf/cosf results); compare."""
    src = ekf_lib.source_dir("float")
    sources = [HERE / name for name in EKF_SOURCES]
    depends = [src / name for name in ekf_lib.SOURCES]
    host = _build("host", sources, [src], "pil_ekf", depends=depends)
    target = _build("target", sources, [src], "pil_ekf", target_flags, depends=depends)
    t = ekf_dtypes()
    S = ekf_lib.structs("float")
    head = (bytes(S["params"](**params)) + bytes(S["state"](**state0))
            + np.int32(len(inputs)).tobytes()
            + np.ascontiguousarray(inputs, dtype=t["inputs"]).tobytes())
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "pil_ekf_in.bin").write_bytes(head)
        subprocess.run([str(host)], cwd=folder, check=True, timeout=timeout)
        host_out = (folder / "pil_ekf_out.bin").read_bytes()
        recorded = np.frombuffer((folder / "pil_libm.bin").read_bytes(), dtype=LIBM_RECORD)
        pad = np.zeros(-len(recorded) % LIBM_CHUNK, dtype=LIBM_RECORD)
        pad["fn"] = LIBM_PAD
        (folder / "pil_libm.bin").write_bytes(recorded.tobytes() + pad.tobytes())
        (folder / "pil_ekf_out.bin").unlink()
        _run_target(target, folder, timeout)
        target_out = (folder / "pil_ekf_out.bin").read_bytes()
        own = np.frombuffer((folder / "pil_libm_own.bin").read_bytes(), dtype=LIBM_RECORD)
        for name in ("pil_ekf_out.bin", "pil_libm.bin", "pil_libm_own.bin"):
            (folder / name).unlink()
        _run_target(target, folder, timeout)  # no host record to read: newlib's own results
        own_libm_out = (folder / "pil_ekf_out.bin").read_bytes()

    def parse(data: bytes):
        n_params = t["params"].itemsize
        status = int(np.frombuffer(data[:4], "<i4")[0])
        records = np.frombuffer(data[4 + n_params:len(data) - 8], dtype=t["record"])
        return status, data[4:4 + n_params], records, tuple(np.frombuffer(data[-8:], "<i4"))

    hs, hd, h, (h_calls, _) = parse(host_out)
    ts, td, tr, (t_calls, t_differing) = parse(target_out)
    if len(h) != len(inputs) or len(tr) != len(inputs):
        raise RuntimeError(f"EKF replay wrote {len(h)} (host) / {len(tr)} (target) of "
                           f"{len(inputs)} steps")
    differ, fields = differences(h, tr, ("out", "state"))
    k = min(len(own), len(recorded))
    same_call = (own["fn"][:k] == recorded["fn"][:k]) & (own["arg"][:k] == recorded["arg"][:k])
    ulps = np.abs(_ordered(own["result"][:k]) - _ordered(recorded["result"][:k]))[same_call]
    return EkfPilResult(len(inputs), int(np.count_nonzero(differ)), fields, (hs, ts), hd == td,
                        h, tr, (int(h_calls), int(t_calls)), int(t_differing),
                        int(np.count_nonzero(ulps)), int(ulps.max(initial=0)),
                        parse(own_libm_out)[2])
