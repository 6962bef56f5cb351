"""Data parallelism over devices (and hosts) with JAX's own machinery: a 1-D device mesh whose
axis splits the worlds, and `jax.shard_map` around the learner.

Each device steps its slice of the worlds; parameters, optimizer state and normaliser are
replicated, and the learner averages gradients and statistics over the mesh axis (see
`algos.ppo.make_learner`). The same code runs on one device (a mesh of one).

Several hosts: start one process per host with the same command after setting the variables
`jax.distributed.initialize()` reads (`JAX_COORDINATOR_ADDRESS=host:port`,
`JAX_NUM_PROCESSES`, `JAX_PROCESS_ID`; on SLURM or Cloud TPU they are detected), and pass
`--distributed` to `door-rl train`: the mesh then spans every process's devices, every process
builds the same initial state from the seed, and process 0 writes the config, logs and
checkpoints (the run directory must be on a file system all hosts see, for resuming). This path
follows JAX's multi-controller model but has not been run on several hosts here.

Layer: training (may import door_rl.algos, door_rl.envs, door_rl.expert, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

AXIS = "worlds"


def select_devices(devices="all") -> list:
    """`"all"` (every device of every process), or the first N devices."""
    available = jax.devices()
    if devices in (None, "all"):
        return list(available)
    try:
        n = int(devices)
    except (TypeError, ValueError) as err:
        raise ValueError(f"devices must be 'all' or a number in [1, {len(available)}], got {devices!r}") from err
    if not 1 <= n <= len(available):
        raise ValueError(f"devices must be 'all' or a number in [1, {len(available)}], got {n}")
    return list(available[:n])


def make_mesh(devices) -> Mesh:
    return Mesh(np.array(devices), (AXIS,))


def state_specs(ts):
    """PartitionSpecs of a TrainState with a leading seed axis: env worlds split, the rest replicated.

    An env-state leaf is split when it is [seeds, worlds, ...]. MuJoCo Warp also keeps buffers
    shared by the whole batch (the contact pool of contacts_per_world x max_worlds slots and its
    counters), which have no worlds axis: they are scratch space rewritten every step, so each
    device gets a whole copy.
    """
    seeds, worlds = ts.env_state.obs.shape[:2]

    def env_spec(leaf):
        return P(None, AXIS) if leaf.ndim >= 2 and tuple(leaf.shape[:2]) == (seeds, worlds) else P()

    replicated = jax.tree_util.tree_map(lambda _: P(), ts)
    return replicated.replace(env_state=jax.tree_util.tree_map(env_spec, ts.env_state))


def shard_state(ts, mesh: Mesh):
    """Places a TrainState on the mesh (worlds split over devices).

    Called before every chunk, not only once: a compiled chunk returns zero-size leaves
    (MuJoCo's `act`, `history`, `userdata` in a model without actuator state, [seeds, worlds, 0])
    replicated whatever their out_spec, and the next call wants them split. Leaves already
    placed as wanted are not copied, so this costs nothing per chunk.
    """
    return jax.device_put(ts, state_shardings(ts, mesh))


def state_shardings(ts, mesh: Mesh):
    """`state_specs` placed on `mesh`; `ts` may be abstract (`jax.eval_shape`'s shapes)."""
    return jax.tree_util.tree_map(lambda spec: NamedSharding(mesh, spec), state_specs(ts))


def sharded_run(learner, mesh: Mesh, num_iterations: int, example_state, masked: bool = False):
    """jit(shard_map(vmap over seeds of `learner.iterate`)) for `num_iterations` iterations; with
    `masked`, the function takes a second argument, how many of them to run (an int32 scalar;
    the rest leave the state as it is and give zero metrics), so one compile serves any
    shorter chunk."""
    specs = state_specs(example_state)
    if masked:
        def per_device(ts, active):
            return jax.vmap(lambda s: learner.iterate(s, num_iterations, active))(ts)

        in_specs = (specs, P())
    else:
        def per_device(ts):
            return jax.vmap(lambda s: learner.iterate(s, num_iterations))(ts)

        in_specs = (specs,)
    # Metrics are psum'd / pmean'd inside the learner, so they leave the map replicated.
    mapped = jax.shard_map(per_device, mesh=mesh, in_specs=in_specs, out_specs=(specs, P()), check_vma=False)
    return jax.jit(mapped)


def to_host(tree):
    """The whole (possibly multi-process) pytree as host numpy arrays on every process."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)
