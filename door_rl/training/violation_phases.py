"""Where a DoorOpen policy breaks the strict rule: each violation's first step, its phase and its part.

    python -m door_rl.training.violation_phases RUN_DIR --episodes 1000 --out DIR [--which best]

The policy (deterministic, its own config: frame, latency, sensing) plays `--episodes` episodes
from the normal reset, in batches of `--worlds`, to the episode's end or its success. For every
episode it records the first step of each of the strict rule's violations (contact, door
overspeed, grasp-point overspeed) and, at that step, the phase of the opening: "approach" (the
fingers not yet closed on the lever), "turn" (closed on it at least once, the latch still
holding) or "swing" (the latch released), the door and handle angles, the grasp point's distance
to its target on the lever, and for a contact which
part touched: the base's chassis, or which of the arm's probe points (door_rl.envs.rewards.ARM_PROBES).
It also records how the episode held the handle until the latch released (the evaluation's
`grasp_held_until_unlatch`): "held", "never_grasped" (the fingers never closed on the lever
before the latch released), "let_go" (closed on it, then not, before the latch released) or
"not_released"; and for the last two failures which of the grasp test's conditions
(`DoorEnv.grasp_test_parts`: gripper commanded shut, fingers stopped by the bar, grasp point on
the lever's axis) failed, at the last step before the release or at the first let-go, with the
episode's grasp friction and handle stiffness draws, the steps of its first grasp and of the
release, and how many steps a let-go lasted.
Writes DIR/violation_phases.json (the per-episode records and the counts) and
DIR/violation_phases.md (counts by violation x phase, contacts by part, holds by outcome and
failed condition), so a reward designer sees which failure to work on and where in the opening
it happens.

Layer: training (may import door_rl.algos, door_rl.envs, door_rl.expert, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from door_rl import envs
from door_rl.envs import rewards
from door_rl.envs.tasks import DoorOpen

PHASES = ("approach", "turn", "swing")
HOLDS = ("held", "never_grasped", "let_go", "not_released")
GRASP_CONDITIONS = ("commanded_closed", "stopped_by_bar", "on_axis")


def rollout_batch(env, deterministic, key, worlds: int):
    """Per-step records [T, worlds] of one episode per world under the deterministic policy."""
    state = jax.vmap(env.reset)(jax.random.split(key, worlds))

    def body(carry, _):
        st, alive = carry
        nxt = jax.vmap(env.step)(st, deterministic(st.obs))
        sig = jax.vmap(env.eval_signals)(nxt)
        v = nxt.info["episode_violations"]
        rec = {"alive": alive, "success": nxt.metrics["reward/success"], **{k: v[k] for k in DoorOpen.VIOLATIONS},
               "fingers_closed": sig["fingers_closed"].astype(jnp.float32), "latch_released": sig["latch_released"],
               "door_rad": nxt.pipeline_state.qpos[:, env.door_qpos],
               "handle_rad": nxt.pipeline_state.qpos[:, env.handle_qpos], "distance_m": sig["distance_m"],
               "probe": jax.vmap(env.probes_touching_panel)(nxt.pipeline_state, nxt.info), "base": sig["base_contact"],
               **{f"grip_{k}": v for k, v in jax.vmap(env.grasp_test_parts)(nxt.pipeline_state).items()}}
        return (nxt, alive & (nxt.done < 0.5)), rec

    _, recs = jax.lax.scan(body, (state, jnp.ones(worlds, bool)), None, length=env.config.episode_length)
    door = state.info["door_params"]
    return {**recs, "grasp_friction": door["grasp_friction"], "handle_stiffness": door["handle_stiffness"]}


def hold_outcome(r: dict, w: int) -> dict:
    """How world `w`'s episode held the handle until the latch released, and for a failed hold
    which grasp-test conditions held at the step that decided it (see the module docstring)."""
    alive = r["alive"][:, w].astype(bool)
    released = (r["latch_released"][:, w] > 0.5) & alive
    closed = (r["fingers_closed"][:, w] > 0.5) & alive
    out = {"grasp_friction": round(float(r["grasp_friction"][w]), 3),
           "handle_stiffness": round(float(r["handle_stiffness"][w]), 3)}
    if not released.any():
        return {"hold": "not_released", **out}
    t_release = int(np.argmax(released))
    before = closed[:t_release]
    if not before.any():
        kind, t = "never_grasped", max(t_release - 1, 0)
    else:
        first = int(np.argmax(before))
        gaps = np.nonzero(~before[first:])[0]
        if not gaps.size:
            return {"hold": "held", "grasp_step": first, "release_step": t_release, **out}
        kind, t = "let_go", first + int(gaps[0])
        # How long the fingers stayed off (until closed again or the release): a step or two off
        # and closed again is a flicker of the grasp test, longer a hold lost.
        regrasp = np.nonzero(before[t:])[0]
        out.update(grasp_step=first, gap_steps=int(regrasp[0]) if regrasp.size else t_release - t)
    out["release_step"] = t_release
    return {"hold": kind, "step": t, **{c: bool(r[f"grip_{c}"][t, w]) for c in GRASP_CONDITIONS},
            "commanded_opening_mm": round(1000 * float(r["grip_commanded_opening_m"][t, w]), 2),
            "finger_opening_mm": round(1000 * float(r["grip_finger_opening_m"][t, w]), 2),
            "axis_distance_mm": round(1000 * float(r["grip_axis_distance_m"][t, w]), 2),
            "lever_tilt_deg": round(float(np.degrees(r["grip_lever_tilt_rad"][t, w])), 1),
            "handle_deg": round(float(np.degrees(r["handle_rad"][t, w])), 1), **out}


def first_violations(recs: dict, probe_names, dt: float) -> list[dict]:
    """One record per episode: success and, per violation seen, its first step's phase and part."""
    r = {k: np.asarray(v) for k, v in recs.items()}
    alive = r["alive"].astype(bool)
    grasped_yet = np.maximum.accumulate(r["fingers_closed"] > 0.5, axis=0)
    out = []
    for w in range(alive.shape[1]):
        ep = {"success": bool((r["success"][:, w] * alive[:, w]).sum() > 0)}
        for kind in DoorOpen.VIOLATIONS:
            seen = (r[kind][:, w] > 0.5) & alive[:, w]
            if not seen.any():
                continue
            t = int(np.argmax(seen))
            phase = "swing" if r["latch_released"][t, w] else ("turn" if grasped_yet[t, w] else "approach")
            v = {"step": t, "time_s": round(t * dt, 3), "phase": phase,
                 "door_deg": round(float(np.degrees(r["door_rad"][t, w])), 2),
                 "handle_deg": round(float(np.degrees(r["handle_rad"][t, w])), 2),
                 "grasp_to_target_cm": round(float(100 * r["distance_m"][t, w]), 2)}
            if kind == "contact":
                v["parts"] = ([n for n, hit in zip(probe_names, r["probe"][t, w]) if hit]
                              + (["base_chassis"] if r["base"][t, w] else []))
            ep[kind] = v
        ep["hold"] = hold_outcome(r, w)
        out.append(ep)
    return out


def counts(episodes: list[dict], probe_names) -> dict:
    n = len(episodes)
    table = {kind: {ph: sum(1 for e in episodes if kind in e and e[kind]["phase"] == ph) / n for ph in PHASES}
             for kind in DoorOpen.VIOLATIONS}
    by_part = {p: sum(1 for e in episodes if "contact" in e and p in e["contact"]["parts"]) / n
               for p in (*probe_names, "base_chassis")}
    holds = {}
    for kind in HOLDS:
        these = [e["hold"] for e in episodes if e["hold"]["hold"] == kind]
        row = {"share": len(these) / n,
               "grasp_friction_mean": float(np.mean([h["grasp_friction"] for h in these])) if these else None}
        if kind in ("never_grasped", "let_go"):  # which conditions failed (shares of these episodes)
            row.update({f"{c}_failed": (sum(not h[c] for h in these) / len(these)) if these else None
                        for c in GRASP_CONDITIONS})
        if kind == "let_go":  # off the lever for at most two steps before closing on it again
            row["brief_gap_share"] = (sum(h["gap_steps"] <= 2 for h in these) / len(these)) if these else None
        holds[kind] = row
    return {"episodes": n, "success_rate": sum(e["success"] for e in episodes) / n,
            "first_violation_share_by_phase": table, "contact_share_by_part": by_part, "hold": holds}


def markdown(record: dict) -> str:
    c = record["counts"]
    lines = [f"`{record['run']}` ({record['which']} checkpoint), {c['episodes']} episodes, strict success "
             f"{c['success_rate']:.3f}; shares of all episodes whose first violation of each kind falls in a phase:", "",
             "| violation | " + " | ".join(PHASES) + " | all |", "|---" * (len(PHASES) + 2) + "|"]
    for kind, row in c["first_violation_share_by_phase"].items():
        lines.append(f"| {kind} | " + " | ".join(f"{row[p]:.3f}" for p in PHASES) + f" | {sum(row.values()):.3f} |")
    lines += ["", "Contact by part at its first step (an episode may count under several):", "",
              "| part | share of episodes |", "|---|---|"]
    lines += [f"| {p} | {v:.3f} |" for p, v in c["contact_share_by_part"].items()]
    fmt = lambda v: "—" if v is None else f"{v:.3f}"  # noqa: E731
    lines += ["", "The handle until the latch released: share of all episodes, their mean grasp friction "
              "draw, and for a failed hold the share of those episodes whose grasp-test condition failed "
              "(at the last step before the release, or at the first let-go):", "",
              "| outcome | share | grasp friction | " + " | ".join(f"not {c}" for c in GRASP_CONDITIONS) + " |",
              "|---" * (3 + len(GRASP_CONDITIONS)) + "|"]
    for kind, row in c["hold"].items():
        lines.append(f"| {kind} | {row['share']:.3f} | {fmt(row['grasp_friction_mean'])} | "
                     + " | ".join(fmt(row.get(f"{k}_failed")) for k in GRASP_CONDITIONS) + " |")
    lines += ["", f"Of the let-go episodes, the fingers off the lever for at most two steps before closing on it "
              f"again: {fmt(c['hold']['let_go'].get('brief_gap_share'))}."]
    return "\n".join(lines) + "\n"


def door_open_policy(run: str, worlds: int, which: str = "latest"):
    """(env, deterministic policy, env fields) of a DoorOpen run in its own config, on the doors it
    was trained on, for `worlds` worlds; ValueError for a run of another task."""
    from door_rl.training import env_spec, kept
    from door_rl.training import loop as train

    env_name, fields = train.run_env_fields(run)
    if env_name != "DoorOpen":
        raise ValueError(f"{run} is a {env_name} run; this tool reads DoorOpen's strict rule and grasp")
    config, _ = train.load_configs(run)
    env = envs.make("DoorOpen", randomization=env_spec.randomization(env_spec.training_ranges(config)),
                    **{**fields, "max_worlds": worlds})
    deterministic, _, _ = kept.policy_functions(run, env, which=which)
    return env, deterministic, fields


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", help="a DoorOpen run or kept policy directory")
    p.add_argument("--out", required=True)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--worlds", type=int, default=250, help="episodes per batch")
    p.add_argument("--which", default="latest", choices=("latest", "best"))
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    if a.episodes < 1 or a.worlds < 1:
        p.error("--episodes and --worlds must be >= 1")
    worlds = min(a.worlds, a.episodes)
    try:
        env, deterministic, fields = door_open_policy(a.run, worlds, a.which)
    except ValueError as e:
        p.error(str(e))
    probe_names = [name for name, _, _ in rewards.ARM_PROBES]
    run_batch = jax.jit(lambda k: rollout_batch(env, deterministic, k, worlds))
    t0, episodes, b = time.perf_counter(), [], 0
    while len(episodes) < a.episodes:
        recs = jax.device_get(run_batch(jax.random.fold_in(jax.random.PRNGKey(20_000 + a.seed), b)))
        episodes += first_violations(recs, probe_names, env.dt)[: a.episodes - len(episodes)]
        b += 1
    record = {"run": a.run, "which": a.which, "env_fields": fields, "seed": a.seed, "device": jax.devices()[0].device_kind,
              "wall_s": round(time.perf_counter() - t0, 1), "counts": counts(episodes, probe_names), "episodes": episodes}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "violation_phases.json").write_text(json.dumps(record, indent=1))
    (out / "violation_phases.md").write_text(markdown(record))
    print(markdown(record))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
