"""The `door-rl` command line.

Subcommands:
  scripted   run the scripted door opening (the paper's §2.4 trajectory) in plain MuJoCo on
             randomized doors; print and save a summary, and a GIF where the machine can render.
  train      train a policy (PPO) in the MJX environments, several seeds in one compile, with
             CSV / TensorBoard logs and checkpoints; `--resume` continues a run.
  eval       evaluate a run's deterministic policy on fresh randomized episodes.
  detect     the handle detector: render a synthetic dataset, train, evaluate.
  demo       the whole door opening with perception in the loop, once, on the stand-in robot
             (CPU): align, look, locate, open; a video and a summary.

jax and the simulator (mujoco, MJX, brax) are imported inside the subcommands, so
`door-rl --help` and `door-rl CMD --help` load neither (tests/test_cli.py holds it), and the
OpenGL backend is chosen before MuJoCo loads.

Layer: cli (the top: wires every layer together, each imported inside its subcommand).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

from door_rl.cli import detect, robot, scripted, train
from door_rl.cli.options import Parser, algo_in


def build_parser(algo: str = "ppo") -> argparse.ArgumentParser:
    parser = Parser(prog="door-rl", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    scripted.add_parser(sub)
    train.add_parsers(sub, algo)
    robot.add_parsers(sub)
    detect.add_parser(sub)
    return parser


def checkpoint_error():
    from door_rl.io.checkpoint import CheckpointError

    return CheckpointError


def quiet_libraries() -> None:
    """MuJoCo Warp's kernel loads ("Module ... load on device 'cpu' took 0.20 ms (cached)") and
    Warp's banner go to stdout by the hundred; the command's own progress is what a user reads.
    DOOR_RL_VERBOSE=1 keeps them."""
    if os.environ.get("DOOR_RL_VERBOSE"):
        return
    try:
        import warp

        warp.config.quiet = True
    except ImportError:
        pass


def out_of_device_memory(err: BaseException, args: argparse.Namespace) -> str | None:
    """The one-line message for a command that ran out of accelerator memory; None for any other
    error. MuJoCo Warp allocates its buffers outside JAX's pool, and JAX takes 75 % of a GPU when
    it starts, so a batch that fits the card can still fail inside the physics step (docs/benchmarks.md has a
    case that ran once preallocation was off)."""
    if type(err).__name__ not in ("JaxRuntimeError", "XlaRuntimeError"):
        return None
    text = str(err)
    found = re.search(r"Failed to allocate \d+ bytes on device '[^']*'|Out of memory[^\n\]]*", text)
    if found is None and "RESOURCE_EXHAUSTED" not in text:
        return None
    cause = found.group(0) if found else "RESOURCE_EXHAUSTED"
    worlds = getattr(args, "num_envs", None)
    fewer = f"fewer worlds (--num-envs, {worlds} now)" if worlds else "a smaller batch"
    if cause.startswith("Failed to allocate"):  # MuJoCo Warp's own allocation, outside JAX's pool
        return (f"out of device memory ({cause}). JAX keeps 75 % of a GPU from the start and MuJoCo "
                f"Warp allocates from the rest: run with XLA_PYTHON_CLIENT_PREALLOCATE=false, or with {fewer}")
    return f"out of device memory ({cause}): run with {fewer}"


def one_line_warning(message, category, filename, lineno, file=None, line=None) -> str:
    return f"door-rl: warning: {message}\n"


def find_kept_models(args: argparse.Namespace) -> None:
    """A `trained/...` path given to (or defaulted by) a command is found outside the repository
    root too: in the installed package or the source tree (door_rl/io/bundled.py)."""
    from door_rl.io import bundled

    for name in ("run", "policy", "detector"):
        value = getattr(args, name, None)
        if isinstance(value, str) and value:
            found = bundled.resolve(value)
            if found != Path(value):
                setattr(args, name, str(found))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    algo = algo_in(argv)
    from door_rl.algos import registry

    if algo not in registry.names():
        algo = "ppo"  # argparse names the bad --algo value below
    args = build_parser(algo).parse_args(argv)
    find_kept_models(args)
    if args.command != "scripted":
        quiet_libraries()
    if args.command not in ("scripted", "run"):  # `run` (the robot runner) must work without jax
        from door_rl.training import compile_cache

        compile_cache.enable()  # a rerun, --resume or eval of the same shapes loads XLA's executables
    import warnings

    saved_format, warnings.formatwarning = warnings.formatwarning, one_line_warning  # one line, like an error
    try:
        return args.func(args)
    except (ValueError, checkpoint_error()) as err:
        # Bad input (a parameter out of range, a broken MJCF file): one clear line, no traceback.
        print(f"door-rl: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        # A file or folder that is missing, unreadable or in the way; the message names it.
        where = f" {err.filename}" if err.filename else ""
        print(f"door-rl: error:{where} {err.strerror or err}", file=sys.stderr)
        return 2
    except Exception as err:
        # The device's memory ran out: what to change, not a traceback from inside jit.
        message = out_of_device_memory(err, args)
        if message is None:
            raise
        print(f"door-rl: error: {message}", file=sys.stderr)
        return 2
    finally:
        warnings.formatwarning = saved_format
