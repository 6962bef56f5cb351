"""The paper's positioning protocol (§5.1), rendered: K = L / x against the camera's distance D,
from the command line: `python -m door_rl.perception.protocol` (`main`). The first line, the
package docstring's, is the --help description (`main` reads it from this module's docstring).

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

from door_rl.perception import scene as handle_scene
from door_rl.perception.protocol.config import DEFAULT_RESOLUTION
from door_rl.perception.protocol.pipeline import run_protocol


def parse_resolution(text: str):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise ValueError(f"resolution must look like 320x240, got {text!r}") from err
    return w, h


def main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m door_rl.perception.protocol", description=__doc__.split("\n")[0])
    parser.add_argument("--resolution", action="append", default=None,
                        help="WxH, repeatable (default {}x{})".format(*DEFAULT_RESOLUTION))
    parser.add_argument("--handle", default="lever", choices=handle_scene.HANDLE_TYPES)
    parser.add_argument("--per-distance", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch", type=int, default=38)
    parser.add_argument("--out", default=None, help="folder for the PNG (and data/ for the JSON)")
    parser.add_argument("--depth-noise", type=float, default=0.0, metavar="K",
                        help="the depth method's depth noise: std K·z² per pixel, K in [0, 0.02] 1/m (default 0)")
    args = parser.parse_args(argv)
    for resolution in map(parse_resolution, args.resolution) if args.resolution else [DEFAULT_RESOLUTION]:
        run_protocol(resolution, args.handle, args.per_distance, args.seed, out_dir=args.out, batch=args.batch,
                     log=print, depth_noise_std_m_per_m2=args.depth_noise)
    return 0
