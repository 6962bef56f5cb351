"""Kept policies on exact and on estimated targets, in MJX: each policy is evaluated with the
target it observes exact (no error, no noise) and with the estimate's error model that the
DR-trained policies learned with (docs/deploy.md: 4.55 mm per axis drawn once per episode, the
detector's error at 50 cm in docs/perception.md, plus 5 mm of noise per reading).

    python experiments/target_error_eval.py --out docs/data/target_error [--episodes 200] [POLICY ...]

Writes `target_error.json` (every evaluation's record) and `target_error.md` (the table).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

EXACT = {"obs_target_error_std_m": 0.0, "obs_target_noise_std_m": 0.0}
ESTIMATED = {"obs_target_error_std_m": 0.00455, "obs_target_noise_std_m": 0.005}
# The four of docs/mission.md's table; the two DR-trained ones are archived (trained/README.md says
# how to restore them), and a policy named here whose folder is absent is skipped with a note.
POLICIES = ["door_reach_ppo", "door_reach_ppo_robot", "door_open_ppo", "door_open_ppo_strict_hand_dr"]
COLUMNS = [("eval/success_rate", "success", "{:.3f}"), ("eval/final_distance_mean_m", "final dist. [cm]", "{:.2f}"),
           ("eval/action_change_sq_mean", "action change²", "{:.3f}")]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("policies", nargs="*", default=POLICIES, help="kept policies under trained/")
    p.add_argument("--out", required=True)
    p.add_argument("--episodes", type=int, default=200, help="episodes per seed and setting")
    a = p.parse_args(argv)

    from door_rl import training
    from door_rl.io import records
    from door_rl.training.run_dir import load_configs

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    evaluated = []
    for name in a.policies:
        run = ROOT / "trained" / name
        if a.policies == POLICIES and not run.is_dir():
            print(f"{name}: not in trained/ (archived; trained/README.md says how to restore it), skipped", flush=True)
            continue
        config, _ = load_configs(run)
        trained_with = {k: dict(config.env_overrides).get(k, 0.0) for k in EXACT}
        for setting, fields in (("exact", EXACT), ("estimated", ESTIMATED)):
            t0 = time.perf_counter()
            r = training.evaluate_run(run, episodes=a.episodes, env_overrides=fields, log=lambda m: None)
            evaluated.append({"policy": name, "env": config.env_name, "trained_with": trained_with, "target": setting,
                              "env_overrides": fields, "episodes": a.episodes, "wall_s": time.perf_counter() - t0,
                              "mean_over_seeds": r["mean_over_seeds"], "checkpoint": r["checkpoint"]})
            m = r["mean_over_seeds"]
            print(f"{name} {setting}: success {m['eval/success_rate']:.3f}, final distance "
                  f"{m['eval/final_distance_mean_m'] * 100:.2f} cm ({time.perf_counter() - t0:.0f} s)", flush=True)
    command = "python experiments/target_error_eval.py " + " ".join(argv if argv is not None else sys.argv[1:])
    stamp = records.provenance(command)
    records.write_json(out / "target_error.json", {"command": command, "date": stamp["date"],
                                                   "machine": stamp["machine"], "records": evaluated}, indent=1)
    table = []
    for r in evaluated:
        m = r["mean_over_seeds"]
        tw = r["trained_with"]
        table.append([r["policy"], r["env"],
                      f"{tw['obs_target_error_std_m'] * 1000:.2f} / {tw['obs_target_noise_std_m'] * 1000:.1f}", r["target"]]
                     + [fmt.format(m[k] * (100 if "distance" in k else 1)) for k, _, fmt in COLUMNS])
    lines = [f"`{command}`, {stamp['date']}, {stamp['machine']}; {a.episodes} episodes per seed and row, "
             "success by each policy's own rule", "",
             records.markdown_table(["policy", "env", "trained with target error / noise [mm]", "target observed"]
                                    + [c[1] for c in COLUMNS], table)]
    (out / "target_error.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
