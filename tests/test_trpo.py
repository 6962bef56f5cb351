"""TRPO: conjugate gradient against a direct solve, the Fisher-vector product against the explicit
Hessian of the mean KL, one update inside the trust region, a failed line search keeping the
policy, and a tiny run learning PointReach (CPU, small)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from door_rl import envs
from door_rl.algos import networks, on_policy, trpo
from door_rl.algos.config import TRPOConfig
from door_rl.training import env_spec
from door_rl.training.evaluate import make_evaluator, summarize, random_policy_success_rate

SMALL = dict(env_name="PointReach", num_envs=16, unroll_length=8, total_env_steps=16 * 8, policy_hidden=(16, 16),
             value_hidden=(16, 16), value_minibatches=4, value_epochs=2)


def test_conjugate_gradient_solves_a_random_spd_system():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(20, 20))
    a = m @ m.T / 20 + 0.5 * np.eye(20)  # SPD, condition number ~ 20
    b = rng.normal(size=20)
    x, residual = trpo.conjugate_gradient(lambda v: jnp.asarray(a, jnp.float32) @ v, jnp.asarray(b, jnp.float32),
                                          iters=60, residual_tol=1e-12)
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(a, b), rtol=1e-3, atol=1e-4)
    assert float(residual) < 1e-4 * np.linalg.norm(b)
    assert float(residual) == pytest.approx(np.linalg.norm(b - a @ np.asarray(x, np.float64)), abs=1e-4)

    # The same system with the vector as a pytree gives the same solution.
    def to_tree(v):
        return {"head": v[:5], "rest": v[5:].reshape(3, 5)}

    def from_tree(t):
        return jnp.concatenate([t["head"], t["rest"].reshape(-1)])

    xt, _ = trpo.conjugate_gradient(lambda t: to_tree(jnp.asarray(a, jnp.float32) @ from_tree(t)),
                                    to_tree(jnp.asarray(b, jnp.float32)), iters=60, residual_tol=1e-12)
    np.testing.assert_allclose(np.asarray(from_tree(xt)), np.asarray(x), rtol=1e-4, atol=1e-5)


def test_fisher_vector_product_equals_the_hessian_of_the_mean_kl():
    net = networks.make_actor_critic(3, 2, policy_hidden=(4,), value_hidden=(4,))
    params = net.init(jax.random.PRNGKey(0), 3)
    flat, unravel = ravel_pytree(params["policy"])
    # Away from the small initial output layer, so every parameter moves the distribution.
    flat0 = flat + 0.5 * jax.random.normal(jax.random.PRNGKey(1), flat.shape)
    obs = jax.random.normal(jax.random.PRNGKey(2), (16, 3))
    old_mean, old_log_std = net.distribution({"policy": unravel(flat0)}, obs)

    def mean_kl(theta):
        mean, log_std = net.distribution({"policy": unravel(theta)}, obs)
        return jnp.mean(trpo.diagonal_gaussian_kl(old_mean, old_log_std, mean, log_std))

    assert float(mean_kl(flat0)) == pytest.approx(0.0, abs=1e-6)
    hessian = np.asarray(jax.jit(jax.hessian(mean_kl))(flat0), np.float64)
    v = np.asarray(jax.random.normal(jax.random.PRNGKey(3), flat.shape), np.float64)
    fvp = jax.jit(trpo.fisher_vector_product(mean_kl, flat0, damping=0.1))
    np.testing.assert_allclose(np.asarray(fvp(jnp.asarray(v, jnp.float32))), hessian @ v + 0.1 * v, rtol=1e-4,
                               atol=1e-5)
    # The Fisher matrix is symmetric positive semi-definite (a sanity check of the reference).
    np.testing.assert_allclose(hessian, hessian.T, atol=1e-5)
    assert np.linalg.eigvalsh(hessian).min() > -1e-5


# ----------------------------------------------------------------------------- one update on a synthetic batch
def _setup(config, advantage_of):
    """(jitted update, params, opt_state, batch): actions sampled from the initial policy on random
    observations, advantages `advantage_of(obs, action, mean, log_std)` [T, B]."""
    net = on_policy.make_network(config, 3, 2)
    params = net.init(jax.random.PRNGKey(0), 3)
    # A policy that already depends on the observation (the initial output layer is nearly 0).
    params["policy"]["mean"]["out"]["kernel"] = 30.0 * params["policy"]["mean"]["out"]["kernel"]
    k_obs, k_act, k_val = jax.random.split(jax.random.PRNGKey(1), 3)
    T, B = config.unroll_length, config.num_envs
    obs = jax.random.normal(k_obs, (T, B, 3))
    mean, log_std = net.distribution(params, obs)
    action, log_prob = networks.sample_action(k_act, mean, log_std)
    target = jax.random.normal(k_val, (T, B)) + obs[..., 0]
    batch = {"obs": obs, "action": action, "log_prob": log_prob, "advantage": advantage_of(obs, action, mean, log_std),
             "target": target, "value": net.value_of(params, obs), "weight": jnp.ones((T, B))}
    ctx = on_policy.Context(config=config, net=net, sharding=on_policy.Sharding(None, 1), norm=lambda s, o: o,
                            make_batch=None)
    algo = trpo.algorithm(config)
    update = jax.jit(lambda p, o, b, k: algo.update(ctx, p, o, b, k))
    return net, update, params, algo.init_opt(params), batch


def _measured(net, old, new, batch, normalize=True):
    """(mean KL(old || new), surrogate(new) − surrogate(old)) written out in numpy."""
    obs, action = batch["obs"].reshape(-1, 3), batch["action"].reshape(-1, 2)
    m0, ls0 = (np.asarray(x, np.float64) for x in net.distribution(old, obs))
    m1, ls1 = (np.asarray(x, np.float64) for x in net.distribution(new, obs))
    kl = np.sum(ls1 - ls0 + (np.exp(2 * ls0) + (m0 - m1) ** 2) / (2 * np.exp(2 * ls1)) - 0.5, axis=-1).mean()
    a = np.asarray(batch["advantage"], np.float64).reshape(-1)
    if normalize:
        a = (a - a.mean()) / (a.std() + 1e-8)
    act = np.asarray(action, np.float64)

    def log_prob(m, ls):
        return np.sum(-0.5 * ((act - m) / np.exp(ls)) ** 2 - ls, axis=-1)

    old_lp = log_prob(m0, ls0)
    return kl, np.mean(np.exp(log_prob(m1, ls1) - old_lp) * a) - np.mean(a)


@pytest.mark.parametrize("fvp_subsample", [1.0, 0.25])
def test_one_update_stays_in_the_trust_region_and_improves_the_surrogate(fvp_subsample):
    config = TRPOConfig(**SMALL, fvp_subsample=fvp_subsample)
    # Advantages that reward the first action dimension and penalise the second's distance from 0.3.
    net, update, params, opt_state, batch = _setup(
        config, lambda obs, a, m, ls: a[..., 0] - (a[..., 1] - 0.3) ** 2 + 0.1 * obs[..., 1])
    new, _, losses = update(params, opt_state, batch, jax.random.PRNGKey(4))
    kl, improvement = _measured(net, params, new, batch)
    assert float(losses["step_accepted"]) == 1.0, losses
    assert 0.0 < kl <= config.max_kl * (1 + 1e-3), (kl, losses)
    assert kl > 0.3 * config.max_kl  # a real step, not a vanishing one
    assert improvement > 0.0
    assert float(losses["kl"]) == pytest.approx(kl, rel=1e-3)
    assert float(losses["surrogate_improvement"]) == pytest.approx(improvement, rel=1e-2)
    assert 0 <= float(losses["backtracks"]) < config.backtrack_iters
    assert float(losses["xHx"]) > 0 and np.isfinite(float(losses["cg_residual"]))
    assert float(losses["entropy"]) == pytest.approx(float(networks.gaussian_entropy(new["policy"]["log_std"])))
    # The value function moved towards the targets.
    v_loss = lambda p: float(jnp.mean(0.5 * (net.value_of(p, batch["obs"]) - batch["target"]) ** 2))  # noqa: E731
    assert v_loss(new) < v_loss(params)


def test_a_failed_line_search_keeps_the_policy_bit_for_bit():
    # Advantages rewarding actions near the mean shrink the std; the quadratic model of the KL in
    # log std (s²) underestimates the true one (s + e^{-2s}/2 − 1/2) for s < 0, so the full step
    # sized for δ = 1 overshoots it (measured: mean KL 7.8, and the surrogate falls by 0.02), and
    # with a single try the search fails. (With 10 tries the 4th, 0.8³ of it, is accepted.)
    advantage = lambda obs, a, m, ls: -jnp.sum(((a - m) / jnp.exp(ls)) ** 2, axis=-1)  # noqa: E731
    config = TRPOConfig(**SMALL, max_kl=1.0, backtrack_iters=1, cg_damping=0.01)
    net, update, params, opt_state, batch = _setup(config, advantage)
    new, new_opt_state, losses = update(params, opt_state, batch, jax.random.PRNGKey(4))
    assert float(losses["step_accepted"]) == 0.0, losses
    assert float(losses["backtracks"]) == 1.0 and float(losses["kl"]) == 0.0
    for a, b in zip(jax.tree_util.tree_leaves(params["policy"]), jax.tree_util.tree_leaves(new["policy"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The value function is fitted all the same.
    assert not np.array_equal(np.asarray(ravel_pytree(params["value"])[0]), np.asarray(ravel_pytree(new["value"])[0]))
    # The rejected step was a finite one (the search failed on its tests, not on a broken step).
    assert float(losses["xHx"]) > 0 and np.isfinite(float(losses["cg_residual"])), losses


# ----------------------------------------------------------------------------- learning
def test_tiny_trpo_run_learns_to_reach():
    # Measured (seed 0, CPU): deterministic success 0.00 before, 1.00 after 100 iterations
    # (102,400 steps); a uniformly random policy 0.013. Final distance 0.66 m -> 0.03 m.
    config = TRPOConfig(env_name="PointReach", num_envs=64, unroll_length=16, total_env_steps=64 * 16 * 100,
                        policy_hidden=(64, 64), value_hidden=(64, 64), value_minibatches=4, value_epochs=5)
    env = envs.make("PointReach", max_worlds=config.num_envs)
    learner = on_policy.make_learner(config, env_spec.vec_env(env, config.num_envs), trpo.algorithm(config))
    ts0 = jax.jit(learner.init)(jax.random.PRNGKey(0))
    ts, metrics = jax.jit(lambda ts: learner.iterate(ts, config.num_iterations))(ts0)
    evaluate = make_evaluator(env, learner.policy, 256)
    before = summarize(evaluate(ts0.params, ts0.obs_stats, jax.random.PRNGKey(7)))
    after = summarize(evaluate(ts.params, ts.obs_stats, jax.random.PRNGKey(7)))
    # A random-action policy for comparison, over the same number of steps.
    random_success = random_policy_success_rate(env, 256, 200, jax.random.PRNGKey(3))
    print(f"success before {before['eval/success_rate']:.3f}, after {after['eval/success_rate']:.3f}, "
          f"random {random_success:.3f}")
    assert before["eval/success_rate"] < 0.1 and random_success < 0.15
    assert after["eval/success_rate"] > 0.8, (before, after, random_success)
    assert after["eval/final_distance_mean_m"] < 0.5 * before["eval/final_distance_mean_m"]
    accepted = np.asarray(metrics["loss/step_accepted"])
    assert accepted.mean() > 0.5
    assert np.all(np.asarray(metrics["loss/kl"]) <= config.max_kl * (1 + 1e-3))
    for k in ("loss/value", "loss/xHx", "loss/entropy", "loss/cg_residual"):
        assert np.all(np.isfinite(np.asarray(metrics[k]))), k
