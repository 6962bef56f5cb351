"""Episode handling for training: time limit, truncation kept apart from termination, auto-reset.

`EpisodeAutoReset` resets every finished world to a *fresh randomized* state (a new door and
placement drawn with the world's own key), not to one cached first state: each world keeps
seeing new doors. Under vmap every world must compute the same program, so a reset is computed
for every world whether it finished or not, and selected with `where`. What that costs, and
when it is computed, is `EnvConfig.reset_refresh`:

- "iteration" (new configs): each world keeps the start it will continue from when its episode
  ends in `info["next_start"]` (physics state, observation, the env's info of a fresh reset),
  and `EpisodeAutoReset.refresh` recomputes it with a new key; the learner calls it once per
  training iteration, before the rollout (`VecEnv.refresh`, `make_batched(...).refresh`). A step
  then costs one extra `mjx.forward` (after the selection, since MuJoCo Warp's derived buffers
  cannot be blended), and a fresh reset (a door drawn, an `mjx.forward`, and for DoorOpen with
  the start curriculum an expert start placed by IK) is paid once per world and iteration
  instead of once per world and step: on DoorOpen with `expert_start_probability` > 0 the
  per-step reset took a third of the training throughput. The price: a world that finishes
  twice within one unroll starts both episodes from the same precomputed state, and edits of
  `info["randomization"]` or `info["start_curriculum"]` reach the starts at the next refresh.
  Whoever steps without calling `refresh` (a tool's own loop) restarts each world from the
  start `reset` cached, over and over.
- "step" (saved runs from before the option, which load with it): the fresh reset is computed
  inside every step for every world (two extra `mjx.forward` per step), so every episode starts
  from its own draw. `refresh` is then the identity.

Both draw the same doors from the same keys: a refresh uses the key the "step" path's next
reset of that world would use (and advances the world's `info["reset_rng"]` as a reset does).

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

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import State, Wrapper

from door_rl.envs.config import RESET_REFRESHES


# The wrapper's info entries a step sets after the selection (not taken from the start).
_SET_AFTER = ("steps", "truncation", "episode_return", "final_obs", "goal_record", "next_start")


class EpisodeAutoReset(Wrapper):
    """Time limit and fresh auto-reset for one world (vmap it, or use `make_batched`).

    `reset_refresh`: "iteration" or "step" (see the module docstring); None takes the env's
    `config.reset_refresh` ("step" for an env without one).
    """

    def __init__(self, env, episode_length: int | None = None, goal_record=None, reset_refresh: str | None = None):
        super().__init__(env)
        self.episode_length = int(episode_length if episode_length is not None else env.config.episode_length)
        if self.episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {self.episode_length}")
        if reset_refresh is None:
            reset_refresh = getattr(getattr(env, "config", None), "reset_refresh", "step")
        if reset_refresh not in RESET_REFRESHES:
            raise ValueError(f"reset_refresh must be one of {RESET_REFRESHES}, got {reset_refresh!r}")
        self.reset_refresh = reset_refresh
        self.start_curriculum = getattr(env, "start_curriculum", None)
        # goal_record(state, next_state) -> dict: what goal relabelling needs about a step, taken
        # before any reset (kept in info["goal_record"]); only for learners that ask for it.
        self.goal_record = goal_record
        self._kept = ("reset_rng", "randomization", "steps", "episode_return", "truncation", "final_obs") + (
            ("start_curriculum",) if self.start_curriculum is not None else ()) + (
            ("goal_record",) if goal_record is not None else ()) + (
            ("next_start",) if self.cached else ())

    @property
    def cached(self) -> bool:
        """Whether finished worlds continue from the start kept in `info["next_start"]`."""
        return self.reset_refresh == "iteration"

    def reset(self, rng: jax.Array) -> State:
        state = self._fresh(rng, self.env.randomization, self.start_curriculum)
        return self.refresh(state) if self.cached else state

    def refresh(self, state: State) -> State:
        """The state with a newly drawn start for the world to continue from when its episode ends
        (`info["next_start"]`, from the next key of `info["reset_rng"]`, which advances); the
        identity with reset_refresh="step". Everything else of the state, the running episode
        included, is left as it is."""
        if not self.cached:
            return state
        fresh = self._fresh(state.info["reset_rng"], state.info["randomization"], state.info.get("start_curriculum"))
        own = set(self._kept) | {"start_curriculum", "goal_record", "next_start"}
        # The physics state proper only (what `physics_checkpoint` keeps; `select_physics` reads
        # no more of it, and the rest is derived): a checkpoint holds it as it is, and no second
        # copy of MuJoCo Warp's batch-wide buffers is carried.
        next_start = {"physics": self.env.physics_checkpoint(fresh.pipeline_state), "obs": fresh.obs,
                      "info": {k: v for k, v in fresh.info.items() if k not in own}}
        return state.replace(info={**state.info, "reset_rng": fresh.info["reset_rng"], "next_start": next_start})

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

    def _start(self, keep: dict, reached):
        """(physics, obs, info entries) of the start a world that finishes this step continues
        from: a fresh reset computed now ("step"), or the one kept in `info["next_start"]`."""
        if not self.cached:
            fresh = self._fresh(keep["reset_rng"], keep["randomization"], keep.get("start_curriculum"))
            return fresh.pipeline_state, fresh.obs, {k: v for k, v in fresh.info.items() if k not in _SET_AFTER}
        cached = keep["next_start"]
        # `select_physics` takes the physics state proper from its first argument, so the kept
        # arrays in the reached state's structure are enough.
        return reached.replace(**cached["physics"]), cached["obs"], {**cached["info"], "reset_rng": keep["reset_rng"]}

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
        start_physics, start_obs, carried = self._start(keep, nxt.pipeline_state)
        info = dict(nxt.info)
        info.update(reset_rng=keep["reset_rng"], randomization=keep["randomization"], steps=steps,
                    truncation=truncated.astype(jnp.float32), episode_return=ep_return, final_obs=nxt.obs)
        if curriculum is not None:
            info["start_curriculum"] = curriculum
        metrics = dict(nxt.metrics)
        metrics.update(episode_return=ep_return, episode_length=steps.astype(jnp.float32), episode_done=done,
                       episode_success=(success > 0.5).astype(jnp.float32) * done)
        stepped = nxt.replace(done=done, info=info, metrics=metrics)

        # Finished worlds continue from the start; the finished step's reward, done, truncation
        # and metrics stay what they were (the learner needs them).
        def pick(new, old):
            return jnp.where(done > 0.5, new, old)

        carried.update(randomization=keep["randomization"])
        if curriculum is not None:
            carried["start_curriculum"] = curriculum
        new_info = jax.tree_util.tree_map(pick, carried, {k: v for k, v in info.items() if k not in _SET_AFTER})
        new_info.update(truncation=info["truncation"], steps=jnp.where(done > 0.5, 0, steps),
                        episode_return=jnp.where(done > 0.5, 0.0, ep_return))
        # The observation the step reached, before any reset: a learner bootstraps a truncated
        # episode from it, and a relabeller needs the true next observation.
        new_info["final_obs"] = nxt.obs
        if self.goal_record is not None:
            new_info["goal_record"] = self.goal_record(inner, nxt)
        if self.cached:
            new_info["next_start"] = keep["next_start"]  # a world finishing again this unroll starts there too
        data = self.env.select_physics(done > 0.5, start_physics, nxt.pipeline_state, new_info)
        return stepped.replace(pipeline_state=data, obs=pick(start_obs, nxt.obs), info=new_info)


class Batched(NamedTuple):
    """`make_batched`'s result: unpacks as (reset, step, wrapper), as it always did.

    reset(key) -> State of `num_envs` worlds; step(State, actions [num_envs, act]) -> State;
    wrapper: the per-world `EpisodeAutoReset`; `refresh` (State -> State) is its `refresh`, vmapped.
    """

    reset: Callable
    step: Callable
    wrapper: EpisodeAutoReset

    @property
    def refresh(self) -> Callable:
        return jax.vmap(self.wrapper.refresh)


def make_batched(env, num_envs: int, episode_length: int | None = None, goal_record=None,
                 reset_refresh: str | None = None) -> Batched:
    """(reset(key) -> State of `num_envs` worlds, step(State, actions [num_envs, act]) -> State,
    wrapper), vmapped; `.refresh` recomputes the worlds' next starts (call it once per training
    iteration where the env's `reset_refresh` is "iteration"; see the module docstring).

    `goal_record`, `reset_refresh`: see `EpisodeAutoReset` (goal relabelling's per-step record; None
    takes the env config's)."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    wrapped = EpisodeAutoReset(env, episode_length, goal_record, reset_refresh)

    def reset(key):
        return jax.vmap(wrapped.reset)(jax.random.split(key, num_envs))

    return Batched(reset, jax.vmap(wrapped.step), wrapped)
