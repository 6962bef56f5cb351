"""The kept policies, exported, run by the robot runner on the stand-in robot (CPU): 100 episodes
each with the perturbations off and on, with the default safety envelope and with its motion
limits lifted (to tell the envelope's share from the perturbations'), and the paper's Figure 17
protocol (18 targets × 50 trials) for every DoorReach learner kept.

    python experiments/deploy_standin.py --out docs/data/deploy [--episodes 100] [--trials 50]

Writes standin.json, standin.md, protocol.json, protocol.md and figure17_standin.png in --out.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from door_rl.io import records

ROOT = Path(__file__).resolve().parent.parent
# Every policy docs/deploy.md's tables measured; all but door_reach_ppo, door_reach_trpo, door_open_ppo
# and door_open_ppo_world_frame are archived (trained/README.md says how to restore them), and a
# policy whose folder is absent is skipped with a note.
KEPT = {"door_reach_ppo": "ppo", "door_reach_trpo": "trpo", "door_reach_improved_ppo": "improved_ppo",
        "door_open_ppo": "ppo", "door_open_ppo_world_frame": "ppo", "door_reach_ppo_robot": "ppo", "door_open_ppo_dr": "ppo", "door_open_ppo_strict": "ppo", "door_open_ppo_strict_base": "ppo",
        "door_open_ppo_strict_latency": "ppo", "door_open_ppo_strict_bound": "ppo", "door_open_ppo_strict_grasp": "ppo",
        "door_open_ppo_strict_hand_dr": "ppo",
        "door_open_ppo_robot": "ppo", "door_open_ppo_robot_palm": "ppo"}
# The paper's three learners, trained as the paper trains them, are what Figure 17 compares.
PROTOCOL = ("door_reach_ppo", "door_reach_trpo", "door_reach_improved_ppo")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--targets", type=int, default=18)
    p.add_argument("--trials", type=int, default=50)
    p.add_argument("--protocol-only", action="store_true", help="redraw the protocol's table and figure from protocol.json")
    p.add_argument("--only", nargs="+", default=None, metavar="NAME",
                   help="evaluate these kept policies only (their rows added to standin.json); no protocol run")
    a = p.parse_args(argv)
    from door_rl.deploy.safety import SafetyConfig
    from door_rl.sim import standin_eval
    from door_rl.training import export

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    exported = {}
    for name in a.only or KEPT:
        if name not in KEPT:
            raise SystemExit(f"--only: {name!r} is not one of {sorted(KEPT)}")
        if (ROOT / "trained" / name).is_dir():
            exported[name] = export.export_policy(ROOT / "trained" / name, out / "exported" / name, onnx=False)
        else:
            print(f"{name}: not in trained/ (archived; trained/README.md says how to restore it), skipped", flush=True)
    # The largest motion limits SafetyConfig accepts: above anything the policies command (2–4 rad/s,
    # 0.5 m/s), so only the finite, limit, watchdog, workspace and reach rules remain.
    lifted = SafetyConfig(joint_vel_limit_rad_s=(10.0,) * 6, joint_accel_limit_rad_s2=(1000.0,) * 6,
                          base_vel_limit=(5.0, 5.0, 5.0), base_accel_limit=(100.0, 100.0, 100.0))
    rows = []
    for name, d in ({} if a.protocol_only else exported).items():
        for perturbed in (False, True):
            for label, safety in (("default", SafetyConfig()), ("limits lifted", lifted)):
                t0 = time.perf_counter()
                r = standin_eval.evaluate(d, episodes=a.episodes, perturbed=perturbed, safety=safety)
                s = r["summary"]
                rows.append({"policy": name, "perturbed": perturbed, "envelope": label, "wall_s": time.perf_counter() - t0,
                             **{k: v for k, v in s.items()}})
                print(f"{name:24s} perturbed={perturbed!s:5s} envelope={label:13s} success {s['success_rate']:.2f} "
                      f"distance {s['final_distance_mean_m'] * 100:.2f} cm, door vel {s['max_door_vel_mean_rad_s']:.2f}, "
                      f"collisions {s['collision_rate']:.2f}, ends {s['end_reasons']}", flush=True)
    record = {"date": records.today(), "machine": records.machine(),
              "command": "python experiments/deploy_standin.py " + " ".join(argv or __import__("sys").argv[1:]),
              "rows": rows}
    if a.only and (out / "standin.json").is_file():  # the other policies' rows stay, with their own date
        old = json.loads((out / "standin.json").read_text())
        kept_rows = [dict(r, date=r.get("date", old["date"]), command=r.get("command", old["command"]))
                     for r in old["rows"] if r["policy"] not in a.only]
        rows = kept_rows + [dict(r, date=record["date"], command=record["command"]) for r in rows]
        record["rows"] = rows
    if not a.protocol_only:
        records.write_json(out / "standin.json", record)
    lines = [records.markdown_table(
        ["policy", "perturbations", "envelope", "success", "final distance [cm]", "collision", "peak door vel [rad/s]",
         "episodes with an intervention", "ends"],
        [[r["policy"], "on" if r["perturbed"] else "off", r["envelope"], f"{r['success_rate']:.2f}",
          f"{r['final_distance_mean_m'] * 100:.2f} ± {r['final_distance_std_m'] * 100:.2f}", f"{r['collision_rate']:.2f}",
          f"{r['max_door_vel_mean_rad_s']:.2f}", f"{r['episodes_with_intervention']:.2f}", r["end_reasons"]]
         for r in rows])]
    if not a.protocol_only:
        (out / "standin.md").write_text("\n".join(lines) + "\n")
    if a.only:
        print("\n".join(lines))
        return
    reach = {KEPT[n]: d for n, d in exported.items() if n in PROTOCOL}
    if a.protocol_only and (out / "protocol.json").is_file():
        proto = json.loads((out / "protocol.json").read_text())
    else:
        proto = standin_eval.paper_protocol(reach, targets=a.targets, trials=a.trials)
        proto.update(date=record["date"], machine=record["machine"], command=record["command"])
        records.write_json(out / "protocol.json", proto)
    standin_eval.plot_protocol(proto, out / "figure17_standin.png")
    lines = [records.markdown_table(
        ["learner", "final distance mean ± std [cm]", "10–90 % [cm]", "success", "episodes with an intervention"],
        [[name, f"{v['final_distance_mean_m'] * 100:.2f} ± {v['final_distance_std_m'] * 100:.2f}",
          f"{v['final_distance_p10_m'] * 100:.2f}–{v['final_distance_p90_m'] * 100:.2f}", f"{v['success_rate']:.3f}",
          f"{v['episodes_with_intervention']:.2f}"] for name, v in proto["policies"].items()])]
    (out / "protocol.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
