"""`wmrslip schema KIND`: the JSON Schema of a configuration file kind, for
editors with a TOML language server (a file names it with a first line
`#:schema ../schemas/KIND.schema.json`); committed under schemas/."""

import json

from wmrslip.config.gains import GainsFile
from wmrslip.config.replay import ReplayFile
from wmrslip.config.scenario import ScenarioFile
from wmrslip.config.sweep import SweepSpec
from wmrslip.config.tune import TuneSpecFile


def models() -> dict:
    return {"gains": GainsFile, "scenario": ScenarioFile, "tune": TuneSpecFile,
            "sweep": SweepSpec, "replay": ReplayFile}


KINDS = ("gains", "scenario", "tune", "sweep", "replay")


def schema_text(kind: str) -> str:
    schema = models()[kind].model_json_schema()
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema",
              "$id": f"{kind}.schema.json", **schema}
    return json.dumps(schema, indent=2, sort_keys=True, allow_nan=False) + "\n"


def add_arguments(parser) -> None:
    parser.add_argument("kind", choices=KINDS, help="configuration file kind")


def run(args) -> int:
    print(schema_text(args.kind), end="")
    return 0
