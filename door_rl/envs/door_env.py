"""The MJX door environments (Brax `Env` / `State` API), shared by DoorReach and DoorOpen.

One world's episode: a door drawn from `Randomization` is built by overwriting a few MuJoCo
model fields (kept in `state.info["door"]`, so every world has its own door and the model is
rebuilt per world inside `step`), placed in front of the robot through the door's mocap pose,
and stepped `n_substeps` physics steps per action with the latch torque recomputed every physics
step. `reset` and `step` are pure functions of their inputs; vmap them over worlds.

`reset` is the normal start (what evaluation uses). `reset_with(rng, randomization, curriculum)`
is the training start: with a `StartCurriculum` (DoorOpen with `expert_start_probability` > 0)
some episodes begin part-way along the scripted expert's plan (`door_rl.envs.curriculum`).

The raw environment ends an episode only on termination (success or a non-finite physics
state); episode length, truncation and auto-reset are `wrappers.EpisodeAutoReset`'s job, and
Brax's own wrappers (`brax.envs.wrappers.training`) can be used instead.

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from door_rl.robot import door
from door_rl.robot.assets import build_model  # noqa: F401 (door_env.build_model: the scene, base welded unless mobile)
from door_rl.envs import curriculum as start_states
from door_rl.envs import observation, rewards, symmetry
from door_rl.envs.config import EnvConfig, Randomization, RewardScales, StartCurriculum, check_randomization
from door_rl.robot.kinematics import ARM_DH, normalize_joint_angles
from door_rl.envs import warp_kernels, warp_substeps
from door_rl.robot.scene_model import BASE_JOINTS, Q_HOME, SceneIds, door_root_pose, planar_from_world, planar_to_world

# The fields of mjx.Data that make up the physics state (everything else is derived by forward).
PHYSICS_STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart", "qfrc_applied",
                        "xfrc_applied", "time")


class DoorEnv(Env):
    """Common machinery of the door tasks; subclasses define the observation, reward and success."""

    mobile_base: bool = False
    layout_fields: tuple = observation.REACH_FIELDS
    # Env-state keys renamed since older checkpoints were written ({old: new}, dotted paths under
    # state.info); the training loop applies them when it restores a run.
    renamed_info_keys = {"door_params.mirror": "door_params.right_hinged"}
    # Top-level state.info keys added since older checkpoints were written: a restore that finds
    # none of a key's entries fills them with zeros (`training.loop.Trainer.restore`).
    added_info_keys: tuple = ()

    def __init__(
        self,
        config: EnvConfig = EnvConfig(),
        randomization: Randomization | None = None,
        reward_scales: RewardScales | None = None,
    ):
        self.config = config
        self.randomization = randomization if randomization is not None else Randomization()
        check_randomization(self.randomization)
        self.reward_scales = reward_scales if reward_scales is not None else RewardScales()
        if config.expert_start_probability > 0 and not self.mobile_base:
            raise ValueError(f"EnvConfig.expert_start_probability applies to DoorOpen only (the expert's plan opens the "
                             f"door), got {config.expert_start_probability:g} for {type(self).__name__}")
        self.mj_model = build_model(self.mobile_base)
        self.door_layout = door.DoorLayout.from_model(self.mj_model)
        self.obs_layout = observation.ObservationLayout(self.layout_fields)
        self.latch = door.LatchParams()
        m = self.mj_model
        if config.impl == "warp":
            model = mjx.put_model(m, impl="warp", graph_mode=warp_kernels.graph_mode(config.warp_graph_mode))
            # MuJoCo Warp prints a line from inside its kernels, per world and step, whenever a
            # solver or line search stops at its iteration limit. In a 4096-world training run
            # that was gigabytes of log per hour; the physics is the same without the print.
            self.mjx_model = model.replace(opt=model.opt.replace(_impl=model.opt._impl.replace(warn_overflow=0)))
        else:
            self.mjx_model = mjx.put_model(m, impl="jax")
        self._ids(m)
        self._fused_step = None
        fused = config.warp_fused_substeps
        if fused == "auto":  # measured: the one call wins on a CPU and loses on a GPU (EnvConfig)
            fused = jax.default_backend() == "cpu"
        if config.impl == "warp" and fused:
            if warp_substeps.available():
                self._fused_step = warp_substeps.make_step(config.n_substeps, int(self.door_qpos), int(self.door_dof),
                                                           int(self.handle_qpos), self.latch)
            else:
                warnings.warn("this mujoco-mjx's Warp step cannot take the substeps in one call; stepping them one "
                              "call each (EnvConfig.warp_fused_substeps)", stacklevel=2)
        # A template physics state, made once outside any trace: MuJoCo Warp's data constructor
        # caches device buffers, which must not be created under jit / vmap.
        if config.impl == "warp":
            self._data0 = mjx.make_data(m, impl="warp", naconmax=config.naconmax, njmax=config.njmax)
            # Compile MuJoCo Warp's kernel modules on a thread pool now rather than one by one
            # inside the first jitted step (door_rl/envs/warp_kernels.py: ~40 modules, minutes on
            # a fresh GPU machine); once per process and model (kernels another buffer size
            # specialises differently are built at first launch, as without the prebuild).
            warp_kernels.prebuild(m, self.mjx_model.opt._impl, naconmax=config.naconmax, njmax=config.njmax,
                                  key=(type(self).__name__, self.mobile_base))
        else:
            self._data0 = mjx.make_data(self.mjx_model)

    # ----------------------------------------------------------------- construction helpers
    def _ids(self, m: mujoco.MjModel) -> None:
        """Addresses looked up once by name, as numpy ints (never inside jit): `SceneIds`, as the CPU scene's."""
        ids = self.ids = SceneIds.from_model(m)
        # The env's own names for them (other code reads these attributes).
        self.arm_qpos, self.arm_dof, self.arm_act = ids.arm_qpos, ids.arm_dof, ids.arm_act
        self.gripper_act, self.finger_qpos = ids.gripper_act, ids.finger_qpos
        self.door_hinge_jnt, self.door_qpos, self.door_dof = ids.door_jnt, ids.door_qpos, ids.door_dof
        self.handle_qpos, self.handle_dof = ids.handle_qpos, ids.handle_dof
        self.grasp_site, self.frame0_site = ids.grasp_site, ids.frame0_site
        self.handle_grasp_site, self.handle_pivot_site = ids.handle_grasp_site, ids.handle_pivot_site
        self.lever_geom, self.panel_geom = ids.lever_geom, ids.panel_geom
        self.door_root_body, self.door_mocap = ids.door_root_body, ids.door_mocap
        self.grasp_pairs = ids.grasp_pairs
        if self.mobile_base:
            self.base_qpos, self.base_dof, self.base_act = ids.base_qpos, ids.base_dof, ids.base_act
            self.base_yaw_jnt = ids.base_yaw_jnt
        # The collision term's probe points (rewards.ARM_PROBES): their bodies and offsets in them.
        self.probe_bodies = np.array([m.body(body).id for _, body, _ in rewards.ARM_PROBES])
        self.probe_offsets = np.array([offset for _, _, offset in rewards.ARM_PROBES], np.float32)
        self.chassis_geom = m.geom("base_chassis").id
        self.chassis_half_size = jnp.asarray(m.geom_size[self.chassis_geom], jnp.float32)
        self.palm_geom = m.geom("gripper_palm").id
        self.palm_half_size = jnp.asarray(m.geom_size[self.palm_geom], jnp.float32)
        self.q_lo = jnp.asarray(ARM_DH.q_min_rad)
        self.q_hi = jnp.asarray(ARM_DH.q_max_rad)
        self.finger_travel_m = float(m.actuator_ctrlrange[self.gripper_act, 1])
        self.lever_radius_m = float(m.geom_size[self.lever_geom, 0])
        # The grasp test's bound on the grasp point's distance to the lever's axis: the radius + 6 mm.
        self.axis_bound_m = self.lever_radius_m + 0.006
        self.lever_half_length_m = float(m.geom_size[self.lever_geom, 1])
        self.finger_body = m.body("finger_left").id  # its slide axis is the fingers' closing direction
        self.finger_slide_axis = jnp.asarray(m.jnt_axis[m.joint("finger_left").id], jnp.float32)
        self.waist_xy = np.asarray(m.body_pos[ids.arm_mount_body, :2])
        self.frame0_pos = jnp.asarray(m.body_pos[ids.arm_mount_body])  # base welded at the origin

    # ----------------------------------------------------------------- Brax Env interface
    @property
    def action_size(self) -> int:
        return 10 if self.mobile_base else 7

    @property
    def observation_size(self) -> int:
        return self.obs_layout.size

    @property
    def backend(self) -> str:
        return f"mjx-{self.config.impl}"

    @property
    def dt(self) -> float:
        return self.config.control_dt_s

    @property
    def start_curriculum(self) -> StartCurriculum | None:
        """The training starts' curriculum the config asks for (None: every episode starts normally)."""
        if self.config.expert_start_probability <= 0:
            return None
        return StartCurriculum(probability=jnp.asarray(self.config.expert_start_probability, jnp.float32),
                               plan_time_s=jnp.asarray(self.config.expert_start_time_s, jnp.float32))

    def reset(self, rng: jax.Array) -> State:
        """The normal start (a fresh door, the robot parked at home): never on the expert's path."""
        return self.reset_with(rng, self.randomization)

    def reset_with(self, rng: jax.Array, randomization: Randomization,
                   curriculum: StartCurriculum | None = None) -> State:
        """`reset` with the randomization ranges as an argument (traceable: no recompile to change them).

        With `curriculum` (DoorOpen only) the episode starts with probability
        `curriculum.probability` at a random time of the expert's plan instead; the door and the
        draws of the normal start are the same either way, and `info["expert_start"]` (1 or 0)
        says which it was. `None` compiles none of it.
        """
        if curriculum is not None and not self.mobile_base:
            raise ValueError(f"a start curriculum applies to DoorOpen only, not {type(self).__name__}")
        key_in = rng
        rng, k_door, k_arm = jax.random.split(rng, 3)
        params = sample_door(k_door, randomization)
        fields = self._door_fields(params)
        mj = self.mj_model
        q_arm = jnp.asarray(Q_HOME) + randomization.arm_start_noise_rad * jax.random.uniform(k_arm, (6,), minval=-1.0, maxval=1.0)
        data = self._data0
        qpos = jnp.asarray(mj.qpos0).at[self.arm_qpos].set(q_arm)
        qpos = qpos.at[self.finger_qpos].set(self.finger_travel_m)
        ctrl = jnp.zeros(mj.nu).at[self.arm_act].set(q_arm).at[self.gripper_act].set(self.finger_travel_m)
        grasp_local_y = fields["body_pos"][self._handle_row, 1] + fields["site_pos"][self._grasp_site_row, 1]
        root_pos, root_quat = door_root_pose(
            self.waist_xy, grasp_local_y, params["platform_distance_m"], params["lateral_offset_m"], params["yaw_error_rad"], xp=jnp
        )
        # The door root is a mocap body (its pose lives in data), and its pose is also written to
        # the model: MJX's jax implementation places a mocap body's children from the model.
        fields["root_pos"], fields["root_quat"] = root_pos, root_quat
        model = self._world_model(fields)
        data = data.replace(
            qpos=qpos,
            ctrl=ctrl,
            mocap_pos=data.mocap_pos.at[self.door_mocap].set(root_pos),
            mocap_quat=data.mocap_quat.at[self.door_mocap].set(root_quat),
        )
        data = mjx.forward(model, data)
        q_target = q_arm
        if curriculum is not None:
            data, q_target, from_expert = self._expert_start(jax.random.fold_in(key_in, 1), data, model, q_arm,
                                                             curriculum)
        info = {
            "rng": rng,
            "door": fields,
            "door_params": params,
            "q_target": q_target,
            "prev_action": jnp.zeros(self.action_size),
            "progress": jnp.zeros(()),
        }
        if curriculum is not None:
            info["expert_start"] = from_expert
        if self.mobile_base and self.config.base_accel_clamp:  # the clamp starts from the base's start command
            yaw = data.qpos[self.base_qpos[2]]
            info["base_cmd"] = (planar_from_world(data.ctrl[self.base_act], yaw, xp=jnp)
                                / jnp.asarray(self.config.base_speed))
        if self.observation_perturbed:
            k_err, k_obs = jax.random.split(jax.random.fold_in(key_in, 2))
            info["obs_rng"] = k_obs
            info["target_offset"] = self.config.obs_target_error_std_m * jax.random.normal(k_err, (3,))
        info.update(self._goal_info(data, info))
        obs = self.observe_for_policy(data, info)
        if self.config.obs_latency_steps > 0:  # until the first reports arrive, the policy sees the start
            info["obs_history"] = jnp.tile(obs[None], (self.config.obs_latency_steps, 1))
            if self.config.obs_latency_random:  # this episode's latency, 0 .. obs_latency_steps
                info["obs_latency"] = jax.random.randint(jax.random.fold_in(key_in, 3), (), 0,
                                                         self.config.obs_latency_steps + 1)
        if self.config.act_latency_steps > 0:  # until the first command arrives, the servos hold the start
            hold = jnp.zeros(self.action_size).at[6].set(2.0 * data.ctrl[self.gripper_act] / self.finger_travel_m - 1.0)
            info["action_history"] = jnp.tile(hold[None], (self.config.act_latency_steps, 1))
            if self.config.act_latency_random:  # this episode's latency, 0 .. act_latency_steps
                info["act_latency"] = jax.random.randint(jax.random.fold_in(key_in, 4), (), 0,
                                                         self.config.act_latency_steps + 1)
        terms = self._reward_terms(data, info, jnp.zeros(self.action_size), q_target)
        info["progress"] = terms.get("progress", info["progress"])  # staged tasks' potential
        metrics = self._metrics(terms, jnp.zeros(()), jnp.zeros(()))
        return State(data, obs, jnp.zeros(()), jnp.zeros(()), metrics, info)

    def _expert_start(self, key, data, model, q_arm, curriculum: StartCurriculum):
        """(data, arm targets, 1.0 or 0.0): the world placed on the expert's plan, or left as it is.

        A coin with `curriculum.probability` and a plan time from `curriculum.plan_time_s`; a
        world whose IK fails keeps its normal start.
        """
        k_coin, k_time = jax.random.split(key)
        t_lo, t_hi = curriculum.plan_time_s[0], curriculum.plan_time_s[1]
        t = jax.random.uniform(k_time, (), minval=t_lo, maxval=t_hi)
        placed = start_states.expert_start(self, data, q_arm, t)
        use = (jax.random.uniform(k_coin) < curriculum.probability) & placed.ok
        data = data.replace(qpos=jnp.where(use, placed.qpos, data.qpos), ctrl=jnp.where(use, placed.ctrl, data.ctrl))
        data = mjx.forward(model, data)
        return data, jnp.where(use, placed.q_arm, q_arm), use.astype(jnp.float32)

    def step(self, state: State, action: jax.Array) -> State:
        if action.shape != (self.action_size,):
            raise ValueError(
                f"action must have shape ({self.action_size},) per world (values in [-1, 1]), got {action.shape}"
            )
        # Documented clip: non-finite entries count as 0 (no motion), the rest is clipped to [-1, 1].
        bad_action = jnp.any(~jnp.isfinite(action))
        action = jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)
        action = self.swap_action_frame(state.info, action)  # the policy may have acted for the door's twin
        info = dict(state.info)
        model = self._world_model(info["door"])
        data = state.pipeline_state
        sent = action  # the command that leaves the controller; `action` stays the policy's for the rewards
        if "base_cmd" in info:  # EnvConfig.base_accel_clamp: the runner's base acceleration envelope
            step_max = jnp.asarray(self.config.base_accel_limit) * self.dt / jnp.asarray(self.config.base_speed)
            sent = action.at[7:10].set(jnp.clip(action[7:10], info["base_cmd"] - step_max, info["base_cmd"] + step_max))
        applied = sent
        if self.config.act_latency_steps > 0:  # the servos act on the command of `act_latency_steps` steps ago
            applied, info["action_history"] = _delayed(info["action_history"], sent, info.get("act_latency"))
        q_target = jnp.clip(info["q_target"] + applied[:6] * jnp.asarray(self.config.joint_step_rad), self.q_lo, self.q_hi)
        ctrl = data.ctrl.at[self.arm_act].set(q_target)
        ctrl = ctrl.at[self.gripper_act].set(0.5 * (applied[6] + 1.0) * self.finger_travel_m)
        if self.mobile_base:  # the action's base velocity is in the base's frame, the servos' in the world's
            yaw = data.qpos[self.base_qpos[2]]
            v = applied[7:10] * jnp.asarray(self.config.base_speed)
            ctrl = ctrl.at[self.base_act].set(planar_to_world(v, yaw, xp=jnp))
        data = self._substeps(model, data.replace(ctrl=ctrl))

        # A non-finite physics state ends this world's episode and never reaches the observation.
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        info["q_target"] = q_target
        info.update(self._goal_info(data, info))
        terms = self._reward_terms(data, info, action, state.info["q_target"])  # info["base_cmd"]: still the last
        info["prev_action"] = action
        if "base_cmd" in info:
            info["base_cmd"] = sent[7:10]
        info["progress"] = terms.get("progress", info["progress"])
        reward, success = self._reward(terms, info)
        if self.observation_perturbed:
            info["obs_rng"] = jax.random.split(info["obs_rng"])[0]
        obs = self.observe_for_policy(data, info)
        obs = jnp.where(finite, jnp.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0), jnp.zeros_like(obs))
        if self.config.obs_latency_steps > 0:  # the policy acts on the report of `obs_latency_steps` steps ago
            obs, info["obs_history"] = _delayed(info["obs_history"], obs, info.get("obs_latency"))
        reward = jnp.where(finite, reward, 0.0)
        done = jnp.where(finite, success * self.config.terminate_on_success, 1.0).astype(jnp.float32)
        # Keys that wrappers added to the metrics (Brax's EvalWrapper does) are carried through.
        metrics = {**state.metrics, **self._metrics(terms, 1.0 - finite, bad_action.astype(jnp.float32))}
        return state.replace(pipeline_state=data, obs=obs, reward=reward, done=done, metrics=metrics, info=info)

    def _substeps_loop(self, model, data):
        """One control period's physics: `n_substeps` steps, the latch torque set before each."""

        def physics_step(_, d):
            tau = door.latch_torque(d.qpos[self.door_qpos], d.qvel[self.door_dof], d.qpos[self.handle_qpos], self.latch)
            d = d.replace(qfrc_applied=d.qfrc_applied.at[self.door_dof].set(tau))
            return mjx.step(model, d)

        return jax.lax.fori_loop(0, self.config.n_substeps, physics_step, data)

    def _substeps(self, model, data):
        """`_substeps_loop`, as one MuJoCo Warp call where `EnvConfig.warp_fused_substeps` allows it."""
        if self._fused_step is None:
            return self._substeps_loop(model, data)
        return self._fused_step(model, data)

    def select_physics(self, use_first, first, second, info):
        """Physics state `first` where `use_first` else `second` (one world), derived fields recomputed.

        Only the physics state proper is selected: MuJoCo Warp's data carries internal buffers
        that must not be blended leaf by leaf. `info["door"]` must describe the selected door.
        """
        data = second.replace(**{f: jnp.where(use_first, getattr(first, f), getattr(second, f))
                                 for f in PHYSICS_STATE_FIELDS})
        return mjx.forward(self._world_model(info["door"]), data)

    def physics_checkpoint(self, data) -> dict:
        """The arrays of a physics state that a checkpoint must keep (the rest is derived)."""
        return {f: getattr(data, f) for f in PHYSICS_STATE_FIELDS}

    def physics_restore(self, template, saved: dict, info):
        """Inverse of `physics_checkpoint` for one world: `template` is any state of the same env."""
        return mjx.forward(self._world_model(info["door"]), template.replace(**saved))

    def eval_signals(self, state: State) -> dict:
        """Per-world quantities an evaluation reports: gripper-to-target distance [m], joint velocities [rad/s],
        the door's angular speed [rad/s], the grasp point's speed [m/s], the robot-panel contact flag
        (the collision test's) and, apart, whether the base's chassis overlaps the panel (whatever
        `collision_includes_base` says: which part touches is what a reward designer asks)."""
        data = state.pipeline_state
        return {"distance_m": jnp.linalg.norm(state.info["achieved_goal"] - state.info["desired_goal"]),
                "joint_vel": data.qvel[self.arm_dof],
                "door_speed": jnp.abs(data.qvel[self.door_dof]),
                "grasp_speed": jnp.linalg.norm(site_linear_velocity(data, self.grasp_site, self.mj_model)),
                "contact": jnp.asarray(state.info["collision"], bool),
                "base_contact": self._base_touches_panel(data, state.info),
                "fingers_closed": jnp.asarray(state.info["fingers_closed"], bool)}

    # ----------------------------------------------------------------- per-world door model
    @functools.cached_property
    def _handle_row(self) -> int:
        return int(np.nonzero(self.door_layout.body_ids == self.door_layout.handle_body_id)[0][0])

    @functools.cached_property
    def _grasp_site_row(self) -> int:
        return int(np.nonzero(self.door_layout.site_ids == self.handle_grasp_site)[0][0])

    def _door_fields(self, params) -> dict:
        f = door.door_model_fields(
            self.door_layout,
            right_hinged=params["right_hinged"],
            handle_height_m=params["handle_height_m"],
            door_width_m=params["door_width_m"],
            door_damping=params["door_damping"],
            handle_stiffness=params["handle_stiffness"],
        )
        f = {k: jnp.asarray(v, dtype=jnp.float32) for k, v in f.items()}
        f["grasp_friction"] = jnp.asarray(params["grasp_friction"], jnp.float32)
        return f

    def _world_model(self, f: dict):
        """This world's model: the shared one with the door's fields overwritten.

        The door's own fields are `door.door_model_writes` (the CPU model gets the same writes,
        `door.apply_door_params`), the bounds collision culling reads derived from the sizes there
        rather than kept in info["door"], so the per-world state stays as it was. Only the MJX
        worlds also write the door frame's pose and the grasp friction into the model.
        """
        mu = f["grasp_friction"]
        friction = jnp.stack([mu, mu, 0.005, 1e-4, 1e-4])
        root = self.door_root_body
        writes = door.door_model_writes(self.door_layout, f) + [
            ("body_pos", root, f["root_pos"]),
            ("body_quat", root, f["root_quat"]),
            ("pair_friction", self.grasp_pairs, jnp.broadcast_to(friction, (len(self.grasp_pairs), 5))),
        ]
        mx, new = self.mjx_model, {}
        for name, rows, values in writes:
            a = new.get(name, getattr(mx, name))
            # Values in the model's own layout (geom_aabb: warp [n, 2, 3], jax [n, 6]).
            new[name] = a.at[rows].set(jnp.reshape(values, np.shape(rows) + a.shape[1:]))
        return mx.replace(**new)

    # ----------------------------------------------------------------- task pieces
    def _goal_info(self, data, info) -> dict:
        """Achieved and desired goals (world frame) and the grasp / collision flags."""
        achieved = data.site_xpos[self.grasp_site]
        desired = data.site_xpos[self.handle_grasp_site]
        return {
            "achieved_goal": achieved,
            "desired_goal": desired,
            "fingers_closed": self._fingers_closed_on_handle(data),
            "collision": self._robot_touches_panel(data, info),
        }

    def _fingers_closed_on_handle(self, data):
        """Gripper commanded shut, fingers stopped by the lever, grasp point on the lever's axis."""
        parts = self.grasp_test_parts(data)
        return parts["commanded_closed"] & parts["stopped_by_bar"] & parts["on_axis"]

    def grasp_test_parts(self, data) -> dict:
        """The grasp test's three conditions for one world, and the lengths [m] they compare: the
        commanded finger opening (shut: under half the finger travel), the finger opening (stopped
        by the bar: between half the lever's radius and the radius + 4 mm) and the grasp point's
        distance to the lever's axis segment (on it: under the radius + 6 mm). Which condition
        fails says why a hold is lost. And the lever's tilt [rad] out of the plane square to the
        fingers' closing direction: a lever held at a tilt θ spreads them to r / cos θ."""
        opening = data.qpos[self.finger_qpos[0]]
        c = data.geom_xpos[self.lever_geom]
        axis = data.geom_xmat[self.lever_geom].reshape(3, 3)[:, 2]
        p = data.site_xpos[self.grasp_site] - c
        t = jnp.clip(jnp.dot(p, axis), -self.lever_half_length_m, self.lever_half_length_m)
        axis_distance = jnp.linalg.norm(p - t * axis)
        return {"commanded_closed": data.ctrl[self.gripper_act] < 0.5 * self.finger_travel_m,
                "stopped_by_bar": (opening > 0.5 * self.lever_radius_m) & (opening < self.lever_radius_m + 0.004),
                "on_axis": axis_distance < self.axis_bound_m,
                "commanded_opening_m": data.ctrl[self.gripper_act], "finger_opening_m": opening,
                "axis_distance_m": axis_distance, "lever_tilt_rad": jnp.arcsin(jnp.clip(jnp.abs(jnp.dot(
                    axis, data.xmat[self.finger_body].reshape(3, 3) @ self.finger_slide_axis)), 0.0, 1.0))}

    def _arm_probe_points(self, data):
        """World positions [P, 3] of the collision term's probe points (rewards.ARM_PROBES)."""
        rot = data.xmat[self.probe_bodies].reshape(-1, 3, 3)
        return data.xpos[self.probe_bodies] + jnp.einsum("pij,pj->pi", rot, self.probe_offsets)

    def _arm_touches_panel(self, data, info):
        """R_c's test (rewards.arm_touches_panel) against this world's panel."""
        return rewards.arm_touches_panel(self._arm_probe_points(data), *self._panel_box(data, info))

    def probes_touching_panel(self, data, info):
        """Which of the arm's probe points (rewards.ARM_PROBES, in order) touch this world's panel [P]."""
        return rewards.probes_touching_panel(self._arm_probe_points(data), *self._panel_box(data, info))

    def _panel_box(self, data, info):
        """This world's panel as a box: centre [3], rotation [3, 3] (axes as columns), half sizes [3]."""
        return (data.geom_xpos[self.panel_geom], data.geom_xmat[self.panel_geom].reshape(3, 3),
                info["door"]["geom_size"][self._panel_geom_row])

    def _robot_touches_panel(self, data, info):
        """The collision test: the arm's probes, with `EnvConfig.collision_palm_box` the palm's box
        and with `EnvConfig.collision_includes_base` the base's chassis box against the panel's box."""
        touch = self._arm_touches_panel(data, info)
        if self.config.collision_palm_box:
            touch = touch | self._palm_touches_panel(data, info)
        if self.config.collision_includes_base:
            touch = touch | self._base_touches_panel(data, info)
        return touch

    def _box_touches_panel(self, data, info, geom: int, half_size):
        """A box geom of the robot against this world's panel box (rewards.boxes_overlap)."""
        return rewards.boxes_overlap(data.geom_xpos[geom], data.geom_xmat[geom].reshape(3, 3), half_size,
                                     *self._panel_box(data, info))

    def _palm_touches_panel(self, data, info):
        """The gripper's palm box against the panel. The palm probe's 5 cm sphere misses the box's
        ends, 6 cm from its centre along the fingers' opening axis."""
        return self._box_touches_panel(data, info, self.palm_geom, self.palm_half_size)

    def _base_touches_panel(self, data, info):
        """The base's chassis box against the panel."""
        return self._box_touches_panel(data, info, self.chassis_geom, self.chassis_half_size)

    @functools.cached_property
    def _panel_geom_row(self) -> int:
        return int(np.nonzero(self.door_layout.geom_ids == self.panel_geom)[0][0])

    def _observe(self, data, info):
        raise NotImplementedError

    @property
    def observation_perturbed(self) -> bool:
        """Whether the observation carries sensor noise or a target error (EnvConfig.obs_*);
        when not, none of it is traced and the observation is the exact one."""
        c = self.config
        return (c.obs_target_noise_std_m > 0 or c.obs_target_error_std_m > 0 or c.obs_joint_pos_noise_std_rad > 0
                or c.obs_joint_vel_noise_std_rad_s > 0)

    def _sensor_noise(self, info) -> dict:
        """This step's reading errors, drawn from `info["obs_rng"]`: the target's (world frame,
        the episode's offset plus per-reading noise) [m], the joint angles' [rad] and velocities'
        [rad/s]; zeros where EnvConfig.obs_* is 0."""
        c = self.config
        k_t, k_q, k_v = jax.random.split(info["obs_rng"], 3)
        return {"target": info["target_offset"] + c.obs_target_noise_std_m * jax.random.normal(k_t, (3,)),
                "q": c.obs_joint_pos_noise_std_rad * jax.random.normal(k_q, (6,)),
                "qvel": c.obs_joint_vel_noise_std_rad_s * jax.random.normal(k_v, (6,))}

    def observe_for_policy(self, data, info):
        """The observation in the world's frame, or as the right-hinged twin's (EnvConfig.observe_as_right_hinged)."""
        obs = self._observe(data, info)
        if not self.config.observe_as_right_hinged:
            return obs
        mirrored = symmetry.mirror_observation(obs, self.obs_layout, self.q_lo, self.q_hi)
        return jnp.where(self._right_hinged(info), obs, mirrored)

    def swap_action_frame(self, info, action):
        """An action between the policy's frame and the world's (the same map both ways: the
        mirror is an involution); the identity unless EnvConfig.observe_as_right_hinged."""
        if not self.config.observe_as_right_hinged:
            return action
        return jnp.where(self._right_hinged(info), action, symmetry.mirror_action(action))

    @staticmethod
    def _right_hinged(info):
        """Whether this world's door is right-hinged (bool [])."""
        return info["door_params"]["right_hinged"] > 0.5

    def _reward_terms(self, data, info, action, prev_q_target) -> dict:
        raise NotImplementedError

    def _reward(self, terms: dict, info) -> tuple:
        raise NotImplementedError

    def _metrics(self, terms: dict, nan_episode, nan_action) -> dict:
        m = {f"reward/{k}": v.astype(jnp.float32) for k, v in terms.items()}
        m["nan_physics"] = jnp.asarray(nan_episode, jnp.float32)
        m["nan_action"] = jnp.asarray(nan_action, jnp.float32)
        return m

    # shared observation parts
    def _common_obs(self, data, info) -> dict:
        # Sensor noise and the target's error (EnvConfig.obs_*, domain randomisation for the
        # robot): on what the robot reads (joint encoders, the perceived target), not on the
        # state the reward sees. The gripper's pose is the exact one.
        noise = self._sensor_noise(info) if self.observation_perturbed else None
        q_read = data.qpos[self.arm_qpos] + (noise["q"] if noise is not None else 0.0)
        q_norm = normalize_joint_angles(q_read, self.q_lo, self.q_hi)
        frame0_pos = data.site_xpos[self.frame0_site]
        frame0_rot = data.site_xmat[self.frame0_site].reshape(3, 3)
        ee_pos = frame0_rot.T @ (info["achieved_goal"] - frame0_pos)
        ee_rot = frame0_rot.T @ data.site_xmat[self.grasp_site].reshape(3, 3)
        target_read = info["desired_goal"] + (noise["target"] if noise is not None else 0.0)
        to_target = frame0_rot.T @ (target_read - info["achieved_goal"])
        # Base pose in the door frame (x, y of the waist, heading relative to the door's normal).
        root_pos = data.mocap_pos[self.door_mocap]
        root_yaw = 2.0 * jnp.arctan2(data.mocap_quat[self.door_mocap, 3], data.mocap_quat[self.door_mocap, 0])
        base_in_door = planar_from_world(frame0_pos[:2] - root_pos[:2], root_yaw, xp=jnp)
        base_yaw = jnp.arctan2(frame0_rot[1, 0], frame0_rot[0, 0]) - root_yaw
        # Grasp-point velocity from the site's Jacobian-free estimate: body velocity of link 6.
        ee_vel = frame0_rot.T @ site_linear_velocity(data, self.grasp_site, self.mj_model)
        return {
            "base_pose_in_door": jnp.concatenate([base_in_door, jnp.stack([jnp.sin(base_yaw), jnp.cos(base_yaw)])]),
            "hinge_sign": jnp.where(self._right_hinged(info), -1.0, 1.0)[None],
            "gripper_to_target": to_target,
            "joint_pos_normalized": q_norm,
            "joint_vel": data.qvel[self.arm_dof] + (noise["qvel"] if noise is not None else 0.0),
            "gripper_opening": (data.qpos[self.finger_qpos[0]] / self.finger_travel_m)[None],
            "ee_pos": ee_pos,
            "ee_rot6": ee_rot[:, :2].T.reshape(-1),
            "ee_linvel": ee_vel,
        }


def _delayed(history, latest, latency=None):
    """(the entry `latency` steps old, the updated history) of a latency line.

    `history` [n, ...] holds the last n entries, oldest first; `latest` joins it and the oldest
    drops out. `latency`: this episode's draw in 0 .. n (`*_latency_random`), or None for
    always n steps (the oldest).
    """
    entries = jnp.concatenate([history, latest[None]])
    n = history.shape[0]
    return entries[0 if latency is None else n - latency], entries[1:]


def site_linear_velocity(data, site_id, mj_model):
    """World-frame linear velocity of a site, from its body's spatial velocity (cvel)."""
    body = int(mj_model.site_bodyid[site_id])
    # cvel is [rot, lin] about the subtree centre of mass of the body's tree root.
    cvel = data.cvel[body]
    root = int(mj_model.body_rootid[body])
    offset = data.site_xpos[site_id] - data.subtree_com[root]
    return cvel[3:] + jnp.cross(cvel[:3], offset)


def sample_door(key: jax.Array, r: Randomization) -> dict:
    """One door and placement drawn from the ranges (a dict of scalars)."""
    keys = jax.random.split(key, 9)
    u = lambda k, rng: jax.random.uniform(k, (), minval=rng[0], maxval=rng[1])
    return {
        "right_hinged": (jax.random.uniform(keys[0]) < r.right_hinge_probability).astype(jnp.float32),
        "handle_height_m": u(keys[1], r.handle_height_m),
        "door_width_m": u(keys[2], r.door_width_m),
        "platform_distance_m": u(keys[3], r.platform_distance_m),
        "lateral_offset_m": u(keys[4], r.lateral_offset_m),
        "yaw_error_rad": u(keys[5], r.yaw_error_rad),
        "door_damping": u(keys[6], r.door_damping),
        "handle_stiffness": u(keys[7], r.handle_stiffness),
        "grasp_friction": u(keys[8], r.grasp_friction),
    }
