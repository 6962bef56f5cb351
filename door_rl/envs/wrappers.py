"""Episode handling for training: time limit, truncation kept apart from termination, auto-reset.

`EpisodeAutoReset` resets every finished world to a *fresh randomized* state (a new door and
placement drawn with the world's own key), not to one cached first state: each world keeps
seeing new doors. The reset is computed every step for every world and selected with `where`
(the usual price of auto-reset under vmap: here two extra `mjx.forward` per step, one in the
fresh reset and one after the selection, since MuJoCo Warp's derived buffers cannot be blended).

`info["final_obs"]` is the observation a step reached before any reset (the true next state of
a finished episode). `info["truncation"]` is 1 when the episode hit the time limit without terminating, so a learner
can bootstrap there; `state.done` is 1 for either. The ranges of the randomization live in
`info["randomization"]` and can be edited between jitted calls (a curriculum) without
recompiling; so does the start curriculum of an env that has one (`env.start_curriculum`, DoorOpen
with `expert_start_probability` > 0), in `info["start_curriculum"]`: the wrapper's resets (the
training starts) pass it to `env.reset_with`, while `env.reset` (evaluation) never uses it.

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State, Wrapper

class EpisodeAutoReset(Wrapper):
    """Time limit and fresh auto-reset for one world (vmap it, or use `make_batched`)."""

    def __init__(self, env, episode_length: int | None = None, goal_record=None):
        super().__init__(env)
        self.episode_length = int(episode_length if episode_length is not None else env.config.episode_length)
        if self.episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {self.episode_length}")
        self.start_curriculum = getattr(env, "start_curriculum", None)
        # goal_record(state, next_state) -> dict: what goal relabelling needs about a step, taken
        # before any reset (kept in info["goal_record"]); only for learners that ask for it.
        self.goal_record = goal_record
        self._kept = ("reset_rng", "randomization", "steps", "episode_return", "truncation", "final_obs") + (
            ("start_curriculum",) if self.start_curriculum is not None else ()) + (
            ("goal_record",) if goal_record is not None else ())

    def reset(self, rng: jax.Array) -> State:
        return self._fresh(rng, self.env.randomization, self.start_curriculum)

    def _fresh(self, rng, randomization, curriculum=None) -> State:
        rng, k = jax.random.split(rng)
        if curriculum is None:
            state = self.env.reset_with(k, randomization)
        else:
            state = self.env.reset_with(k, randomization, curriculum)
        info = dict(state.info)
        info.update(
            reset_rng=rng,
            randomization=randomization,
            steps=jnp.zeros((), jnp.int32),
            truncation=jnp.zeros(()),
            episode_return=jnp.zeros(()),
            final_obs=state.obs,
        )
        if curriculum is not None:
            info["start_curriculum"] = curriculum
        if self.goal_record is not None:  # a placeholder of the record's structure (no step yet)
            info["goal_record"] = self.goal_record(state, state)
        metrics = dict(state.metrics)
        metrics.update(episode_return=jnp.zeros(()), episode_length=jnp.zeros(()), episode_done=jnp.zeros(()),
                       episode_success=jnp.zeros(()))
        return state.replace(info=info, metrics=metrics)

    def step(self, state: State, action: jax.Array) -> State:
        keep = {k: state.info[k] for k in self._kept}
        inner = state.replace(info={k: v for k, v in state.info.items() if k not in keep},
                              metrics={k: v for k, v in state.metrics.items() if not k.startswith("episode_")})
        nxt = self.env.step(inner, action)
        steps = keep["steps"] + 1
        terminated = nxt.done
        truncated = (steps >= self.episode_length) & (terminated < 0.5)
        done = jnp.maximum(terminated, truncated.astype(jnp.float32))
        ep_return = keep["episode_return"] + nxt.reward
        success = nxt.metrics.get("reward/success", nxt.metrics.get("reward/task", jnp.zeros(())))

        curriculum = keep.get("start_curriculum")
        fresh = self._fresh(keep["reset_rng"], keep["randomization"], curriculum)
        info = dict(nxt.info)
        info.update(reset_rng=keep["reset_rng"], randomization=keep["randomization"], steps=steps,
                    truncation=truncated.astype(jnp.float32), episode_return=ep_return, final_obs=nxt.obs)
        if curriculum is not None:
            info["start_curriculum"] = curriculum
        metrics = dict(nxt.metrics)
        metrics.update(episode_return=ep_return, episode_length=steps.astype(jnp.float32), episode_done=done,
                       episode_success=(success > 0.5).astype(jnp.float32) * done)
        stepped = nxt.replace(done=done, info=info, metrics=metrics)

        # Finished worlds continue from the fresh state; the finished step's reward, done,
        # truncation and metrics stay what they were (the learner needs them).
        def pick(new, old):
            return jnp.where(done > 0.5, new, old)

        carried = {k: v for k, v in fresh.info.items() if k != "goal_record"}  # set below, from this step
        carried.update(randomization=keep["randomization"])
        if curriculum is not None:
            carried["start_curriculum"] = curriculum
        new_info = jax.tree_util.tree_map(pick, carried, {**info})
        new_info.update(truncation=info["truncation"], steps=jnp.where(done > 0.5, 0, steps),
                        episode_return=jnp.where(done > 0.5, 0.0, ep_return))
        # The observation the step reached, before any reset: a learner bootstraps a truncated
        # episode from it, and a relabeller needs the true next observation.
        new_info["final_obs"] = nxt.obs
        if self.goal_record is not None:
            new_info["goal_record"] = self.goal_record(inner, nxt)
        data = self.env.select_physics(done > 0.5, fresh.pipeline_state, nxt.pipeline_state, new_info)
        return stepped.replace(pipeline_state=data, obs=pick(fresh.obs, nxt.obs), info=new_info)


def make_batched(env, num_envs: int, episode_length: int | None = None, goal_record=None):
    """(reset(key) -> State of `num_envs` worlds, step(State, actions [num_envs, act]) -> State), vmapped.

    `goal_record`: see `EpisodeAutoReset` (goal relabelling's per-step record)."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    wrapped = EpisodeAutoReset(env, episode_length, goal_record)

    def reset(key):
        return jax.vmap(wrapped.reset)(jax.random.split(key, num_envs))

    return reset, jax.vmap(wrapped.step), wrapped
