"""The mirror symmetry of the door tasks: the arm's twin from the D-H model, the maps being
involutions, and a left-hinged world and its right-hinged twin going through the same motions
when both are shown to the policy as right-hinged doors (EnvConfig.observe_as_right_hinged)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import envs
from door_rl.robot import kinematics
from door_rl.envs import observation, symmetry
from door_rl.envs.config import Randomization
from door_rl.sim import Q_HOME

M = np.diag([1.0, -1.0, 1.0])
RZ_PI = np.diag([-1.0, -1.0, 1.0])


def test_the_arms_twin_is_the_mirror_image_of_its_grasp_pose():
    qs = np.random.default_rng(0).uniform(-2.0, 2.0, (16, 6))
    for q in qs:
        p, R = (np.asarray(x) for x in kinematics.forward_kinematics(jnp.asarray(q)))
        p2, R2 = (np.asarray(x) for x in kinematics.forward_kinematics(symmetry.mirror_joint_angles(jnp.asarray(q))))
        np.testing.assert_allclose(p2, M @ p, atol=1e-5)
        np.testing.assert_allclose(R2, M @ R @ M @ RZ_PI, atol=1e-5)


def test_the_maps_are_involutions_and_the_home_pose_is_its_own_twin():
    layout = observation.ObservationLayout(observation.OPEN_FIELDS)
    lo, hi = np.asarray(kinematics.ARM_DH.q_min_rad), np.asarray(kinematics.ARM_DH.q_max_rad)
    obs = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (5, layout.size)), jnp.float32)
    twice = symmetry.mirror_observation(symmetry.mirror_observation(obs, layout, lo, hi), layout, lo, hi)
    np.testing.assert_allclose(twice, obs, atol=1e-5)
    action = jnp.asarray(np.random.default_rng(2).uniform(-1, 1, (5, 10)), jnp.float32)
    np.testing.assert_array_equal(symmetry.mirror_action(symmetry.mirror_action(action)), action)
    np.testing.assert_allclose(symmetry.mirror_joint_angles(jnp.asarray(Q_HOME)), Q_HOME,
                               atol=1e-6)
    with pytest.raises(ValueError, match="7 .* or 10"):
        symmetry.mirror_action(jnp.zeros(8))


def test_a_left_door_and_its_right_twin_look_and_move_the_same_to_the_policy():
    env = envs.make("DoorOpen", impl="warp", max_worlds=2, observe_as_right_hinged=True)

    def ranges(right, lateral_m, yaw_rad):
        return Randomization(right_hinge_probability=jnp.asarray(float(right)),
                             lateral_offset_m=jnp.asarray([lateral_m, lateral_m]),
                             yaw_error_rad=jnp.asarray([yaw_rad, yaw_rad]), arm_start_noise_rad=jnp.asarray(0.0))

    # The twin: hinge on the other side, lateral offset and yaw error mirrored; the other draws
    # are the same because both worlds use the same key.
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), ranges(0, 0.08, 0.1), ranges(1, -0.08, -0.1))
    key = jnp.stack([jax.random.PRNGKey(3)] * 2)
    state = jax.jit(jax.vmap(env.reset_with))(key, both)
    assert np.asarray(state.info["door_params"]["right_hinged"]).tolist() == [0.0, 1.0]
    step = jax.jit(jax.vmap(env.step))
    actions = jax.random.uniform(jax.random.PRNGKey(4), (8, env.action_size), minval=-1.0, maxval=1.0)
    gaps = [float(jnp.max(jnp.abs(state.obs[0] - state.obs[1])))]
    for a in actions:
        state = step(state, jnp.stack([a, a]))
        gaps.append(float(jnp.max(jnp.abs(state.obs[0] - state.obs[1]))))
    assert max(gaps) < 1e-4, gaps  # about 5e-6 on the CPU: float32 rounding
    s = env.obs_layout.slices
    # Both are shown as right-hinged, and the match is not trivial: world 0's own (raw) frame
    # differs from what it is shown by y -> -y, and its grasp point is off the centre line.
    np.testing.assert_array_equal(np.asarray(state.obs[:, s["hinge_sign"]]), [[-1.0], [-1.0]])
    assert abs(float(state.obs[0, s["ee_pos"]][1])) > 0.01
    assert float(state.reward[0]) == pytest.approx(float(state.reward[1]), abs=1e-3)
