"""The paper's positioning protocol (§5.1), rendered: K = L / x against the camera's distance D,
the fit K = a·D^b, its distance errors, and the handle's 3-D position from a box.

Protocol. The camera looks straight at the door (optical axis along the door's normal, up to
sub-degree yaw / pitch errors), centred on the handle's grip up to a small lateral / vertical
placement error, at D = 10, 15, ..., 100 cm (19 distances), `per_distance` measurements at each;
every measurement draws its own small pose error, colours, lights and sensor noise the way the
synthetic dataset does (`dataset.Renderer.sample` and its sensor model). A measurement is one
rendered image and the handle's box in it: the exact box from segmentation (what a perfect
detector would give) or a detector's box through `detect_fn`.

Definition of D. The lever stands 7.2 cm out of the door face, so a camera 10 cm from the door
would be 2.8 cm from the grip and see a fraction of it. D here is the distance from the camera
to the handle's front (the plane of the grip's surface facing the camera, `HandleShape.standoff_m`
in front of the door face): what a camera can range, and what keeps the paper's 10 cm end
meaningful. The distance to the door face (D + standoff) is reported beside it, with its own
fit, since the paper measures "the vertical distance between the camera and the door plane".
Before rendering, `handle_fits_view` checks with the handle's real geometry (the scene's geoms,
whose extents are `scene.SHAPES`) and the model's fovy that the whole handle stays inside the
image at each distance under the largest pose errors; distances where it does not are skipped
for that handle type and listed in the summary. At 4:3 and fovy 60°, the lever fits from 10 cm
(its bar spans ±7.6 cm at 11 cm depth, the rose sits 6 cm further back and projects inside), the
knob everywhere, and the 25 cm pull bar only from 25 cm.

Which length is L. L is the box's extent along the handle's axis (`HandleShape.along`: the
image width for the lever and the knob, the height for the pull bar) and x the image's size in
the same direction, as in the paper (a horizontal lever, "the length of the picture"). For the
lever this is also the longer side at every distance; for the knob, whose box is about square,
the longer side would switch between width and height with pixel noise and make K jump, while
a fixed axis keeps one quantity.

Why b need not be -1. A pinhole camera gives L = f·l / depth for a flat handle of length l
facing it, so K ∝ 1 / D and b = -1. The rendered lever departs from this in two ways: its box is
bounded by parts at different depths (the bar's end at D + 1.1 cm, the rose at D + 6.2 cm), so
L = f·(l1 / (D + c1) + l2 / (D + c2)) with the rose's share growing with distance (near the
camera the rose projects inside the bar's span and the box is the bar alone); and segmentation
boxes are whole pixels. A K ∝ 1 / (D + c) law read as a power law over 10-100 cm has b > -1:
measured, b = -0.93 with D to the handle's front, the same from the exact silhouette without
pixels (`geometric_ratio`) and from renders at 160 to 640 px. The opposite happens with D
measured to the door face, as the paper does: K ∝ 1 / (D_door - s) for a handle standing s out
of the door needs b < -1 (measured: -1.22 for the lever's 7.2 cm; a gap of only 1 cm between
the plane D is measured to and a flat handle gives -1.053 over 10-100 cm) — the likeliest
reason for the paper's -1.051, besides lens distortion (none here) and a detector's box padding (a constant
added to L, which moves b towards 0). Both fits are reported.

A power law is not the real curve either: fitted to the exact silhouette, it misses by up to
5 mm of distance (median about 3 mm over 10-100 cm), a floor under the distance error that more
pixels do not lower (`geometry.power_law_misfit_mm` in the summary).

Position. The distance comes from the inverted fit (to the handle's front; the grip's centre is
`grip_behind_front_m` further), the offsets from the box centre's pixel offset times the real
handle length over L (`positioning.handle_position_camera`), and the camera's pose takes it to
the world frame (as `positioning.handle_position_world` does, after adding the grip's depth in
the camera frame). The box centre is the centre of what is
seen (for the lever: rose edge to bar tip), not the grip's centre; the gap (up to ~1 cm for the
lever, along the bar) is part of the reported error, as it is in the paper's method.

Depth. The full door opening does not range the handle by its box's size: it takes the depth
pixels inside the box standing out of the door plane (`handle_depth`, `door_rl.mission.locate`).
For the lever, every run measures the same images that way too (`depth_estimates`): the door plane
is fitted to each image's own depth (`door_plane.fit_door_plane`, nothing of the scene's truth),
the handle's points are the pixels in the box (exact or the detector's, grown by a fifth each way)
standing 2-14.2 cm out of it, and D is the camera's distance to the plane less the lever front's
standout (the points' 95th percentile: the same front as `HandleShape.standoff_m`), the grip's
centre the middle of the lever's ends on its axis (front less the bar's radius, as
`grip_behind_front_m`) at the points' median height, compared with `handle_pos`. The rendered
depth is exact; `ProtocolConfig.depth_noise_std_m_per_m2` adds a range-squared noise. Errors go
to `summary["depth_method"][box source]`, with the box-size method's on the same sets beside them.

`run_protocol(...)` renders a fit set, an independent check set at the same distances (another
seed) and a third set midway between them, fits on the first and reports errors on all (the other two are
the honest figures; whole-pixel box lengths repeat at a distance whatever the small pose errors,
so the check set on the fit's own grid flatters low resolutions, which the midway set shows),
and writes a JSON summary and the Figure 15 analogue. From the command line:

    python -m door_rl.perception.protocol --resolution 320x240 --out docs

The modules, one job each: `config` (ProtocolConfig and the shared constants), `geometry` (the
handle's silhouette, the view check), `render` (the protocol's images), `analysis` (boxes, the
fit and the box-size method's errors), `depth` (the depth method), `figures` (the two figures),
`pipeline` (`run_protocol`, `format_summary`) and `cli` (the command line, run by `__main__`).
The names below are the protocol's API, importable from `door_rl.perception.protocol` itself.

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

from door_rl.perception.protocol.analysis import (analyse, detector_boxes, image_px_for_one_pixel, length_ratio,
                                                  one_pixel_mm, positions_world)
from door_rl.perception.protocol.cli import main, parse_resolution
from door_rl.perception.protocol.config import (BAND_EDGES_CM, DEFAULT_RESOLUTION, DEPTH_POSITION_TARGET_MM,
                                                DISTANCE_TARGET_MM, PAPER_DISTANCES_CM, POSITION_TARGET_MM,
                                                STRAIGHT_CAMERA_MAT, ProtocolConfig)
from door_rl.perception.protocol.depth import (DEPTH_STATUS, HONEST_SETS, analyse_depth, depth_estimates,
                                               door_plane_world, noisy_depth)
from door_rl.perception.protocol.figures import write_depth_figure, write_figure
from door_rl.perception.protocol.geometry import (geometric_ratio, grip_behind_front_m, grip_local_m,
                                                  handle_fits_view, silhouette_slopes, usable_distances,
                                                  view_extent)
from door_rl.perception.protocol.pipeline import format_summary, run, run_protocol
from door_rl.perception.protocol.render import make_renderer, protocol_keys, render_protocol

__all__ = [
    "BAND_EDGES_CM", "DEFAULT_RESOLUTION", "DEPTH_POSITION_TARGET_MM", "DEPTH_STATUS", "DISTANCE_TARGET_MM",
    "HONEST_SETS", "PAPER_DISTANCES_CM", "POSITION_TARGET_MM", "STRAIGHT_CAMERA_MAT", "ProtocolConfig",
    "analyse", "analyse_depth", "depth_estimates", "detector_boxes", "door_plane_world", "format_summary",
    "geometric_ratio", "grip_behind_front_m", "grip_local_m", "handle_fits_view", "image_px_for_one_pixel",
    "length_ratio", "main", "make_renderer", "noisy_depth", "one_pixel_mm", "parse_resolution", "positions_world",
    "protocol_keys", "render_protocol", "run", "run_protocol", "silhouette_slopes", "usable_distances",
    "view_extent", "write_depth_figure", "write_figure",
]
