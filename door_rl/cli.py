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
import json
import math
import os
import re
import sys
from pathlib import Path


def _choose_gl_backend() -> None:
    # MuJoCo picks its OpenGL backend when it is first imported. Without a display, EGL is the
    # headless backend that needs no extra system packages on most Linux machines.
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and sys.platform.startswith("linux"):
        os.environ["MUJOCO_GL"] = "egl"


def cmd_scripted(args: argparse.Namespace) -> int:
    _choose_gl_backend()
    import numpy as np

    from door_rl.robot.door import DoorParams
    from door_rl.expert import ExpertConfig
    from door_rl.sim import DoorScene, EpisodeRanges, Placement, run_scripted_opening

    # The fixed values are checked (by their own constructors) before anything is created.
    if args.handle_height is not None:
        DoorParams(hinge_side="left", handle_height_m=args.handle_height)
    if args.distance is not None:
        Placement(args.distance, 0.0, 0.0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = DoorScene()
    rng = np.random.default_rng(args.seed)
    ranges = EpisodeRanges()
    target = math.radians(args.target_deg)

    video = None
    if args.render:
        from door_rl.sim import video

        reason = video.gl_unavailable_reason()
        if reason is not None:
            print(f"rendering unavailable ({reason}); no video will be written")
            video = None

    summaries = []
    print(f"{'ep':>3} {'hinge':>5} {'handle_h':>8} {'dist':>5} {'door_deg':>8} {'handle_deg':>10} "
          f"{'collisions':>10} {'wall_s':>6}  ok")
    for ep in range(args.episodes):
        door_params, placement = ranges.sample(rng)
        if args.hinge_side != "random":
            door_params = DoorParams(hinge_side=args.hinge_side, handle_height_m=door_params.handle_height_m)
        if args.handle_height is not None:
            door_params = DoorParams(hinge_side=door_params.hinge_side, handle_height_m=args.handle_height)
        if args.distance is not None:
            placement = Placement(args.distance, placement.lateral_offset_m, placement.yaw_error_rad)
        render_fn = video.scene_snapshot if video is not None and ep == 0 else None
        s = run_scripted_opening(scene, door_params, placement, ExpertConfig(), target, render_fn=render_fn,
                                 render_every=2)
        summaries.append(s)
        print(f"{ep:>3} {door_params.hinge_side:>5} {door_params.handle_height_m:>8.3f} "
              f"{placement.platform_distance_m:>5.2f} {s.final_door_angle_deg:>8.1f} {s.max_handle_angle_deg:>10.1f} "
              f"{s.collision_contact_steps:>10d} {s.wall_time_s:>6.2f}  {'yes' if s.success else 'NO'}")
        if s.frames:
            rollout = video.rollout_from_scene_frames(s.frames, config=ExpertConfig(), target_angle_rad=target,
                                                      title=("scripted expert",))
            try:
                path = video.render_rollout(rollout, out / "episode_000.mp4", log=print)
                print(f"    wrote {path}")
            except video.RenderUnavailable as err:
                print(f"rendering unavailable ({err}); no video written")

    n_ok = sum(s.success for s in summaries)
    result = {
        "episodes": [s.as_dict() for s in summaries],
        "success_rate": n_ok / max(1, len(summaries)),
        "target_door_angle_deg": args.target_deg,
        "seed": args.seed,
    }
    (out / "summary.json").write_text(json.dumps(result, indent=2))
    mean_door = sum(s.final_door_angle_deg for s in summaries) / max(1, len(summaries))
    print(f"success {n_ok}/{len(summaries)} (door >= {args.target_deg:g} deg), mean final door angle "
          f"{mean_door:.1f} deg, sim time {summaries[0].sim_time_s if summaries else 0:.1f} s per episode; "
          f"summary in {out / 'summary.json'}")
    return 0 if n_ok == len(summaries) else 1


def _field_help(cls) -> dict[str, str]:
    """Per-field help from a dataclass's "Attributes:" docstring section (one source for docs and --help)."""
    import re

    helps: dict[str, str] = {}
    for base in reversed(cls.__mro__[:-1]):  # inherited fields (OnPolicyConfig's) first
        if base.__doc__ and "Attributes:" in base.__doc__:
            helps.update(_field_help_of(base.__doc__))
    return helps


def _field_help_of(docstring: str) -> dict[str, str]:
    import re

    doc = docstring.split("Attributes:", 1)
    helps: dict[str, str] = {}
    if len(doc) < 2:
        return helps
    current = None
    for line in doc[1].splitlines():
        m = re.match(r"^\s{4,8}([a-z_][a-z0-9_, ]*):\s*(.*)$", line)
        if m:
            current = [n.strip() for n in m.group(1).split(",")]
            for n in current:
                helps[n] = m.group(2).strip()
        elif current and line.strip():
            for n in current:
                helps[n] += " " + line.strip()
    return helps


def _add_dataclass_args(parser, cls, skip=(), renames=None) -> None:
    """One --option per field of a frozen config dataclass, typed from its default."""
    import dataclasses

    renames = renames or {}
    helps = _field_help(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        flag = "--" + renames.get(f.name, f.name).replace("_", "-")
        default = f.default
        text = helps.get(f.name, "") + f" (default {default})"
        if isinstance(default, bool):
            parser.add_argument(flag, dest=f.name, type=_parse_bool, default=None, metavar="BOOL", help=text)
        elif isinstance(default, tuple):
            kind = float if any(isinstance(v, float) for v in default) else int
            parser.add_argument(flag, dest=f.name, type=_tuple_parser(kind), default=None,
                                metavar="X,X,..." if kind is float else "N,N,...", help=text)
        else:
            parser.add_argument(flag, dest=f.name, type=type(default), default=None, help=text)


def _parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _tuple_parser(kind):
    """argparse type: comma-separated values of `kind` (int or float) -> tuple."""
    what = "integers" if kind is int else "numbers"

    def parse(text: str) -> tuple:
        try:
            return tuple(kind(v) for v in text.split(",") if v.strip())
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"expected comma-separated {what}, got {text!r}") from err

    return parse


def _picked(args, cls) -> dict:
    import dataclasses

    return {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
            if getattr(args, f.name, None) is not None}


def _config_file(path) -> tuple[str | None, dict, dict]:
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


def cmd_train(args: argparse.Namespace) -> int:
    from door_rl import training as train
    from door_rl.algos import registry
    from door_rl.training import env_spec, parallel
    from door_rl.training.config import RunConfig
    from door_rl.validation import parse_assignments

    # Everything is checked before anything is created: a rejected command leaves no folder behind.
    if args.distributed:
        import jax

        jax.distributed.initialize()  # reads JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID
    parallel.select_devices(args.devices)
    if args.resume:
        if args.out or args.config:
            raise ValueError("--resume continues a run with its own config.json: give no --out or --config with it")
        summary = train.resume(args.resume, stop_after_chunks=args.stop_after_chunks, devices=args.devices)
        return 0 if summary is not None else 1
    if not args.out:
        raise ValueError("--out is required (the run directory), or --resume RUN_DIR")
    file_algo, base, run_base = _config_file(args.config) if args.config else (None, {}, {})
    algo = args.algo or file_algo or "ppo"
    if file_algo and args.algo and file_algo != args.algo:
        raise ValueError(f"--algo {args.algo} disagrees with the --config file's algo {file_algo!r}")
    cls = registry.config_class(algo)
    where = f" in --config file {args.config}" if args.config else ""
    fields = {**base, **_picked(args, cls)}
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
        run_config = RunConfig.from_dict({**run_base, **_picked(args, RunConfig)})
    except (TypeError, ValueError) as err:
        raise ValueError(f"{err}{where}") from None
    # An --out that already holds a run is refused by train.run, before anything is built or written.
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise ValueError(f"--out {args.out} exists and is not a directory")
    train.run(config, run_config, args.out, stop_after_chunks=args.stop_after_chunks, devices=args.devices)
    return 0


def _results_dir(run_dir, out) -> Path:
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


def _write_result(run_dir, out, what: str, record: dict) -> Path:
    """Writes an evaluation's `record` as eval_<what>.json into `_results_dir(run_dir, out)`."""
    from door_rl.io import checkpoint

    out_dir = _results_dir(run_dir, out)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / checkpoint.eval_file_name(what)
    path.write_text(json.dumps(record, indent=2))
    return path


def cmd_eval(args: argparse.Namespace) -> int:
    from door_rl import training as train
    from door_rl.validation import parse_assignments

    overrides = parse_assignments(args.env_set, "--env-set")
    ranges = parse_assignments(args.randomization_set, "--randomization-set")
    train.load_configs(args.run)  # a missing or damaged config.json is named before anything runs
    from door_rl.training import env_spec

    env_spec.randomization(ranges)  # a bad range is named before anything is built
    record = train.evaluate_run(args.run, episodes=args.episodes, seed=args.seed, env_overrides=overrides,
                                randomization_overrides=ranges, which=args.checkpoint)
    tag = "_best" if args.checkpoint == "best" else ""
    tag += "".join(f"_{k}={json.dumps(v, separators=(',', ':'))}" for k, v in sorted({**overrides, **ranges}.items()))
    out = _write_result(args.run, args.out, f"{args.episodes}x_seed{args.seed}{tag}", record)
    m = record["mean_over_seeds"]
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
    print(f"success {m['eval/success_rate']:.3f}, final distance {m['eval/final_distance_mean_m'] * 100:.2f} "
          f"± {m['eval/final_distance_std_m'] * 100:.2f} cm (mean over seeds); written to {out}")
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
    return 0


def cmd_export(args: argparse.Namespace) -> int:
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
    from door_rl.training import sweep_plots

    paths = sweep_plots.plot_sweep(args.sweep_dir)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _policy_dirs(items) -> dict:
    out = {}
    for item in items or []:
        if "=" not in item or not item.split("=", 1)[0]:
            raise ValueError(f"--policies takes NAME=DIR items (e.g. ppo=exported/door_reach_ppo), got {item!r}")
        name, d = item.split("=", 1)
        out[name] = d
    return out


def cmd_run(args: argparse.Namespace) -> int:
    if args.video:
        _choose_gl_backend()  # before MuJoCo is first imported
    from door_rl.deploy import load_policy
    from door_rl.deploy.safety import SafetyConfig

    out = Path(args.out)
    if args.protocol == "paper":
        from door_rl.sim import standin_eval

        policies = _policy_dirs(args.policies)
        if not policies:
            raise ValueError("--protocol paper needs --policies NAME=DIR [NAME=DIR ...] (exported DoorReach policies)")
        for d in policies.values():
            load_policy(d)  # every file checked before anything moves
        record = standin_eval.paper_protocol(policies, targets=args.targets, trials=args.trials, seed=args.seed,
                                             perturbed=args.perturbations == "on", log=print)
        out.mkdir(parents=True, exist_ok=True)
        (out / "protocol.json").write_text(json.dumps(record, indent=2))
        png = standin_eval.plot_protocol(record, out / "figure17_standin.png")
        for name, v in record["policies"].items():
            print(f"{name}: final distance {v['final_distance_mean_m'] * 100:.2f} ± {v['final_distance_std_m'] * 100:.2f} "
                  f"cm over {args.targets} targets x {args.trials} trials, success {v['success_rate']:.3f}, "
                  f"envelope stepped in on {v['episodes_with_intervention']:.0%} of episodes")
        print(f"written to {out / 'protocol.json'} and {png}")
        return 0
    if not args.policy:
        raise ValueError("door-rl run needs --policy DIR (an exported policy: door-rl export RUN --out DIR)")
    policy = load_policy(args.policy)
    from door_rl.deploy.runner import Runner

    out.mkdir(parents=True, exist_ok=True)
    if args.driver == "replay":
        from door_rl.deploy.replay import ReplayDriver

        if not args.replay:
            raise ValueError("--driver replay needs --replay LOG (a runner log, JSON lines)")
        driver = ReplayDriver(args.replay)
        runner = Runner(policy, driver, backend=args.backend, clock=driver.clock, sleep=driver.sleep,
                        log_path=out / "replay.jsonl")
        result = runner.run_episode()
        print(f"replayed {result.steps} steps: end {result.end_reason}; {len(driver.mismatches())} command(s) differ "
              f"from the log; written to {out / 'replay.jsonl'}")
        return 0
    from door_rl.sim import standin_eval
    from door_rl.sim.standin import StandInDriver

    driver = StandInDriver(standin_eval.standin_config(policy, args.perturbations == "on"), seed=args.seed)
    filmed = None
    if args.video:
        from door_rl.sim import video

        reason = video.gl_unavailable_reason()
        if reason is not None:
            print(f"rendering unavailable ({reason}); no video will be written")
        else:
            filmed = video.StandInRecorder(driver)
    max_steps = int(policy.spec["env"]["episode_length"])
    rows = []
    for k in range(args.episodes):
        runner = Runner(policy, filmed or driver, safety=SafetyConfig(), backend=args.backend, clock=driver.clock,
                        sleep=driver.sleep, log_path=out / f"episode_{k:04d}.jsonl")
        row = standin_eval.run_episode(runner, driver, max_steps, episode_seed=k)
        rows.append(row)
        print(f"episode {k}: {'success' if row['success'] else 'no success'} after {row['steps']} steps "
              f"({row['end_reason']}), final distance {row['final_distance_m'] * 100:.2f} cm, envelope stepped in "
              f"{row['stepped_in']} time(s)")
        if filmed is not None and k == 0:
            title = (f"{policy.spec['env']['name']} / {policy.spec['training']['algo']} on the stand-in",)
            try:
                path = video.render_rollout(video.rollout_from_standin(filmed, title=title), out / "episode_0000.mp4",
                                            log=print)
                print(f"    wrote {path}")
            except video.RenderUnavailable as err:
                print(f"rendering unavailable ({err}); no video written")
            filmed = None  # one filmed episode is enough
    summary = standin_eval.summarize(rows)
    (out / "summary.json").write_text(json.dumps({"policy": args.policy, "perturbations": args.perturbations,
                                                  "seed": args.seed, "summary": summary, "episodes": rows}, indent=2))
    print(f"success {summary['success_rate']:.3f} over {len(rows)} episode(s); logs and summary.json in {out}")
    return 0


def cmd_detect(args: argparse.Namespace) -> int:
    from door_rl.perception import dataset, train_detector
    from door_rl.perception.config import DatasetConfig, DetectorTrainConfig

    if args.detect_command == "dataset":
        renderer = dataset.Renderer(DatasetConfig(**_picked(args, DatasetConfig)))
        out = dataset.write(args.out, renderer, seed=args.seed, count=args.images)
        print(f"wrote {args.images} images ({renderer.config.width}x{renderer.config.height}) to {out}")
        return 0
    if args.detect_command == "train":
        config = DetectorTrainConfig(**_picked(args, DetectorTrainConfig))
        summary = train_detector.train(args.data, args.out, config)
        print(f"done: {summary['steps']} steps in {summary['wall_s']:.0f} s ({summary['compile_s']:.0f} s compiling); "
              f"run in {args.out}")
        return 0
    if args.detect_command == "protocol":
        from door_rl.perception import protocol

        detect_fn = None
        if args.detector:
            model_config, params = train_detector.load(args.detector)
            detect_fn = lambda images: train_detector.detect(model_config, params, images)  # noqa: E731
        texts = args.resolution or []
        for resolution in map(protocol.parse_resolution, texts) if texts else [protocol.DEFAULT_RESOLUTION]:
            protocol.run_protocol(resolution, args.handle, args.per_distance, args.seed, detect_fn=detect_fn,
                                  out_dir=args.out, log=print, depth_noise_std_m_per_m2=args.depth_noise)
        return 0
    if args.detect_command == "predict":
        results = train_detector.predict(args.run, args.images, score_threshold=args.score_threshold, draw_dir=args.draw)
        text = json.dumps(results, indent=1)
        if args.out:
            Path(args.out).write_text(text)
        for r in results:
            found = ", ".join(f"{c} {s:.2f} at ({', '.join(f'{v:.0f}' for v in b)})"
                              for b, s, c in zip(r["boxes"], r["scores"], r["classes"])) or "no handle"
            print(f"{r['image']}: {found}")
        return 0
    result = train_detector.evaluate(args.run, args.data, score_threshold=args.score_threshold, figures_dir=args.figures)
    out = _write_result(args.run, args.out, Path(args.data).name, result)
    o = result["overall"]
    print(f"precision {o['precision']:.3f}  recall {o['recall']:.3f}  mAP@0.5 {o['map50']:.3f}  "
          f"mAP@0.5:0.95 {o['map50_95']:.3f} on {o['images']} images; written to {out}")
    return 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _algo_in(argv) -> str:
    """The learner named on the command line (`--algo NAME` or `--algo=NAME`), for its options."""
    argv = list(argv)
    for i, a in enumerate(argv):
        if a == "--algo" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--algo="):
            return a.split("=", 1)[1]
    return "ppo"


def _approach_distance(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a distance in metres, got {text!r}") from None
    if not 1.5 <= value <= 4.0:
        raise argparse.ArgumentTypeError(f"must lie in [1.5, 4] m, got {value:g}")
    return value


def cmd_demo(args: argparse.Namespace) -> int:
    _choose_gl_backend()  # before MuJoCo is first imported
    import tempfile

    from door_rl import mission
    from door_rl.sim import video
    from door_rl.training import export

    reason = video.gl_unavailable_reason()
    if reason is not None:
        raise ValueError(f"door-rl demo films the robot's cameras and needs OpenGL, unavailable here: {reason}")
    policy = Path(args.policy)
    if not (policy / "policy.json").is_file():  # a kept policy or run: exported first
        policy = export.export_policy(policy, Path(tempfile.mkdtemp(prefix="door_rl_demo_")) / "policy", onnx=False)
    mission.demo(args.out, policy, detector_dir=args.detector, door=args.door, seed=args.seed,
                 perturbed=args.perturbations == "on", open_with=args.open_with, every=args.every,
                 approach_from_m=args.approach_from)
    return 0


def build_parser(algo: str = "ppo") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="door-rl", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("scripted", help="scripted door opening in plain MuJoCo (CPU)")
    p.add_argument("--episodes", type=_positive_int, default=3, help="randomized doors to open (default 3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the door and placement draws")
    p.add_argument("--hinge-side", choices=("left", "right", "random"), default="random")
    p.add_argument("--handle-height", type=float, default=None, help="fix the handle height [m] (0.7-1.3)")
    p.add_argument("--distance", type=float, default=None, help="fix the platform distance [m] (0.3-1.0)")
    p.add_argument("--target-deg", type=float, default=60.0, help="door angle that counts as open [deg]")
    p.add_argument("--out", default="runs/scripted", help="output folder (summary.json, episode GIF)")
    p.add_argument("--no-render", dest="render", action="store_false", help="skip the GIF")
    p.set_defaults(func=cmd_scripted)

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
                   help="multi-host: call jax.distributed.initialize() first (see door_rl/parallel.py)")
    p.add_argument("--stop-after-chunks", type=_positive_int, default=None,
                   help="stop with a checkpoint after this many chunks (continue later with --resume)")
    _add_dataclass_args(p, registry.config_class(algo),
                        skip=("env_overrides", "reward_overrides", "randomization_overrides"),
                        renames={"env_name": "env", "total_env_steps": "total_steps"})
    _add_dataclass_args(p, RunConfig)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("eval", help="evaluate a run's deterministic policy on fresh episodes")
    p.add_argument("run", help="run directory")
    p.add_argument("--episodes", type=_positive_int, default=1000, help="episodes per seed (default 1000)")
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
    p.add_argument("--video-episodes", type=_positive_int, default=3, help="episodes to film with --video (default 3)")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("sweep", help="run a sweep file: algorithms x config fields x seeds, each point a run")
    p.add_argument("file", help="sweep file (TOML or JSON, e.g. experiments/sweeps/pointreach_demo.toml)")
    p.add_argument("--out", metavar="DIR", help="sweep folder (default runs/sweeps/NAME); rerun to resume")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: points one after another here; ray: one Ray task per point (the [ray] extra)")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("plot", help="a sweep's learning curves (IQM, 95 %% bootstrap CIs) and final distances")
    p.add_argument("sweep_dir", help="sweep folder written by door-rl sweep")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("export", help="write a run's policy as policy.npz / policy.json / policy.onnx for the "
                                      "numpy runner (door_rl.deploy)")
    p.add_argument("run", help="run directory or kept policy (e.g. trained/door_reach_ppo)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write the exported files to")
    p.add_argument("--seed-index", type=int, default=None,
                   help="which of the run's seeds to export (default: the best in its eval.json, else 0)")
    p.add_argument("--no-onnx", action="store_true", help="skip policy.onnx (needs the [export] extra: jax2onnx)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("run", help="run an exported policy with the robot runner on the stand-in robot (or a "
                                   "replayed log); --protocol paper runs the Figure 17 protocol")
    p.add_argument("--policy", metavar="DIR", help="exported policy folder (door-rl export)")
    p.add_argument("--driver", choices=("sim", "replay"), default="sim",
                   help="sim: the MuJoCo stand-in robot (CPU); replay: play a runner log back (--replay)")
    p.add_argument("--replay", metavar="LOG", help="runner log (JSON lines) for --driver replay")
    p.add_argument("--episodes", type=_positive_int, default=1, help="stand-in episodes (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the stand-in's doors and perturbations")
    p.add_argument("--perturbations", choices=("on", "off"), default="on",
                   help="the stand-in's noise, delay and model errors (default on)")
    p.add_argument("--backend", choices=("numpy", "onnx"), default="numpy", help="policy evaluation (default numpy)")
    p.add_argument("--video", action="store_true", help="a GIF of the first episode where the machine can render")
    p.add_argument("--protocol", choices=("paper",), help="paper: 18 target coordinates x 50 trials per policy")
    p.add_argument("--policies", nargs="+", metavar="NAME=DIR", help="the policies of --protocol paper")
    p.add_argument("--targets", type=_positive_int, default=18, help="target coordinates of --protocol paper")
    p.add_argument("--trials", type=_positive_int, default=50, help="trials per target of --protocol paper")
    p.add_argument("--out", default="runs/deploy", help="folder for logs, summary and figures (default runs/deploy)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("demo", help="the whole door opening with perception in the loop on the stand-in robot "
                                    "(CPU): a video and a summary")
    p.add_argument("--policy", default="trained/door_open_ppo",
                   help="a kept DoorOpen policy or run, or an exported one (default trained/door_open_ppo)")
    p.add_argument("--detector", default="trained/handle_detector", help="the handle detector (default the kept one)")
    p.add_argument("--door", type=int, default=0, help="which randomized door (episode) to open (default 0)")
    p.add_argument("--seed", type=int, default=0, help="seed of the stand-in's doors and perturbations")
    p.add_argument("--perturbations", choices=("on", "off"), default="on",
                   help="the stand-in's noise, delay and model errors (default on)")
    p.add_argument("--open-with", choices=("policy", "scripted"), default="policy",
                   help="the exported policy through the runner, or the §2.4 trajectory (default policy)")
    p.add_argument("--every", type=_positive_int, default=2, help="film every n-th control period (default 2)")
    p.add_argument("--approach-from", type=_approach_distance, default=None, metavar="M",
                   help="start M metres from the door (1.5-4), 0.3 m off the handle's axis, and drive in first")
    p.add_argument("--out", default="runs/demo", help="folder for the video and summary.json (default runs/demo)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("detect", help="the handle detector: dataset | train | eval | predict | protocol")
    dsub = p.add_subparsers(dest="detect_command", required=True)
    from door_rl.perception.config import DatasetConfig, DetectorTrainConfig

    q = dsub.add_parser("dataset", help="render a synthetic handle dataset")
    q.add_argument("--out", required=True, help="dataset directory to write")
    q.add_argument("--images", type=_positive_int, default=1000, help="number of images (default 1000)")
    q.add_argument("--seed", type=int, default=0, help="dataset seed (use other seeds for held-out sets)")
    _add_dataclass_args(q, DatasetConfig)
    q = dsub.add_parser("train", help="train the detector on a dataset")
    q.add_argument("--data", required=True, help="dataset directory")
    q.add_argument("--out", required=True, help="run directory to create")
    _add_dataclass_args(q, DetectorTrainConfig)
    q = dsub.add_parser("eval", help="precision, recall and mAP of a detector run on a dataset")
    q.add_argument("run", help="detector run directory")
    q.add_argument("--data", required=True, help="dataset directory (a held-out seed)")
    q.add_argument("--score-threshold", type=float, default=0.5, help="score above which a box counts (default 0.5)")
    q.add_argument("--figures", metavar="DIR", help="also write pr_curve.png and examples.png here")
    q.add_argument("--out", metavar="DIR", help="folder for the result JSON (default: the run directory; "
                                                "runs/eval/NAME for a kept detector, whose folder is left as it is)")
    q = dsub.add_parser("protocol", help="the paper's positioning protocol: K = L/x against D, the fit, the errors")
    q.add_argument("--detector", metavar="RUN", help="also use this detector's boxes (else segmentation boxes only)")
    q.add_argument("--resolution", action="append", metavar="WxH", help="image size, repeatable (default 320x240)")
    q.add_argument("--handle", default="lever", choices=("lever", "knob", "pull_bar"))
    q.add_argument("--per-distance", type=_positive_int, default=10, help="measurements per distance (default 10)")
    q.add_argument("--seed", type=int, default=0, help="seed of the fit set (check sets use the next two)")
    q.add_argument("--out", help="folder for the figure (and data/ for the JSON summary)")
    q.add_argument("--depth-noise", type=float, default=0.0, metavar="K",
                   help="the depth method's depth noise: std K·z² per pixel, K in [0, 0.02] 1/m (default 0: exact)")
    q = dsub.add_parser("predict", help="detect handles in image files or dataset folders")
    q.add_argument("run", help="detector run directory (or a kept one, e.g. trained/handle_detector)")
    q.add_argument("images", nargs="+", help="image files (PNG, JPEG; the detector's training size) or dataset folders")
    q.add_argument("--score-threshold", type=float, default=0.5, help="report boxes scoring above this (default 0.5)")
    q.add_argument("--draw", metavar="DIR", help="write each image with its detections drawn here")
    q.add_argument("--out", help="write the detections as JSON here")
    p.set_defaults(func=cmd_detect)
    return parser


def _checkpoint_error():
    from door_rl.io.checkpoint import CheckpointError

    return CheckpointError


def _quiet_libraries() -> None:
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


def _out_of_device_memory(err: BaseException, args: argparse.Namespace) -> str | None:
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


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> str:
    return f"door-rl: warning: {message}\n"


def _find_kept_models(args: argparse.Namespace) -> None:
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
    algo = _algo_in(argv)
    from door_rl.algos import registry

    if algo not in registry.names():
        algo = "ppo"  # argparse names the bad --algo value below
    args = build_parser(algo).parse_args(argv)
    _find_kept_models(args)
    if args.command != "scripted":
        _quiet_libraries()
    if args.command not in ("scripted", "run"):  # `run` (the robot runner) must work without jax
        from door_rl.training import compile_cache

        compile_cache.enable()  # a rerun, --resume or eval of the same shapes loads XLA's executables
    import warnings

    saved_format, warnings.formatwarning = warnings.formatwarning, _one_line_warning  # one line, like an error
    try:
        return args.func(args)
    except (ValueError, _checkpoint_error()) as err:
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
        message = _out_of_device_memory(err, args)
        if message is None:
            raise
        print(f"door-rl: error: {message}", file=sys.stderr)
        return 2
    finally:
        warnings.formatwarning = saved_format


if __name__ == "__main__":
    sys.exit(main())
