"""The door opening with perception in the loop on the stand-in robot (CPU): N randomized doors,
perturbations off and on, opened by the kept DoorOpen policy through the runner and by the
§2.4 trajectory, scored by the stand-in's ground truth (door_rl.mission.standin_trials).

    python experiments/mission_standin.py --doors 100 --out docs/data/mission
    python experiments/mission_standin.py --doors 100 --approach --open-with policy --out docs/data/mission

`--approach`: every platform starts 1.5-3 m from its door, up to 0.4 m off the handle's axis
and turned up to 0.4 rad, and drives in first (files named ..._approach).

Writes `standin_{policy,scripted}_perturbations_{off,on}.json` (every door's record and the
summary) and `standin.md` (the summaries side by side) into --out. About 2-3 s a door on two cores.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from door_rl.io import records

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    if "MUJOCO_GL" not in os.environ and sys.platform.startswith("linux"):
        os.environ["MUJOCO_GL"] = "egl"  # the cameras render offscreen; before MuJoCo is imported
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--doors", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--policy", default=str(ROOT / "trained" / "door_open_ppo"), help="a kept DoorOpen policy")
    p.add_argument("--out", required=True)
    p.add_argument("--only", choices=("off", "on"), help="run one of the two settings")
    p.add_argument("--open-with", nargs="+", default=["policy", "scripted"], choices=("policy", "scripted"))
    p.add_argument("--target", choices=("estimated", "true"), default="estimated",
                   help="true: open on the true grasp point (a diagnostic; files named ..._true_target)")
    p.add_argument("--score-threshold", type=float, default=None,
                   help="the detector's score a box needs (MissionConfig.score_threshold; default its 0.5)")
    p.add_argument("--detector", default=str(ROOT / "trained" / "handle_detector"),
                   help="the handle detector (default the kept one; docs/mission.md's tables before 2026-12-24 used "
                        "trained/handle_detector_2026_12_13, archived: trained/README.md says how to restore it)")
    p.add_argument("--approach", action="store_true",
                   help="start 1.5-3 m away, up to 0.4 m off-axis, and drive in first (files named ..._approach)")
    a = p.parse_args(argv)

    from door_rl import mission
    from door_rl.training import export

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    exported = export.export_policy(a.policy, Path(tempfile.mkdtemp(prefix="door_rl_mission_")) / "policy", onnx=False)
    config = mission.MissionConfig() if a.score_threshold is None else \
        mission.MissionConfig(score_threshold=a.score_threshold)
    results = {}
    for opener, setting in [(o, s) for o in a.open_with for s in ([a.only] if a.only else ["off", "on"])]:
        t0 = time.perf_counter()
        r = mission.standin_trials(exported, doors=a.doors, seed=a.seed, perturbed=setting == "on", open_with=opener,
                                   config=config,
                                   target=a.target, detector_dir=Path(a.detector), log=print,
                                   approach_from_m=(1.5, 3.0) if a.approach else None,
                                   lateral_offset_m=(-0.4, 0.4) if a.approach else None)
        r.update(policy=os.path.relpath(a.policy, ROOT), detector=os.path.relpath(a.detector, ROOT),
                 wall_s=time.perf_counter() - t0,
                 **records.provenance(" ".join(["python", "experiments/mission_standin.py"] + (argv or sys.argv[1:]))))
        suffix = ("_true_target" if a.target == "true" else "") + ("_approach" if a.approach else "")
        records.write_json(out / f"standin_{opener}_perturbations_{setting}{suffix}.json", r, indent=1)
        results[(opener, setting)] = r
        print(opener, setting, json.dumps(r["summary"], indent=1))
    table = []
    for (opener, setting), r in results.items():
        s = r["summary"]
        f = ", ".join(f"{k} {v}" for k, v in s["failures"].items()) or "none"
        e = "/".join("-" if s[k] is None else f"{s[k]:.1f}" for k in ("estimate_error_median_mm", "estimate_error_p90_mm",
                                                                      "estimate_error_max_mm"))
        pc = s["phase_counts"]
        table.append([opener, setting, s["doors"], f"{s['success_rate']:.3f}", pc["aligned"], pc["located"],
                      pc["opened"], f, e, s["panel_contact"], f"{s['wall_s_median']:.1f}"])
    lines = [records.markdown_table(["opened by", "perturbations", "doors", "success", "aligned", "located",
                                     "opened (sensed)", "failures", "estimate error median / p90 / max [mm]",
                                     "panel contact", "s per door"], table)]
    name = "standin" + ("_true_target" if a.target == "true" else "") + ("_approach" if a.approach else "")
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
