"""The violation-phase bookkeeping (door_rl.training.violation_phases) on hand-made step records."""

import numpy as np

from door_rl.training import violation_phases as vp

PROBES = ["elbow", "forearm_mid", "wrist_centre", "palm"]


def records(steps=6, worlds=3):
    z = np.zeros((steps, worlds))
    return {"alive": np.ones((steps, worlds)), "success": z.copy(), "contact": z.copy(), "door_speed": z.copy(),
            "grasp_speed": z.copy(), "fingers_closed": z.copy(), "latch_released": z.copy().astype(bool),
            "door_rad": z.copy(), "handle_rad": z.copy(), "distance_m": z.copy() + 0.5, "probe": np.zeros((steps, worlds, 4), bool),
            "base": z.copy().astype(bool)}


def test_first_violation_phase_and_part():
    r = records()
    # World 0: palm on the panel at step 1, before any grasp (approach); the flags stay set after.
    r["contact"][1:, 0] = 1.0
    r["probe"][1, 0, 3] = True
    # World 1: grasped at step 1 (then the fingers open again), door overspeed at step 3 with the latch
    # still holding (turn), then the base's chassis hit at step 4 after the latch released (swing).
    r["fingers_closed"][1, 1] = 1.0
    r["door_speed"][3:, 1] = 1.0
    r["latch_released"][4:, 1] = True
    r["contact"][4:, 1] = 1.0
    r["base"][4, 1] = True
    r["door_rad"][4, 1] = np.radians(20.0)
    # World 2: succeeds at step 2 and ends; a contact flag after its end does not count.
    r["success"][2, 2] = 1.0
    r["alive"][3:, 2] = 0.0
    r["contact"][4:, 2] = 1.0
    eps = vp.first_violations(r, PROBES, dt=0.02)
    assert eps[0] == {"success": False, "contact": {"step": 1, "time_s": 0.02, "phase": "approach", "door_deg": 0.0,
                                                    "handle_deg": 0.0, "grasp_to_target_cm": 50.0,
                                                    "parts": ["palm"]}}
    assert eps[1]["door_speed"]["phase"] == "turn" and eps[1]["door_speed"]["step"] == 3
    assert eps[1]["contact"]["phase"] == "swing" and eps[1]["contact"]["parts"] == ["base_chassis"]
    assert eps[1]["contact"]["door_deg"] == 20.0 and "grasp_speed" not in eps[1]
    assert eps[2] == {"success": True}
    c = vp.counts(eps, PROBES)
    assert c["success_rate"] == 1 / 3
    assert c["first_violation_share_by_phase"]["contact"] == {"approach": 1 / 3, "turn": 0.0, "swing": 1 / 3}
    assert c["contact_share_by_part"]["palm"] == 1 / 3 and c["contact_share_by_part"]["base_chassis"] == 1 / 3
    assert "| contact | 0.333 | 0.000 | 0.333 | 0.667 |" in vp.markdown({"run": "r", "which": "latest", "counts": c})


def test_probes_touching_panel_names_the_probe_inside():
    import jax.numpy as jnp

    from door_rl.envs import rewards

    panel = (jnp.zeros(3), jnp.eye(3), jnp.asarray([0.02, 0.4, 1.0]))  # a 4 cm x 0.8 m x 2 m box at the origin
    points = jnp.asarray([[0.5, 0.0, 0.0],     # 0.48 m in front of the face: clear
                          [0.06, 0.1, 0.2],    # 4 cm from the face: inside the 5 cm radius
                          [0.0, 0.46, 0.0],    # 6 cm past the side edge: clear
                          [0.0, 0.0, -1.04]])  # 4 cm below the bottom edge: inside
    flags = rewards.probes_touching_panel(points, *panel)
    assert flags.tolist() == [False, True, False, True]
    assert bool(rewards.arm_touches_panel(points, *panel))
    assert not bool(rewards.arm_touches_panel(points[jnp.asarray([0, 2])], *panel))
