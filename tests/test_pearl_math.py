"""PEARL maths against hand-computed values; gradient routing; context variants; buffers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.pearl import buffers
from mjx_pih.pearl.context import (
    Transition,
    context_features,
    context_signal,
    reward_signal,
)
from mjx_pih.pearl.losses import make_losses
from mjx_pih.pearl.networks import make_networks, sample_action
from mjx_pih.pearl.posterior import (
    Gaussian,
    kl_to_prior,
    log_density,
    product_of_gaussians,
    sample,
)


def test_product_of_two_gaussians_by_hand():
    # N(1, 1) · N(3, 3): precision 1 + 1/3 = 4/3 → σ² = 0.75, μ = 0.75 (1/1 + 3/3) = 1.5.
    post = product_of_gaussians(jnp.array([[1.0], [3.0]]), jnp.array([[1.0], [3.0]]))
    np.testing.assert_allclose(post.variance, [0.75], rtol=1e-6)
    np.testing.assert_allclose(post.mean, [1.5], rtol=1e-6)


def test_single_factor_posterior_is_the_factor():
    post = product_of_gaussians(jnp.array([[0.3, -2.0]]), jnp.array([[0.2, 5.0]]))
    np.testing.assert_allclose(post.mean, [0.3, -2.0], rtol=1e-6)
    np.testing.assert_allclose(post.variance, [0.2, 5.0], rtol=1e-6)


def test_variance_clamp_at_1e_minus_7():
    # A zero-variance factor is clamped to 1e-7 and dominates: μ ≈ its mean, σ² ≈ 1e-7.
    post = product_of_gaussians(jnp.array([[2.0], [-1.0]]), jnp.array([[0.0], [1.0]]))
    np.testing.assert_allclose(post.variance, [1.0 / (1e7 + 1.0)], rtol=1e-5)
    np.testing.assert_allclose(post.mean, [(2.0 * 1e7 - 1.0) / (1e7 + 1.0)], rtol=1e-5)
    assert np.all(np.isfinite(np.asarray(post.mean)))


def test_mask_ignores_factors_and_empty_is_prior():
    mean = jnp.array([[1.0], [3.0], [100.0]])
    var = jnp.array([[1.0], [3.0], [0.01]])
    post = product_of_gaussians(mean, var, mask=jnp.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(post.mean, [1.5], rtol=1e-6)
    empty = product_of_gaussians(mean, var, mask=jnp.zeros(3))
    np.testing.assert_allclose(empty.mean, [0.0])
    np.testing.assert_allclose(empty.variance, [1.0])


def test_kl_to_prior_by_hand():
    # 0.5 [(1 + 1 - 1 - 0) + (0.5 + 0 - 1 - log 0.5)] = 0.59657
    kl = kl_to_prior(Gaussian(jnp.array([1.0, 0.0]), jnp.array([1.0, 0.5])))
    assert float(kl) == pytest.approx(0.5 * (1.0 + (0.5 - 1.0 - np.log(0.5))), rel=1e-6)
    assert float(kl_to_prior(Gaussian(jnp.zeros(5), jnp.ones(5)))) == pytest.approx(0.0)


def test_log_density_and_sampling():
    post = Gaussian(jnp.array([1.0, -1.0]), jnp.array([4.0, 0.25]))
    z = jnp.array([3.0, -1.5])
    expected = sum(-0.5 * ((zi - m) ** 2 / v + np.log(2 * np.pi * v))
                   for zi, m, v in [(3.0, 1.0, 4.0), (-1.5, -1.0, 0.25)])
    assert float(log_density(z, post)) == pytest.approx(expected, rel=1e-6)
    draws = sample(jax.random.PRNGKey(0), Gaussian(jnp.ones((20000, 2)), jnp.full((20000, 2), 4.0)))
    np.testing.assert_allclose(np.mean(draws, 0), [1.0, 1.0], atol=0.05)
    np.testing.assert_allclose(np.std(draws, 0), [2.0, 2.0], atol=0.05)


def test_tanh_gaussian_log_prob_change_of_variables():
    mean, log_std = jnp.array([[0.3]]), jnp.array([[-0.5]])
    action, log_prob = sample_action(jax.random.PRNGKey(3), mean, log_std)
    pre = np.arctanh(float(action[0, 0]))
    std = np.exp(-0.5)
    expected = (-0.5 * ((pre - 0.3) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
                - np.log(1 - np.tanh(pre) ** 2))
    assert float(log_prob[0]) == pytest.approx(expected, rel=1e-4)


def _transitions(tasks=3, n=5, obs=3, act=3, seed=0):
    k = jax.random.split(jax.random.PRNGKey(seed), 6)
    return Transition(
        obs=jax.random.normal(k[0], (tasks, n, obs)),
        action=jax.random.uniform(k[1], (tasks, n, act), minval=-1, maxval=1),
        reward=-jnp.abs(jax.random.normal(k[2], (tasks, n))),
        motion=jax.random.normal(k[3], (tasks, n)),
        next_obs=jax.random.normal(k[4], (tasks, n, obs)),
        done=jnp.zeros((tasks, n)))


def test_variants_differ_exactly_in_context_signal_and_reward():
    t = _transitions()
    for variant, ctx, rew in [("OP", t.reward, t.reward), ("MP", t.motion, t.reward),
                              ("MR", t.motion, t.motion)]:
        np.testing.assert_array_equal(context_signal(variant, t), ctx)
        np.testing.assert_array_equal(reward_signal(variant, t), rew)
        feats = context_features(variant, t, obs_scale=2.0, signal_scale=10.0)
        np.testing.assert_allclose(feats[..., -1], ctx * 10.0)
        np.testing.assert_allclose(feats[..., :3], t.obs * 2.0)
        np.testing.assert_allclose(feats[..., 3:6], t.action)
        np.testing.assert_allclose(feats[..., 6:9], t.next_obs * 2.0)
    with pytest.raises(ValueError, match="unknown context variant"):
        context_signal("XP", t)


@pytest.fixture(scope="module")
def setup():
    nets = make_networks(latent_size=2, action_size=3)
    params = nets.init(jax.random.PRNGKey(0), 3, 3, 10)
    losses = make_losses(nets, gamma=0.99, kl_weight=0.1, target_entropy=-3.0)
    t = _transitions()
    context = context_features("MP", t, 1.0, 1.0)
    return nets, params, losses, t, context


def _norm(tree):
    return float(sum(jnp.sum(jnp.abs(x)) for x in jax.tree.leaves(tree)))


@pytest.mark.slow
def test_encoder_gradient_only_from_critic_and_kl(setup):
    _nets, params, (posterior, critic_loss, actor_loss, alpha_loss, _, _), t, context = setup
    key = jax.random.PRNGKey(1)

    def critic(enc):
        return critic_loss({"encoder": enc, "q": params["q"]}, params["q"], params["policy"],
                           jnp.zeros(()), context, t, key)[0]

    def actor(enc):
        z = sample(key, posterior(enc, context))
        return actor_loss(params["policy"], params["q"], jnp.zeros(()), t.obs, z, key)[0]

    def temperature(enc):
        z = sample(key, posterior(enc, context))
        log_prob = actor_loss(params["policy"], params["q"], jnp.zeros(()), t.obs, z,
                              key)[1]["log_prob"]
        return alpha_loss(jnp.float32(0.3), log_prob)

    assert _norm(jax.grad(critic)(params["encoder"])) > 1e-6
    assert _norm(jax.grad(actor)(params["encoder"])) == 0.0
    assert _norm(jax.grad(temperature)(params["encoder"])) == 0.0
    # The actor loss does train the policy.
    z = sample(key, posterior(params["encoder"], context))
    g = jax.grad(lambda p: actor_loss(p, params["q"], jnp.zeros(()), t.obs, z, key)[0])(
        params["policy"])
    assert _norm(g) > 1e-6


def test_v_network_form_routes_gradients():
    """oyster's form: the Q target comes from the target V; V's loss trains V only."""
    nets = make_networks(latent_size=2, action_size=3)
    params = nets.init(jax.random.PRNGKey(0), 3, 3, 10, value=True)
    posterior, critic_loss, _, _, value_loss, _ = make_losses(
        nets, gamma=0.99, kl_weight=0.1, target_entropy=-3.0, sac_form="v_network")
    t = _transitions()
    context = context_features("MP", t, 1.0, 1.0)
    key = jax.random.PRNGKey(3)
    shifted = jax.tree.map(lambda x: x + 0.1, params["v"])
    loss = lambda tv: critic_loss({"encoder": params["encoder"], "q": params["q"]}, tv,
                                  params["policy"], jnp.zeros(()), context, t, key)[0]
    assert float(loss(shifted)) != float(loss(params["v"]))  # the target V is used
    z = sample(key, posterior(params["encoder"], context))
    g_v = jax.grad(lambda v: value_loss(v, params["q"], params["policy"], jnp.zeros(()),
                                        t.obs, z, key)[0])(params["v"])
    assert _norm(g_v) > 1e-6

    def through_encoder(enc):
        z = sample(key, posterior(enc, context))
        return value_loss(params["v"], params["q"], params["policy"], jnp.zeros(()), t.obs,
                          z, key)[0]

    assert _norm(jax.grad(through_encoder)(params["encoder"])) == 0.0


def test_kl_term_pulls_encoder(setup):
    _nets, params, (posterior, critic_loss, *_), t, context = setup
    metrics = critic_loss(params, params["q"], params["policy"], jnp.zeros(()), context, t,
                          jax.random.PRNGKey(2))[1]
    post = posterior(params["encoder"], context)
    np.testing.assert_allclose(metrics["kl"], jnp.sum(kl_to_prior(post)), rtol=1e-5)


def test_buffers_ring_and_sample():
    buf = buffers.init({"x": jnp.zeros(2)}, num_tasks=3, capacity=4)
    for i in range(3):  # 6 transitions into capacity 4: wraps
        batch = {"x": jnp.full((3, 2, 2), float(i)) + jnp.arange(3.0)[:, None, None] * 10}
        buf = buffers.add(buf, batch)
    assert int(buf.size) == 4 and int(buf.insert) == 2
    np.testing.assert_array_equal(buf.data["x"][0, :, 0], [2.0, 2.0, 1.0, 1.0])
    got = buffers.sample(buf, jax.random.PRNGKey(0), jnp.array([2, 0]), 50)
    assert got["x"].shape == (2, 50, 2)
    assert set(np.unique(got["x"][0, :, 0])) <= {21.0, 22.0}  # only task 2's entries
    assert set(np.unique(got["x"][1, :, 0])) <= {1.0, 2.0}
    with pytest.raises(ValueError, match="capacity"):
        buffers.add(buf, {"x": jnp.zeros((3, 5, 2))})


def test_buffer_windows_are_aligned_runs_of_one_task():
    """sample_window: per task one run k·w … (k+1)·w − 1 of that task's entries, every
    full run drawn (12 entries, windows of 4: runs starting at 0, 4, 8)."""
    data = {"x": jnp.arange(2 * 12.0).reshape(2, 12) + jnp.array([[0.0], [100.0]])}
    buf = buffers.filled(data)
    starts = set()
    for i in range(40):
        got = np.asarray(buffers.sample_window(buf, jax.random.PRNGKey(i), jnp.array([1, 0]),
                                               4)["x"])
        assert got.shape == (2, 4)
        np.testing.assert_array_equal(np.diff(got, axis=1), 1.0)  # consecutive entries
        assert got[0, 0] >= 100 and got[1, 0] < 100  # task 1's, then task 0's
        assert got[1, 0] % 4 == 0
        starts.add(int(got[1, 0]))
    assert starts == {0, 4, 8}
