"""OOD latent ascent: L_OOD, its gradient, the jitted loop, the NumPy twin, and the probe."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.deploy import ood as np_ood
from mjx_pih.ood_config import OODConfig
from mjx_pih.pearl import ood
from mjx_pih.pearl.adaptation import NEVER, adapt
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.networks import ContextEncoder
from mjx_pih.pearl.posterior import product_of_gaussians
from mjx_pih.pearl.train import make_trainer
from mjx_pih.probe import PointConfig, PointGoalEnv

SMALL = {"envs_per_task": 2, "grad_steps": 2, "batch_size": 16, "context_batch": 8,
         "replay_capacity": 400, "hidden": (16, 16), "num_train_tasks": 2, "meta_batch": 2}


@pytest.mark.parametrize("field, value", [
    ("samples", 0), ("samples", -3), ("step_budget", 0), ("grad_steps", 0),
    ("alpha_1", 0.0), ("alpha_2", -1.0), ("alpha_3", float("nan")), ("learning_rate", 0.0),
    ("samples", 2.5), ("baseline", 1), ("prob_form", "logs"), ("posterior_context", 0),
    ("alpha_2_decay", 0.0), ("alpha_2_decay", 1.5), ("alpha_2_decay", float("inf")),
    ("alpha_2_decay", True),
])
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"OODConfig.{field}"):
        OODConfig(**{field: value})


def test_budget_must_leave_a_round():
    with pytest.raises(ValueError, match="step_budget"):
        OODConfig(samples=100, step_budget=120).rounds(50)
    assert OODConfig(samples=100, step_budget=375).rounds(50) == 3


def test_alpha_2_decays_per_round():
    config = OODConfig(alpha_2=2.0, alpha_2_decay=0.5)
    assert [config.alpha_2_at(r) for r in range(3)] == [2.0, 1.0, 0.5]
    assert OODConfig(alpha_2=2.0).alpha_2_at(40) == 2.0  # the default keeps α₂
    weights = ood.weights_of(config)
    for r in range(3):
        np.testing.assert_allclose(float(ood.round_weights(weights, jnp.int32(r)).alpha_2),
                                   config.alpha_2_at(r), rtol=1e-6)
    np.testing.assert_allclose(float(ood.round_weights(weights, 2).alpha_3), config.alpha_3,
                               rtol=1e-6)


def _linear_encoder(mean, variance):
    """A one-layer encoder (no hidden layer) whose every factor is N(mean, variance)."""
    encoder = ContextEncoder(latent_size=1, hidden=())
    init = encoder.init(jax.random.PRNGKey(0), jnp.zeros((1, 2)))
    pre = math.log(math.expm1(variance))  # softplus⁻¹
    dense = {"kernel": jnp.zeros((2, 2)), "bias": jnp.array([mean, pre])}
    params = {"params": {"MLP_0": {"Dense_0": dense}}}
    assert jax.tree.structure(params) == jax.tree.structure(init)
    return encoder, params


def test_loss_against_hand_computed_value():
    encoder, params = _linear_encoder(0.3, 0.5)
    config = OODConfig(alpha_1=1.0, alpha_2=0.1, alpha_3=2.0, prob_form="density")
    context = jnp.zeros((2, 2))
    z, m = jnp.array([[0.3], [0.8]]), jnp.array([1.0, -2.0])
    loss, (post, terms) = ood.ood_loss(params, encoder.apply, context, z, m, jnp.array([0.1]),
                                       config)
    # Two factors N(0.3, 0.5): posterior N(0.3, 0.25).
    var, mu = 0.25, 0.3
    density = [math.exp(-(zn - mu) ** 2 / (2 * var)) / math.sqrt(2 * math.pi * var)
               for zn in (0.3, 0.8)]
    expected = -(density[0] * 1.0 + density[1] * -2.0) + 0.1 / var + 2.0 * (mu - 0.1) ** 2
    np.testing.assert_allclose(float(loss), expected, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(post.variance), [var], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(terms), [expected - 0.1 / var - 2.0 * 0.2**2,
                                                   0.1 / var, 2.0 * 0.2**2], rtol=1e-6)
    # A masked transition counts in no term: one factor N(0.3, 0.5) and the first sample.
    masked, _ = ood.ood_loss(params, encoder.apply, context, z, m, jnp.array([0.1]), config,
                             mask=jnp.array([1.0, 0.0]))
    alone = -1.0 / math.sqrt(2 * math.pi * 0.5) + 0.1 / 0.5 + 2.0 * 0.2**2
    np.testing.assert_allclose(float(masked), alone, rtol=1e-6)
    # The baseline: m − mean(m) = (1.5, −1.5) in the first term.
    centred, _ = ood.ood_loss(params, encoder.apply, context, z, m, jnp.array([0.1]),
                              dataclasses.replace(config, baseline=True))
    expected = -(density[0] * 1.5 + density[1] * -1.5) + 0.1 / var + 2.0 * (mu - 0.1) ** 2
    np.testing.assert_allclose(float(centred), expected, rtol=1e-6, atol=1e-6)  # float32


def test_log_and_normalised_prob_forms_against_hand_computed_values():
    encoder, params = _linear_encoder(0.3, 0.5)
    context = jnp.zeros((2, 2))
    z, m = jnp.array([[0.3], [0.8]]), jnp.array([1.0, -2.0])
    var, mu = 0.25, 0.3  # two factors N(0.3, 0.5)
    log_p = [-(zn - mu) ** 2 / (2 * var) - 0.5 * math.log(2 * math.pi * var)
             for zn in (0.3, 0.8)]
    rest = 0.1 / var + 2.0 * (mu - 0.1) ** 2
    share = [math.exp(lp) / sum(math.exp(x) for x in log_p) for lp in log_p]
    for form, prob in (("log", log_p), ("normalised", share)):
        config = OODConfig(alpha_1=1.5, alpha_2=0.1, alpha_3=2.0, prob_form=form)
        loss, _ = ood.ood_loss(params, encoder.apply, context, z, m, jnp.array([0.1]), config)
        expected = -1.5 * (prob[0] * 1.0 + prob[1] * -2.0) + rest
        np.testing.assert_allclose(float(loss), expected, rtol=1e-6)
    # The posterior from the first transition alone, N(0.3, 0.5), and both samples counted.
    config = OODConfig(alpha_1=1.0, alpha_2=0.1, alpha_3=2.0, prob_form="density")
    loss, _ = ood.ood_loss(params, encoder.apply, context, z, m, jnp.array([0.1]), config,
                           mask=jnp.array([1.0, 0.0]), sample_mask=jnp.ones(2))
    density = [math.exp(-(zn - mu) ** 2 / (2 * 0.5)) / math.sqrt(2 * math.pi * 0.5)
               for zn in (0.3, 0.8)]
    expected = -(density[0] - 2.0 * density[1]) + 0.1 / 0.5 + 2.0 * 0.2**2
    np.testing.assert_allclose(float(loss), expected, rtol=1e-6)


def test_normalised_weights_still_pull_a_posterior_far_from_its_samples():
    # Posterior N(0, 1e-3): samples at 0.5 and 0.52 lie ~16 σ away, log-density −125 and
    # −135: their density underflows in float32, their ratio (e^−10) does not.
    encoder, params = _linear_encoder(0.0, 2e-3)
    context, z, m = jnp.zeros((2, 2)), jnp.array([[0.5], [0.52]]), jnp.array([0.0, 1.0])

    def mean_grad(form):
        config = OODConfig(alpha_2=1e-9, alpha_3=1e-9, prob_form=form)
        grads = jax.grad(lambda p: ood.ood_loss(p, encoder.apply, context, z, m,
                                                jnp.zeros(1), config)[0])(params)
        return float(grads["params"]["MLP_0"]["Dense_0"]["bias"][0])

    assert mean_grad("density") == 0.0
    assert mean_grad("normalised") < 0.0  # descent raises μ, towards the sample of higher m


def test_a_huge_density_leaves_the_other_forms_gradients_finite():
    # 100 factors N(0.3, 1e-7) in each of 10 latent dims: log-density ~94 at the mean,
    # whose exp overflows float32; the "log" and "normalised" forms must not see it.
    latent = 10
    encoder = ContextEncoder(latent_size=latent, hidden=())
    params = {"params": {"MLP_0": {"Dense_0": {
        "kernel": jnp.zeros((2, 2 * latent)),
        "bias": jnp.concatenate([jnp.full(latent, 0.3), jnp.full(latent, -30.0)])}}}}
    context, z = jnp.zeros((100, 2)), jnp.full((2, latent), 0.3) + jnp.array([[0.0], [1e-6]])
    m = jnp.array([1.0, -1.0])
    for form in ("log", "normalised"):
        config = OODConfig(alpha_2=1e-9, prob_form=form)
        grads = jax.grad(lambda p, c=config: ood.ood_loss(p, encoder.apply, context, z, m,
                                                          jnp.zeros(latent), c)[0])(params)
        assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves(grads)), form


def test_masks_of_another_length_are_refused_on_both_sides():
    encoder, params = _linear_encoder(0.3, 0.5)
    context, mask = jnp.zeros((3, 2)), jnp.ones(3)  # 3 context rows, 2 samples
    z, m = jnp.array([[0.3], [0.8]]), jnp.array([1.0, -2.0])
    config = OODConfig()
    with pytest.raises(ValueError, match="sample_mask"):
        ood.ood_loss(params, encoder.apply, context, z, m, jnp.zeros(1), config, mask=mask)
    with pytest.raises(ValueError, match="sample_mask"):
        np_ood.ood_loss_and_grad(_layers(params), context, z, m, np.zeros(1), config, mask)
    # with its own sample mask the same call runs
    ood.ood_loss(params, encoder.apply, context, z, m, jnp.zeros(1), config, mask=mask,
                 sample_mask=jnp.ones(2))
    opt = ood.optimizer(config).init(params)
    with pytest.raises(ValueError, match="next_mask"):
        ood.round_update(encoder.apply, config, params, opt, context[:2], z, m, jnp.zeros(1),
                         mask[:2], next_context=context)
    with pytest.raises(ValueError, match="next_mask"):
        np_ood.round_update(_layers(params), np_ood.Adam(_layers(params), 1e-3), context[:2],
                            z, m, np.zeros(1), config, mask[:2], next_context=context)


def _mlp_encoder(key, feat=5, latent=2, hidden=(8, 8)):
    encoder = ContextEncoder(latent, hidden)
    return encoder, encoder.init(key, jnp.zeros((1, feat)))


def test_gradient_moves_the_mean_towards_high_m_samples():
    encoder, params = _mlp_encoder(jax.random.PRNGKey(1))
    context = jax.random.normal(jax.random.PRNGKey(2), (40, 5))
    post = product_of_gaussians(*encoder.apply(params, context))
    sigma = jnp.sqrt(post.variance)
    # Samples one σ either side of the mean along dim 0: those on the + side moved to the hole.
    side = jnp.where(jnp.arange(40) % 2 == 0, 1.0, -1.0)
    z = post.mean + side[:, None] * sigma * jnp.array([1.0, 0.0])
    m = side * 1.0
    config = OODConfig(alpha_2=1e-6, alpha_3=1e-6, learning_rate=1e-3, grad_steps=5)
    opt = ood.optimizer(config).init(params)
    _, _, new, _ = ood.round_update(encoder.apply, config, params, opt, context, z, m, post.mean)
    shift = np.asarray(new.mean - post.mean)
    assert shift[0] > 0.1 * float(sigma[0]), shift
    assert abs(shift[1]) < shift[0], shift
    # With the signs of m swapped the mean goes the other way.
    _, _, away, _ = ood.round_update(encoder.apply, config, params, opt, context, z, -m,
                                     post.mean)
    assert float(away.mean[0] - post.mean[0]) < -0.1 * float(sigma[0])


@pytest.fixture(scope="module")
def small_loop():
    """An untrained agent on the point probe, and one jitted loop that counts its traces."""
    def build(success_radius):
        env = PointGoalEnv(PointConfig(episode_length=5, success_radius=success_radius))
        tasks = env.tasks(2)
        trainer = make_trainer(env, PearlConfig(variant="MP", **SMALL), tasks)
        return trainer, jax.jit(trainer.init)(jax.random.PRNGKey(0)).params

    config = OODConfig(samples=4, step_budget=5 + 3 * 4, grad_steps=2, learning_rate=1e-2)
    traces = []
    loops = {}
    for name, radius in (("never", 1e-9), ("always", 100.0)):
        trainer, params = build(radius)

        def run(p, tasks, key, trainer=trainer):
            traces.append(1)
            return ood.ood_adapt(trainer, p, tasks, key, config, trials_per_task=3)

        loops[name] = (jax.jit(run), params, trainer)
    return loops, traces, config


def test_loop_traced_once_for_any_task_set(small_loop):
    loops, traces, config = small_loop
    run, params, _ = loops["never"]
    before = len(traces)
    for seed in range(3):
        tasks = PointGoalEnv().tasks(2, seed=seed)
        result = run(params, jnp.asarray(tasks), jax.random.PRNGKey(seed))
    assert len(traces) - before == 1
    total = ood.total_steps(config, 5)
    assert result.first_success.shape == (6,)
    assert np.all(np.asarray(result.first_success) == NEVER)  # never solved
    assert result.mean_path.shape == (6, config.rounds(5) + 1, 2)
    assert result.loss_terms.shape == (6, config.rounds(5), 2, 3)  # first / last step
    # Unsolved trials keep updating their posterior every round.
    steps = np.abs(np.diff(np.asarray(result.mean_path), axis=1)).sum(-1)
    assert np.all(steps > 0)
    assert np.all(np.asarray(ood.success_curve(result, total)) == 0.0)
    # a curve asked for more steps than were run still counts no failed trial
    assert np.all(np.asarray(ood.success_curve(result, total + 100)) == 0.0)


def test_trials_stop_at_success_and_count_once(small_loop):
    loops, _, config = small_loop
    run, params, _ = loops["always"]
    result = run(params, jnp.asarray(PointGoalEnv().tasks(2)), jax.random.PRNGKey(0))
    # Every step succeeds: each trial's first success is step 1, not a later one.
    np.testing.assert_array_equal(np.asarray(result.first_success), 1)
    path = np.asarray(result.mean_path)
    np.testing.assert_array_equal(path, np.broadcast_to(path[:, :1], path.shape))  # frozen
    curve = np.asarray(ood.success_curve(result, ood.total_steps(config, 5)))
    np.testing.assert_array_equal(curve, 1.0)


def test_a_sweep_of_weights_in_one_program_equals_separate_runs(small_loop):
    loops, _, config = small_loop
    _, params, trainer = loops["never"]
    tasks, key = jnp.asarray(PointGoalEnv().tasks(2)), jax.random.PRNGKey(5)
    other = dataclasses.replace(config, alpha_1=3.0, alpha_3=0.2, learning_rate=1e-3,
                                baseline=True)
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), ood.weights_of(config),
                           ood.weights_of(other))
    swept = jax.jit(jax.vmap(lambda w: ood.ood_adapt(trainer, params, tasks, key, config, 3,
                                                     weights=w)))(stacked)
    for i, setting in enumerate((config, other)):
        alone = jax.jit(lambda s=setting: ood.ood_adapt(trainer, params, tasks, key, s, 3))()
        np.testing.assert_allclose(np.asarray(swept.mean_path[i]), np.asarray(alone.mean_path),
                                   rtol=1e-5, atol=1e-6)
    assert not np.allclose(np.asarray(swept.mean_path[0]), np.asarray(swept.mean_path[1]))


def test_sampled_and_explored_contexts_start_each_round_at_the_sampling_posterior(small_loop):
    loops, _, config = small_loop
    _, params, trainer = loops["never"]
    tasks, key = jnp.asarray(PointGoalEnv().tasks(2)), jax.random.PRNGKey(6)
    settings = [dataclasses.replace(config, posterior_context=c)
                for c in ("round", "sampled", "explored")]
    settings.append(dataclasses.replace(config, posterior_context="sampled", alpha_2=0.3,
                                        alpha_2_decay=0.5))
    stacked = jax.tree.map(lambda *w: jnp.stack(w), *[ood.weights_of(c) for c in settings])
    out = jax.jit(jax.vmap(lambda w: ood.ood_adapt(trainer, params, tasks, key, config, 3,
                                                   weights=w)))(stacked)
    anchor_first = np.asarray(out.loss_terms)[:, :, :, 0, 2]  # (setting, trial, round)
    # L_OOD's posterior at a round's first step is the one its zₙ were drawn from: μ = μᵢ
    np.testing.assert_allclose(anchor_first[1:], 0.0, atol=1e-9)
    assert np.all(anchor_first[0] > 0)  # the round's own transitions give another posterior
    # ... so its width term is α₂ of that round times Σ 1/σ² of the sampling posterior
    width_first = np.asarray(out.loss_terms)[:, :, :, 0, 1]
    precision = np.sum(1.0 / np.asarray(out.variance_path)[:, :, :-1], axis=-1)
    for i in (1, 3):
        alpha_2 = np.array([settings[i].alpha_2_at(r) for r in range(config.rounds(5))])
        np.testing.assert_allclose(width_first[i], alpha_2 * precision[i], rtol=1e-5)


# --- the NumPy twin ------------------------------------------------------------------------

def _layers(params):
    dense = params["params"]["MLP_0"]
    return [(np.asarray(dense[f"Dense_{i}"]["kernel"], np.float64),
             np.asarray(dense[f"Dense_{i}"]["bias"], np.float64)) for i in range(len(dense))]


def _round_data(seed, n=30, feat=5, latent=2):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(n, feat)), rng.normal(size=(n, latent)) * 0.3,
            rng.uniform(-2, 2, n), rng.normal(size=latent) * 0.1,
            (rng.uniform(size=n) > 0.2).astype(np.float64))


@pytest.mark.slow
def test_numpy_backward_pass_matches_jax_grad():
    config = OODConfig(alpha_1=1.3, alpha_2=0.02, alpha_3=0.7)
    with jax.enable_x64(True):
        encoder, params = _mlp_encoder(jax.random.PRNGKey(3))
        params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64) * 1.5, params)
        cases = [(0, False, False, "density"), (1, True, False, "density"),
                 (2, True, True, "density"), (3, True, False, "log"),
                 (4, True, True, "log"), (5, False, False, "normalised"),
                 (6, True, True, "normalised")]
        for seed, masked, baseline, form in cases:
            context, z, m, anchor, mask = _round_data(seed)
            mask = mask if masked else None
            config = dataclasses.replace(config, baseline=baseline, prob_form=form)
            # another context than the samples' (posterior_context "sampled"): its own mask
            sample_mask = None if seed % 2 else np.ones(len(m))
            (loss, (post, _)), grads = jax.value_and_grad(ood.ood_loss, has_aux=True)(
                params, encoder.apply, context, z, m, anchor, config, mask, sample_mask)
            np_loss, np_grads, (mu, var) = np_ood.ood_loss_and_grad(
                _layers(params), context, z, m, anchor, config, mask, sample_mask)
            np.testing.assert_allclose(np_loss, float(loss), rtol=1e-5, atol=1e-8)
            np.testing.assert_allclose(mu, np.asarray(post.mean), rtol=1e-5, atol=1e-8)
            np.testing.assert_allclose(var, np.asarray(post.variance), rtol=1e-5)
            for (gk, gb), (jk, jb) in zip(np_grads, _layers(grads), strict=True):
                scale = max(np.abs(jk).max(), np.abs(jb).max())
                np.testing.assert_allclose(gk, jk, rtol=1e-5, atol=1e-5 * scale)
                np.testing.assert_allclose(gb, jb, rtol=1e-5, atol=1e-5 * scale)


def test_numpy_rounds_match_jax_rounds_on_the_same_samples():
    config = OODConfig(learning_rate=1e-2, grad_steps=4)
    with jax.enable_x64(True):
        encoder, params = _mlp_encoder(jax.random.PRNGKey(4))
        params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), params)
        jax_params, opt = params, ood.optimizer(config).init(params)
        layers, adam = _layers(params), np_ood.Adam(_layers(params), config.learning_rate)
        anchor = np.zeros(2)
        for seed in range(3):  # three rounds, each anchored at the last round's mean
            context, z, m, _, _ = _round_data(10 + seed)
            jax_params, opt, post, terms = ood.round_update(
                encoder.apply, config, jax_params, opt, context, z, m, anchor)
            layers, (mu, var), loss = np_ood.round_update(layers, adam, context, z, m, anchor,
                                                          config)
            np.testing.assert_allclose(mu, np.asarray(post.mean), rtol=1e-6, atol=1e-9)
            np.testing.assert_allclose(var, np.asarray(post.variance), rtol=1e-6)
            np.testing.assert_allclose(loss, float(jnp.sum(terms[-1])), rtol=1e-6)
            anchor = mu
        for (k, b), (jk, jb) in zip(layers, _layers(jax_params), strict=True):
            np.testing.assert_allclose(k, jk, rtol=1e-6, atol=1e-9)
            np.testing.assert_allclose(b, jb, rtol=1e-6, atol=1e-9)


def test_ood_config_is_shared_by_both_sides():
    assert ood.OODConfig is OODConfig
    assert dataclasses.fields(OODConfig)  # frozen dataclass with documented fields
    with pytest.raises(dataclasses.FrozenInstanceError):
        OODConfig().samples = 3


# --- the hidden-goal probe: goals far outside the training half circle ------------------

PROBE = {"envs_per_task": 4, "grad_steps": 200, "batch_size": 128, "context_batch": 32,
         "replay_capacity": 4000, "hidden": (64, 64), "reward_scale": 1.0, "gamma": 0.9,
         "num_train_tasks": 4, "meta_batch": 4}
# Trained on goals 1.0 from the start (upper half circle); these lie ~1.9 away.
FAR_GOALS = np.array([[1.9, 0.0, 0.0], [1.85, 0.3, 0.0], [-1.2, 1.5, 0.0]], np.float32)


@pytest.fixture(scope="module")
def probe_runs():
    """A PEARL MP agent trained on the probe (as tests/test_learning), then both adaptations
    on the far goals with the same step budget."""
    env = PointGoalEnv(PointConfig(success_radius=0.2))
    tasks = env.tasks(4)
    trainer = make_trainer(env, PearlConfig(variant="MP", **PROBE), tasks)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    iteration = jax.jit(trainer.iteration)
    for _ in range(50):
        state, _ = iteration(state)
    # the paper's density reading at lr 1e-2 for the probe's small encoder (62–88 % measured)
    config = OODConfig(step_budget=3000, learning_rate=1e-2, prob_form="density",
                       alpha_2=1e-3, alpha_3=1.0)
    total = ood.total_steps(config, env.config.episode_length)
    far, key = jnp.asarray(FAR_GOALS), jax.random.PRNGKey(1)
    plain = jax.jit(lambda p: adapt(trainer, p, far, key, total, "single", 8))(state.params)
    ascent = jax.jit(lambda p: ood.ood_adapt(trainer, p, far, key, config, 8))(state.params)
    return plain, ascent, total, config, env


@pytest.mark.slow
def test_probe_far_goals_solved_by_the_ascent_not_by_plain_adaptation(probe_runs):
    plain, ascent, total, _, _ = probe_runs
    plain_rate = float(np.mean(np.asarray(plain.first_success) <= total))
    ascent_rate = float(np.mean(np.asarray(ascent.first_success) <= total))
    assert plain_rate <= 0.1, (plain_rate, ascent_rate)
    assert ascent_rate >= 0.5, (plain_rate, ascent_rate)


@pytest.mark.slow
def test_probe_solved_trials_freeze_after_their_success(probe_runs):
    _, ascent, total, config, env = probe_runs
    explore = env.config.episode_length
    first = np.asarray(ascent.first_success)
    path = np.asarray(ascent.mean_path)
    solved = np.nonzero(first <= total)[0]
    assert solved.size
    # a success is the point at its goal (trials are task-major, 8 per goal)
    goal = FAR_GOALS[solved // 8, :2]
    miss = np.linalg.norm(np.asarray(ascent.success_obs)[solved] - goal, axis=1)
    assert np.all(miss < env.config.success_radius), miss
    for i in solved:
        # path[r + 1] follows round r; the round the success fell in skips its update
        done = max(0, -(-(int(first[i]) - explore) // config.samples) - 1)
        np.testing.assert_array_equal(path[i, done:], np.broadcast_to(path[i, done],
                                                                      path[i, done:].shape))
