"""A Gymnasium adapter: one world on the CPU, numpy in and out.

`GymDoorEnv(make("DoorReach"))` is a `gymnasium.Env` with Box spaces; `reset(seed=…)` re-seeds
the world's key, so equal seeds give equal episodes. Episode length and truncation come from
the env's config. Gymnasium is an optional dependency (`pip install door_rl[gym]`).

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np


class GymDoorEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, env, episode_length: int | None = None):
        self.env = env
        self.episode_length = int(episode_length or env.config.episode_length)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (env.observation_size,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)
        self._reset = jax.jit(env.reset)
        self._step = jax.jit(env.step)
        self._state = None
        self._key = jax.random.PRNGKey(0)
        self._steps = 0

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, k = jax.random.split(self._key)
        self._state = self._reset(k)
        self._steps = 0
        return self._obs(), self._info()

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float32)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        self._state = self._step(self._state, jnp.asarray(a))
        self._steps += 1
        terminated = bool(self._state.done > 0.5)
        truncated = (not terminated) and self._steps >= self.episode_length
        return self._obs(), float(self._state.reward), terminated, truncated, self._info()

    def _obs(self):
        return np.asarray(self._state.obs, dtype=np.float32)

    def _info(self):
        info = {k: float(v) for k, v in self._state.metrics.items()}
        info["achieved_goal"] = np.asarray(self._state.info["achieved_goal"])
        info["desired_goal"] = np.asarray(self._state.info["desired_goal"])
        return info
