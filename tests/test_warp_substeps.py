"""A control period's substeps and latch in one MuJoCo Warp call (`door_rl/envs/warp_substeps.py`)
give the physics of the per-substep loop: latched, unlatched and swinging doors alike."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import envs
from door_rl.envs import warp_substeps
from door_rl.envs.config import EnvConfig
from door_rl.robot import door

pytestmark = [pytest.mark.skipif(not warp_substeps.available(), reason="this mujoco-mjx's Warp step cannot be rebuilt"),
              pytest.mark.fidelity]


@pytest.fixture(scope="module")
def env():
    return envs.make("DoorOpen", impl="warp", max_worlds=3, warp_fused_substeps=True)


def _states(env):
    """Three worlds from one reset: latched and pushed open, unlatched (handle past 30 deg) and
    pushed, and swinging free well past the latch's catch zone."""
    state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), 3))
    data = state.pipeline_state
    qpos = np.array(data.qpos)
    qvel = np.array(data.qvel)
    qpos[:, env.door_qpos] = [0.02, 0.02, 0.4]
    qpos[:, env.handle_qpos] = [0.0, 0.7, 0.0]
    qvel[:, env.door_dof] = [0.5, 0.5, -0.3]
    ctrl = np.array(data.ctrl) + np.random.default_rng(0).normal(0.0, 0.05, data.ctrl.shape)
    return data.replace(qpos=jnp.asarray(qpos, data.qpos.dtype), qvel=jnp.asarray(qvel, data.qvel.dtype),
                        ctrl=jnp.asarray(ctrl, data.ctrl.dtype)), state.info


def test_one_call_per_env_step_steps_as_the_loop_does(env):
    assert env._fused_step is not None
    data, info = _states(env)
    models = jax.vmap(env._world_model)(info["door"])
    loop = jax.jit(jax.vmap(env._substeps_loop))
    fused = jax.jit(jax.vmap(env._substeps))
    a, b = loop(models, data), fused(models, data)
    # The latch acted in the one call too: after one env step the latched door (world 0) is pulled
    # back towards closed, the unlatched one (world 1) swung on outwards, the free one moved.
    angle = np.asarray(b.qpos[:, env.door_qpos])
    assert angle[0] < 0.02 < angle[1] and abs(angle[2] - 0.4) > 1e-3
    assert list(door.latch_engaged(np.asarray(data.qpos[:, env.door_qpos]), np.asarray(data.qpos[:, env.handle_qpos]),
                                   env.latch)) == [True, False, False]
    for _ in range(9):  # 10 env steps of 5 substeps each in all
        a, b = loop(models, a), fused(models, b)
    np.testing.assert_allclose(np.asarray(b.qpos), np.asarray(a.qpos), atol=2e-5)
    np.testing.assert_allclose(np.asarray(b.qvel), np.asarray(a.qvel), atol=2e-4)
    np.testing.assert_array_equal(np.asarray(b.time), np.asarray(a.time))
    # The fields `mjx.step` derives after MuJoCo Warp's call too (mujoco-mjx 4.2 derives the
    # rotation matrices from quaternions there; a one-call step without it left them stale).
    for name in ("xpos", "xmat", "ximat", "geom_xpos", "geom_xmat", "site_xpos", "site_xmat"):
        np.testing.assert_allclose(np.asarray(getattr(b, name)), np.asarray(getattr(a, name)), atol=1e-4, err_msg=name)
    np.testing.assert_array_equal(np.asarray(b.qfrc_applied), np.asarray(data.qfrc_applied))  # as passed in


def test_the_loop_stays_available_and_bad_values_are_refused():
    assert dataclasses.replace(EnvConfig(), warp_fused_substeps=False).warp_fused_substeps is False
    with pytest.raises(ValueError, match="EnvConfig.warp_fused_substeps must be true, false or \"auto\""):
        EnvConfig(warp_fused_substeps="yes")
    # "auto", the default, takes the one call where it is the faster: on the CPU, not on a GPU.
    auto = envs.make("DoorReach", impl="warp", max_worlds=1)
    assert EnvConfig().warp_fused_substeps == "auto"
    assert (auto._fused_step is not None) == (jax.default_backend() == "cpu")
    assert envs.make("DoorReach", impl="warp", max_worlds=1, warp_fused_substeps=False)._fused_step is None
    with pytest.raises(ValueError, match="n_substeps must be at least 1"):
        warp_substeps.make_step(0, 0, 0, 0)


def test_a_step_that_does_more_than_this_module_knows_is_not_rebuilt(monkeypatch):
    # mujoco-mjx 4.2's `mjx.step` began deriving the rotation matrices after MuJoCo Warp's call;
    # a one-call step that did not repeat it froze every xmat. Any name in `mjx.step`'s code that
    # the module does not know now turns the one call off (the env then steps the loop).
    assert warp_substeps._after_warp_step() is not None
    monkeypatch.setattr(warp_substeps, "_KNOWN_STEP_NAMES", warp_substeps._KNOWN_STEP_NAMES - {"forward"})
    assert warp_substeps._after_warp_step() is None and not warp_substeps.available()
