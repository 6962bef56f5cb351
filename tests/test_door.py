"""The door's physics: the latch, the handle spring, hinge-side mirroring, parameter checks, and
the CPU model and an MJX world's model written alike from one description of the door's fields."""

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from door_rl.robot import assets, door
from door_rl.robot.door import DOOR_LIMITS, DoorParams, LatchParams, latch_torque
from door_rl.sim import Placement

# Stand the robot back so the swinging panel cannot reach it in these tests.
FAR = Placement(platform_distance_m=1.0)


def apply_torques(scene, door_nm=0.0, handle_nm=0.0):
    """External torques on the panel and the handle, about their hinge axes (opening / turning down)."""
    m, d, ids = scene.model, scene.data, scene.ids
    d.xfrc_applied[:] = 0.0
    d.xfrc_applied[ids.door_panel_body, 3:] = door_nm * d.xaxis[ids.door_jnt]
    d.xfrc_applied[m.body("handle").id, 3:] = handle_nm * d.xaxis[ids.handle_jnt]


def run_for(scene, seconds, **torques):
    n = int(round(seconds / scene.timestep))
    for _ in range(n):
        apply_torques(scene, **torques)
        scene.step()


@pytest.mark.parametrize("hinge_side", ["left", "right"])
def test_latch_holds_with_handle_at_rest(scene, hinge_side):
    scene.reset(DoorParams(hinge_side=hinge_side), FAR)
    max_angle = 0.0
    for _ in range(int(2.0 / scene.timestep)):
        apply_torques(scene, door_nm=20.0)
        scene.step()
        max_angle = max(max_angle, abs(scene.door_angle))
    assert math.degrees(max_angle) < 1.0
    assert scene.latch_engaged()


@pytest.mark.parametrize("hinge_side", ["left", "right"])
def test_latch_releases_with_handle_turned(scene, hinge_side):
    scene.reset(DoorParams(hinge_side=hinge_side), FAR)
    # Turn the handle past the unlatch angle first and keep it there, then push the panel.
    run_for(scene, 0.3, handle_nm=3.0)
    assert scene.handle_angle > LatchParams().unlatch_angle_rad
    run_for(scene, 2.0, door_nm=20.0, handle_nm=3.0)
    assert math.degrees(scene.door_angle) > 20.0


def test_door_opens_toward_the_robot(scene):
    for side in ("left", "right"):
        scene.reset(DoorParams(hinge_side=side), FAR)
        grasp0 = scene.data.site_xpos[scene.ids.handle_grasp_site].copy()
        run_for(scene, 0.3, handle_nm=3.0)
        run_for(scene, 0.5, door_nm=20.0, handle_nm=3.0)
        grasp1 = scene.data.site_xpos[scene.ids.handle_grasp_site]
        # The robot stands at the origin facing +x; a pull door brings the handle closer.
        assert grasp1[0] < grasp0[0] - 0.05, side


def test_door_relatches_when_closed_with_handle_at_rest(scene):
    scene.reset(DoorParams(), FAR)
    run_for(scene, 0.3, handle_nm=3.0)
    run_for(scene, 0.5, door_nm=20.0, handle_nm=3.0)
    assert math.degrees(scene.door_angle) > 5.0
    # Let go of the handle, close the door, then try to open it without the handle.
    run_for(scene, 3.0, door_nm=-20.0)
    assert scene.latch_engaged()
    run_for(scene, 2.0, door_nm=20.0)
    assert math.degrees(scene.door_angle) < 1.0


def test_handle_spring_returns_handle_to_rest(scene):
    scene.reset(DoorParams(), FAR)
    run_for(scene, 0.5, handle_nm=3.0)
    assert math.degrees(scene.handle_angle) > 50.0
    run_for(scene, 1.0)
    assert abs(math.degrees(scene.handle_angle)) < 2.0


def test_handle_height_and_hinge_side_move_the_handle(scene):
    scene.reset(DoorParams(handle_height_m=0.9), Placement())
    left = scene.data.site_xpos[scene.ids.handle_grasp_site].copy()
    assert left[2] == pytest.approx(0.9, abs=1e-9)
    scene.reset(DoorParams(hinge_side="right", handle_height_m=1.15), Placement())
    right = scene.data.site_xpos[scene.ids.handle_grasp_site].copy()
    assert right[2] == pytest.approx(1.15, abs=1e-9)
    # The placement puts the grasp point straight ahead of the waist for either hinge side.
    waist = scene.data.site_xpos[scene.ids.frame0_site]
    for p in (left, right):
        assert abs(p[1] - waist[1]) < 1e-9
    # The lever points toward the hinge: from the pivot, the grasp point lies on the hinge side.
    pivot = scene.data.site_xpos[scene.ids.handle_pivot_site]
    hinge = scene.data.xanchor[scene.ids.door_jnt]
    assert np.sign(right[1] - pivot[1]) == np.sign(hinge[1] - pivot[1])


def test_mirroring_twice_gives_back_the_left_door(scene):
    scene.reset(DoorParams(hinge_side="left"), Placement())
    before = scene.model.geom_pos.copy(), scene.model.jnt_axis.copy()
    scene.reset(DoorParams(hinge_side="right"), Placement())
    scene.reset(DoorParams(hinge_side="left"), Placement())
    np.testing.assert_array_equal(scene.model.geom_pos, before[0])
    np.testing.assert_array_equal(scene.model.jnt_axis, before[1])


@pytest.fixture(scope="module")
def door_open():
    from door_rl import envs

    return envs.make("DoorOpen", impl="warp", max_worlds=1)  # the whole scene: numbered as the CPU's


@pytest.mark.parametrize("hinge_side", ["left", "right"])
def test_cpu_and_mjx_models_agree_on_every_door_field(scene, door_open, hinge_side):
    # A random door of the family, built from the same DoorParams by both writers of
    # door.door_model_writes: the CPU scene (door.apply_door_params) and an MJX world (DoorEnv._world_model).
    import jax.numpy as jnp

    env = door_open
    rng = np.random.default_rng(20261215 + (hinge_side == "right"))
    params = DoorParams(hinge_side=hinge_side, **{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in DOOR_LIMITS.items()})
    scene.reset(params, Placement())
    cpu = scene.model
    fields = env._door_fields({"right_hinged": params.right_hinged, "handle_height_m": params.handle_height_m,
                               "door_width_m": params.door_width_m, "door_damping": params.door_damping,
                               "handle_stiffness": params.handle_stiffness, "grasp_friction": 1.0})
    root = env.door_root_body  # the door frame's pose: the CPU's stays in the model as loaded (it moves the mocap)
    fields["root_pos"], fields["root_quat"] = jnp.asarray(cpu.body_pos[root]), jnp.asarray(cpu.body_quat[root])
    world = env._world_model(fields)
    written = {name for name, _, _ in door.door_model_writes(env.door_layout, fields)}
    assert {"body_pos", "geom_size", "geom_rbound", "geom_aabb", "jnt_axis", "dof_damping", "jnt_stiffness"} <= written
    for name in sorted(written):  # the whole arrays: the door's rows and every other row alike
        expected = getattr(cpu, name)
        got = np.asarray(getattr(world, name), np.float64).reshape(expected.shape)  # warp's geom_aabb is [n, 2, 3]
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6, err_msg=f"{name} ({params})")

    # Neither writer touches a field outside the description: the CPU model differs from the
    # model as loaded only there, the MJX world's from the shared model only there and in what
    # only the MJX worlds keep in the model (the door frame's pose, the grasp friction).
    loaded = assets.load_model()
    cpu_changed = {n for n in dir(loaded) if not n.startswith("_") and isinstance(getattr(loaded, n), np.ndarray)
                   and not np.array_equal(getattr(loaded, n), getattr(cpu, n))}
    assert cpu_changed <= written, cpu_changed - written
    shared = env.mjx_model
    mjx_changed = {f.name for f in dataclasses.fields(world) if hasattr(getattr(world, f.name), "shape")
                   and not np.array_equal(np.asarray(getattr(world, f.name)), np.asarray(getattr(shared, f.name)))}
    assert mjx_changed <= written | {"pair_friction"}, mjx_changed - written


def test_latch_torque_is_array_generic():
    import jax.numpy as jnp

    args = (np.array([0.0, 0.01, 0.2]), np.zeros(3), np.array([0.0, 0.0, 0.0]))
    np_tau = latch_torque(*args)
    jax_tau = latch_torque(*(jnp.asarray(a) for a in args))
    np.testing.assert_allclose(np.asarray(jax_tau), np_tau, rtol=1e-6)
    assert np_tau[0] == 0.0 and np_tau[1] < 0.0 and np_tau[2] == 0.0


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"hinge_side": "middle"}, "hinge_side"),
        ({"handle_height_m": 2.0}, "handle_height_m"),
        ({"door_damping": -1.0}, "door_damping"),
        ({"handle_stiffness": float("nan")}, "handle_stiffness"),
    ],
)
def test_bad_door_params_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        DoorParams(**kwargs)


def test_bad_placement_names_the_field():
    with pytest.raises(ValueError, match="platform_distance_m"):
        Placement(platform_distance_m=0.1)


def test_physics_is_stable_under_random_servo_targets(scene):
    scene.reset(DoorParams(), Placement())
    m, d = scene.model, scene.data
    rng = np.random.default_rng(0)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    for _ in range(30):
        d.ctrl[:] = rng.uniform(lo, hi)
        scene.step(25)  # 0.1 s per target
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0
    assert np.max(np.abs(d.qvel)) < 50.0
