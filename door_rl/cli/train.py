"""`door-rl train | eval | export | sweep | plot`: training runs, their evaluation and export,
and sweeps of runs.

Layer: cli (the top: wires every layer together, each imported inside its subcommand).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from door_rl.cli.options import add_dataclass_args, picked, positive_int


def config_file(path) -> tuple[str | None, dict, dict]:
    """(algo or None, learner fields, RunConfig fields) of a --config file: a run's config.json
    ({"algo": ..., "learner": {...}, "run": {...}}; version 1: {"ppo": {...}, "run": {...}}),
    experiments/*.json in either layout, or learner fields at the top level."""
    from door_rl.validation import read_json

    record = read_json(path, "--config file")
    if not isinstance(record, dict):
        raise ValueError(f"--config file {path}: expected a JSON object, got {type(record).__name__}")
    algo = record.get("algo")
    if "learner" in record:
        section, base = "learner", record["learner"]
    elif "ppo" in record:
        section, base, algo = "ppo", record["ppo"], algo or "ppo"
    else:
        section = "learner"
        base = {k: v for k, v in record.items() if k not in ("run", "algo", "format_version")}
    run_base = record.get("run", {})
    for name, part in ((section, base), ("run", run_base)):
        if not isinstance(part, dict):
            raise ValueError(f"--config file {path}: {name!r} must be an object of fields, got {type(part).__name__}")
    if isinstance(record.get("env"), dict):  # a run's config.json: its env fields keep the run's meaning
        from door_rl.training.run_dir import old_env_fields  # (a DoorOpen run saved without success_rule: "door_angle")

        base = old_env_fields(record, base)
    return algo, base, run_base


# Env steps per second (all seeds together) a training run reaches on a CPU, for the estimate
# below: docs/benchmarks.md, "Environment throughput on the CPU" (the door tasks' envs alone at
# 256 worlds, so an upper bound for training; PointReach, without physics, a default-size run).
CPU_ENV_STEPS_PER_S = {"DoorReach": 924, "DoorOpen": 757, "PointReach": 40_000}
LONG_RUN_S = 300.0  # a run expected to take longer than this on a CPU is announced with how to shrink it


def cpu_run_seconds(env_name: str, env_steps_per_seed: int, seeds: int) -> float | None:
    """Seconds a run of `seeds` x `env_steps_per_seed` env steps takes on a CPU at the rate
    measured for `env_name` (CPU_ENV_STEPS_PER_S), compile not included; None for an env not measured."""
    rate = CPU_ENV_STEPS_PER_S.get(env_name)
    return None if rate is None else seeds * env_steps_per_seed / rate


def duration_text(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} minutes"
    return f"{seconds / 3600:.1f} hours"


def cpu_size_warning(env_name: str, env_steps_per_seed: int, seeds: int, num_envs: int, platform: str) -> str | None:
    """The line to print before a run on a CPU that will take longer than LONG_RUN_S: how long,
    from what rate, and the options that make it small; None on an accelerator or for a short run."""
    seconds = cpu_run_seconds(env_name, env_steps_per_seed, seeds)
    if platform != "cpu" or seconds is None or seconds <= LONG_RUN_S:
        return None
    rate = CPU_ENV_STEPS_PER_S[env_name]
    return (f"door-rl: warning: no GPU: {seeds} seed(s) x {env_steps_per_seed:,} env steps of {env_name} take about "
            f"{duration_text(seconds)} on a CPU (at {rate:,} env steps/s, as measured on one); for a short run give "
            f"fewer steps and worlds, e.g. --total-steps 50000 --num-envs 64 (now {env_steps_per_seed:,} and {num_envs:,})")


def cmd_train(args: argparse.Namespace) -> int:
    from door_rl import training
    from door_rl.algos import registry
    from door_rl.training import env_spec, parallel
    from door_rl.training.config import RunConfig
    from door_rl.validation import parse_assignments

    # Everything is checked before anything is created: a rejected command leaves no folder behind.
    if args.distributed:
        import jax

        jax.distributed.initialize()  # reads JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID
    devices = parallel.select_devices(args.devices)
    if args.resume:
        if args.out or args.config:
            raise ValueError("--resume continues a run with its own config.json: give no --out or --config with it")
        summary = training.resume(args.resume, stop_after_chunks=args.stop_after_chunks, devices=args.devices)
        return 0 if summary is not None else 1
    if not args.out:
        raise ValueError("--out is required (the run directory), or --resume RUN_DIR")
    file_algo, base, run_base = config_file(args.config) if args.config else (None, {}, {})
    algo = args.algo or file_algo or "ppo"
    if file_algo and args.algo and file_algo != args.algo:
        raise ValueError(f"--algo {args.algo} disagrees with the --config file's algo {file_algo!r}")
    cls = registry.config_class(algo)
    where = f" in --config file {args.config}" if args.config else ""
    fields = {**base, **picked(args, cls)}
    env_overrides = {**dict(base.get("env_overrides", {}) or {}), **parse_assignments(args.env_set, "--env-set")}
    fields["env_overrides"] = env_overrides
    reward_overrides = {**dict(base.get("reward_overrides", {}) or {}), **parse_assignments(args.reward_set, "--reward-set")}
    if reward_overrides:
        fields["reward_overrides"] = reward_overrides
    ranges = {**dict(base.get("randomization_overrides", {}) or {}),
              **parse_assignments(args.randomization_set, "--randomization-set")}
    if ranges:
        fields["randomization_overrides"] = ranges
    try:
        config = cls.from_dict(fields)
        env_spec.check_config(config)
        run_config = RunConfig.from_dict({**run_base, **picked(args, RunConfig)})
    except (TypeError, ValueError) as err:
        raise ValueError(f"{err}{where}") from None
    # An --out that already holds a run is refused by training.train, before anything is built or written.
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise ValueError(f"--out {args.out} exists and is not a directory")
    from door_rl.algos import on_policy

    # Said before the environment is built and compiled (minutes on a CPU), so that a run too large
    # for the machine can be stopped and shrunk at once.
    warning = cpu_size_warning(config.env_name, on_policy.env_steps(config, config.num_iterations), run_config.seeds,
                               config.num_envs, devices[0].platform)
    if warning:
        import sys

        print(warning, file=sys.stderr, flush=True)
    training.train(config, run_config, args.out, stop_after_chunks=args.stop_after_chunks, devices=args.devices)
    return 0


def results_dir(run_dir, out) -> Path:
    """Where an evaluation of `run_dir` writes: `out` if given; else the run directory itself,
    except for a kept model (its newest checkpoint is a kept, parameters-only one, as
    `checkpoint.keep_run` writes them and older versions' `keep_policy` and the detector's `keep`
    did), whose folder stays as it is in the repository: its results go to runs/eval/<name>/ instead."""
    from door_rl.io import checkpoint

    if out:
        return Path(out)
    if checkpoint.is_kept(checkpoint.latest_meta(Path(run_dir) / checkpoint.CHECKPOINTS_DIR)):
        return Path("runs") / "eval" / Path(run_dir).resolve().name
    return Path(run_dir)


def write_result(run_dir, out, what: str, record: dict) -> Path:
    """Writes an evaluation's `record` as eval_<what>.json into `results_dir(run_dir, out)`."""
    from door_rl.io import checkpoint

    out_dir = results_dir(run_dir, out)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / checkpoint.eval_file_name(what)
    path.write_text(json.dumps(record, indent=2))
    return path


def cmd_eval(args: argparse.Namespace) -> int:
    from door_rl import training
    from door_rl.validation import parse_assignments

    overrides = parse_assignments(args.env_set, "--env-set")
    ranges = parse_assignments(args.randomization_set, "--randomization-set")
    config, run_config = training.load_configs(args.run)  # a missing or damaged config.json is named before anything runs
    from door_rl.training import env_spec, evaluate

    env_spec.randomization(ranges)  # a bad range is named before anything is built
    with evaluate.reporting(evaluate.EvalProgress(run_config.seeds)):  # a minute on a CPU: show it moving
        record = training.evaluate_run(args.run, episodes=args.episodes, seed=args.seed, env_overrides=overrides,
                                    randomization_overrides=ranges, which=args.checkpoint)
    tag = "_best" if args.checkpoint == "best" else ""
    tag += "".join(f"_{k}={json.dumps(v, separators=(',', ':'))}" for k, v in sorted({**overrides, **ranges}.items()))
    out = write_result(args.run, args.out, f"{args.episodes}x_seed{args.seed}{tag}", record)
    m = record["mean_over_seeds"]
    from door_rl.training.loop import eval_line

    print(f"{eval_line(config.env_name, m)} (mean over seeds); written to {out}")
    if "eval/failure_door_not_at_target_rate" in m:
        print(f"failed: door never at its target {m['eval/failure_door_not_at_target_rate']:.3f}, at the target but "
              f"with a violation {m['eval/failure_at_target_with_violation_rate']:.3f} (contact "
              f"{m['eval/failure_with_contact_violation_rate']:.3f}, door overspeed "
              f"{m['eval/failure_with_door_speed_violation_rate']:.3f}, grasp overspeed "
              f"{m['eval/failure_with_grasp_speed_violation_rate']:.3f}; shares of all episodes)")
    if "eval/base_contact_episode_rate" in m:
        print(f"contact in {m['eval/contact_episode_rate']:.3f} of the episodes; the base's chassis on the panel in "
              f"{m['eval/base_contact_episode_rate']:.3f}")
    if "eval/base_overaccel_steps_mean" in m:
        print(f"base commands changing faster than its acceleration limits: {m['eval/base_overaccel_steps_mean']:.1f} "
              f"steps per episode (a runner's envelope clamps them)")
    if "eval/latch_released_rate" in m:
        print(f"latch released in {m['eval/latch_released_rate']:.3f} of the episodes: the handle held until then "
              f"{m['eval/grasp_held_until_unlatch_rate']:.3f}, never grasped before {m['eval/unlatched_without_grasp_rate']:.3f}, "
              f"grasped and let go before {m['eval/unlatched_after_letting_go_rate']:.3f}")
    if args.video:
        from door_rl.sim import video
        from door_rl.training import video_eval

        try:
            for path in video_eval.record_eval_videos(args.run, args.video, episodes=args.video_episodes,
                                                      seed=args.seed, env_overrides=overrides, log=lambda line: None,
                                                      which=args.checkpoint):
                print(f"wrote {path}")
        except video.RenderUnavailable as err:
            print(f"rendering unavailable ({err}); no video written")
    return 0


def check_folder_creatable(path) -> None:
    """ValueError "cannot create the folder PATH: why" unless `path` is a folder or can be made one,
    found out by making it (and its missing parents) and removing what was made: the one test
    that holds for every reason a folder cannot be made (a file in the way, no permission, /proc)."""
    path = Path(path)
    if path.is_dir():
        return
    missing = [p for p in (path, *path.parents) if not p.exists()]  # deepest first
    try:
        path.mkdir(parents=True)
    except OSError as err:
        raise ValueError(f"cannot create the folder {path}: {err.strerror or err}") from None
    for p in missing:
        p.rmdir()


def cmd_export(args: argparse.Namespace) -> int:
    check_folder_creatable(args.out)  # before the run is loaded (seconds) and exported
    from door_rl.training import export

    out = export.export_policy(args.run, args.out, seed_index=args.seed_index, onnx=not args.no_onnx)
    from door_rl.deploy import load_policy

    spec = load_policy(out).spec
    files = ", ".join(sorted(p.name for p in Path(out).iterdir() if p.suffix in (".npz", ".json", ".onnx")))
    print(f"exported {spec['env']['name']} / {spec['training']['algo']} seed {spec['training']['seed_index']} "
          f"(iteration {spec['training']['iteration']}) to {out}: {files}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from door_rl.training import sweep

    plan = sweep.load_sweep(args.file)  # every point checked before anything runs
    out = Path(args.out) if args.out else Path("runs") / "sweeps" / plan.name
    rows = sweep.run_sweep(plan, out, log=print, backend=args.backend)
    print(f"{len(rows)} point(s) done; summary in {out / 'summary.md'}")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from door_rl.io.checkpoint import CONFIG_FILE

    if (Path(args.sweep_dir) / CONFIG_FILE).is_file():  # one run's folder, not a sweep's
        from door_rl.training import plotting

        paths = [plotting.plot_run(args.sweep_dir)]
    else:
        from door_rl.training import sweep_plots

        paths = sweep_plots.plot_sweep(args.sweep_dir)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def add_parsers(sub, algo: str) -> None:
    """The `train`, `eval`, `sweep`, `plot` and `export` subcommands; `algo`: the learner whose options `train` shows."""
    # Config modules that import no jax: --help stays quick.
    from door_rl.algos import registry
    from door_rl.training.config import RunConfig

    p = sub.add_parser("train", help="train a policy with PPO, TRPO or improved PPO (several seeds in one compile)",
                       description=f"Options below are {algo}'s; `door-rl train --algo NAME --help` shows another "
                                   f"learner's ({', '.join(registry.names())}).")
    p.add_argument("--algo", default=None, choices=registry.names(),
                   help="the learner (default ppo, or the --config file's); its own options follow")
    p.add_argument("--out", help="run directory to create (config, logs, checkpoints)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue this run from its last good checkpoint")
    p.add_argument("--config", help="a JSON file to start from: a run's config.json ({\"algo\": ..., \"learner\": "
                                    "fields, \"run\": RunConfig fields}; the older {\"ppo\": ...} too) or "
                                    "experiments/*.json; options given here win")
    p.add_argument("--env-set", action="append", metavar="NAME=VALUE",
                   help="override an EnvConfig field, e.g. --env-set episode_length=100 (repeatable)")
    p.add_argument("--reward-set", action="append", metavar="NAME=VALUE",
                   help="override a reward weight (RewardScales), e.g. --reward-set action_rate=0.01 (repeatable)")
    p.add_argument("--randomization-set", action="append", metavar="NAME=[LO,HI]",
                   help="train on other ranges of the episode draws (Randomization's fields), e.g. "
                        "--randomization-set grasp_friction=[0.6,1.8] (repeatable; the run's evaluations use them too)")
    p.add_argument("--devices", default="all",
                   help="devices to split the worlds over: 'all' (default) or the first N")
    p.add_argument("--distributed", action="store_true",
                   help="multi-host: call jax.distributed.initialize() first (see door_rl/training/parallel.py)")
    p.add_argument("--stop-after-chunks", type=positive_int, default=None,
                   help="stop with a checkpoint after this many chunks (continue later with --resume)")
    add_dataclass_args(p, registry.config_class(algo),
                        skip=("env_overrides", "reward_overrides", "randomization_overrides"),
                        renames={"env_name": "env", "total_env_steps": "total_steps"})
    add_dataclass_args(p, RunConfig)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("eval", help="evaluate a run's deterministic policy on fresh episodes")
    p.add_argument("run", help="run directory")
    p.add_argument("--episodes", type=positive_int, default=1000, help="episodes per seed (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes (default 0)")
    p.add_argument("--checkpoint", choices=("latest", "best"), default="latest",
                   help="the newest checkpoint (default) or each seed's best policy of a run trained with "
                        "--keep-best true")
    p.add_argument("--env-set", action="append", metavar="NAME=VALUE",
                   help="change an EnvConfig field for this evaluation only, e.g. --env-set "
                        "observe_as_right_hinged=true (repeatable; recorded in the result)")
    p.add_argument("--randomization-set", action="append", metavar="NAME=[LO,HI]",
                   help="change a range of the episode draws for this evaluation only, e.g. --randomization-set "
                        "door_damping=[1,20] (repeatable; Randomization's fields; recorded in the result)")
    p.add_argument("--out", metavar="DIR", help="folder for the result JSON (default: the run directory; "
                                                "runs/eval/NAME for a kept policy, whose folder is left as it is)")
    p.add_argument("--video", metavar="DIR", help="also write the first evaluation episodes as videos into DIR "
                                                  "(MP4 with imageio-ffmpeg, else GIF; needs offscreen OpenGL)")
    p.add_argument("--video-episodes", type=positive_int, default=3, help="episodes to film with --video (default 3)")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("sweep", help="run a sweep file: algorithms x config fields x seeds, each point a run")
    p.add_argument("file", help="sweep file (TOML or JSON, e.g. experiments/sweeps/pointreach_demo.toml)")
    p.add_argument("--out", metavar="DIR", help="sweep folder (default runs/sweeps/NAME); rerun to resume")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: points one after another here; ray: one Ray task per point (the [ray] extra)")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("plot", help="a sweep's learning curves (IQM, 95 %% bootstrap CIs) and final distances, "
                                    "or one run's learning curves (its seeds' mean and range)")
    p.add_argument("sweep_dir", metavar="DIR", help="sweep folder written by door-rl sweep, or a run folder "
                                                     "(door-rl train; its plot goes to DIR/plots/learning_curves.png)")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("export", help="write a run's policy as policy.npz / policy.json / policy.onnx for the "
                                      "numpy runner (door_rl.deploy)")
    p.add_argument("run", help="run directory or kept policy (e.g. trained/door_reach_ppo)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write the exported files to")
    p.add_argument("--seed-index", type=int, default=None,
                   help="which of the run's seeds to export (default: the best in its eval.json, else 0)")
    p.add_argument("--no-onnx", action="store_true", help="skip policy.onnx (needs the [export] extra: jax2onnx)")
    p.set_defaults(func=cmd_export)
