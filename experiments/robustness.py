"""A kept policy's robustness: its evaluation on doors, placements and sensing outside what it
was trained on, one condition at a time (issue "A door opening a robot could run").

    python experiments/robustness.py RUN_DIR --out DIR [--episodes 1000] [--conditions NAME ...]

Each condition is `door_rl.training.evaluate_run` with EnvConfig fields (`env`) and episode-draw
ranges (`randomization`) changed for the evaluation only; the policy's own success rule and
frame are kept. Writes DIR/robustness.json (every record) and DIR/robustness.md (one row per
condition: success, time to success, peak door and grasp speeds, contact, saturation, jitter).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from door_rl.io import records

# name -> (what it is, EnvConfig overrides, Randomization overrides)
CONDITIONS = {
    "nominal": ("the training ranges", {}, {}),
    "heavy_door": ("door damping 1-20 N·m·s/rad (training: 1-6)", {}, {"door_damping": [1.0, 20.0]}),
    "stiff_handle": ("handle stiffness 1-6 N·m/rad (training: 1-2.5)", {}, {"handle_stiffness": [1.0, 6.0]}),
    "slippery_grasp": ("grasp friction 0.6-1.8 (training: 1.0-1.8)", {}, {"grasp_friction": [0.6, 1.8]}),
    "wide_placement": ("platform 0.35-0.9 m away, ±0.25 m sideways, ±0.3 rad yaw (training: 0.4-0.8, ±0.15, ±0.15)",
                       {}, {"platform_distance_m": [0.35, 0.9], "lateral_offset_m": [-0.25, 0.25],
                            "yaw_error_rad": [-0.3, 0.3]}),
    "target_noise": ("5 mm (per axis) of noise on each target reading", {"obs_target_noise_std_m": 0.005}, {}),
    # Fixed, also for a policy trained with a random latency (act_latency_random).
    "action_delay": ("one control step of command latency", {"act_latency_steps": 1, "act_latency_random": False}, {}),
    "prompt_servos": ("no command latency (for a policy trained with one)", {"act_latency_steps": 0,
                                                                            "act_latency_random": False}, {}),
}
DEFAULT_CONDITIONS = [c for c in CONDITIONS if c != "prompt_servos"]
COLUMNS = (("success", "eval/success_rate", "{:.3f}"), ("time to success [s]", "eval/time_to_success_mean_s", "{:.2f}"),
           ("peak door speed [rad/s], mean / max", ("eval/peak_door_vel_mean_rad_s", "eval/peak_door_vel_max_rad_s"),
            "{:.2f} / {:.2f}"),
           ("peak grasp speed [m/s], mean / max", ("eval/peak_grasp_speed_mean_m_s", "eval/peak_grasp_speed_max_m_s"),
            "{:.2f} / {:.2f}"),
           ("episodes with contact", "eval/contact_episode_rate", "{:.2f}"),
           ("saturated actions", "eval/saturated_action_share_mean", "{:.2f}"),
           ("action change²", "eval/action_change_sq_mean", "{:.3f}"),
           ("base commands past the acceleration limit [steps/episode]", "eval/base_overaccel_steps_mean", "{:.1f}"))


def cell(m: dict, keys, fmt: str) -> str:
    keys = (keys,) if isinstance(keys, str) else keys
    return fmt.format(*(m[k] for k in keys)) if all(k in m for k in keys) else "—"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", help="a run or kept policy directory")
    p.add_argument("--out", required=True)
    p.add_argument("--episodes", type=int, default=1000, help="episodes per condition and seed")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--conditions", nargs="+", default=DEFAULT_CONDITIONS, choices=list(CONDITIONS))
    a = p.parse_args(argv)
    import jax

    from door_rl import training

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    evaluated = {}
    for name in a.conditions:
        what, env, ranges = CONDITIONS[name]
        t0 = time.perf_counter()
        rec = training.evaluate_run(a.run, episodes=a.episodes, seed=a.seed, env_overrides=env,
                                    randomization_overrides=ranges, log=lambda line: None)
        rec["condition"], rec["wall_s"] = what, time.perf_counter() - t0
        evaluated[name] = rec
        m = rec["mean_over_seeds"]
        print(f"{name}: success {m['eval/success_rate']:.3f} ({rec['wall_s']:.0f} s)", flush=True)
        records.write_json(out / "robustness.json",
                           {"run": str(a.run), "episodes_per_seed": a.episodes, "seed": a.seed, "date": records.today(),
                            "device": jax.devices()[0].device_kind, "conditions": evaluated}, default=float)
    from door_rl.training import env_spec

    trained_on = env_spec.training_ranges(training.load_configs(a.run)[0])
    note = (f"; the run trains on other ranges than the defaults the conditions name: "
            f"{json.dumps(trained_on, separators=(', ', ': '))}" if trained_on else "")
    lines = [f"`python experiments/robustness.py {a.run} --episodes {a.episodes}`, {records.today()}, "
             f"{jax.devices()[0].device_kind}; mean over the run's seeds{note}", "",
             records.markdown_table(["condition"] + [c for c, _, _ in COLUMNS],
                                    [[f"{name}: {rec['condition']}"] + [cell(rec["mean_over_seeds"], k, fmt)
                                                                         for _, k, fmt in COLUMNS]
                                     for name, rec in evaluated.items()])]
    (out / "robustness.md").write_text("\n".join(lines) + "\n")
    print((out / "robustness.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
