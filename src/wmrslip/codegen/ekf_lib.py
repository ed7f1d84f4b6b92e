"""The generated EKF (wmr_ekf.h / wmr_ekf.c) as a library: its rendered
sources in the build cache, and a ctypes binding whose structs are made
from the same ordered lists as the C structs (`program.ekf_program`)."""

import ctypes
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from wmrslip.codegen.build import build_shared
from wmrslip.codegen.render import _cached_folder, render_all
from wmrslip.config.gains import load_gains
from wmrslip.program import ekf_program as ep

CTYPES_REAL = {"double": ctypes.c_double, "float": ctypes.c_float}
SOURCES = ("wmr_ekf.h", "wmr_ekf.c")


@cache
def source_dir(real: str = "double", cache_dir: Path | None = None) -> Path:
    """Folder holding wmr_ekf.h and wmr_ekf.c of one real type, as
    `wmrslip generate` writes them (the shipped gains' defaults)."""
    files = render_all(load_gains())
    return _cached_folder({name: files[f"{real}/{name}"] for name in SOURCES}, cache_dir)


def _make(name, fields):
    return type(name, (ctypes.Structure,), {"_fields_": fields})


@cache
def structs(real: str = "double") -> dict[str, type[ctypes.Structure]]:
    """Structure classes {"params", "config", "inputs", "state", "outputs"}."""
    r = CTYPES_REAL[real]
    params = [(s.name, r) for s in ep.PARAMS]
    return {
        "params": _make("wmr_ekf_params", params),
        "config": _make("wmr_ekf_config", params),
        "inputs": _make("wmr_ekf_inputs", [(s.name, r) for s in ep.INPUTS]
                        + [(ep.FIX_VALID, ctypes.c_int32)]),
        "state": _make("wmr_ekf_state", [(s.name, r) for s in ep.STATE]),
        "outputs": _make("wmr_ekf_outputs", [(n, r) for n in ep.output_names()]
                         + [("status", ctypes.c_int32)]),
    }


@dataclass
class EkfLibrary:
    lib: ctypes.CDLL
    real: str
    Params: type
    Config: type
    Inputs: type
    State: type
    Outputs: type
    path: Path

    def params_default(self):
        p = self.Params()
        self.lib.wmr_ekf_params_default(ctypes.byref(p))
        return p

    def configure(self, p, config=None):
        """(status, config): status 0 or the WMR_EKF_PARAM_<NAME> index."""
        config = self.Config() if config is None else config
        return int(self.lib.wmr_ekf_configure(ctypes.byref(p), ctypes.byref(config))), config

    def init(self, *args, state=None):
        """(status, state) from (X0, Y0, theta0, var_position, var_theta, var_u, var_b)."""
        state = self.State() if state is None else state
        return int(self.lib.wmr_ekf_init(*args, ctypes.byref(state))), state

    def predict(self, config, inp, state) -> int:
        return int(self.lib.wmr_ekf_predict(ctypes.byref(config), ctypes.byref(inp),
                                            ctypes.byref(state)))

    def _call(self, fn, config, inp, state, out):
        return int(fn(ctypes.byref(config), ctypes.byref(inp), ctypes.byref(state),
                      ctypes.byref(out)))

    def update_gyro(self, config, inp, state, out) -> int:
        return self._call(self.lib.wmr_ekf_update_gyro, config, inp, state, out)

    def update_fix(self, config, inp, state, out) -> int:
        return self._call(self.lib.wmr_ekf_update_fix, config, inp, state, out)

    def step(self, config, inp, state, out) -> int:
        return self._call(self.lib.wmr_ekf_step, config, inp, state, out)


def _declare(lib, real: str, S: dict) -> None:
    r = CTYPES_REAL[real]
    P = ctypes.POINTER
    lib.wmr_ekf_params_default.argtypes = [P(S["params"])]
    lib.wmr_ekf_params_default.restype = None
    lib.wmr_ekf_configure.argtypes = [P(S["params"]), P(S["config"])]
    lib.wmr_ekf_configure.restype = ctypes.c_int32
    lib.wmr_ekf_init.argtypes = [*[r] * len(ep.INIT_ARGS), P(S["state"])]
    lib.wmr_ekf_init.restype = ctypes.c_int32
    lib.wmr_ekf_predict.argtypes = [P(S["config"]), P(S["inputs"]), P(S["state"])]
    lib.wmr_ekf_predict.restype = ctypes.c_int32
    for fn in ("wmr_ekf_update_gyro", "wmr_ekf_update_fix", "wmr_ekf_step"):
        getattr(lib, fn).argtypes = [P(S["config"]), P(S["inputs"]), P(S["state"]),
                                     P(S["outputs"])]
        getattr(lib, fn).restype = ctypes.c_int32


def load(real: str = "double", cc: str = "gcc", src: Path | None = None) -> EkfLibrary:
    """Build (cached) and load the EKF of one real type (`src`: a folder
    holding wmr_ekf.h/wmr_ekf.c to use instead of the rendered one)."""
    folder = src if src is not None else source_dir(real)
    path = build_shared([folder / "wmr_ekf.c"], [folder], name=f"wmr_ekf_{real}", cc=cc)
    lib = ctypes.CDLL(str(path))
    S = structs(real)
    _declare(lib, real, S)
    return EkfLibrary(lib, real, S["params"], S["config"], S["inputs"], S["state"],
                      S["outputs"], path)
