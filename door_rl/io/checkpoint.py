"""Atomic, verified checkpoints of a pytree (orbax for the arrays, a manifest for integrity).

Layout of a checkpoint directory:

    checkpoints/step_000000120/   one checkpoint (the number is the training iteration)
        state/                    orbax's StandardCheckpointer output: the pytree's leaves by path
        meta.json                 what the caller attached (iteration, env steps, config hash, ...)
        MANIFEST.json             size and SHA-256 of every file above, written last

A save writes everything into a hidden temporary directory, fsyncs it and renames it into place
(an atomic operation on one file system): a save killed midway leaves only a temporary
directory, which is ignored and cleaned up, and never touches the last good checkpoint. Restore
walks checkpoints from the newest, verifies the manifest, and falls back to the previous one
with a warning naming what is wrong; with none left it raises `CheckpointError`.

Leaves are stored as host arrays keyed by their pytree path, so a checkpoint does not depend on
the devices it was written from, and restoring into a structure that does not match (another
config) fails with a message naming the first mismatching leaf.

The names of a run directory's files (`CONFIG_FILE`, `METRICS_FILE`, ..., `eval_file_name`) live
here too, for both kinds of run (a policy's, `door_rl.training.loop`; the detector's,
`door_rl.perception.train_detector`), and so does keeping a
run (`keep_run`: its record files and a parameters-only checkpoint marked `"kept": true`).

Layer: io (imports nothing of door_rl outside door_rl.io; jax and numpy for the pytrees, orbax for the arrays).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from door_rl.io import records

STEP_DIR = re.compile(r"^step_(\d{9,})$")
_TMP_PREFIX = ".tmp-"


class CheckpointError(RuntimeError):
    """No usable checkpoint, or one that does not match what it is restored into."""


def _leaf_key(path) -> str:
    return ".".join(_key_str(k) for k in path) or "root"


def _key_str(k) -> str:
    for attr in ("key", "name", "idx"):
        if hasattr(k, attr):
            return str(getattr(k, attr))
    return str(k)


def flatten(tree) -> dict[str, np.ndarray]:
    """{path: host array} of a pytree's leaves."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    out = {}
    for path, leaf in leaves:
        key = _leaf_key(path)
        if key in out:
            raise CheckpointError(f"two leaves share the checkpoint key {key!r}")
        out[key] = np.asarray(jax.device_get(leaf))
    return out


def unflatten(template, arrays: dict[str, np.ndarray]):
    """The pytree `template` with its leaves replaced by `arrays` (checked for shape and dtype)."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    missing = [_leaf_key(p) for p, _ in leaves if _leaf_key(p) not in arrays]
    if missing:
        raise CheckpointError(f"checkpoint lacks {len(missing)} entries of the state, first {missing[0]!r} "
                              "(written by another configuration or version?)")
    extra = sorted(set(arrays) - {_leaf_key(p) for p, _ in leaves})
    if extra:
        raise CheckpointError(f"checkpoint has {len(extra)} entries the state does not, first {extra[0]!r} "
                              "(written by another configuration or version?)")
    new = []
    for path, leaf in leaves:
        key = _leaf_key(path)
        a = np.asarray(arrays[key])
        want_shape = tuple(np.shape(leaf))
        want_dtype = np.dtype(leaf.dtype) if hasattr(leaf, "dtype") else np.asarray(leaf).dtype
        if a.shape != want_shape or a.dtype != want_dtype:
            raise CheckpointError(f"checkpoint entry {key!r} is {a.dtype}{list(a.shape)}, the state expects "
                                  f"{want_dtype}{list(want_shape)} (another configuration?)")
        new.append(a)
    return jax.tree_util.tree_unflatten(treedef, new)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _fsync_tree(root: Path) -> None:
    for dirpath, _, files in os.walk(root):
        for name in files:
            with open(os.path.join(dirpath, name), "rb") as f:
                os.fsync(f.fileno())
        fd = os.open(dirpath, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _manifest(root: Path) -> dict:
    files = {}
    for dirpath, _, names in os.walk(root):
        for name in names:
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            if rel != "MANIFEST.json":
                files[rel] = [p.stat().st_size, _sha256(p)]
    return dict(sorted(files.items()))


def step_dir_name(step: int) -> str:
    return f"step_{int(step):09d}"


def save(directory, step: int, tree, meta: dict | None = None, keep: int = 3,
         _before_commit: Callable[[Path], None] | None = None) -> Path:
    """Writes `tree` as checkpoint `step` under `directory` atomically; keeps the newest `keep`.

    `_before_commit` (for tests) is called with the temporary directory once everything is
    written but before it is renamed into place.
    """
    import orbax.checkpoint as ocp

    directory = Path(directory).absolute()  # orbax needs absolute paths
    directory.mkdir(parents=True, exist_ok=True)
    final = directory / step_dir_name(step)
    tmp = directory / f"{_TMP_PREFIX}{final.name}-{os.getpid()}-{time.time_ns()}"
    arrays = flatten(tree)
    # orbax refuses zero-size arrays (e.g. MuJoCo's `act` in a model without activations):
    # their shape and dtype are all there is to them, so they go in the metadata.
    empty = {k: [list(a.shape), a.dtype.str] for k, a in arrays.items() if a.size == 0}
    arrays = {k: a for k, a in arrays.items() if a.size > 0}
    checkpointer = ocp.StandardCheckpointer()
    try:
        checkpointer.save(tmp / "state", arrays)
        checkpointer.wait_until_finished()
    finally:
        checkpointer.close()
    info = {"step": int(step), "written_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "num_leaves": len(arrays),
            "empty_leaves": empty, **(meta or {})}
    (tmp / "meta.json").write_text(json.dumps(info, indent=2, sort_keys=True))
    (tmp / "MANIFEST.json").write_text(json.dumps({"files": _manifest(tmp)}, indent=1))
    _fsync_tree(tmp)
    if _before_commit is not None:
        _before_commit(tmp)
    if final.exists():  # re-saving a step: move the old one aside first, drop it only after
        old = directory / f"{_TMP_PREFIX}old-{final.name}-{time.time_ns()}"
        os.rename(final, old)
        os.rename(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, final)
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    _prune(directory, keep)
    return final


def _prune(directory: Path, keep: int) -> None:
    steps = list_steps(directory)
    for s in steps[:-keep] if keep > 0 else []:
        shutil.rmtree(directory / step_dir_name(s), ignore_errors=True)
    for p in directory.glob(f"{_TMP_PREFIX}*"):  # leftovers of killed saves
        if str(os.getpid()) not in p.name:
            shutil.rmtree(p, ignore_errors=True)


def list_steps(directory) -> list[int]:
    """Steps of the committed checkpoints under `directory`, oldest first."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    return sorted(int(m.group(1)) for p in directory.iterdir() if (m := STEP_DIR.match(p.name)) and p.is_dir())


def latest_meta(directory) -> dict | None:
    """meta.json of the newest committed checkpoint under `directory` (not verified), or None."""
    steps = list_steps(directory)
    if not steps:
        return None
    try:
        return json.loads((Path(directory) / step_dir_name(steps[-1]) / "meta.json").read_text())
    except (OSError, ValueError):
        return None


def verify(path) -> str | None:
    """None if the checkpoint at `path` is complete and intact, else what is wrong."""
    path = Path(path)
    man = path / "MANIFEST.json"
    if not man.is_file():
        return "no MANIFEST.json (incomplete write)"
    try:
        files = json.loads(man.read_text())["files"]
    except (ValueError, KeyError) as err:
        return f"unreadable MANIFEST.json ({err})"
    for rel, (size, digest) in files.items():
        p = path / rel
        if not p.is_file():
            return f"missing file {rel}"
        if p.stat().st_size != size:
            return f"file {rel} has {p.stat().st_size} bytes, the manifest says {size}"
        if _sha256(p) != digest:
            return f"file {rel} does not match its checksum"
    return None


def read(path) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, meta) of one checkpoint, verified first."""
    import orbax.checkpoint as ocp

    path = Path(path)
    problem = verify(path)
    if problem:
        raise CheckpointError(f"checkpoint {path} is unusable: {problem}")
    checkpointer = ocp.StandardCheckpointer()
    try:
        arrays = checkpointer.restore((path / "state").absolute())
    except Exception as err:  # orbax raises many types for damaged data
        _ignore_reads_orphaned_by_a_failed_restore()
        # tensorstore's messages carry its whole JSON spec; the first part says what is wrong.
        text = str(err).split(" [tensorstore_spec=", 1)[0].splitlines()[0] if str(err) else ""
        raise CheckpointError(f"checkpoint {path} could not be read by orbax: {type(err).__name__}: {text}") from None
    finally:
        checkpointer.close()
    meta = json.loads((path / "meta.json").read_text())
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    for k, (shape, dtype) in meta.get("empty_leaves", {}).items():
        arrays[k] = np.zeros(shape, np.dtype(dtype))
    return arrays, meta


def _ignore_reads_orphaned_by_a_failed_restore() -> None:
    """When one array of a restore fails, orbax closes its event loop while tensorstore's other
    reads of the same checkpoint are still in flight; as each finishes, its callback hits the
    closed loop and Python prints "RuntimeError: Event loop is closed" through
    `sys.unraisablehook`, long after the error was reported. Those reads belong to a checkpoint
    already declared unusable, so exactly that message is dropped; every other unraisable error
    still reaches the previous hook."""
    previous = sys.unraisablehook
    if getattr(previous, "_door_rl_filter", False):
        return

    def hook(unraisable):
        if unraisable.exc_type is RuntimeError and str(unraisable.exc_value) == "Event loop is closed":
            return
        previous(unraisable)

    hook._door_rl_filter = True
    sys.unraisablehook = hook


def restore_latest(directory, template=None, renamed: dict[str, str] | None = None,
                   defaults: dict[str, np.ndarray] | None = None) -> tuple[Any, dict, Path]:
    """(state, meta, path) of the newest usable checkpoint under `directory`.

    With a `template` the arrays are put into its structure (and checked against it); without,
    the flat {path: array} dict is returned. Damaged checkpoints are skipped with a warning.
    `renamed`: {old key: new key} of leaves whose name changed since the checkpoint was written
    (so a run started by an older version still resumes).
    `defaults`: {key: array} of leaves added since: a checkpoint without one gets this value.
    """
    directory = Path(directory)
    steps = list_steps(directory)
    if not steps:
        raise CheckpointError(f"no checkpoint found in {directory}")
    problems = []
    for i, s in enumerate(reversed(steps)):
        path = directory / step_dir_name(s)
        try:
            arrays, meta = read(path)
            arrays = {(renamed or {}).get(k, k): v for k, v in arrays.items()}
            arrays = {**(defaults or {}), **arrays}
            state = unflatten(template, arrays) if template is not None else arrays
            return state, meta, path
        except CheckpointError as err:
            text = str(err) if str(path) in str(err) else f"checkpoint {path}: {err}"
            problems.append(text)
            if i + 1 < len(steps):  # the last one's problem is in the error below
                warnings.warn(f"{text}; trying the previous checkpoint", RuntimeWarning, stacklevel=2)
    raise CheckpointError(f"no usable checkpoint in {directory}: " + "; ".join(problems))


# ----------------------------------------------------------------------------- run directories
CONFIG_FILE = "config.json"  # everything needed to rebuild the run
METRICS_FILE = "metrics.csv"  # the training log
SUMMARY_FILE = "summary.json"  # what the run's training call returned
EVAL_FILE = "eval.json"  # the evaluation at the end of training
CHECKPOINTS_DIR = "checkpoints"  # the checkpoints of this module, one step_* folder each
BEST_DIR = "best_checkpoint"  # each seed's policy at its best evaluation (RunConfig.keep_best)
_EVAL_PREFIX, _EVAL_SUFFIX = "eval_", ".json"  # evaluations run afterwards: eval_<what>.json
# Keys `save` writes into every meta.json itself (so a copy of a checkpoint does not carry them over).
OWN_META_KEYS = ("step", "written_at", "num_leaves", "empty_leaves")
# The meta key of a kept checkpoint, and the ones older versions wrote (the models in trained/
# carry them: "policy_only" from keep_policy, "params_only" from the detector's keep).
KEPT_KEY = "kept"
KEPT_KEYS = (KEPT_KEY, "policy_only", "params_only")


def eval_file_name(what: str) -> str:
    """The file an evaluation run after training writes its result to: eval_<what>.json."""
    return f"{_EVAL_PREFIX}{what}{_EVAL_SUFFIX}"


def record_files(run_dir) -> list[Path]:
    """The files of a run directory that describe it (config, logs, summary, evaluations), those present."""
    run_dir = Path(run_dir)
    names = [CONFIG_FILE, METRICS_FILE, SUMMARY_FILE, EVAL_FILE]
    evals = sorted(run_dir.glob(f"{_EVAL_PREFIX}*{_EVAL_SUFFIX}"))
    return [p for p in [run_dir / n for n in names] + evals if p.is_file()]


def is_kept(meta: dict | None) -> bool:
    """Whether a checkpoint's meta marks it as a kept copy (parameters only), in any version's words."""
    return bool(meta) and any(meta.get(k) for k in KEPT_KEYS)


def keep_run(run_dir, dest, tree, step: int, source, meta: dict | None = None, what: str = "run") -> Path:
    """Copies `run_dir`'s record files (`record_files`) to `dest` and writes `tree` (the
    parameters a model needs, no optimizer or environment state) as its only checkpoint, step
    `step`, with `meta` (less `OWN_META_KEYS`), `"kept": true` and the `source` checkpoint's path.

    The copy is small enough to keep in a repository; the run's own loaders read it like the run.
    Refuses a `dest` that already holds a run (its `CONFIG_FILE`), naming it as a `what`.
    """
    dest = Path(dest)
    if (dest / CONFIG_FILE).exists():
        raise ValueError(f"{dest} already holds a {what}")
    dest.mkdir(parents=True, exist_ok=True)
    for path in record_files(run_dir):
        shutil.copy2(path, dest / path.name)
    info = {k: v for k, v in (meta or {}).items() if k not in OWN_META_KEYS + KEPT_KEYS}
    save(dest / CHECKPOINTS_DIR, step, tree, meta=info | {KEPT_KEY: True, "source": str(source)})
    return dest


# The one atomic JSON writer (door_rl.io.records), under the name the run folders' writers call.
write_json = records.write_json
