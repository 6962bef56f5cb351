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


VERBOSE_HELP = ("keep the libraries' own output (MuJoCo Warp's module loads, Warp's banner), which is "
                "left out by default; DOOR_RL_VERBOSE=1 does the same")


def build_parser(algo: str = "ppo") -> argparse.ArgumentParser:
    parser = Parser(prog="door-rl", description=__doc__.split("\n")[0])
    parser.add_argument("--verbose", action="store_true", help=VERBOSE_HELP)
    sub = parser.add_subparsers(dest="command", required=True)
    scripted.add_parser(sub)
    train.add_parsers(sub, algo)
    robot.add_parsers(sub)
    detect.add_parser(sub)
    add_verbose_to_subcommands(parser)
    return parser


def add_verbose_to_subcommands(parser: argparse.ArgumentParser) -> None:
    """`door-rl eval RUN --verbose` as well as `door-rl --verbose eval RUN`: every subcommand's
    parser takes it too, defaulting to nothing so that it never undoes the one given first."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):  # aliases map to one parser
                child.add_argument("--verbose", action="store_true", default=argparse.SUPPRESS, help=VERBOSE_HELP)
                add_verbose_to_subcommands(child)


def checkpoint_error():
    from door_rl.io.checkpoint import CheckpointError

    return CheckpointError


def quiet_libraries(verbose: bool = False) -> None:
    """MuJoCo Warp's kernel loads ("Module ... load on device 'cpu' took 0.20 ms (cached)") and
    Warp's banner go to stdout by the hundred; the command's own progress is what a user reads.
    `verbose` (`--verbose`) or DOOR_RL_VERBOSE=1 keeps them."""
    if verbose or os.environ.get("DOOR_RL_VERBOSE"):
        return
    try:
        import warp
    except ImportError:
        return
    # Warp 1.20 reads a log level (its banner and module loads are INFO) and ignores `quiet`, the
    # setting of the versions before it.
    warp.config.log_level = warp.LOG_WARNING
    warp.config.quiet = True
    if not cuda_driver_loads():
        init_warp_without_driver_notice(warp)


# What Warp's native code prints to the process's stderr as it initializes on a machine without
# the NVIDIA driver: no setting silences it, and on such a machine the CPU is what is meant.
NO_DRIVER_NOTICE = "Could not find or load the NVIDIA CUDA driver"


def cuda_driver_loads() -> bool:
    """Whether the CUDA driver library loads here, as Warp loads it."""
    import ctypes

    for name in ("libcuda.so", "libcuda.so.1"):
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            continue
    return False


def init_warp_without_driver_notice(warp) -> None:
    """`warp.init()` (25 ms on a CPU) with the file descriptor 2 caught, passed on without
    NO_DRIVER_NOTICE. Only where no driver loads: on a GPU Warp initializes when MJX first needs
    it, in the order the two libraries were tested in."""
    import tempfile

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as caught:
        os.dup2(caught.fileno(), 2)
        try:
            warp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        caught.seek(0)
        text = caught.read().decode(errors="replace")
    sys.stderr.write("".join(line for line in text.splitlines(keepends=True) if NO_DRIVER_NOTICE not in line))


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
        quiet_libraries(args.verbose)
    if args.command not in ("scripted", "run"):  # `run` (the robot runner) must work without jax
        from door_rl.training import compile_cache

        compile_cache.enable()  # a rerun, --resume or eval of the same shapes loads XLA's executables
    import warnings

    saved_format, warnings.formatwarning = warnings.formatwarning, one_line_warning  # one line, like an error
    try:
        return args.func(args)
    except KeyboardInterrupt:
        # Ctrl-C: `train` has saved and said how to go on; a traceback from wherever the
        # interrupt landed tells a user nothing. 130 = 128 + SIGINT, as shells report it.
        print("door-rl: interrupted", file=sys.stderr)
        return 130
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
