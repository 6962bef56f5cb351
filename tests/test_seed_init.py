"""Several seeds initialised at once on the CPU: no deadlock, and each seed's values those of
that seed alone. Under `jax.vmap`, the default 256-wide networks' orthogonal initialisation
becomes batched QRs, which jaxlib 0.10 spreads over the thread pool that runs them and waits
for: on a 2-core machine two at once never finish (`networks.one_at_a_time_under_vmap`). Run in a
subprocess so that a hang fails the test instead of stopping the suite."""

import subprocess
import sys

SCRIPT = """
import jax, numpy as np
from door_rl.algos.config import PPOConfig
from door_rl.training import loop, run_dir
from door_rl.training.config import RunConfig

config = PPOConfig(env_name="PointReach", num_envs=4, unroll_length=4, num_minibatches=1, update_epochs=1,
                   total_env_steps=4 * 4)  # the default 256 x 256 networks
run_config = RunConfig(seeds=8, eval_episodes=4, tensorboard=False)
trainer = loop.Trainer(config, run_config)
keys = run_dir.seed_keys(run_config)
together = jax.device_get(trainer.init(keys).params)
alone = jax.jit(trainer.learner.init)
for s in (0, 7):
    one = jax.device_get(alone(keys[s]).params)
    for a, b in zip(jax.tree.leaves(together), jax.tree.leaves(one)):
        np.testing.assert_allclose(a[s], b, rtol=1e-6, atol=1e-7)
print("initialised", len(keys))
"""


def test_eight_seeds_of_default_networks_initialise_on_the_cpu_without_hanging():
    try:
        done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=240)
    except subprocess.TimeoutExpired:
        raise AssertionError("initialising 8 seeds did not finish in 240 s (the batched-QR deadlock)") from None
    assert done.returncode == 0, done.stderr[-3000:]
    assert "initialised 8" in done.stdout
