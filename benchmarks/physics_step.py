"""Raw `mjx.step` cost of the scene: welded base (DoorReach's tree) and mobile base (DoorOpen's).

No env, no latch, no per-world models: just the physics, vmapped over `--worlds` and scanned
`--steps` times, for each implementation. Shows where the time goes before the env adds to it.

    python benchmarks/physics_step.py --worlds 64 --impls warp jax
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
from mujoco import mjx

from door_rl.envs.door_env import build_model


def measure(mobile_base: bool, impl: str, worlds: int, steps: int) -> tuple[float, float]:
    m = build_model(mobile_base)
    mx = mjx.put_model(m, impl=impl)
    if impl == "warp":
        d = mjx.make_data(m, impl="warp", naconmax=24 * worlds, njmax=96)
    else:
        d = mjx.make_data(mx)
    batch = jax.vmap(lambda _: d)(jnp.arange(worlds))

    def rollout(b):
        return jax.lax.scan(lambda b, _: (jax.vmap(mjx.step, in_axes=(None, 0))(mx, b), None), b, None, length=steps)[0]

    f = jax.jit(rollout)
    t0 = time.perf_counter()
    out = f(batch)
    jax.block_until_ready(out.qpos)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = f(out)
    jax.block_until_ready(out.qpos)
    per_step = (time.perf_counter() - t0) / steps
    return first, per_step


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--worlds", type=int, default=64)
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--impls", nargs="+", default=["warp", "jax"])
    args = p.parse_args()
    print(f"device: {jax.devices()[0].device_kind}; {args.worlds} worlds, {args.steps}-step scanned rollout")
    print(f"{'base':>7} {'impl':>5} {'nv':>3} {'compile+first_s':>15} {'s/physics step':>15} {'world-steps/s':>14}")
    for mobile in (False, True):
        nv = build_model(mobile).nv
        for impl in args.impls:
            first, per_step = measure(mobile, impl, args.worlds, args.steps)
            print(f"{'mobile' if mobile else 'welded':>7} {impl:>5} {nv:>3} {first:>15.1f} {per_step:>15.4f} "
                  f"{args.worlds / per_step:>14.0f}", flush=True)


if __name__ == "__main__":
    main()
