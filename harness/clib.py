"""The batch engine (csrc/batch.c) compiled with the generated step and
plant into one shared library (through `codegen.build`, cached by the hash
of the sources and flags), and its ctypes binding."""

import ctypes
from functools import cache
from pathlib import Path

import numpy as np

from wmrslip.codegen.build import GENERATED, build_shared, variant_dir
from wmrslip.codegen.ctypes_api import CTYPES_REAL, structs

CSRC = Path(__file__).resolve().parent / "csrc"


def params_struct(real: str):
    """wmr_params for `real`, from the step's ctypes binding."""
    return structs(real)["params"]


@cache
def load(real: str = "double"):
    """The loaded library for one real type (double or float); its
    `params_type` is the matching wmr_params structure."""
    from .batch import Config, MetricsStruct, RunStruct

    sources = [variant_dir(real) / "wmr.c", GENERATED / "wmr_plant.c", CSRC / "batch.c"]
    path = build_shared(sources, include_dirs=[variant_dir(real), GENERATED],
                        name=f"wmrbatch_{real}")
    lib = ctypes.CDLL(str(path))
    lib.params_type = params_struct(real)
    dptr = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    P = ctypes.POINTER
    lib.wmr_batch.restype = None
    lib.wmr_batch.argtypes = [P(Config), ctypes.c_int64, P(lib.params_type), P(RunStruct),
                              dptr, dptr, dptr, dptr, P(MetricsStruct), dptr, ctypes.c_void_p,
                              dptr]
    raw = lib.wmr_batch

    def wmr_batch(cfg, count, params, runs, ref, at, aL, aR, metrics, seg, trace, scratch):
        """The trace is optional (NULL when None); the other arrays are checked."""
        tptr = None if trace is None else trace.ctypes.data_as(ctypes.c_void_p)
        return raw(cfg, count, params, runs, ref, at, aL, aR, metrics, seg, tptr, scratch)

    lib.wmr_batch = wmr_batch
    lib.wmr_batch_noise.restype = None
    lib.wmr_batch_noise.argtypes = [P(RunStruct), ctypes.c_double, ctypes.c_int64, dptr]
    for name in ("wmr_batch_columns", "wmr_batch_real_size", "wmr_batch_run_size",
                 "wmr_batch_metrics_size", "wmr_batch_config_size"):
        getattr(lib, name).restype = ctypes.c_int32
    sizes = {"wmr_batch_real_size": ctypes.sizeof(CTYPES_REAL[real]),
             "wmr_batch_run_size": ctypes.sizeof(RunStruct),
             "wmr_batch_metrics_size": ctypes.sizeof(MetricsStruct),
             "wmr_batch_config_size": ctypes.sizeof(Config)}
    for name, size in sizes.items():
        if getattr(lib, name)() != size:
            raise RuntimeError(f"csrc/batch.c and harness/batch.py disagree: {name}")
    return lib
