"""How far from the lever's axis a DoorOpen policy holds the handle while it turns it.

    python experiments/hold_axis_distance.py RUN [--episodes 64] [--which latest] [--seed 7] [--out FILE.json]

The policy (deterministic, its own config and training ranges) plays one batch of episodes
(`door_rl.training.violation_phases.rollout_batch`). Over the steps before the episode ends, it
gives the percentiles of the grasp point's distance to the lever's axis (`DoorEnv.grasp_test_parts`)
in three sets of steps: the fingers closed on the lever while the handle is turned past 2° and the
latch still holds ("held, turning"); the gripper commanded shut on a turned handle but the grasp
test failing ("shut, not held, turning"); the fingers closed on the lever after the latch released
("held, swing"). The grasp test's bound is 17 mm (the lever's 11 mm radius + 6 mm); the reward
term `off_axis_turn` grades the distance between the two.
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from door_rl.io import records

PERCENTILES = (5, 25, 50, 75, 95)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run")
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--which", default="latest", choices=("latest", "best"))
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--out")
    a = p.parse_args(argv)
    from door_rl.training.violation_phases import door_open_policy, rollout_batch

    try:
        env, deterministic, _ = door_open_policy(a.run, a.episodes, a.which)
    except ValueError as e:
        p.error(str(e))
    r = jax.device_get(jax.jit(lambda k: rollout_batch(env, deterministic, k, a.episodes))(jax.random.PRNGKey(a.seed)))
    d_mm = np.asarray(r["grip_axis_distance_m"]) * 1000.0
    alive, released = np.asarray(r["alive"]), np.asarray(r["latch_released"]) > 0.5
    held, shut = np.asarray(r["fingers_closed"]) > 0.5, np.asarray(r["grip_commanded_closed"]) > 0.5
    turning = (np.asarray(r["handle_rad"]) > np.radians(2.0)) & ~released & alive
    sets = {"held, turning": held & turning, "shut, not held, turning": shut & ~held & turning,
            "held, swing": held & released & alive}
    record = {"run": a.run, "which": a.which, "episodes": a.episodes, "seed": a.seed,
              "device": jax.devices()[0].device_kind, "sets": {}}
    for name, mask in sets.items():
        x = d_mm[mask]
        record["sets"][name] = {"steps": int(mask.sum()),
                                "percentiles_mm": dict(zip(map(str, PERCENTILES),
                                                           np.percentile(x, PERCENTILES).round(1).tolist()))
                                if x.size else None,
                                "share_over_11mm": float(np.mean(x > 11.0)) if x.size else None,
                                "share_over_14mm": float(np.mean(x > 14.0)) if x.size else None}
    print(json.dumps(record, indent=1))
    if a.out:
        records.write_json(a.out, record, indent=1, end="\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
