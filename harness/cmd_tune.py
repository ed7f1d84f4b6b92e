"""`wmrslip tune SPEC [--json] [--gains-out FILE] [--generate DIR]`: tune
gains on scenarios, write the tuned gains file, and optionally regenerate
the embedded C from it and compile it."""

from pathlib import Path


def add_arguments(parser) -> None:
    parser.add_argument("spec", type=Path, help="tuning spec TOML")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--gains-out", type=Path, default=None,
                        help="write the tuned gains TOML here")
    parser.add_argument("--generate", type=Path, default=None, metavar="DIR",
                        help="regenerate the C from the tuned gains into DIR and compile it")


def run(args) -> int:
    from wmrslip.design.config import dump_gains
    from wmrslip.design.validation import check_output, dumps

    from .tune import load_spec, tune, tuned_gains

    check_output(args.gains_out, "--gains-out")
    check_output(args.generate, "--generate", directory=True)
    spec = load_spec(args.spec)
    result = tune(spec)
    if result["best"]["objective"] == float("inf"):
        print(f"wmrslip tune: {spec.source}: no candidate completed every scenario")
        return 1
    gains = tuned_gains(spec, result)
    text = dump_gains(gains, f"Tuned by `wmrslip tune {spec.source}` ({spec.objective}: "
                             f"{result['start']['objective']:.6g} -> "
                             f"{result['best']['objective']:.6g}).")
    if args.gains_out is not None:
        args.gains_out.parent.mkdir(parents=True, exist_ok=True)
        args.gains_out.write_text(text)
        result["gains_file"] = str(args.gains_out)
    if args.generate is not None:
        from wmrslip.codegen.build import build_shared
        from wmrslip.codegen.render import render_all, write

        write(render_all(gains), args.generate)
        for real in ("double", "float"):
            build_shared([args.generate / real / "wmr.c"], [args.generate / real],
                         name=f"wmr_{real}")
        result["generated"] = str(args.generate)
    if args.json:
        print(dumps(result, indent=2))
        return 0
    for h in result["history"]:
        vals = ", ".join(f"{k} = {v:.4g}" for k, v in h["values"].items())
        print(f"sweep {h['sweep']}: {vals}: {spec.objective} = {h['objective']:.6g}")
    if args.gains_out is not None:
        print(f"tuned gains: {args.gains_out}")
    if args.generate is not None:
        print(f"regenerated and compiled: {args.generate} "
              f"(build it into firmware, or `make -C {args.generate}`)")
    return 0
