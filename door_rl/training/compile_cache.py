"""JAX's persistent compilation cache, switched on for the command line.

A run's chunk, its evaluator and the env's reset are compiled by XLA for every process (9–15 s
on two CPU cores, 21–35 s on the GPUs we measured). With the cache on, a second process that
compiles the same functions (a rerun, `--resume`, `door-rl eval` of a run, a sweep point of the
same shapes) loads the executables instead: a DoorReach run's compile went from 14.6 s to 3.0 s
on this workplace's CPU, with identical metrics (docs/benchmarks.md). It changes no result, only
compile time; MuJoCo Warp's FFI calls are keyed by the call order of the trace that the cache key
is computed from, so a hit always pairs an executable with the trace that made it.

Where: `$DOOR_RL_JAX_CACHE_DIR`, else `$XDG_CACHE_HOME/door_rl/jax` (~/.cache/door_rl/jax),
at most 4 GB (JAX evicts the least recently used entries). Left alone when the user configured
JAX's cache (JAX_COMPILATION_CACHE_DIR set, even to ""), or with DOOR_RL_JAX_CACHE=0.

Layer: training. Imports jax only.
"""

from __future__ import annotations

import os
from pathlib import Path

MAX_BYTES = 4 * 1024**3


def default_dir() -> Path:
    if os.environ.get("DOOR_RL_JAX_CACHE_DIR"):
        return Path(os.environ["DOOR_RL_JAX_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "door_rl" / "jax"


def enable() -> Path | None:
    """Points JAX's persistent compilation cache at `default_dir()` unless configured otherwise
    (see the module's docstring); returns the folder, or None when left alone."""
    if os.environ.get("DOOR_RL_JAX_CACHE", "1") in ("0", "false", "no") or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return None
    import jax

    if jax.config.jax_compilation_cache_dir:
        return None
    path = default_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # a read-only home: run without the cache rather than fail
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    return path
