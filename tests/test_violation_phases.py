"""The violation-phase bookkeeping (door_rl.training.violation_phases) on hand-made step records."""

import numpy as np

from door_rl.training import violation_phases as vp

PROBES = ["elbow", "forearm_mid", "wrist_centre", "palm"]


def records(steps=6, worlds=3):
    z = np.zeros((steps, worlds))
    return {"alive": np.ones((steps, worlds)), "success": z.copy(), "contact": z.copy(), "door_speed": z.copy(),
            "grasp_speed": z.copy(), "fingers_closed": z.copy(), "latch_released": z.copy().astype(bool),
            "door_rad": z.copy(), "handle_rad": z.copy(), "distance_m": z.copy() + 0.5, "probe": np.zeros((steps, worlds, 4), bool),
            "base": z.copy().astype(bool), "grip_commanded_closed": z.copy().astype(bool),
            "grip_stopped_by_bar": z.copy().astype(bool), "grip_on_axis": z.copy().astype(bool),
            "grip_commanded_opening_m": z.copy() + 0.04, "grip_finger_opening_m": z.copy() + 0.04, "grip_axis_distance_m": z.copy() + 0.1,
            "grip_lever_tilt_rad": z.copy() + np.radians(30.0),
            "grasp_friction": np.linspace(0.6, 1.8, worlds), "handle_stiffness": np.full(worlds, 2.0)}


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
                                                    "parts": ["palm"]},
                       "hold": {"hold": "not_released", "grasp_friction": 0.6, "handle_stiffness": 2.0}}
    assert eps[1]["door_speed"]["phase"] == "turn" and eps[1]["door_speed"]["step"] == 3
    assert eps[1]["contact"]["phase"] == "swing" and eps[1]["contact"]["parts"] == ["base_chassis"]
    assert eps[1]["contact"]["door_deg"] == 20.0 and "grasp_speed" not in eps[1]
    assert eps[2] == {"success": True, "hold": {"hold": "not_released", "grasp_friction": 1.8, "handle_stiffness": 2.0}}
    c = vp.counts(eps, PROBES)
    assert c["success_rate"] == 1 / 3
    assert c["first_violation_share_by_phase"]["contact"] == {"approach": 1 / 3, "turn": 0.0, "swing": 1 / 3}
    assert c["contact_share_by_part"]["palm"] == 1 / 3 and c["contact_share_by_part"]["base_chassis"] == 1 / 3
    assert "| contact | 0.333 | 0.000 | 0.333 | 0.667 |" in vp.markdown({"run": "r", "which": "latest", "counts": c})


def test_how_the_handle_was_held_until_the_latch_released():
    r = records(steps=8, worlds=4)
    # World 0: closed on the lever from step 2, the latch released at step 5: held.
    r["fingers_closed"][2:, 0] = 1.0
    r["latch_released"][5:, 0] = True
    # World 1: pressed the lever with the gripper commanded open (fingers stopped by the bar, on
    # its axis): released at step 4 without a grasp; its conditions are read at step 3.
    r["grip_stopped_by_bar"][:, 1] = r["grip_on_axis"][:, 1] = True
    r["grip_finger_opening_m"][3, 1] = 0.012
    r["latch_released"][4:, 1] = True
    # World 2: closed at steps 1-2, the grasp point off the axis at step 3 (let go), closed again
    # at step 4, released at step 6: let go, read at step 3.
    r["fingers_closed"][[1, 2, 4, 5], 2] = 1.0
    r["grip_commanded_closed"][:, 2] = r["grip_stopped_by_bar"][:, 2] = True
    r["grip_on_axis"][:, 2] = True
    r["grip_on_axis"][3, 2] = False
    r["grip_axis_distance_m"][3, 2] = 0.021
    r["latch_released"][6:, 2] = True
    # World 3: grasped, never released.
    r["fingers_closed"][1:, 3] = 1.0
    eps = vp.first_violations(r, PROBES, dt=0.02)
    holds = [e["hold"] for e in eps]
    assert [h["hold"] for h in holds] == ["held", "never_grasped", "let_go", "not_released"]
    assert holds[1] == {"hold": "never_grasped", "step": 3, "commanded_closed": False, "stopped_by_bar": True,
                        "on_axis": True, "commanded_opening_mm": 40.0, "finger_opening_mm": 12.0, "axis_distance_mm": 100.0,
                        "lever_tilt_deg": 30.0, "handle_deg": 0.0,
                        "grasp_friction": 1.0, "handle_stiffness": 2.0, "release_step": 4}
    assert holds[2]["step"] == 3 and not holds[2]["on_axis"] and holds[2]["commanded_closed"]
    assert (holds[2]["grasp_step"], holds[2]["gap_steps"], holds[2]["release_step"]) == (1, 1, 6)
    assert (holds[0]["grasp_step"], holds[0]["release_step"]) == (2, 5) and holds[1]["release_step"] == 4
    assert holds[2]["axis_distance_mm"] == 21.0
    c = vp.counts(eps, PROBES)["hold"]
    assert {k: row["share"] for k, row in c.items()} == {k: 0.25 for k in vp.HOLDS}
    assert c["never_grasped"]["commanded_closed_failed"] == 1.0 and c["never_grasped"]["on_axis_failed"] == 0.0
    assert c["let_go"]["on_axis_failed"] == 1.0 and c["let_go"]["stopped_by_bar_failed"] == 0.0
    assert c["held"]["grasp_friction_mean"] == 0.6 and "on_axis_failed" not in c["held"]
    assert c["let_go"]["brief_gap_share"] == 1.0
    md = vp.markdown({"run": "r", "which": "latest", "counts": vp.counts(eps, PROBES)})
    assert "| never_grasped | 0.250 | 1.000 | 1.000 | 0.000 | 0.000 |" in md
    assert "| held | 0.250 | 0.600 | — | — | — |" in md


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
