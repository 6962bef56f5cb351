"""`door-rl run | demo`: an exported policy through the robot runner on the stand-in robot (or a
replayed log), and the whole door opening with perception in the loop.

Layer: cli (the top: wires every layer together, each imported inside its subcommand).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from door_rl.cli.options import approach_distance, positive_int
from door_rl.cli.scripted import choose_gl_backend


def policy_dirs(items) -> dict:
    out = {}
    for item in items or []:
        if "=" not in item or not item.split("=", 1)[0]:
            raise ValueError(f"--policies takes NAME=DIR items (e.g. ppo=exported/door_reach_ppo), got {item!r}")
        name, d = item.split("=", 1)
        out[name] = d
    return out


def cmd_run(args: argparse.Namespace) -> int:
    if args.video:
        choose_gl_backend()  # before MuJoCo is first imported
    from door_rl.deploy import load_policy

    out = Path(args.out)
    if args.protocol == "paper":
        from door_rl.sim import standin_eval

        policies = policy_dirs(args.policies)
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

    def say(k, row):
        print(f"episode {k}: {'success' if row['success'] else 'no success'} after {row['steps']} steps "
              f"({row['end_reason']}), final distance {row['final_distance_m'] * 100:.2f} cm, envelope stepped in "
              f"{row['stepped_in']} time(s)")

    video_lines = []  # the video's own lines, said after the episodes' table rather than inside it
    record = standin_eval.evaluate(args.policy, episodes=args.episodes, seed=args.seed,
                                   perturbed=args.perturbations == "on", backend=args.backend, log_dir=out,
                                   on_episode=say, film_first_to=out / "episode_0000.mp4" if args.video else None,
                                   video_log=video_lines.append)
    summary, rows = record["summary"], record["episodes"]
    (out / "summary.json").write_text(json.dumps({"policy": args.policy, "perturbations": args.perturbations,
                                                  "seed": args.seed, "summary": summary, "episodes": rows}, indent=2))
    print(f"success {summary['success_rate']:.3f} over {len(rows)} episode(s); logs and summary.json in {out}")
    for line in video_lines:
        print(line)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    choose_gl_backend()  # before MuJoCo is first imported
    import tempfile

    from door_rl import mission
    from door_rl.sim import video
    from door_rl.training import export

    reason = video.gl_unavailable_reason()
    if reason is not None:
        raise ValueError(f"door-rl demo films the robot's cameras and needs OpenGL, unavailable here: {reason}")
    policy, source = Path(args.policy), None
    with tempfile.TemporaryDirectory(prefix="door_rl_demo_") as tmp:
        if not (policy / "policy.json").is_file():  # a kept policy or run: exported for this demo only
            print(f"demo: exporting the policy of {policy}")
            source, policy = policy, export.export_policy(policy, Path(tmp) / "policy", onnx=False)
        # The summary names `source`, the folder that stays, not the temporary export.
        mission.demo(args.out, policy, detector_dir=args.detector, door=args.door, seed=args.seed,
                     perturbed=args.perturbations == "on", open_with=args.open_with, every=args.every,
                     approach_from_m=args.approach_from, policy_source=source)
    return 0


def add_parsers(sub) -> None:
    """The `run` and `demo` subcommands."""
    p = sub.add_parser("run", help="run an exported policy with the robot runner on the stand-in robot (or a "
                                   "replayed log); --protocol paper runs the Figure 17 protocol")
    p.add_argument("--policy", metavar="DIR", help="exported policy folder (door-rl export)")
    p.add_argument("--driver", choices=("sim", "replay"), default="sim",
                   help="sim: the MuJoCo stand-in robot (CPU); replay: play a runner log back (--replay)")
    p.add_argument("--replay", metavar="LOG", help="runner log (JSON lines) for --driver replay")
    p.add_argument("--episodes", type=positive_int, default=1, help="stand-in episodes (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the stand-in's doors and perturbations")
    p.add_argument("--perturbations", choices=("on", "off"), default="on",
                   help="the stand-in's noise, delay and model errors (default on)")
    p.add_argument("--backend", choices=("numpy", "onnx"), default="numpy", help="policy evaluation (default numpy)")
    p.add_argument("--video", action="store_true", help="a GIF of the first episode where the machine can render")
    p.add_argument("--protocol", choices=("paper",), help="paper: 18 target coordinates x 50 trials per policy")
    p.add_argument("--policies", nargs="+", metavar="NAME=DIR", help="the policies of --protocol paper")
    p.add_argument("--targets", type=positive_int, default=18, help="target coordinates of --protocol paper")
    p.add_argument("--trials", type=positive_int, default=50, help="trials per target of --protocol paper")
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
    p.add_argument("--every", type=positive_int, default=2, help="film every n-th control period (default 2)")
    p.add_argument("--approach-from", type=approach_distance, default=None, metavar="M",
                   help="start M metres from the door (1.5-4), 0.3 m off the handle's axis, and drive in first")
    p.add_argument("--out", default="runs/demo", help="folder for the video and summary.json (default runs/demo)")
    p.set_defaults(func=cmd_demo)
