"""Evaluating a deterministic policy on fresh randomized episodes.

Each evaluation world plays exactly one episode (no auto-reset): from a fresh reset until it
terminates or reaches the episode length. Reported per episode: success, the gripper-to-target
distance when the episode ended [m], and two jitter measures over its steps: the mean squared
change of the action between consecutive steps, and the mean squared joint acceleration
[rad²/s⁴], estimated from joint velocities one control step apart (the paper claims improved PPO
moves more smoothly). For the door tasks also: the time to success [s] (NaN without one), the
peak door angular speed [rad/s] and grasp-point speed [m/s] over the episode (its start
included), the number of steps with robot-panel contact (the env's collision test) and, apart,
of those with the base's chassis on the panel, the share of action entries at saturation
(|a| >= 0.99), and for DoorOpen whether the fingers, once closed on the handle, stayed closed
until the latch released (handle past the unlatch angle or door off the latch; False if the latch
never released or the handle was never grasped before), whether the door reached its target angle
at some step, and which of the strict rule's violations (contact, door overspeed, grasp-point
overspeed) the episode saw: the summaries break the failures down by them; with a mobile base,
the number of steps whose base velocity command changed faster than `EnvConfig.base_accel_limit`
(the steps a runner's envelope would clamp; the first step's change is from standstill).

Inside `reporting(report)` an evaluator tells `report` how far it has got after each chunk of
steps; `EvalProgress` turns that into `door-rl eval`'s progress lines.

Layer: training (may import door_rl.algos, door_rl.envs, door_rl.expert, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import math
import time
from typing import Callable, Iterator

import jax
import jax.numpy as jnp
import numpy as np

# The chunks an evaluation's steps run in while its progress is reported: a tick per chunk, not
# a host round trip per step.
PROGRESS_CHUNKS = 20


@dataclasses.dataclass(frozen=True)
class EvalTick:
    """Where one evaluation call stands: `step` of `horizon` steps run, `ended` of `episodes`
    episodes over; `finished` on the call's last tick."""

    step: int
    horizon: int
    ended: int
    episodes: int
    finished: bool


# Who hears an evaluation's ticks (`reporting`); nobody by default, and the steps then run as one
# compiled loop, with no host round trip inside.
_REPORT: contextvars.ContextVar[Callable[[EvalTick], None] | None] = contextvars.ContextVar("eval_report",
                                                                                            default=None)


@contextlib.contextmanager
def reporting(report: Callable[[EvalTick], None]) -> Iterator[None]:
    """Every evaluator called inside the block tells `report` its progress (an `EvalTick` after
    each chunk of steps): how `door-rl eval` shows a long evaluation moving without threading a
    callback through `evaluate_run`."""
    token = _REPORT.set(report)
    try:
        yield
    finally:
        _REPORT.reset(token)


def make_evaluator(env, policy: Callable, num_episodes: int, episode_length: int | None = None) -> Callable:
    """`evaluate(params, obs_stats, key) -> per-episode arrays` for `num_episodes` worlds, built
    from jitted pieces (the reset, the steps, the summaries).

    policy(params, obs_stats, obs [B, obs]) -> actions [B, act] (deterministic). Inside
    `reporting(report)` the steps run in `PROGRESS_CHUNKS` chunks, each followed by a tick to
    `report`; the results are the same as in one call.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
    horizon = int(episode_length if episode_length is not None else env.config.episode_length)
    dt = float(env.dt)
    reset = jax.vmap(env.reset)
    step = jax.vmap(env.step)
    signals = jax.vmap(env.eval_signals)

    def success_of(state):
        m = state.metrics
        flag = m["reward/success"] if "reward/success" in m else m["reward/task"]
        return flag > 0.5

    def start(key):
        state = reset(jax.random.split(key, num_episodes))
        sig0 = signals(state)
        zeros = jnp.zeros(num_episodes)
        carry0 = {
            "state": state,
            "alive": jnp.ones(num_episodes, bool),
            "success": jnp.zeros(num_episodes, bool),
            "length": zeros,
            "final_distance": sig0["distance_m"],
            "prev_action": jnp.zeros((num_episodes, env.action_size)),
            "prev_joint_vel": sig0["joint_vel"],
            "action_change_sq": zeros,
            "joint_accel_sq": zeros,
            "time_to_success": jnp.full(num_episodes, jnp.nan),
            "saturated": zeros,
        }
        door = "door_speed" in sig0  # the door tasks' extra signals (PointReach has none)
        latch = "latch_released" in sig0  # DoorOpen's
        base = "reward/base_overaccel" in state.metrics  # DoorOpen's (a mobile base)
        if door:
            carry0.update(peak_door_speed=sig0["door_speed"], peak_grasp_speed=sig0["grasp_speed"],
                          contact_steps=sig0["contact"].astype(jnp.float32),
                          base_contact_steps=sig0["base_contact"].astype(jnp.float32))
        if latch:
            carry0.update(released=sig0["latch_released"], grasped=sig0["fingers_closed"] & ~sig0["latch_released"],
                          grasp_broken=jnp.zeros(num_episodes, bool), at_target=sig0["door_at_target"],
                          violations=sig0["violations"])
        if base:
            carry0["base_overaccel_steps"] = zeros
        return carry0

    def step_all(params, obs_stats, c, t):
        """One step of every world, its records masked by `alive`."""
        # Which task's records the carry holds (`start` adds them): the door's, the latch's, the base's.
        door, latch, base = "peak_door_speed" in c, "released" in c, "base_overaccel_steps" in c
        action = jnp.clip(policy(params, obs_stats, c["state"].obs), -1.0, 1.0)
        nxt = step(c["state"], action)
        sig = signals(nxt)
        alive = c["alive"]
        a = alive.astype(jnp.float32)
        change = jnp.sum((action - c["prev_action"]) ** 2, axis=-1) * (t > 0)
        accel = jnp.sum(((sig["joint_vel"] - c["prev_joint_vel"]) / dt) ** 2, axis=-1)
        first_success = alive & success_of(nxt) & ~c["success"]
        out = {
            "time_to_success": jnp.where(first_success, (c["length"] + 1.0) * dt, c["time_to_success"]),
            "saturated": c["saturated"] + a * jnp.mean((jnp.abs(action) >= 0.99).astype(jnp.float32), axis=-1),
        }
        if door:
            out.update(peak_door_speed=jnp.where(alive, jnp.maximum(c["peak_door_speed"], sig["door_speed"]),
                                                 c["peak_door_speed"]),
                       peak_grasp_speed=jnp.where(alive, jnp.maximum(c["peak_grasp_speed"], sig["grasp_speed"]),
                                                  c["peak_grasp_speed"]),
                       contact_steps=c["contact_steps"] + a * sig["contact"],
                       base_contact_steps=c["base_contact_steps"] + a * sig["base_contact"])
        if latch:
            before = alive & ~c["released"]  # a step that starts with the latch engaged
            let_go = before & c["grasped"] & ~sig["fingers_closed"] & ~sig["latch_released"]
            out.update(released=c["released"] | (alive & sig["latch_released"]),
                       grasped=c["grasped"] | (before & sig["fingers_closed"]),
                       grasp_broken=c["grasp_broken"] | let_go,
                       at_target=c["at_target"] | (alive & sig["door_at_target"]),
                       violations={k: v | (alive & sig["violations"][k]) for k, v in c["violations"].items()})
        if base:
            # The env's own term of this step (on the action sent, from standstill at the first).
            over = nxt.metrics["reward/base_overaccel"] > 0.0
            out["base_overaccel_steps"] = c["base_overaccel_steps"] + a * over
        return {
            **out,
            "state": nxt,
            "alive": alive & (nxt.done < 0.5),
            "success": c["success"] | (alive & success_of(nxt)),
            "length": c["length"] + a,
            "final_distance": jnp.where(alive, sig["distance_m"], c["final_distance"]),
            "prev_action": action,
            "prev_joint_vel": sig["joint_vel"],
            "action_change_sq": c["action_change_sq"] + a * change,
            "joint_accel_sq": c["joint_accel_sq"] + a * accel,
        }

    def advance(params, obs_stats, t, c, t_stop):
        """Steps from step `t` to `t_stop` (or until every episode has ended); returns (t, carry)."""
        # Stop once every episode has ended: every record above is masked by `alive`, so the steps
        # a fixed-length scan would add after that change nothing (DoorReach's kept policy ends
        # its episodes in 18 of 200 steps on average).
        return jax.lax.while_loop(lambda tc: (tc[0] < t_stop) & jnp.any(tc[1]["alive"]),
                                  lambda tc: (tc[0] + 1, step_all(params, obs_stats, tc[1], tc[0])), (t, c))

    def finish(c):
        door, latch, base = "peak_door_speed" in c, "released" in c, "base_overaccel_steps" in c
        n = jnp.maximum(c["length"], 1.0)
        extra = {"time_to_success_s": c["time_to_success"],
                 "saturated_action_share": c["saturated"] / n}
        if door:
            extra.update(peak_door_vel_rad_s=c["peak_door_speed"], peak_grasp_speed_m_s=c["peak_grasp_speed"],
                         contact_steps=c["contact_steps"], base_contact_steps=c["base_contact_steps"])
        if latch:
            extra["grasp_held_until_unlatch"] = c["released"] & c["grasped"] & ~c["grasp_broken"]
            # Its parts, for why a hold fails: the latch released at all, the fingers closed on the
            # lever at some step before that, and let go of it (at least once) before that.
            extra.update(latch_released=c["released"], grasped_before_unlatch=c["grasped"],
                         grasp_let_go_before_unlatch=c["grasp_broken"])
            extra["door_reached_target"] = c["at_target"]
            extra.update({f"violation_{k}": v for k, v in c["violations"].items()})
        if base:
            extra["base_overaccel_steps"] = c["base_overaccel_steps"]
        return {
            "success": c["success"],
            "final_distance_m": c["final_distance"],
            "episode_length": c["length"],
            "action_change_sq": c["action_change_sq"] / jnp.maximum(c["length"] - 1.0, 1.0),
            "joint_accel_sq": c["joint_accel_sq"] / n,
            **extra,
        }

    start, advance, finish = jax.jit(start), jax.jit(advance), jax.jit(finish)

    def evaluate(params, obs_stats, key):
        carry = start(key)
        report = _REPORT.get()
        if report is None:
            _, carry = advance(params, obs_stats, jnp.int32(0), carry, jnp.int32(horizon))
            return finish(carry)
        chunk = max(1, math.ceil(horizon / PROGRESS_CHUNKS))
        t, done = jnp.int32(0), 0
        report(EvalTick(0, horizon, 0, num_episodes, False))
        while True:
            t, carry = advance(params, obs_stats, t, carry, jnp.int32(min(done + chunk, horizon)))
            done, alive = int(t), int(jnp.sum(carry["alive"]))
            over = done >= horizon or alive == 0
            report(EvalTick(done, horizon, num_episodes if over else num_episodes - alive, num_episodes, over))
            if over:
                return finish(carry)

    return evaluate


def _duration(s: float) -> str:
    """`s` seconds as the sweep's progress line writes them ("1m05s", "2h03m", "--" when unknown)."""
    if not math.isfinite(s):
        return "--"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _bar(fraction: float, width: int = 24) -> str:
    filled = int(round(min(max(fraction, 0.0), 1.0) * width))
    return "#" * filled + "." * (width - filled)


def eval_progress_line(seed: int, seeds: int, tick: EvalTick, elapsed_s: float, left_s: float) -> str:
    """One progress line of `door-rl eval`: seed `seed` (0-based) of `seeds`, at `tick`."""
    done = (seed + (1.0 if tick.finished else tick.step / max(tick.horizon, 1))) / max(seeds, 1)
    return (f"eval [{_bar(done)}] seed {seed + 1}/{seeds}: step {tick.step:>{len(str(tick.horizon))}d}/{tick.horizon}, "
            f"{tick.ended}/{tick.episodes} episodes over | {_duration(elapsed_s)} so far, at most {_duration(left_s)} left")


class EvalProgress:
    """`door-rl eval`'s progress, told by the evaluator's ticks (`reporting`): a line when an
    evaluation starts compiling, then one every `every_s` seconds and one as each seed's
    evaluation ends. The time left is a bound: the steps left at the rate measured after the first
    chunk (which includes the compilation), and an evaluation stops early once all its episodes
    are over (most end at their success)."""

    def __init__(self, seeds: int, log: Callable[[str], None] = print, every_s: float = 5.0,
                 clock: Callable[[], float] = time.perf_counter):
        self.seeds, self.log, self.every_s, self.clock = seeds, log, every_s, clock
        self.t_start = clock()
        self.seed = 0  # evaluations (seeds) over
        self.step = 0  # the step the running evaluation is at
        self.steps_run = 0  # steps run in all evaluations so far
        self.rate_from: tuple[float, int] | None = None  # (time, steps run) once the first chunk ran
        self.t_line = -math.inf

    def __call__(self, tick: EvalTick) -> None:
        now = self.clock()
        self.steps_run += tick.step - self.step
        self.step = tick.step
        if tick.step == 0 and self.seed == 0:
            self.log(f"eval: {tick.episodes} episodes x {self.seeds} seed(s), at most {tick.horizon} steps each; "
                     f"compiling")
        elif tick.finished or now - self.t_line >= self.every_s:
            self.log(eval_progress_line(self.seed, self.seeds, tick, now - self.t_start, self.left_s(tick, now)))
            self.t_line = now
        if self.rate_from is None and tick.step > 0:
            self.rate_from = (now, self.steps_run)
        if tick.finished:
            self.seed, self.step = self.seed + 1, 0

    def left_s(self, tick: EvalTick, now: float) -> float:
        """The most seconds left after `tick` (nan before a rate is known)."""
        left = (0 if tick.finished else tick.horizon - tick.step) + tick.horizon * (self.seeds - self.seed - 1)
        if left == 0:
            return 0.0
        if self.rate_from is None or now <= self.rate_from[0] or self.steps_run <= self.rate_from[1]:
            return math.nan
        return left * (now - self.rate_from[0]) / (self.steps_run - self.rate_from[1])


def summarize(per_episode: dict) -> dict:
    """Means (and the distance's std) over episodes, as plain floats, under `eval/` names."""
    e = {k: np.asarray(v, np.float64) for k, v in per_episode.items()}
    return {
        "eval/episodes": int(e["success"].size),
        "eval/success_rate": float(e["success"].mean()),
        "eval/final_distance_mean_m": float(e["final_distance_m"].mean()),
        "eval/final_distance_std_m": float(e["final_distance_m"].std()),
        "eval/episode_length_mean": float(e["episode_length"].mean()),
        "eval/action_change_sq_mean": float(e["action_change_sq"].mean()),
        "eval/joint_accel_sq_mean": float(e["joint_accel_sq"].mean()),
        **_added_summaries(e),
    }


def _added_summaries(e: dict) -> dict:
    """The summaries of the per-episode metrics added since the first evaluations (those `e` holds)."""
    out = {}
    if "time_to_success_s" in e:
        t = e["time_to_success_s"][np.isfinite(e["time_to_success_s"])]
        # Over the successful episodes only; -1 when none succeeded (a summary stays finite, so
        # evaluations compare and average as numbers).
        out["eval/time_to_success_mean_s"] = float(t.mean()) if t.size else -1.0
    if "saturated_action_share" in e:
        out["eval/saturated_action_share_mean"] = float(e["saturated_action_share"].mean())
    if "peak_door_vel_rad_s" in e:
        out.update({
            "eval/peak_door_vel_mean_rad_s": float(e["peak_door_vel_rad_s"].mean()),
            "eval/peak_door_vel_max_rad_s": float(e["peak_door_vel_rad_s"].max()),
            "eval/peak_grasp_speed_mean_m_s": float(e["peak_grasp_speed_m_s"].mean()),
            "eval/peak_grasp_speed_max_m_s": float(e["peak_grasp_speed_m_s"].max()),
            "eval/contact_steps_mean": float(e["contact_steps"].mean()),
            "eval/contact_episode_rate": float((e["contact_steps"] > 0).mean()),
        })
    if "base_contact_steps" in e:  # the base's chassis on the panel, counted or not by the collision test
        out["eval/base_contact_episode_rate"] = float((e["base_contact_steps"] > 0).mean())
    if "base_overaccel_steps" in e:
        out["eval/base_overaccel_steps_mean"] = float(e["base_overaccel_steps"].mean())
    if "grasp_held_until_unlatch" in e:
        out["eval/grasp_held_until_unlatch_rate"] = float(e["grasp_held_until_unlatch"].mean())
    if "latch_released" in e:
        # The episodes whose latch released, split three ways (the shares add up to the first):
        # held until then (the rate above), never closed on the lever before it released (pressed
        # open-fingered, or the grasp test never passed), or closed on it and let go before it did.
        released, grasped = e["latch_released"] > 0.5, e["grasped_before_unlatch"] > 0.5
        let_go = e["grasp_let_go_before_unlatch"] > 0.5
        out["eval/latch_released_rate"] = float(released.mean())
        out["eval/unlatched_without_grasp_rate"] = float((released & ~grasped).mean())
        out["eval/unlatched_after_letting_go_rate"] = float((released & grasped & let_go).mean())
    if "door_reached_target" in e:
        # The failures by cause, as shares of all episodes: the door never reached its target, or
        # it did in an episode that broke the strict rule (each violation counted apart; one
        # episode can break several).
        failed = e["success"] < 0.5
        reached = e["door_reached_target"] > 0.5
        out["eval/failure_door_not_at_target_rate"] = float((failed & ~reached).mean())
        out["eval/failure_at_target_with_violation_rate"] = float((failed & reached).mean())
        for k in ("contact", "door_speed", "grasp_speed"):
            if f"violation_{k}" in e:
                out[f"eval/failure_with_{k}_violation_rate"] = float((failed & (e[f"violation_{k}"] > 0.5)).mean())
    return out


def random_policy_success_rate(env, num_worlds: int, num_steps: int, key) -> float:
    """Share of the episodes finished in `num_steps` steps of `num_worlds` auto-resetting worlds
    that succeed under uniform random actions in [-1, 1]: the baseline a learned policy beats.
    Every episode starts from its own fresh reset (the auto-reset's "step" refresh, whatever the
    env config says: this loop has no training iterations to refresh in)."""
    from door_rl.envs.wrappers import make_batched

    reset, step, _ = make_batched(env, num_worlds, reset_refresh="step")

    def rollout(key):
        def body(s, k):
            s = step(s, jax.random.uniform(k, (num_worlds, env.action_size), minval=-1, maxval=1))
            return s, (s.metrics["episode_done"].sum(), s.metrics["episode_success"].sum())

        _, (done, succ) = jax.lax.scan(body, reset(key), jax.random.split(key, num_steps))
        return succ.sum() / done.sum()

    return float(jax.jit(rollout)(key))
