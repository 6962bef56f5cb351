"""`door-rl scripted`: the scripted door opening (the paper's §2.4 trajectory) in plain MuJoCo on
randomized doors; a summary, and a video where the machine can render.

Layer: cli (the top: wires every layer together, each imported inside its subcommand).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from door_rl.cli.options import positive_int


def choose_gl_backend() -> None:
    # MuJoCo picks its OpenGL backend when it is first imported. Without a display, EGL is the
    # headless backend that needs no extra system packages on most Linux machines.
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and sys.platform.startswith("linux"):
        os.environ["MUJOCO_GL"] = "egl"


def cmd_scripted(args: argparse.Namespace) -> int:
    choose_gl_backend()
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

    summaries, video_lines = [], []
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
            try:  # its lines after the table, once (render_rollout says what it wrote)
                video.render_rollout(rollout, out / "episode_000.mp4", log=video_lines.append)
            except video.RenderUnavailable as err:
                video_lines.append(f"rendering unavailable ({err}); no video written")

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
    for line in video_lines:
        print(line)
    return 0 if n_ok == len(summaries) else 1


def add_parser(sub) -> None:
    """The `scripted` subcommand."""
    p = sub.add_parser("scripted", help="scripted door opening in plain MuJoCo (CPU)")
    p.add_argument("--episodes", type=positive_int, default=3, help="randomized doors to open (default 3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the door and placement draws")
    p.add_argument("--hinge-side", choices=("left", "right", "random"), default="random",
                   help="which side the door's hinge is on, seen from the robot (default random, per door)")
    p.add_argument("--handle-height", type=float, default=None, help="fix the handle height [m] (0.7-1.3)")
    p.add_argument("--distance", type=float, default=None, help="fix the platform distance [m] (0.3-1.0)")
    p.add_argument("--target-deg", type=float, default=60.0, help="door angle that counts as open [deg]")
    p.add_argument("--out", default="runs/scripted", help="output folder (summary.json, episode GIF)")
    p.add_argument("--no-render", dest="render", action="store_false", help="skip the GIF")
    p.set_defaults(func=cmd_scripted)
