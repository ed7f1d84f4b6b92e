"""The harness's one loader of the generated C: `load(variant)`
builds one build of the step (rendered into the hash-keyed cache by
`codegen.render.source_dir`), the generated plant and the batch engine
(csrc/batch.c), with the generated EKF (wmr_ekf.c, of the same real type:
the engine's other estimator) into one shared library and binds it. The batch engine's
structs are declared once, in harness/engine_abi.py; their sizes and every
field's name, offset and size (batch.c's offsetof tables), and the trace
column names, are checked against C's on load."""

import ctypes
from functools import cache

import numpy as np

from wmrslip import paths
from wmrslip.codegen import ekf_lib
from wmrslip.codegen.build import build_shared
from wmrslip.codegen.ctypes_api import CTYPES_REAL, StepLibrary, declare_plant, load_step_library
from wmrslip.codegen.render import source_dir
from wmrslip.harness.engine_abi import (
    LAYOUT,
    TRACE_COLUMNS,
    Config,
    LayoutField,
    MetricsStruct,
    RunStruct,
    layout_mismatch,
)
from wmrslip.program.step import DEFAULT, Variant

CSRC = paths.BATCH_C


@cache
def load(variant: Variant = DEFAULT) -> StepLibrary:
    """The step of `variant` with the plant and the batch engine; the
    engine's functions are on `.lib`."""
    ekf = ekf_lib.source_dir(variant.real)
    lib = load_step_library(variant,
                            extra_sources=[CSRC / "batch.c", ekf / "wmr_ekf.c"],
                            extra_include_dirs=[ekf], with_plant=True, name="wmrbatch")
    c = lib.lib
    declare_plant(c)
    dptr = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
    P = ctypes.POINTER
    c.wmr_batch.restype = None
    c.wmr_batch.argtypes = [P(Config), ctypes.c_int64, P(lib.Params), P(RunStruct), dptr, dptr,
                            dptr, dptr, P(MetricsStruct), dptr, ctypes.c_void_p, dptr]
    c.wmr_batch_scratch.restype = ctypes.c_int64
    c.wmr_batch_scratch.argtypes = [P(Config)]
    c.wmr_batch_fix_error.restype = ctypes.c_int32
    c.wmr_batch_fix_error.argtypes = [P(RunStruct), ctypes.c_int64, P(ctypes.c_double),
                                      P(ctypes.c_double)]
    c.wmr_batch_noise.restype = None
    c.wmr_batch_noise.argtypes = [P(RunStruct), ctypes.c_double, ctypes.c_int64, dptr]
    for name in ("wmr_batch_columns", "wmr_batch_real_size", "wmr_batch_run_size",
                 "wmr_batch_metrics_size", "wmr_batch_config_size"):
        getattr(c, name).restype = ctypes.c_int32
    sizes = {"wmr_batch_real_size": ctypes.sizeof(CTYPES_REAL[variant.real]),
             "wmr_batch_run_size": ctypes.sizeof(RunStruct),
             "wmr_batch_metrics_size": ctypes.sizeof(MetricsStruct),
             "wmr_batch_config_size": ctypes.sizeof(Config)}
    for name, size in sizes.items():
        if getattr(c, name)() != size:
            raise RuntimeError(f"csrc/batch.c and harness/engine_abi.py disagree: {name}")
    # field by field (offsetof tables in batch.c), and the trace columns by name
    c.wmr_batch_layout.restype = ctypes.POINTER(LayoutField)
    c.wmr_batch_layout.argtypes = [ctypes.c_int32]
    c.wmr_batch_column.restype = ctypes.c_char_p
    c.wmr_batch_column.argtypes = [ctypes.c_int32]
    for which, cls in enumerate(LAYOUT):
        if (why := layout_mismatch(c, which, cls)) is not None:
            raise RuntimeError(f"csrc/batch.c and harness/engine_abi.py disagree: {why}")
    columns = tuple(c.wmr_batch_column(i).decode() for i in range(c.wmr_batch_columns()))
    if columns != TRACE_COLUMNS:
        raise RuntimeError(f"csrc/batch.c and engine_abi.TRACE_COLUMNS disagree: {columns}")
    return lib


def batch_call(lib: StepLibrary, cfg, count, params, runs, ref, at, aL, aR, metrics, seg, trace,
               scratch) -> None:
    """wmr_batch; `trace` None passes NULL (no trace kept)."""
    tptr = None if trace is None else trace.ctypes.data_as(ctypes.c_void_p)
    lib.lib.wmr_batch(cfg, count, params, runs, ref, at, aL, aR, metrics, seg, tptr, scratch)


__all__ = ["batch_call", "build_shared", "load", "source_dir"]
