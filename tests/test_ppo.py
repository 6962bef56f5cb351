"""PPO and its shared pieces: GAE against a plain loop, the loss against hand values, the
normaliser against numpy, learning, determinism and seeds (on PointReach: the same code paths
as the door tasks, without the physics cost)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import envs, training
from door_rl.algos import gae, networks, normalizer, ppo
from door_rl.algos.config import PPOConfig
from door_rl.training.config import RunConfig
from door_rl.envs.wrappers import make_batched
from door_rl.training.evaluate import make_evaluator, summarize, random_policy_success_rate

TINY = dict(env_name="PointReach", num_envs=64, unroll_length=16, num_minibatches=4, update_epochs=4,
            learning_rate=1e-3, policy_hidden=(64, 64), value_hidden=(64, 64))


def gae_loop(rewards, values, next_values, term, trunc, gamma, lam):
    """GAE written as the textbook backward loop over time, world by world."""
    T, B = rewards.shape
    adv = np.zeros((T, B))
    for b in range(B):
        running = 0.0
        for t in reversed(range(T)):
            if term[t, b]:
                delta = rewards[t, b] - values[t, b]
            else:
                delta = rewards[t, b] + gamma * next_values[t, b] - values[t, b]
            if term[t, b] or trunc[t, b]:
                running = 0.0  # the next step belongs to another episode
            running = delta + gamma * lam * running
            adv[t, b] = running
    return adv, adv + values


def test_gae_equals_a_plain_loop_with_truncations_and_terminations():
    rng = np.random.default_rng(0)
    T, B = 23, 5
    rewards, values, next_values = (rng.normal(size=(T, B)) for _ in range(3))
    term = rng.random((T, B)) < 0.1
    trunc = (rng.random((T, B)) < 0.1) & ~term
    assert term.any() and trunc.any()
    adv, target = gae.compute_gae(jnp.asarray(rewards), jnp.asarray(values), jnp.asarray(next_values),
                                  jnp.asarray(term, jnp.float32), jnp.asarray(trunc, jnp.float32), 0.97, 0.9)
    adv_ref, target_ref = gae_loop(rewards, values, next_values, term, trunc, 0.97, 0.9)
    np.testing.assert_allclose(np.asarray(adv), adv_ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(target), target_ref, rtol=1e-5, atol=1e-5)


def test_truncation_bootstraps_and_termination_does_not():
    # One step each: truncated -> r + γ V(s'), terminated -> r.
    one = jnp.ones((1, 2))
    adv, target = gae.compute_gae(one, 0 * one, 2 * one, jnp.array([[0.0, 1.0]]), jnp.array([[1.0, 0.0]]), 0.5, 1.0)
    np.testing.assert_allclose(np.asarray(target), [[1.0 + 0.5 * 2.0, 1.0]])


def test_ppo_loss_terms_equal_hand_computed_values():
    eps = 0.2
    old = jnp.log(jnp.array([0.5, 0.5, 0.5, 0.5]))
    # ratios 1.5, 0.5, 1.1, 0.9 with advantages +1, +1, -2, -1
    new = jnp.log(jnp.array([0.75, 0.25, 0.55, 0.45]))
    adv = jnp.array([1.0, 1.0, -2.0, -1.0])
    values = jnp.array([0.0, 1.0, 2.0, 3.0])
    targets = jnp.array([1.0, 1.0, 0.0, 3.0])
    entropy = jnp.array([0.3, 0.3, 0.3, 0.3])
    t = ppo.ppo_loss_terms(new, old, adv, values, targets, entropy, eps)
    # min(ρA, clip(ρ)A): 1.5 -> min(1.5, 1.2) = 1.2; 0.5 -> min(0.5, 0.8) = 0.5;
    # 1.1, A=-2 -> min(-2.2, -2.2) = -2.2; 0.9, A=-1 -> min(-0.9, -0.9) = -0.9.
    assert float(t["policy"]) == pytest.approx(-(1.2 + 0.5 - 2.2 - 0.9) / 4, abs=1e-6)
    assert float(t["value"]) == pytest.approx(0.5 * (1 + 0 + 4 + 0) / 4, abs=1e-6)
    assert float(t["entropy"]) == pytest.approx(0.3, abs=1e-6)
    kl = np.mean([(r - 1) - math.log(r) for r in (1.5, 0.5, 1.1, 0.9)])
    assert float(t["approx_kl"]) == pytest.approx(kl, abs=1e-6)
    assert float(t["clip_frac"]) == pytest.approx(0.5)  # 1.5 and 0.5 are outside [0.8, 1.2]


def test_the_kl_and_clip_share_of_collected_and_relabelled_samples_are_apart():
    # Two collected samples (ratios 1.1 and 0.9) and two relabelled ones, one of them far in the
    # tail (log ratio 12, as a goal the action was not drawn for gives) and one weighing 0.
    old = jnp.zeros(4)
    new = jnp.array([math.log(1.1), math.log(0.9), 12.0, 5.0])
    z = jnp.zeros(4)
    weight, collected = jnp.array([1.0, 1.0, 1.0, 0.0]), jnp.array([1.0, 1.0, 0.0, 0.0])
    t = ppo.ppo_loss_terms(new, old, z, z, z, z, 0.2, weight=weight, collected=collected)
    kl = lambda r: (r - 1) - math.log(r)  # noqa: E731
    assert float(t["approx_kl"]) == pytest.approx((kl(1.1) + kl(0.9)) / 2, rel=1e-5)
    assert float(t["clip_frac"]) == 0.0
    assert float(t["relabelled_approx_kl"]) == pytest.approx(kl(math.exp(12.0)), rel=1e-5)
    assert float(t["relabelled_clip_frac"]) == 1.0
    # Without the mask every weighted sample counts, the tail one dominating.
    mixed = ppo.ppo_loss_terms(new, old, z, z, z, z, 0.2, weight=weight)
    assert float(mixed["approx_kl"]) > 1e4 and "relabelled_approx_kl" not in mixed


def test_dual_clip_bounds_samples_with_a_negative_advantage():
    old = jnp.zeros(4)
    # ratios 5, 1.5, 5, 0.5 with advantages -1, -1, +1, -1
    new = jnp.log(jnp.array([5.0, 1.5, 5.0, 0.5]))
    adv = jnp.array([-1.0, -1.0, 1.0, -1.0])
    z = jnp.zeros(4)

    def policy(new_log_prob, dual_clip):
        return ppo.ppo_loss_terms(new_log_prob, old, adv, z, z, z, 0.2, dual_clip=dual_clip)["policy"]

    # min(ρA, clip(ρ)A): -5, -1.5, 1.2, -0.8; the dual clip raises the first to 3 x -1 only.
    assert float(policy(new, 0.0)) == pytest.approx(-(-5 - 1.5 + 1.2 - 0.8) / 4, abs=1e-6)
    assert float(policy(new, 3.0)) == pytest.approx(-(-3 - 1.5 + 1.2 - 0.8) / 4, abs=1e-6)
    g = np.asarray(jax.grad(policy)(new, 3.0))
    assert g[0] == 0.0 and g[2] == 0.0  # past the dual clip, and past 1 + ε with A > 0: no pull
    assert g[1] != 0.0 and g[3] == 0.0  # 1.5 < 3 with A < 0 still pulls; 0.5 < 1 - ε with A < 0 is clipped
    with pytest.raises(ValueError, match=r"PPOConfig.dual_clip must be 0 \(off\) or greater than 1"):
        PPOConfig(**TINY, total_env_steps=10_000, dual_clip=0.5)


def test_the_action_bound_loss_pulls_only_means_past_the_bound():
    class Net:  # a stand-in whose mean action is the observation itself
        def distribution(self, params, obs):
            return obs * params["scale"], jnp.zeros_like(obs)

        def value_of(self, params, obs):
            return jnp.zeros(obs.shape[0])

    obs = jnp.array([[0.5, -0.95], [3.0, 0.0]])
    batch = {"obs": obs, "action": jnp.zeros_like(obs), "log_prob": jnp.zeros(2), "advantage": jnp.array([1.0, -1.0]),
             "target": jnp.zeros(2), "value": jnp.zeros(2)}
    params = {"scale": jnp.ones(())}
    off = PPOConfig(**TINY, total_env_steps=10_000)
    on = PPOConfig(**TINY, total_env_steps=10_000, action_bound_coef=2.0, action_bound=0.9)
    total_off, aux_off = ppo.ppo_loss(Net(), params, batch, off)
    total_on, aux_on = ppo.ppo_loss(Net(), params, batch, on)
    assert "action_bound" not in aux_off
    # excess past 0.9: 0.05 (the -0.95 entry) and 2.1 (the 3.0 entry), one sample each
    expected = ((0.05 ** 2) + (2.1 ** 2)) / 2
    assert float(aux_on["action_bound"]) == pytest.approx(expected, rel=1e-5)
    assert float(total_on - total_off) == pytest.approx(2.0 * expected, rel=1e-5)
    inside = {**batch, "obs": jnp.array([[0.5, -0.2], [0.1, 0.9]])}
    assert float(ppo.ppo_loss(Net(), params, inside, on)[1]["action_bound"]) == 0.0
    # its gradient shrinks the means that are past the bound
    g = jax.grad(lambda p: ppo.ppo_loss(Net(), p, batch, on)[0] - ppo.ppo_loss(Net(), p, batch, off)[0])(params)
    assert float(g["scale"]) > 0.0
    with pytest.raises(ValueError, match=r"PPOConfig.action_bound must be in"):
        PPOConfig(**TINY, total_env_steps=10_000, action_bound=1.5)


def test_a_ratio_past_overflow_gives_finite_gradients():
    # exp(200) is inf in float32; bounded, the sample sits far outside the clip range and pulls nothing.
    old = jnp.array([-300.0, 0.0])
    new = jnp.array([-100.0, 0.1])
    adv, z = jnp.array([-1.0, 1.0]), jnp.zeros(2)
    for dual_clip in (0.0, 3.0):
        loss = lambda n: ppo.ppo_loss_terms(n, old, adv, z, z, z, 0.2, dual_clip=dual_clip)["policy"]  # noqa: E731
        g = np.asarray(jax.grad(loss)(new))
        assert np.all(np.isfinite(g)) and np.isfinite(float(loss(new)))
        assert g[1] != 0.0


def test_an_update_step_with_a_non_finite_gradient_is_dropped_and_counted():
    from door_rl.algos import on_policy

    config = PPOConfig(**TINY, total_env_steps=10_000)
    net = ppo.make_network(config, 3, 2)
    params = net.init(jax.random.PRNGKey(0), 3)
    tx = ppo.make_optimizer(config)
    update = ppo.make_update(config, tx)
    ctx = on_policy.Context(config=config, net=net, sharding=on_policy.Sharding(None, 1), norm=None, make_batch=None)
    T, B = 4, 16  # 64 samples, 4 minibatches of 16
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    batch = {"obs": jax.random.normal(k[0], (T, B, 3)), "action": jax.random.normal(k[1], (T, B, 2)),
             "log_prob": jnp.full((T, B), -2.0), "advantage": jax.random.normal(k[2], (T, B)),
             "target": jnp.zeros((T, B)), "value": jnp.zeros((T, B)), "weight": jnp.ones((T, B))}
    clean = update(ctx, params, tx.init(params), batch, jax.random.PRNGKey(2))
    assert float(clean[2]["nonfinite_steps"]) == 0.0
    poisoned = {**batch, "obs": batch["obs"].at[0, 0, 0].set(jnp.nan)}
    new_params, _, losses = update(ctx, params, tx.init(params), poisoned, jax.random.PRNGKey(2))
    # the poisoned sample lies in one minibatch per epoch: those steps are dropped, the rest taken
    assert float(losses["nonfinite_steps"]) == config.update_epochs
    leaves = jax.tree_util.tree_leaves(new_params)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
    assert not all(np.array_equal(a, b) for a, b in zip(leaves, jax.tree_util.tree_leaves(params)))


def test_gaussian_log_prob_and_entropy_match_the_formulas():
    mean, log_std, x = jnp.array([0.1, -0.3]), jnp.array([-0.5, 0.2]), jnp.array([0.4, 0.0])
    sd = np.exp(np.asarray(log_std))
    ref = np.sum(-0.5 * ((np.asarray(x) - np.asarray(mean)) / sd) ** 2 - np.log(sd) - 0.5 * np.log(2 * np.pi))
    assert float(networks.gaussian_log_prob(mean, log_std, x)) == pytest.approx(ref, abs=1e-5)
    assert float(networks.gaussian_entropy(log_std)) == pytest.approx(np.sum(np.log(sd) + 0.5 * np.log(2 * np.pi * np.e)),
                                                                     abs=1e-5)


def test_entropy_bonus_stops_pushing_the_std_past_its_cap():
    config = PPOConfig(**TINY, entropy_coef=0.01, entropy_max_log_std=0.0)
    net = ppo.make_network(config, 3, 2)
    params = net.init(jax.random.PRNGKey(0), 3)
    batch = {"obs": jnp.ones((4, 3)), "action": jnp.zeros((4, 2)), "log_prob": jnp.zeros(4),
             "advantage": jnp.array([1.0, -1.0, 0.5, -0.5]), "target": jnp.zeros(4)}

    def bonus_grad(log_std):
        p = jax.tree_util.tree_map(lambda x: x, params)
        p["policy"]["log_std"] = jnp.asarray(log_std)
        g = lambda c: jax.grad(lambda q: ppo.ppo_loss(net, q, batch, c)[0])(p)["policy"]["log_std"]
        return np.asarray(g(config)) - np.asarray(g(config.replace(entropy_coef=0.0)))

    # below the cap the bonus lowers the loss by entropy_coef per unit of each log std; above it, not at all
    np.testing.assert_allclose(bonus_grad([-0.5, 1.5]), [-0.01, 0.0], atol=1e-6)
    # the logged entropy is the policy's own, uncapped
    p = jax.tree_util.tree_map(lambda x: x, params)
    p["policy"]["log_std"] = jnp.array([-0.5, 1.5])
    logged = float(ppo.ppo_loss(net, p, batch, config)[1]["entropy"])
    assert logged == pytest.approx(float(networks.gaussian_entropy(jnp.array([-0.5, 1.5]))), abs=1e-5)


def test_running_normalizer_equals_numpy_over_all_batches():
    rng = np.random.default_rng(1)
    batches = [rng.normal(3.0, 2.0, size=(n, 4)) for n in (7, 50, 3)]
    stats = normalizer.init(4)
    for b in batches:
        stats = normalizer.update(stats, jnp.asarray(b))
    allx = np.concatenate(batches)
    np.testing.assert_allclose(np.asarray(stats.mean), allx.mean(0), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(normalizer.std(stats)), allx.std(0, ddof=1), rtol=1e-4)
    z = normalizer.normalize(stats, jnp.asarray(allx[:2]))
    np.testing.assert_allclose(np.asarray(z), (allx[:2] - allx.mean(0)) / allx.std(0, ddof=1), rtol=1e-3, atol=1e-4)


def test_auto_reset_keeps_the_true_final_observation():
    env = envs.make("PointReach", episode_length=3, terminate_on_success=False)
    reset, step, _ = make_batched(env, 2)
    s = jax.jit(reset)(jax.random.PRNGKey(0))
    step = jax.jit(step)
    a = jnp.full((2, 3), 0.5)
    for _ in range(3):
        prev = s
        s = step(s, a)
    assert np.all(np.asarray(s.info["truncation"]) == 1.0)
    # The final observation continues the episode (point moved by 0.05 * 0.5 per axis, unless at the wall)...
    pos_prev = np.asarray(prev.obs[:, :3])
    np.testing.assert_allclose(np.asarray(s.info["final_obs"][:, :3]), np.clip(pos_prev + 0.025, -0.5, 0.5), atol=1e-6)
    # ... while the observation is the fresh episode's.
    assert not np.allclose(np.asarray(s.obs), np.asarray(s.info["final_obs"]))


@pytest.fixture(scope="module")
def tiny_learner():
    config = PPOConfig(**TINY, total_env_steps=64 * 16 * 50)
    learner = training.make_learner(config)
    run = jax.jit(lambda ts: learner.iterate(ts, config.num_iterations))
    return config, learner, run


def test_tiny_ppo_run_learns_to_reach(tiny_learner):
    config, learner, run = tiny_learner
    ts0 = jax.jit(learner.init)(jax.random.PRNGKey(0))
    evaluate = make_evaluator(learner.vec_env.env, learner.policy, 256)
    before = summarize(evaluate(ts0.params, ts0.obs_stats, jax.random.PRNGKey(7)))
    ts, metrics = run(ts0)
    after = summarize(evaluate(ts.params, ts.obs_stats, jax.random.PRNGKey(7)))
    # A random-action policy for comparison, over the same number of steps.
    random_success = random_policy_success_rate(learner.vec_env.env, 256, 200, jax.random.PRNGKey(3))
    assert before["eval/success_rate"] < 0.1 and random_success < 0.15
    assert after["eval/success_rate"] > 0.8, (before, after, random_success)
    assert after["eval/final_distance_mean_m"] < 0.5 * before["eval/final_distance_mean_m"]
    assert np.all(np.isfinite(np.asarray(metrics["loss/total"])))


def test_same_seed_same_metrics():
    config = PPOConfig(**{**TINY, "num_envs": 16}, total_env_steps=16 * 16 * 3)
    key = jax.random.PRNGKey(5)
    # Two independently built and compiled trainings with the same seed.
    train_a = jax.jit(training.make_train(config))
    a = train_a(key)
    b = jax.jit(training.make_train(config))(key)
    for k in a[1]:
        np.testing.assert_array_equal(np.asarray(a[1][k]), np.asarray(b[1][k]), err_msg=k)
    c = train_a(jax.random.PRNGKey(6))
    assert not np.allclose(np.asarray(a[1]["loss/total"]), np.asarray(c[1]["loss/total"]))


@pytest.mark.parametrize("field, value, message", [
    ("num_minibatches", 3, "PPOConfig.num_minibatches"),
    ("gamma", 1.5, r"PPOConfig.gamma must be in \[0, 1\]"),
    ("num_envs", 0, r"PPOConfig.num_envs must be an integer in \[1,"),
    ("lr_schedule", "cosine", "PPOConfig.lr_schedule"),
    ("activation", "gelu", "PPOConfig.activation"),
])
def test_bad_config_is_a_clear_error(field, value, message):
    with pytest.raises(ValueError, match=message):
        PPOConfig(**{**TINY, "total_env_steps": 10_000, field: value})


@pytest.mark.parametrize("field, value, message", [
    ("env_name", "DoorClose", "PPOConfig.env_name must be one of"),
    ("env_overrides", {"episode_lenght": 5}, "unknown EnvConfig field"),
    ("env_overrides", {"episode_length": 0}, "EnvConfig.episode_length"),
])
def test_bad_env_fields_are_a_clear_error_where_the_env_is_built(field, value, message):
    # The learner's config does not know the environments; the layer that builds them checks.
    from door_rl.training import env_spec

    config = PPOConfig(**{**TINY, "total_env_steps": 10_000, field: value})
    with pytest.raises(ValueError, match=message):
        env_spec.check_config(config)
    with pytest.raises(ValueError, match=message):
        env_spec.make_env(config)


def test_bad_run_config_is_a_clear_error():
    with pytest.raises(ValueError, match=r"RunConfig.seeds must be an integer in \[1, 4096\]"):
        RunConfig(seeds=0)
    with pytest.raises(ValueError, match="RunConfig.eval_episodes"):
        RunConfig(eval_episodes=-1)


def test_config_round_trips_through_a_dict():
    c = PPOConfig(**TINY, total_env_steps=5000, env_overrides={"episode_length": 20})
    assert PPOConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown PPOConfig field"):
        PPOConfig.from_dict({**c.to_dict(), "learning_rat": 1.0})


def test_experiment_configs_are_valid():
    """Every experiments/**/*.json loads as `door-rl train --config` reads it (either layout),
    with its env fields and reward weights checked."""
    from pathlib import Path

    from door_rl.algos import registry
    from door_rl.cli import config_file as _config_file
    from door_rl.training import env_spec

    files = sorted((Path(__file__).resolve().parent.parent / "experiments").rglob("*.json"))
    assert len(files) >= 10
    for f in files:
        algo, fields, run = _config_file(f)
        config = registry.config_class(algo or "ppo").from_dict(fields)
        env_spec.check_config(config)
        RunConfig(**run)
