"""The public Python API: what the CLI's subcommands do, as functions that
return typed results (`doc` in each is the document `--json` prints).
Configuration errors raise `wmrslip.config.base.ConfigError` (the CLI
prints it as one line and exits 2)."""

from dataclasses import dataclass
from pathlib import Path

from wmrslip import paths
from wmrslip.codegen.render import previous_files, render_all, write
from wmrslip.config.base import ConfigError, check_output
from wmrslip.config.conditions import require_sampled_stability, require_valid_gains
from wmrslip.config.gains import Gains, load_gains
from wmrslip.harness.replay import ReplayRun
from wmrslip.harness.replay import replay as _replay
from wmrslip.harness.simulate import Simulation
from wmrslip.harness.simulate import simulate as _simulate
from wmrslip.harness.sweep_run import SweepRun, run_sweep
from wmrslip.harness.tune import run_tuning
from wmrslip.program.step import Variant
from wmrslip.verification import format_report, run_verification

__all__ = ["Generated", "ReplayRun", "Simulation", "SweepRun", "TuneRun", "Variant",
           "Verification", "generate", "replay", "simulate", "sweep", "tune", "verify"]


def _gains(gains: Gains | str | Path | None) -> tuple[Gains, str]:
    if isinstance(gains, Gains):
        return gains, "gains"
    path = Path(gains) if gains is not None else paths.PAPER_GAINS
    return load_gains(path), str(path)


@dataclass(frozen=True)
class Verification:
    """`verify`'s result: `ok` when every claim holds; `doc` the report
    (claims with their residuals, the paper's errata, the gains' checks)."""
    ok: bool
    doc: dict

    def __str__(self) -> str:
        return format_report(self.doc)


def verify(gains: Gains | str | Path | None = None) -> Verification:
    """Verify the derivation exactly and the gains against its conditions
    (default: the paper's gains)."""
    g, source = _gains(gains)
    doc = run_verification(g, Path(source).name)
    return Verification(bool(doc["ok"]), doc)


@dataclass(frozen=True)
class Generated:
    """`generate`'s result: the folder, the files written (relative paths)
    and the stale files of an earlier generation it removed."""
    out: Path
    variant: Variant
    files: tuple[str, ...]
    removed: tuple[str, ...]


def generate(out: str | Path, gains: Gains | str | Path | None = None,
             variant: Variant | None = None) -> Generated:
    """Write the embedded C for `gains` (default: the paper's) into `out`.
    The variant's law and observer default to the gains file's; gains that
    fail their derived conditions, the observer's period bound or (for the
    build asked for) the sampled loop's Schur stability are refused."""
    out = Path(out)
    check_output(out, "out", directory=True)
    previous_files(out)  # a folder of someone else's files: refused before any work
    g, source = _gains(gains)
    require_valid_gains(g, source)
    variant = variant or Variant.of(g)
    if variant.real != "double":
        raise ConfigError("generate: a generated folder holds both real types; "
                          "give a Variant with the default real")
    # the build generated: its sampled loop at its converged motions
    require_sampled_stability(g.replace(law=variant.law, variant=variant.observer), source)
    files = render_all(g, variant)
    removed = write(files, out)
    return Generated(out, variant, tuple(sorted(files)), tuple(removed))


def simulate(scenario, **overrides) -> Simulation:
    """One closed-loop run of a scenario file (or loaded scenario) with the
    C step in the loop; `overrides` as `wmrslip simulate`'s options (law,
    omega_source, observer, real, out, compare, allow_unstable_ts)."""
    return _simulate(scenario, **overrides)


def sweep(spec: str | Path, **overrides) -> SweepRun:
    """A Monte Carlo sweep of a sweep spec; `overrides` as `wmrslip sweep`'s
    options (runs, seed, workers, scheduler, out, progress)."""
    return run_sweep(spec, **overrides)


@dataclass(frozen=True)
class TuneRun:
    """`tune`'s result: the study's document (trials, the chosen trial, the
    tuned gains file, with `generate` the checks of the regenerated C)."""
    doc: dict

    @property
    def gains_file(self) -> Path | None:
        return Path(self.doc["gains_file"]) if "gains_file" in self.doc else None


def tune(spec: str | Path, **overrides) -> TuneRun:
    """Tune the gains of a tuning spec with Optuna; `overrides` as `wmrslip
    tune`'s options (trials, storage, out, gains_out, generate, workers,
    scheduler, progress)."""
    return TuneRun(run_tuning(spec, **overrides))


def replay(log: str | Path, config: str | Path | None = None, **overrides) -> ReplayRun:
    """Run an estimator on a recorded log (ROS 1 bag, ROS 2 bag, MCAP) with a
    replay configuration (default: the shipped Husky one); `overrides` as
    `wmrslip replay`'s options (out, trace, bag, estimator). The result's
    `doc` is the JSON summary, `traces` each estimator's columns."""
    return _replay(log, config, **overrides)
