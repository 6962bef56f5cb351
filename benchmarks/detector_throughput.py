"""Handle-detector inference speed: batched images/s on the default device, per-image latency.

Times the network and the decoding of its grids into scored boxes (`detector.predictions`), on
device, and separately the host-side non-maximum suppression per image, because a robot loop
pays both. Uses a trained run's parameters when `--run` is given (the speed does not depend on
the values, but the number of boxes passing the score threshold, and so NMS, does), else a
freshly initialised network of `--width`.

    python benchmarks/detector_throughput.py --run runs/detector --batch 256 --out detector_gpu.json
    JAX_PLATFORMS=cpu python benchmarks/detector_throughput.py --run runs/detector --batch 1 --out detector_cpu.json
"""

from __future__ import annotations

import argparse
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from door_rl.io import records
from door_rl.perception import detector as det


def _model(args):
    if args.run:
        from door_rl.perception import train_detector

        config, params = train_detector.load(args.run)
        width, height = train_detector.image_size(args.run)
        return config, params, (height, width)
    config = det.DetectorConfig(width=args.width)
    hw = (args.height, args.image_width)
    return config, det.init(config, jax.random.PRNGKey(0), hw), hw


def measure(config, params, hw, batch: int, repeats: int, seed: int = 0) -> dict:
    h, w = hw
    fwd = jax.jit(lambda p, x: det.predictions(det.apply(config, p, x.astype(jnp.float32) / 255.0), (h, w)))
    rng = np.random.default_rng(seed)
    images = jnp.asarray(rng.integers(0, 256, (batch, h, w, 3), dtype=np.uint8))
    t0 = time.perf_counter()
    fwd = fwd.lower(params, images).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(fwd(params, images))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fwd(params, images))
        times.append(time.perf_counter() - t0)
    boxes, scores, classes = jax.device_get(out)
    t0 = time.perf_counter()
    for b, s, c in zip(boxes, scores, classes):
        det.nms(b, s, c)
    nms_s = (time.perf_counter() - t0) / batch
    per_batch = float(np.median(times))
    return {"batch": batch, "image_hw": [h, w], "compile_s": compile_s, "median_batch_s": per_batch,
            "images_per_s": batch / per_batch, "latency_ms_per_image": 1e3 * per_batch / batch,
            "p90_batch_s": float(np.percentile(times, 90)), "nms_ms_per_image": 1e3 * nms_s, "repeats": repeats}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", help="detector run directory (door-rl detect train --out ...)")
    p.add_argument("--width", type=int, default=16, help="network width without --run")
    p.add_argument("--image-width", type=int, default=320, help="image width [px] without --run")
    p.add_argument("--height", type=int, default=240, help="image height [px] without --run")
    p.add_argument("--batch", default="1,256", help="comma-separated batch sizes")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--out", default="detector_throughput.json")
    args = p.parse_args()
    config, params, hw = _model(args)
    dev = jax.devices()[0]
    rows = [measure(config, params, hw, int(b), args.repeats) for b in args.batch.split(",")]
    result = {"device": dev.device_kind, "platform": dev.platform, "host": platform.node(),
              "cpu_count": __import__("os").cpu_count(), "jax": jax.__version__,
              "model": {"width": config.width, "depth": config.depth, "num_classes": config.num_classes},
              "date": records.today(), "rows": rows}
    records.write_json(args.out, result)
    print(f"{dev.device_kind} ({dev.platform}), image {hw[1]}x{hw[0]}, width {config.width}")
    print(f"{'batch':>6} {'compile s':>10} {'images/s':>10} {'ms/image':>9} {'NMS ms/image':>13}")
    for r in rows:
        print(f"{r['batch']:>6} {r['compile_s']:>10.1f} {r['images_per_s']:>10.0f} {r['latency_ms_per_image']:>9.2f} "
              f"{r['nms_ms_per_image']:>13.2f}")


if __name__ == "__main__":
    main()
