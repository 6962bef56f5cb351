"""The outer training loop: jitted chunks of iterations, vmapped over seeds, with logs,
evaluation and checkpoints between chunks.

    from door_rl import training
    from door_rl.algos.config import PPOConfig
    summary = training.train(PPOConfig(env_name="DoorReach"), training.RunConfig(seeds=4), "runs/reach")
    summary = training.resume("runs/reach")            # continues from the last good checkpoint

A run directory holds `config.json` (everything needed to rebuild the run; its format is
`door_rl.training.run_dir`'s), `metrics.csv`,
`tb/seed_*` (TensorBoard), `checkpoints/step_*` (see `door_rl.io.checkpoint`, which keeps
these names), `eval.json` and `summary.json`. Everything inside a chunk is one compiled function
(`jax.vmap` over seeds of `Learner.iterate`), so the per-chunk Python work costs nothing
measurable at useful chunk sizes.

Layer: training. May import door_rl.algos, door_rl.envs (through env_spec) and door_rl.training.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from door_rl.algos import on_policy, registry
from door_rl.algos.config import OnPolicyConfig
from door_rl.envs import warp_kernels
from door_rl.io import checkpoint
from door_rl.training import env_spec, parallel
from door_rl.io.checkpoint import CHECKPOINTS_DIR, CONFIG_FILE, EVAL_FILE, SUMMARY_FILE
from door_rl.training.config import RunConfig
from door_rl.training.evaluate import make_evaluator, summarize
from door_rl.training.run_dir import config_hash, config_record, load_configs, read_record, run_env_fields, seed_keys
from door_rl.training.run_log import RunLog, carried_wall_s, read_csv

def init_source(source, config: OnPolicyConfig, env, template) -> tuple:
    """(params, obs_stats), seeds first, of the run or kept policy `source` (`RunConfig.init_from`)
    for a run whose fresh state has the shapes of `template` (`jax.eval_shape` of its init): seed
    k takes the source's seed k mod its seed count. The source must observe the same env through
    the same layout with the same networks: anything else is a ValueError naming what differs."""
    from door_rl.training import kept

    where = f"RunConfig.init_from ({source})"
    src_config, _, params, stats, _, _ = kept.load_policy(source)
    record, _ = read_record(source)
    if src_config.env_name != config.env_name:
        raise ValueError(f"{where}: trained on {src_config.env_name}, this run is {config.env_name}")
    src_layout = [f["name"] for f in record.get("env", {}).get("observation_layout", [])]
    layout = [f["name"] for f in env.obs_layout.describe()]
    if src_layout != layout:
        raise ValueError(f"{where}: its observation layout {src_layout} is not this run's {layout}")
    if src_config.normalize_observations != config.normalize_observations:
        raise ValueError(f"{where}: normalize_observations is {src_config.normalize_observations} there, "
                         f"{config.normalize_observations} here")

    def shapes(tree):  # per seed
        return {jax.tree_util.keystr(k): tuple(v.shape[1:]) for k, v in jax.tree_util.tree_leaves_with_path(tree)}

    want, have = shapes(template.params), shapes(params)
    if want != have:
        first = sorted(k for k in want.keys() | have.keys() if want.get(k) != have.get(k))[0]
        raise ValueError(f"{where}: its networks differ from this run's (policy_hidden, value_hidden and activation "
                         f"must match); first difference at {first}: {have.get(first)} there, {want.get(first)} here")
    seeds = jax.tree_util.tree_leaves(template.params)[0].shape[0]
    pick = np.arange(seeds) % jax.tree_util.tree_leaves(params)[0].shape[0]
    take = lambda tree: jax.tree_util.tree_map(lambda a: jnp.asarray(a)[pick], tree)  # noqa: E731
    return take(params), take(stats)


def _is_log_std(path) -> bool:
    return any(getattr(k, "key", None) == "log_std" for k in path)


# ----------------------------------------------------------------------------- state <-> checkpoint
def _saveable(env, ts: on_policy.TrainState) -> on_policy.TrainState:
    es = ts.env_state
    return ts.replace(env_state=es.replace(pipeline_state=env.physics_checkpoint(es.pipeline_state)))


def added_info_defaults(env, saveable_template) -> dict:
    """{checkpoint key: zeros} of the env-state leaves under the info keys the env added since
    older checkpoints were written (env.added_info_keys; DoorOpen's episode violation flags): a
    checkpoint without them restores with zeros there (no violation seen so far)."""
    added = tuple(f"env_state.info.{k}" for k in getattr(env, "added_info_keys", ()))
    if not added:
        return {}
    return {k: np.zeros_like(v) for k, v in checkpoint.flatten(saveable_template).items()
            if any(k == a or k.startswith(a + ".") for a in added)}


def _restore_physics(env):
    per_world = env.physics_restore
    return jax.jit(jax.vmap(jax.vmap(per_world)))  # [seeds, worlds]


def _eval_key(run_config: RunConfig, s: int) -> jax.Array:
    return jax.random.fold_in(jax.random.PRNGKey(run_config.seed + 1), 1_000_003 + s)


# ----------------------------------------------------------------------------- the loop
def _evaluate_seeds(evaluator, params_all, stats_all, keys) -> list[dict]:
    """Per-seed evaluation summaries: seed s's policy (index s of the leading axis) with keys[s]."""
    out = []
    for s, key in enumerate(keys):
        take = lambda tree: jax.tree_util.tree_map(lambda x: x[s], tree)
        out.append(summarize(jax.device_get(evaluator(take(params_all), take(stats_all), key))))
    return out


def _mean_over_seeds(per_seed: list[dict]) -> dict:
    """{metric: mean over seeds} of per-seed evaluation summaries."""
    return {k: float(np.mean([e[k] for e in per_seed])) for k in per_seed[0]}


class Trainer:
    """Compiled pieces of one run, reusable across chunks (and across runs with the same config).

    `devices`: "all" local (and, after `jax.distributed.initialize`, remote) devices or the first
    N; the worlds are split over them (`door_rl.training.parallel`). The number of devices is not part of
    the run's configuration: a run saved on 4 devices continues on 1, with the same results to
    float rounding.
    """

    def __init__(self, config: OnPolicyConfig, run_config: RunConfig, devices="all"):
        self.config, self.run_config = config, run_config
        self.devices = parallel.select_devices(devices)
        self.mesh = parallel.make_mesh(self.devices)
        self.env = env_spec.make_env(config, num_seeds=run_config.seeds, extra_worlds=run_config.eval_episodes)
        self.learner = env_spec.make_learner(config, self.env, axis_name=parallel.AXIS, num_shards=len(self.devices))
        self.num_iterations = config.num_iterations
        self.chunk = run_config.chunk_size(self.num_iterations)
        self.init = jax.jit(jax.vmap(self.learner.init))
        self._chunks: dict[int, Callable] = {}
        self.evaluator = make_evaluator(self.env, self.learner.policy, run_config.eval_episodes)
        self.compile_s = 0.0
        self.compiled_in_background: list[int] = []  # chunk lengths start_compiling compiled
        self.background_compile_from: float | None = None  # when the last one began (perf_counter)
        # Loaded and checked here, before a run writes anything.
        self.init_source = (init_source(run_config.init_from, config, self.env,
                                        jax.eval_shape(self.init, seed_keys(run_config)))
                            if run_config.init_from else None)

    def _masked(self) -> bool:
        return self.num_iterations % self.chunk != 0 and os.environ.get("DOOR_RL_MASKED_CHUNKS", "1") != "0"

    def _compile_chunk(self, ts, length: int):
        """`length` iterations compiled ahead of time; `ts` may be abstract (shapes and shardings)."""
        masked = self._masked()
        run = parallel.sharded_run(self.learner, self.mesh, length, ts, masked=masked)
        return run.lower(ts, jnp.int32(length)).compile() if masked else run.lower(ts).compile()

    def start_compiling(self) -> None:
        """Starts compiling the run's chunk on a background thread, from the state's shapes alone,
        so that XLA compiles it while this thread builds and runs `init` (or restores a checkpoint):
        XLA lets go of the GIL while it compiles, so the two compiles overlap instead of queueing.
        `chunk_fn` waits for it.

        On by default on a GPU (XLA's GPU back end compiles on one thread; the host has cores to
        spare), off on a CPU, where XLA's compile already takes every core and the two compiles
        only compete (a set of training tests on a 2-core CPU: 140 s with it, 127 s without).
        DOOR_RL_OVERLAP_COMPILE=1 or 0 turns it on or off anywhere."""
        choice = os.environ.get("DOOR_RL_OVERLAP_COMPILE", "")
        wanted = choice == "1" if choice in ("0", "1") else self.devices[0].platform != "cpu"
        if self.chunk in self._chunks or not wanted:
            return
        shapes = jax.eval_shape(self.init, seed_keys(self.run_config))
        abstract = jax.tree_util.tree_map(
            lambda s, sharding: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sharding, weak_type=s.weak_type),
            shapes, parallel.state_shardings(shapes, self.mesh))

        def timed():
            t0 = self.background_compile_from = time.perf_counter()
            compiled = self._compile_chunk(abstract, self.chunk)
            return compiled, time.perf_counter() - t0

        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="door_rl_compile")
        self._chunks[self.chunk] = pool.submit(timed)
        pool.shutdown(wait=False)
        self.compiled_in_background.append(self.chunk)

    def chunk_fn(self, ts, n: int) -> Callable:
        """The compiled chunk of `n` iterations (compiled ahead of time on first use, and timed).
        When the run's iterations are not a multiple of the chunk, every chunk runs through one
        masked function of the full chunk length (the last one with fewer iterations active), so
        the run compiles once instead of twice; its metrics are cut to the `n` that ran.
        DOOR_RL_MASKED_CHUNKS=0 compiles the shorter last chunk on its own instead.
        `compile_s` counts a chunk compiled in the background from its start to its end (while
        the main thread's work went on)."""
        masked = self._masked()
        length = self.chunk if masked else n
        if length not in self._chunks:
            t0 = time.perf_counter()
            self._chunks[length] = self._compile_chunk(ts, length)
            self.compile_s += time.perf_counter() - t0
        if isinstance(self._chunks[length], Future):  # compiling in the background (start_compiling)
            self._chunks[length], seconds = self._chunks[length].result()
            self.compile_s += seconds
        fn = self._chunks[length]
        if not masked:
            return fn

        def chunk(state):
            state, metrics = fn(state, jnp.int32(n))
            return state, jax.tree_util.tree_map(lambda v: v[:, :n], metrics)

        return chunk

    def evaluate(self, ts) -> list[dict]:
        params_all, stats_all = parallel.to_host((ts.params, ts.obs_stats))
        keys = [_eval_key(self.run_config, s) for s in range(self.run_config.seeds)]
        return _evaluate_seeds(self.evaluator, params_all, stats_all, keys)

    def fresh_state(self):
        ts = self.init(seed_keys(self.run_config))
        if self.init_source is not None:  # fine-tuning: the optimiser starts fresh (Adam's moments at zero)
            params, stats = self.init_source
            if self.run_config.init_from_fresh_std:  # keep the fresh init's log_std leaves
                params = jax.tree_util.tree_map_with_path(
                    lambda path, src, fresh: fresh if _is_log_std(path) else src, params, ts.params)
            ts = ts.replace(params=params, obs_stats=stats)
        return parallel.shard_state(ts, self.mesh)

    def save(self, directory, ts, meta: dict):
        host = parallel.to_host(_saveable(self.env, ts))
        if jax.process_index() != 0:  # one writer per run
            return None
        return checkpoint.save(directory, int(np.max(host.iteration)), host, meta=meta,
                               keep=self.run_config.keep_checkpoints)

    def restore(self, directory):
        template = self.init(seed_keys(self.run_config))
        saveable_template = _saveable(self.env, template)
        # Env-state leaves an environment has renamed since (env.renamed_info_keys: {old: new}).
        renamed = {f"env_state.info.{old}": f"env_state.info.{new}"
                   for old, new in getattr(self.env, "renamed_info_keys", {}).items()}
        defaults = added_info_defaults(self.env, saveable_template)
        restored, meta, path = checkpoint.restore_latest(directory, jax.device_get(saveable_template), renamed,
                                                         defaults)
        restored = jax.tree_util.tree_map(jnp.asarray, restored)
        physics = _restore_physics(self.env)(template.env_state.pipeline_state, restored.env_state.pipeline_state,
                                              restored.env_state.info)
        ts = restored.replace(env_state=restored.env_state.replace(pipeline_state=physics))
        return parallel.shard_state(ts, self.mesh), meta, path


def _chunk_rows(m: dict, config: OnPolicyConfig, chunk_index: int, iteration: int, wall_s: float, sps: float) -> list:
    """Per-seed CSV rows from a chunk's metrics (arrays [seeds, iterations])."""
    m = {k: np.asarray(v, np.float64) for k, v in m.items()}
    rows = []
    for s in range(m["episodes/episodes"].shape[0]):
        episodes = m["episodes/episodes"][s].sum()
        per = lambda k: m[k][s].sum() / episodes if episodes > 0 else math.nan
        row = {"seed": s, "chunk": chunk_index, "iteration": iteration, "env_steps": on_policy.env_steps(config, iteration),
               "wall_s": round(wall_s, 3), "train/episodes": float(episodes),
               "train/episode_return": per("episodes/return_sum"), "train/success_rate": per("episodes/success_sum"),
               "train/episode_length": per("episodes/length_sum"), "train/nan_physics": float(m["episodes/nan_physics"][s].sum()),
               "train/reward_mean": float(m["train/reward_mean"][s].mean()),
               "train/action_std": float(m["train/action_std"][s][-1]), "perf/sps": sps}
        for k, v in m.items():
            if k.startswith(("loss/", "relabel/")):
                row[k] = float(v[s].mean())
        rows.append(row)
    return rows


def finished_summary(out_dir, config: OnPolicyConfig) -> dict | None:
    """The summary of a run in `out_dir` that has nothing left to do (its newest checkpoint at the
    config's last iteration and its summary.json written as finished), else None. A run stopped
    between its last checkpoint and its summary still evaluates when resumed."""
    out = Path(out_dir)
    steps = checkpoint.list_steps(out / CHECKPOINTS_DIR)
    if not steps or steps[-1] < config.num_iterations or not (out / SUMMARY_FILE).is_file():
        return None
    try:
        summary = json.loads((out / SUMMARY_FILE).read_text())
    except (OSError, ValueError):
        return None  # a damaged summary: the resume writes it again
    return summary if isinstance(summary, dict) and summary.get("finished") is True else None


def resume_hint(out_dir) -> str:
    return f"continue with resume (`door-rl train --resume {out_dir}`)"


def _progress(done: int, total: int, rows: list, sps: float, width: int = 24) -> str:
    frac = done / max(total, 1)
    bar = "#" * int(round(frac * width)) + "." * (width - int(round(frac * width)))
    def mean(k):
        values = [r.get(k, math.nan) for r in rows]
        return np.nanmean(values) if rows and not all(math.isnan(v) for v in values) else math.nan

    kl = "loss/approx_kl" if rows and "loss/approx_kl" in rows[0] else "loss/kl"  # PPO's estimate, TRPO's exact KL
    return (f"[{bar}] {rows[0]['env_steps'] if rows else 0:>12,d} steps/seed  {sps:>10,.0f} steps/s  "
            f"return {mean('train/episode_return'):8.2f}  success {mean('train/success_rate'):5.2f}  "
            f"kl {mean(kl):.4f}")


class _Interrupts:
    """Ctrl-C (SIGINT) while training: the first lets the running chunk finish, then the loop saves
    it and raises KeyboardInterrupt; a second raises at once. Not at once the first time because a
    chunk runs inside compiled code that MuJoCo Warp calls back into Python from: an exception
    raised in that callback is dropped, and the process then crashed without saving (seen on a
    GPU). Outside the main thread signals cannot be caught and nothing changes."""

    def __init__(self, log: Callable[[str], None]):
        self.log = log
        self.requested = False
        self._installed = False
        self._previous = None

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        self.log("interrupt: saving once the running chunk ends (Ctrl-C again to stop at once)")

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
            self._installed = True
        return self

    def __exit__(self, *exc):
        if self._installed:  # None: the previous handler was not set from Python (the default's)
            signal.signal(signal.SIGINT, signal.SIG_DFL if self._previous is None else self._previous)
        return False


def train(config: OnPolicyConfig, run_config: RunConfig, out_dir, resume: bool = False,
          log: Callable[[str], None] = print, trainer: Trainer | None = None, stop_after_chunks: int | None = None,
          devices="all") -> dict:
    """Trains (or continues) a run in `out_dir` and returns its summary (also in summary.json).

    `stop_after_chunks`: stop (with a checkpoint) after this many chunks of this call, to continue
    later with `resume` (a job on a time-limited queue); the summary then says `"finished": False`.

    metrics.csv and TensorBoard get a chunk's rows only once the checkpoint that covers the chunk
    is committed, so the log never holds rows past the state a resume starts from (a run killed
    between checkpoints, or before its first, resumes without duplicate rows).
    """
    out = Path(out_dir)
    cfg_path = out / CONFIG_FILE
    lead = jax.process_index() == 0  # with several processes, only the first writes files
    if resume:
        saved_config, saved_run = load_configs(out)
        if (saved_config, saved_run) != (config, run_config):
            raise ValueError(f"{out} was started with another configuration; resume it with `train.resume({str(out)!r})`")
        done = finished_summary(out, config)
        if done is not None:  # nothing is built or written: every file of the run stays as it is
            log(f"{out_dir} is finished ({done.get('iterations', config.num_iterations)} iterations); nothing to do")
            return done
    elif cfg_path.exists() and lead:
        raise ValueError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    t_start = time.perf_counter()
    # Built before anything is written: a rejected device count or env field leaves no folder behind.
    trainer = trainer if trainer is not None else Trainer(config, run_config, devices)
    env = trainer.env
    out.mkdir(parents=True, exist_ok=True)
    if not resume and lead:
        checkpoint.write_json(cfg_path, config_record(config, run_config, env), default=str)
    ck_dir = out / CHECKPOINTS_DIR
    runlog = RunLog(out, run_config.seeds, tensorboard=run_config.tensorboard, enabled=lead)
    meta_common = {"config_hash": config_hash(config, run_config)}

    saved_steps = checkpoint.list_steps(ck_dir) if resume else []  # a checkpoint's step is its iteration
    if not saved_steps or saved_steps[-1] < trainer.num_iterations:  # (a finished run trains no chunk)
        trainer.start_compiling()  # the chunk compiles while the state is built or restored
    iteration = 0
    ts = None
    if saved_steps:
        ts, meta, path = trainer.restore(ck_dir)
        if meta.get("config_hash") != meta_common["config_hash"]:
            raise ValueError(f"checkpoint {path} belongs to another configuration")
        iteration = int(meta["iteration"])
        log(f"resumed from {path} (iteration {iteration}, {on_policy.env_steps(config, iteration):,} env steps per seed)")
    wall_before = 0.0  # the run's wall clock so far [s]: metrics.csv's wall_s and the summary carry it on
    if resume:
        runlog.truncate_after(iteration)  # rows of a log written by an older version past the checkpoint
        if runlog.path.is_file():
            wall_before = carried_wall_s(r.get("wall_s", math.nan) for r in read_csv(runlog.path))

    def wall_s() -> float:
        return wall_before + time.perf_counter() - t_start

    if ts is None:
        ts = trainer.fresh_state()
        if run_config.init_from:
            log(f"starting from the policy, value function and normaliser of {run_config.init_from}")
    to_state_s = time.perf_counter() - t_start  # env built, state initialised or restored (its compile included)

    total = trainer.num_iterations
    chunk_index = iteration // trainer.chunk
    log(f"{config.env_name} / {registry.name_of(config)} on {len(trainer.devices)} device(s) ({trainer.devices[0].device_kind}): "
        f"{run_config.seeds} seed(s) x {config.num_envs} worlds, {total} iterations of "
        f"{config.batch_size:,} steps ({on_policy.env_steps(config, total):,} env steps per seed), chunks of {trainer.chunk}")
    prebuilt = warp_kernels.last_report()
    if prebuilt is not None:
        log(f"MuJoCo Warp: {prebuilt.modules} kernel modules built or loaded on {prebuilt.workers} threads in "
            f"{prebuilt.define_s + prebuilt.build_s:.1f} s")
    wall_train = 0.0
    chunk_times: list[float] = []  # this session's chunks [s]: the first pays MuJoCo Warp's kernel builds on a new machine
    to_first_chunk_s = None
    eval_rows = []
    best = None  # each seed's best policy so far (RunConfig.keep_best), kept on the host and in BEST_DIR

    def host_policy():
        return parallel.to_host({"params": ts.params, "obs_stats": ts.obs_stats})

    if run_config.keep_best:
        from door_rl.training.best import BestPolicies

        # to_host is a collective where several processes train: every one takes part, the first writes.
        best = BestPolicies(out / checkpoint.BEST_DIR, host_policy(), meta=meta_common, write=lead)

    def keep_if_best(evals):
        if best is not None:
            best.update(host_policy(), evals, iteration, on_policy.env_steps(config, iteration))

    pending: list[dict] = []  # rows of chunks not yet covered by a committed checkpoint
    chunks_this_call = 0

    def save():
        trainer.save(ck_dir, ts, {**meta_common, "iteration": iteration, "env_steps": on_policy.env_steps(config, iteration)})
        runlog.write(pending)
        pending.clear()

    with _Interrupts(log) as interrupts:
        try:
            while iteration < total:
                if stop_after_chunks is not None and chunks_this_call >= stop_after_chunks:
                    break
                n = min(trainer.chunk, total - iteration)
                fn = trainer.chunk_fn(ts, n)
                t0 = time.perf_counter()
                ts, m = fn(parallel.shard_state(ts, trainer.mesh))
                m = jax.device_get(m)
                dt = time.perf_counter() - t0
                wall_train += dt
                chunk_times.append(dt)
                if to_first_chunk_s is None:
                    to_first_chunk_s = time.perf_counter() - t_start
                iteration += n
                chunk_index += 1
                chunks_this_call += 1
                sps = run_config.seeds * n * config.batch_size / dt
                rows = _chunk_rows(m, config, chunk_index, iteration, wall_s(), sps)
                if run_config.eval_every and chunk_index % run_config.eval_every == 0 and iteration < total:
                    evals = trainer.evaluate(ts)
                    for r, e in zip(rows, evals):
                        r.update(e)
                    keep_if_best(evals)
                pending.extend(rows)
                log(_progress(iteration, total, rows, sps))
                stopping = interrupts.requested or (stop_after_chunks is not None
                                                    and chunks_this_call >= stop_after_chunks)
                if chunk_index % run_config.checkpoint_every == 0 or iteration >= total or stopping:
                    save()
                if stopping:
                    break
        except KeyboardInterrupt:  # a second Ctrl-C, or one outside the handler's reach
            log("interrupted: saving a checkpoint of the last finished chunk before stopping")
            save()
            runlog.close()
            log(f"interrupted: saved at iteration {iteration} of {total}; {resume_hint(out_dir)}")
            raise
    if interrupts.requested:
        runlog.close()
        log(f"interrupted: saved at iteration {iteration} of {total}; {resume_hint(out_dir)}")
        raise KeyboardInterrupt

    if iteration < total:
        runlog.close()
        log(f"stopped after {chunks_this_call} chunk(s) at iteration {iteration} of {total}; {resume_hint(out_dir)}")
        return {"finished": False, "iterations": iteration, "env_steps_per_seed": on_policy.env_steps(config, iteration)}
    evals = trainer.evaluate(ts)
    keep_if_best(evals)
    final_rows = []
    for s, e in enumerate(evals):
        final_rows.append({"seed": s, "chunk": chunk_index, "iteration": iteration,
                           "env_steps": on_policy.env_steps(config, iteration), "wall_s": round(wall_s(), 3),
                           **e})
        eval_rows.append({"seed": s, **e})
    runlog.write(final_rows)
    runlog.close()
    if lead:
        (out / EVAL_FILE).write_text(json.dumps({"episodes_per_seed": run_config.eval_episodes, "seeds": eval_rows},
                                                  indent=2))
    summary = {
        "finished": True, "env": config.env_name, "algo": registry.name_of(config), "seeds": run_config.seeds, "iterations": iteration,
        "env_steps_per_seed": on_policy.env_steps(config, iteration),
        "wall_s_total": wall_s(), "compile_s": trainer.compile_s,  # all sessions' (this one's: train_s_this_session)
        "compiled_in_background": bool(trainer.compiled_in_background),
        # When this run's background compile began, on the run's clock: what came before it (the
        # env built, `init` traced) is start-up the compile cannot hide.
        "background_compile_from_s": (trainer.background_compile_from - t_start
                                      if trainer.background_compile_from is not None else None),
        "train_s_this_session": wall_train,
        # Time to the first chunk's end (compile included), and that chunk's own time against the
        # median of the later ones: the difference is what running it the first time cost (on a
        # GPU machine MuJoCo Warp builds or loads its kernels there; its cache keeps them).
        "to_state_s": to_state_s, "to_first_chunk_s": to_first_chunk_s, "first_chunk_s": chunk_times[0] if chunk_times else None,
        "later_chunk_median_s": float(np.median(chunk_times[1:])) if len(chunk_times) > 1 else None,
        "device": jax.devices()[0].device_kind,
        # This process's parallel MuJoCo Warp kernel build (envs/warp_kernels.py), null if none ran.
        "warp_prebuild": dataclasses.asdict(prebuilt) if prebuilt is not None else None,
        "eval": _mean_over_seeds(evals),
        "eval_per_seed": evals,
    }
    if best is not None and best.score is not None:  # where each seed's kept best came from (RunConfig.keep_best)
        summary["best"] = {"score": "eval/success_rate", "score_per_seed": best.score.tolist(),
                           "iteration_per_seed": best.iteration.tolist(), "env_steps_per_seed": best.env_steps.tolist()}
    if lead:
        (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2))
    log(f"done: eval success {summary['eval']['eval/success_rate']:.3f} (mean over seeds), final "
        f"{distance_name(config.env_name)} distance {summary['eval']['eval/final_distance_mean_m'] * 100:.1f} cm; "
        f"{summary['wall_s_total']:.0f} s in all "
        f"({trainer.compile_s:.0f} s compiling); run in {out}")
    return summary


def resume(out_dir, log: Callable[[str], None] = print, stop_after_chunks: int | None = None, devices="all") -> dict:
    """Continues the run in `out_dir` from its newest usable checkpoint (on any number of devices)."""
    config, run_config = load_configs(out_dir)
    return train(config, run_config, out_dir, resume=True, log=log, stop_after_chunks=stop_after_chunks, devices=devices)


def run(*args, **kwargs) -> dict:
    """`train`'s name before it was the training layer's one verb; warns, then trains."""
    import warnings

    warnings.warn("door_rl.training.run is now door_rl.training.train", DeprecationWarning, stacklevel=2)
    return train(*args, **kwargs)


# What an evaluation's final distance measures in each task (the envs' `eval_signals`): the
# point to its target; in the door tasks the gripper's grasp point to the handle's (DoorOpen's
# too: there it tells whether the gripper still holds the handle once the door is open).
DISTANCE_NAMES = {"PointReach": "point-to-target", "DoorReach": "gripper-to-handle", "DoorOpen": "gripper-to-handle"}


def distance_name(env_name: str) -> str:
    return DISTANCE_NAMES.get(env_name, "distance-to-target")


def accel_name(env_name: str) -> str:
    """The name of `eval/joint_accel_sq_mean` in `env_name`: the arm's joints [rad²/s⁴] in the
    door tasks; PointReach's "joint velocities" are the point's, so there it is the point's [m²/s⁴]."""
    return "point accel² [m²/s⁴]" if env_name == "PointReach" else "joint accel² [rad²/s⁴]"


def eval_line(env_name: str, m: dict) -> str:
    """Success and final distance of an evaluation's metrics `m` (a seed's or the mean over seeds)."""
    return (f"success {m['eval/success_rate']:.3f}, final {distance_name(env_name)} distance "
            f"{m['eval/final_distance_mean_m'] * 100:.2f} ± {m['eval/final_distance_std_m'] * 100:.2f} cm")


def seed_eval_line(env_name: str, m: dict) -> str:
    """`eval_line` with the two smoothness measures, as `evaluate_run` logs each seed."""
    return (f"{eval_line(env_name, m)}, action change² {m['eval/action_change_sq_mean']:.4f}, "
            f"{accel_name(env_name)} {m['eval/joint_accel_sq_mean']:.1f}")


def evaluate_run(out_dir, episodes: int = 1000, seed: int = 0, log: Callable[[str], None] = print,
                 env_overrides: dict | None = None, randomization_overrides: dict | None = None,
                 which: str = "latest") -> dict:
    """Deterministic-policy evaluation of a run's newest checkpoint (`which="best"`: its best
    policies, `RunConfig.keep_best`) on `episodes` fresh episodes per seed.

    `env_overrides`: EnvConfig fields to change from the run's for this evaluation only (say,
    `observe_as_right_hinged`, or the observation perturbations `obs_*`);
    `randomization_overrides`: ranges of the episode draws to change ({"door_damping": [1, 20]},
    `env_spec.randomization`: doors and placements the policy was not trained on). Both are
    recorded with the result.
    """
    from door_rl.training.kept import load_policy

    config, run_config, params_all, stats_all, meta, path = load_policy(out_dir, which=which)
    if env_overrides:
        config = config.replace(env_overrides=run_env_fields(out_dir, env_overrides)[1])
    env = env_spec.make_env(config, num_seeds=0, extra_worlds=episodes, randomization_overrides=randomization_overrides)
    evaluator = make_evaluator(env, env_spec.make_learner(config, env).policy, episodes)
    keys = [jax.random.fold_in(jax.random.PRNGKey(10_000 + seed), s) for s in range(run_config.seeds)]
    results = _evaluate_seeds(evaluator, params_all, stats_all, keys)
    mean = _mean_over_seeds(results)
    record = {"checkpoint": str(path), "which": which, "iteration": meta["iteration"],
              **({"best_iteration_per_seed": meta["best_iteration_per_seed"]} if "best_iteration_per_seed" in meta else {}),
              "episodes_per_seed": episodes, "seed": seed,
              "device": jax.devices()[0].device_kind, "env_overrides_at_eval": dict(env_overrides or {}),
              "randomization_at_eval": dict(randomization_overrides or {}),
              "mean_over_seeds": mean, "per_seed": results}
    log(f"{config.env_name}: {episodes} episodes x {run_config.seeds} seed(s) from {path.name}")
    for s, r in enumerate(results):
        log(f"  seed {s}: {seed_eval_line(config.env_name, r)}")
    return record


__all__ = ["RunConfig", "Trainer", "train", "run", "resume", "evaluate_run", "CONFIG_FILE", "eval_line", "seed_eval_line",
           "distance_name", "accel_name", "carried_wall_s", "finished_summary"]
