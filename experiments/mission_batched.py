"""The door opening with perception in the loop, batched in MJX over many randomized doors
(door_rl.mission.batched.run_batched): per-phase success, the failures by kind, the handle
estimate's errors and the opening's motion, perturbations off or on.

    python experiments/mission_batched.py --doors 1000 --perturbations off --out docs/data/mission_batched
    python experiments/mission_batched.py --doors 1000 --perturbations off --approach --out docs/data/mission_batched

Writes `batched_perturbations_{off,on}[_approach].json` (settings, summary, every door's row)
and `.csv` (one row per door) into --out, and `batched.md` (the summaries found there side by
side). `--approach`: each platform starts 1.5-3.0 m from its door, up to 0.4 m off the
handle's axis, and drives in first (`BatchedConfig.approach_from_m`).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path

from door_rl.io import records

ROOT = Path(__file__).resolve().parent.parent
CSV_FIELDS = ("door", "right_hinged", "handle_height_m", "yaw_error_start_rad", "platform_distance_m",
              "lateral_offset_m", "aligned", "align_rounds", "align_yaw_measured_rad", "align_residual_yaw_true_rad",
              "found_at", "used_look", "estimate_error_norm_m", "outcome", "failure", "success", "contact_phase",
              "time_to_target_s", "peak_door_vel_rad_s", "contact_steps", "latch_released", "grasped_before_unlatch",
              "grasp_let_go_before_unlatch", "door_reached_target", "door_angle_final_rad", "approach_ok",
              "approach_time_s", "approach_end_plane_m", "approach_end_lateral_m", "approach_end_heading_rad")
SETTINGS = (("off", ""), ("on", ""), ("off", "_approach"), ("on", "_approach"))


def table(results: dict) -> str:
    rows = []
    for setting, r in results.items():
        s = r["summary"]
        pc = s["phase_counts"]
        f = ", ".join(f"{k} {v}" for k, v in s["failures"].items()) or "none"
        e = " / ".join("-" if s[k] is None else f"{s[k]:.1f}" for k in ("estimate_error_median_mm", "estimate_error_p90_mm",
                                                                        "estimate_error_max_mm"))
        v = " / ".join("-" if s[k] is None else f"{s[k]:.2f}" for k in ("peak_door_vel_rad_s_median", "peak_door_vel_rad_s_max"))
        t = " / ".join("-" if s[k] is None else f"{s[k]:.2f}" for k in ("time_to_target_s_median", "time_to_target_s_max"))
        rows.append([setting, s["doors"], f"{s['success_rate']:.3f}", pc.get("approached", "—"), pc["aligned"],
                     pc["handle_seen"], pc["located"], pc["door_reached_target"], f, e,
                     f"{s['contact_episodes']} ({s['contact_before_open']})", v, t, f"{r['wall_s'] / s['doors']:.2f}"])
    return records.markdown_table(
        ["perturbations", "doors", "success", "approached", "aligned", "handle seen", "located", "door at 60°", "failures",
         "estimate error median / p90 / max [mm]", "contact (of which before the opening)",
         "peak door speed median / max [rad/s]", "time to 60° median / max [s]", "s per door"], rows) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--doors", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--perturbations", choices=("off", "on"), default="off")
    p.add_argument("--batch-worlds", type=int, default=128, help="worlds simulated and rendered together")
    p.add_argument("--policy", default=str(ROOT / "trained" / "door_open_ppo"), help="a kept DoorOpen policy")
    p.add_argument("--detector", default=str(ROOT / "trained" / "handle_detector"))
    p.add_argument("--approach", action="store_true",
                   help="start 1.5-3.0 m from the door, up to 0.4 m off the handle's axis, and drive in first")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)

    from door_rl.mission import batched as mission_batched

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python", "experiments/mission_batched.py"] + (argv or sys.argv[1:]))

    def write(r):
        """The result so far: JSON, CSV and the side-by-side table (after every batch)."""
        r.update(policy=os.path.relpath(a.policy, ROOT), detector=os.path.relpath(a.detector, ROOT),
                 **records.provenance(command))
        stem = out / f"batched_perturbations_{a.perturbations}{'_approach' if a.approach else ''}"
        records.write_json(stem.with_suffix(".json"), r, indent=1)
        with stem.with_suffix(".csv").open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
            w.writeheader()
            for row in r["rows"]:
                w.writerow({k: row.get(k) for k in CSV_FIELDS})
        results = {}
        for setting, suffix in SETTINGS:
            f = out / f"batched_perturbations_{setting}{suffix}.json"
            if f.exists():
                results[setting + (", approach from 1.5-3 m" if suffix else "")] = json.loads(f.read_text())
        (out / "batched.md").write_text(table(results))
        return results

    r = mission_batched.run_batched(a.policy, a.detector, doors=a.doors, seed=a.seed, perturbed=a.perturbations == "on",
                                    batched=mission_batched.BatchedConfig(
                                        batch_worlds=a.batch_worlds, approach_from_m=(1.5, 3.0) if a.approach else None),
                                    log=lambda line: print(line, flush=True), on_batch=write)
    results = write(r)
    print(json.dumps(r["summary"], indent=1))
    print(table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
