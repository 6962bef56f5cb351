"""Exported policies run by the robot runner on the stand-in robot: many episodes scored by
ground truth (success, final distance, how the robot moved, how often the safety envelope
stepped in), and the paper's Figure 17 protocol (random target coordinates, repeated trials).

Everything here runs on the CPU with plain MuJoCo; the policy runs exactly as it would on a
robot (door_rl.deploy.Runner over door_rl.deploy's exported files), only the driver differs.

Layer: sim (plain MuJoCo on the CPU; may import door_rl.robot, door_rl.expert, door_rl.deploy,
door_rl.validation).
"""

from __future__ import annotations

import collections
import dataclasses
from pathlib import Path

import numpy as np

from door_rl.deploy import load_policy
# The runner's JSON conversion: sim may not import door_rl.io (tests/test_architecture.py), and the
# configs converted here hold finite numbers only, where it and door_rl.io.records.to_jsonable agree.
from door_rl.deploy.runner import Runner, jsonable
from door_rl.deploy.safety import SafetyConfig
from door_rl.sim.standin import StandInConfig, StandInDriver
from door_rl.validation import check_int

# Interventions that are the envelope doing its everyday job rather than stepping in.
ROUTINE = ("blend",)


def standin_config(policy, perturbed: bool, **fields) -> StandInConfig:
    """The stand-in for `policy`'s task, with the default perturbations or none."""
    task = policy.spec["env"]["name"]
    if task == "DoorReach":  # the policy's own success rule (exports before the field: "grasp")
        fields = {"reach_success": policy.spec["env"].get("all_fields", {}).get("reach_success", "grasp")} | fields
    config = StandInConfig(task=task, control_dt_s=policy.control_period_s, **fields)
    return config if perturbed else config.perturbations_off()


def run_episode(runner: Runner, driver: StandInDriver, max_steps: int, episode_seed: int,
                scene_seed: int | None = None) -> dict:
    """One stand-in episode through the runner, ended at the task's success (as the training env
    ends it) or after `max_steps`; scored by the stand-in's ground truth."""
    driver.reset(episode_seed=episode_seed, scene_seed=scene_seed)
    result = runner.run_episode(max_steps=max_steps, until=lambda state: driver.success_now())
    st = driver.status()
    kinds = collections.Counter(i.kind for i in result.interventions)
    return {
        "episode_seed": episode_seed, "scene_seed": scene_seed, "success": st["success"],
        "end_reason": result.end_reason, "steps": result.steps, "final_distance_m": st["distance_m"],
        "door_angle_rad": st["door_angle_rad"], "max_door_vel_rad_s": st["max_door_vel_rad_s"],
        "collision": st["collision"], "panel_contact": st["panel_contact"],
        "panel_contact_geoms": st["panel_contact_geoms"], "panel_contact_door_angle_rad": st["panel_contact_door_angle_rad"],
        "probe_collision": st["probe_collision"], "right_hinged": st["right_hinged"],
        "interventions": dict(kinds), "stepped_in": sum(v for k, v in kinds.items() if k not in ROUTINE),
        "latency_median_s": result.latency_median_s, "latency_p99_s": result.latency_p99_s,
    }


def evaluate(policy_dir, episodes: int = 100, seed: int = 0, perturbed: bool = True, backend: str = "numpy",
             safety: SafetyConfig = SafetyConfig(), max_steps: int | None = None, log_dir=None,
             log=lambda line: None, on_episode=None, film_first_to=None, video_log=lambda line: None) -> dict:
    """`episodes` stand-in episodes of the exported policy in `policy_dir`; the summary and every episode.

    `log_dir`: each episode's runner log as episode_KKKK.jsonl there. `on_episode(k, row)`: called
    after each episode. `film_first_to`: the first episode filmed to this path (MP4, else GIF;
    `door_rl.sim.video`), its lines (what was written, or why nothing was) passed to `video_log`,
    so that a caller printing a table of episodes can say them after it."""
    check_int("episodes", episodes, 1, 1_000_000)
    policy = load_policy(policy_dir)
    driver = StandInDriver(standin_config(policy, perturbed), seed=seed)
    max_steps = int(policy.spec["env"]["episode_length"]) if max_steps is None else max_steps
    filmed = None
    if film_first_to is not None:
        from door_rl.sim import video

        reason = video.gl_unavailable_reason()
        if reason is not None:
            video_log(f"rendering unavailable ({reason}); no video will be written")
        else:
            filmed = video.StandInRecorder(driver)
    rows = []
    for k in range(episodes):
        log_path = None if log_dir is None else Path(log_dir) / f"episode_{k:04d}.jsonl"
        runner = Runner(policy, filmed or driver, safety=safety, backend=backend, clock=driver.clock,
                        sleep=driver.sleep, log_path=log_path)
        rows.append(run_episode(runner, driver, max_steps, episode_seed=k))
        if on_episode is not None:
            on_episode(k, rows[-1])
        if filmed is not None:  # the first episode only
            title = (f"{policy.spec['env']['name']} / {policy.spec['training']['algo']} on the stand-in",)
            try:  # its log says "wrote PATH (frames, size, speed)"
                video.render_rollout(video.rollout_from_standin(filmed, title=title), film_first_to, log=video_log)
            except video.RenderUnavailable as err:
                video_log(f"rendering unavailable ({err}); no video written")
            filmed = None
        if (k + 1) % max(1, episodes // 10) == 0:
            log(f"{k + 1}/{episodes} episodes, success so far {np.mean([r['success'] for r in rows]):.3f}")
    return {"policy": str(policy_dir), "task": policy.spec["env"]["name"], "algo": policy.spec["training"]["algo"],
            "perturbed": perturbed, "standin": jsonable(dataclasses.asdict(driver.config)),
            "safety": jsonable(dataclasses.asdict(safety)), "seed": seed, "summary": summarize(rows),
            "episodes": rows}


def summarize(rows: list[dict]) -> dict:
    d = np.array([r["final_distance_m"] for r in rows])
    ends = collections.Counter(r["end_reason"] for r in rows)
    kinds = collections.Counter()
    for r in rows:
        kinds.update(r["interventions"])
    return {
        "episodes": len(rows), "success_rate": float(np.mean([r["success"] for r in rows])),
        "final_distance_mean_m": float(d.mean()), "final_distance_std_m": float(d.std()),
        "final_distance_p10_m": float(np.percentile(d, 10)), "final_distance_p90_m": float(np.percentile(d, 90)),
        "collision_rate": float(np.mean([r["collision"] for r in rows])),
        "panel_contact_rate": float(np.mean([r.get("panel_contact", False) for r in rows])),
        "probe_collision_rate": float(np.mean([r.get("probe_collision", False) for r in rows])),
        # Which robot geoms touched the panel first, in how many episodes.
        "panel_contact_first_geoms": dict(collections.Counter("+".join(r["panel_contact_geoms"])
                                                              for r in rows if r.get("panel_contact_geoms"))),
        "max_door_vel_mean_rad_s": float(np.mean([r["max_door_vel_rad_s"] for r in rows])),
        "steps_mean": float(np.mean([r["steps"] for r in rows])),
        "episodes_with_intervention": float(np.mean([r["stepped_in"] > 0 for r in rows])),
        "interventions_per_episode": {k: v / len(rows) for k, v in sorted(kinds.items())},
        "end_reasons": dict(ends),
        "latency_p99_s_max": float(np.nanmax([r["latency_p99_s"] for r in rows])),
    }


def paper_protocol(policies: dict, targets: int = 18, trials: int = 50, seed: int = 0, perturbed: bool = True,
                   safety: SafetyConfig = SafetyConfig(), log=lambda line: None) -> dict:
    """The paper's Figure 17 protocol on the stand-in: `targets` target coordinates (door and
    placement draws of a fixed seed), `trials` runs of each policy at each, the perturbations
    (noise, delay, model and target errors) drawn afresh per trial. Final gripper-to-target
    distance per algorithm and per target."""
    check_int("targets", targets, 1, 10_000)
    check_int("trials", trials, 1, 100_000)
    out = {"targets": targets, "trials": trials, "seed": seed, "perturbed": perturbed, "policies": {}}
    for name, policy_dir in policies.items():
        policy = load_policy(policy_dir)
        driver = StandInDriver(standin_config(policy, perturbed), seed=seed)
        runner = Runner(policy, driver, safety=safety, clock=driver.clock, sleep=driver.sleep)
        max_steps = int(policy.spec["env"]["episode_length"])
        per_target = []
        for i in range(targets):
            rows = [run_episode(runner, driver, max_steps, episode_seed=1_000_000 + i * trials + j, scene_seed=i)
                    for j in range(trials)]
            per_target.append({"target": i, **summarize(rows),
                               "final_distances_m": [r["final_distance_m"] for r in rows]})
            log(f"{name}: target {i + 1}/{targets}, success {per_target[-1]['success_rate']:.2f}, "
                f"distance {per_target[-1]['final_distance_mean_m'] * 100:.2f} cm")
        all_d = np.concatenate([t["final_distances_m"] for t in per_target])
        out["policies"][name] = {"dir": str(policy_dir), "algo": policy.spec["training"]["algo"],
                                 "final_distance_mean_m": float(all_d.mean()),
                                 "final_distance_std_m": float(all_d.std()),
                                 "final_distance_p10_m": float(np.percentile(all_d, 10)),
                                 "final_distance_p90_m": float(np.percentile(all_d, 90)),
                                 "success_rate": float(np.mean([t["success_rate"] for t in per_target])),
                                 "episodes_with_intervention": float(np.mean([t["episodes_with_intervention"]
                                                                              for t in per_target])),
                                 "per_target": per_target}
    return out


def plot_protocol(record: dict, path) -> Path:
    """Figure 17's analogue: final distance per target (mean and 10–90 % band) for each policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    names = list(record["policies"])
    width = 0.8 / max(len(names), 1)
    for n, name in enumerate(names):
        pts = record["policies"][name]["per_target"]
        x = np.arange(len(pts)) + (n - (len(names) - 1) / 2) * width
        mean = np.array([t["final_distance_mean_m"] for t in pts]) * 100
        lo = np.array([t["final_distance_p10_m"] for t in pts]) * 100
        hi = np.array([t["final_distance_p90_m"] for t in pts]) * 100
        # The band is the trials' 10–90 % range; a skewed target's mean can lie outside it.
        ax.vlines(x, lo, hi, color=f"C{n}", lw=2, alpha=0.5)
        ax.plot(x, mean, "o", ms=4, color=f"C{n}", label=name)
    ax.set_xlabel("target coordinate")
    ax.set_ylabel("final gripper-to-target distance [cm]\n(mean, 10–90 % of trials)")
    ax.set_xticks(np.arange(record["targets"]))
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
