"""The `door-rl` command line, one module per command group: `scripted`, `train` (train, eval,
export, sweep, plot), `robot` (run, demo), `detect`, their shared option helpers (`options`) and
the entry point that parses and dispatches (`app`: `main`, `build_parser`).

jax and the simulator are imported inside the subcommands, so `door-rl --help` loads neither.

Layer: cli (the top: wires every layer together, each imported inside its subcommand).
"""

from door_rl.cli.app import build_parser, find_kept_models, main
from door_rl.cli.train import config_file, results_dir

__all__ = ["build_parser", "config_file", "find_kept_models", "main", "results_dir"]
