"""wmrslip: symbolic design, exact verification and embedded C generation
for the observer-based adaptive controller of a differential-drive robot
whose wheels slip.

The public Python API (each function returns a typed result whose `doc`
is what the matching CLI subcommand prints with `--json`):

- `verify(gains)`: the derivation's claims and the gains' conditions;
- `generate(out, gains, variant)`: the embedded C into a folder;
- `simulate(scenario)`: one closed-loop run with the C step in the loop;
- `sweep(spec)`: a Monte Carlo sweep on the batch engine;
- `tune(spec)`: gains tuned by Optuna over sweeps;
- `replay(log, config)`: an estimator on a recorded robot log, scored.

`Variant` names one build of the step (update law, observer variant, real
type); `Gains` is a loaded gains file. The names load on first use, so
`import wmrslip` stays cheap.
"""

import importlib

__version__ = "0.1.0"
__all__ = ["Gains", "Generated", "ReplayRun", "Simulation", "SweepRun", "TuneRun", "Variant",
           "Verification", "generate", "load_gains", "replay", "simulate", "sweep", "tune",
           "verify"]

_WHERE = {"Gains": "wmrslip.config.gains", "load_gains": "wmrslip.config.gains",
          "Variant": "wmrslip.program.step", "Simulation": "wmrslip.harness.simulate",
          "SweepRun": "wmrslip.harness.sweep_run", "ReplayRun": "wmrslip.harness.replay"}


def __getattr__(name: str):
    """PEP 562: load an API name on first use (SymPy, CasADi and Dask cost
    seconds to import; the CLI's `--help` needs none of them)."""
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    if name in __all__:
        return getattr(importlib.import_module("wmrslip.api"), name)
    raise AttributeError(f"module 'wmrslip' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
