"""The `door-rl` command line.

Subcommands:
  scripted   run the scripted door opening (the paper's §2.4 trajectory) in plain MuJoCo on
             randomized doors; print and save a summary, and a GIF where the machine can render.

Heavy imports (jax, mujoco) happen inside the subcommands, so `door-rl --help` is instant and
the OpenGL backend can be chosen before MuJoCo loads.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path


def _choose_gl_backend() -> None:
    # MuJoCo picks its OpenGL backend when it is first imported. Without a display, EGL is the
    # headless backend that needs no extra system packages on most Linux machines.
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and sys.platform.startswith("linux"):
        os.environ["MUJOCO_GL"] = "egl"


def _make_renderer(model, width: int, height: int):
    """An offscreen renderer and a camera framing the robot and the door, or (None, reason)."""
    import mujoco

    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as err:  # no OpenGL on this machine: rendering is optional
        return None, f"{type(err).__name__}: {err}".splitlines()[0]
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance = 3.2
    camera.azimuth = -40.0
    camera.elevation = -22.0
    return (renderer, camera), None


def cmd_scripted(args: argparse.Namespace) -> int:
    _choose_gl_backend()
    import numpy as np

    from door_rl.door import DoorParams
    from door_rl.expert import ExpertConfig, run_scripted_opening
    from door_rl.sim import DoorScene, EpisodeRanges, Placement

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = DoorScene()
    rng = np.random.default_rng(args.seed)
    ranges = EpisodeRanges()
    target = math.radians(args.target_deg)

    render = None
    if args.render:
        render, reason = _make_renderer(scene.model, 320, 240)
        if render is None:
            print(f"rendering unavailable ({reason}); no GIF will be written")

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
        render_fn = None
        if render is not None and ep == 0:
            renderer, camera = render

            def render_fn(sc, renderer=renderer, camera=camera):
                camera.lookat[:] = 0.5 * (sc.data.site_xpos[sc.ids.frame0_site] + sc.data.site_xpos[sc.ids.handle_grasp_site])
                renderer.update_scene(sc.data, camera=camera)
                return renderer.render().copy()

        s = run_scripted_opening(scene, door_params, placement, ExpertConfig(), target, render_fn=render_fn)
        summaries.append(s)
        print(f"{ep:>3} {door_params.hinge_side:>5} {door_params.handle_height_m:>8.3f} "
              f"{placement.platform_distance_m:>5.2f} {s.final_door_angle_deg:>8.1f} {s.max_handle_angle_deg:>10.1f} "
              f"{s.collision_contact_steps:>10d} {s.wall_time_s:>6.2f}  {'yes' if s.success else 'NO'}")
        if s.frames:
            from PIL import Image

            images = [Image.fromarray(f) for f in s.frames]
            gif = out / "episode_000.gif"
            frame_ms = int(round(1000 * ExpertConfig().control_dt * 5))
            images[0].save(gif, save_all=True, append_images=images[1:], duration=frame_ms, loop=0)
            print(f"    wrote {gif}")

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


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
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
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as err:
        # Bad input (a parameter out of range, a broken MJCF file): one clear line, no traceback.
        print(f"door-rl: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
