"""Distillation of the F/T context encoder: the KL loss, a synthetic teacher, what the F/T
encoder sees, and a tiny real collection + distillation with a frozen policy."""

import dataclasses
import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.env import PegInHoleEnv
from mjx_pih.env_config import EnvConfig
from mjx_pih.pearl import buffers
from mjx_pih.pearl.adaptation import adapt
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.context import Transition, context_features
from mjx_pih.pearl.distill import (
    DistillConfig,
    distill,
    distillation_loss,
    gaussian_kl,
    init_student,
    known_buffer,
    make_train_student,
)
from mjx_pih.pearl.force_context import (
    FORCE_ENCODER,
    ForceContext,
    force_context,
    force_features,
    force_scale,
)
from mjx_pih.pearl.networks import ContextEncoder
from mjx_pih.pearl.posterior import Gaussian, product_of_gaussians
from mjx_pih.pearl.rollout import transition
from mjx_pih.pearl.train import make_trainer


def hand_kl(mp, vp, mq, vq):
    """KL(N(mp, vp) ‖ N(mq, vq)) of one dimension, written out."""
    return math.log(math.sqrt(vq) / math.sqrt(vp)) + (vp + (mp - mq) ** 2) / (2 * vq) - 0.5


def test_gaussian_kl_is_the_hand_computed_kl():
    p = Gaussian(jnp.array([0.5, -1.0]), jnp.array([0.25, 2.0]))
    q = Gaussian(jnp.array([0.0, 1.0]), jnp.array([1.0, 0.5]))
    expected = hand_kl(0.5, 0.25, 0.0, 1.0) + hand_kl(-1.0, 2.0, 1.0, 0.5)
    np.testing.assert_allclose(float(gaussian_kl(p, q)), expected, rtol=1e-6)
    np.testing.assert_allclose(float(gaussian_kl(p, p)), 0.0, atol=1e-7)


def test_loss_is_kl_teacher_to_student_summed_over_tasks():
    """The loss is Σ_tasks KL(q_teacher ‖ q_student) of the products over each batch, not the
    reverse KL (the values are chosen so the two differ)."""
    encoder = ContextEncoder(latent_size=1, hidden=(8,))
    key_t, key_s, key_a, key_b = jax.random.split(jax.random.PRNGKey(0), 4)
    teacher = encoder.init(key_t, jnp.zeros((1, 3)))
    student = encoder.init(key_s, jnp.zeros((1, 5)))
    actual = jax.random.normal(key_a, (2, 4, 3))  # 2 tasks × 4 transitions
    alternative = jax.random.normal(key_b, (2, 6, 5))  # another batch size, another input
    loss, _ = distillation_loss(student, teacher, encoder, actual, alternative)
    expected, reverse = 0.0, 0.0
    for task in range(2):
        tm, tv = (np.asarray(x, np.float64) for x in encoder.apply(teacher, actual[task]))
        sm, sv = (np.asarray(x, np.float64) for x in encoder.apply(student, alternative[task]))
        t_var = 1 / np.sum(1 / tv)  # product of Gaussians, written out
        t_mean = t_var * np.sum(tm / tv)
        s_var = 1 / np.sum(1 / sv)
        s_mean = s_var * np.sum(sm / sv)
        expected += hand_kl(t_mean, t_var, s_mean, s_var)
        reverse += hand_kl(s_mean, s_var, t_mean, t_var)
    assert abs(expected - reverse) > 1e-3 * abs(expected)
    np.testing.assert_allclose(float(loss), expected, rtol=1e-4)


def test_loss_leaves_the_transitions_of_unknown_m_out_of_the_teachers_posterior():
    """With ``actual_known`` the teacher's posterior is the product over each task's known
    transitions alone (camera m missed a feature on the others), written out per task; the
    student's posterior still takes every transition."""
    encoder = ContextEncoder(latent_size=1, hidden=(8,))
    key_t, key_s, key_a, key_b = jax.random.split(jax.random.PRNGKey(3), 4)
    teacher = encoder.init(key_t, jnp.zeros((1, 3)))
    student = encoder.init(key_s, jnp.zeros((1, 5)))
    actual = jax.random.normal(key_a, (2, 4, 3))
    alternative = jax.random.normal(key_b, (2, 6, 5))
    known = jnp.array([[True, False, True, False], [False, False, False, True]])
    loss, _ = distillation_loss(student, teacher, encoder, actual, alternative, known)
    expected = 0.0
    for task in range(2):
        rows = np.flatnonzero(np.asarray(known[task]))
        tm, tv = (np.asarray(x, np.float64)
                  for x in encoder.apply(teacher, actual[task][rows]))
        sm, sv = (np.asarray(x, np.float64) for x in encoder.apply(student, alternative[task]))
        t_var, s_var = 1 / np.sum(1 / tv), 1 / np.sum(1 / sv)
        expected += hand_kl(t_var * np.sum(tm / tv), t_var, s_var * np.sum(sm / sv), s_var)
    np.testing.assert_allclose(float(loss), expected, rtol=1e-4)
    unmasked, _ = distillation_loss(student, teacher, encoder, actual, alternative)
    assert abs(float(unmasked) - expected) > 1e-3 * abs(expected)


def test_known_flags_are_drawn_with_the_transitions_they_describe():
    """The training step draws the flags under the actual context's key: the same entries,
    so each drawn transition carries its own flag (here a flag computed from its data)."""
    obs = jax.random.normal(jax.random.PRNGKey(4), (3, 50, 2))
    actual = buffers.filled({"obs": obs})
    known = known_buffer(np.asarray(obs[..., 0] > 0), actual)
    key, ids = jax.random.PRNGKey(5), jnp.array([2, 0])
    drawn = buffers.sample(actual, key, ids, 40)
    flags = buffers.sample(known, key, ids, 40)
    np.testing.assert_array_equal(np.asarray(flags), np.asarray(drawn["obs"][..., 0] > 0))


def test_known_flags_must_match_the_buffer_and_leave_each_task_a_known_move():
    actual = buffers.filled({"obs": jnp.zeros((2, 5, 3))})
    with pytest.raises(ValueError, match="shape"):
        known_buffer(np.ones((2, 4), bool), actual)
    with pytest.raises(ValueError, match=r"tasks \[1\] have no transition with a known m"):
        known_buffer(np.array([[True] * 5, [False] * 5]), actual)
    # A partly filled ring buffer: the flags take its size, and a known move beyond it
    # does not count.
    partial = actual._replace(size=jnp.int32(2), insert=jnp.int32(2))
    flags = known_buffer(np.array([[True] * 5, [False, True, False, False, False]]), partial)
    assert int(flags.size) == 2 and int(flags.insert) == 2
    with pytest.raises(ValueError, match=r"tasks \[1\]"):
        known_buffer(np.array([[True] * 5, [False, False, True, True, True]]), partial)


def test_no_gradient_reaches_the_teacher():
    encoder = ContextEncoder(latent_size=2, hidden=(8,))
    teacher = encoder.init(jax.random.PRNGKey(1), jnp.zeros((1, 3)))
    student = encoder.init(jax.random.PRNGKey(2), jnp.zeros((1, 3)))
    x = jax.random.normal(jax.random.PRNGKey(3), (2, 4, 3))
    grads = jax.grad(lambda t: distillation_loss(student, t, encoder, x, x)[0])(teacher)
    assert all(float(jnp.max(jnp.abs(g))) == 0.0 for g in jax.tree.leaves(grads))


OBS, ACT = 3, 3


def synthetic(key, means, n):
    """Per task ``n`` transitions whose m ~ N(task mean, 0.1²) is the only task-specific
    part, and the same steps' f = W m (a fixed linear function of m). o and a vary little,
    so that the teacher's posterior of a task varies little from one batch to the next."""
    k_o, k_a, k_n, k_m = jax.random.split(key, 4)
    tasks = len(means)
    obs = 0.1 * jax.random.normal(k_o, (tasks, n, OBS))
    action = jax.random.uniform(k_a, (tasks, n, ACT), minval=-0.1, maxval=0.1)
    next_obs = obs + 0.01 * jax.random.normal(k_n, (tasks, n, OBS))
    m = jnp.asarray(means)[:, None] + 0.1 * jax.random.normal(k_m, (tasks, n))
    w = jnp.array([0.5, -1.0, 0.2, 0.0, 1.5, -0.3])
    zeros = jnp.zeros((tasks, n))
    actual = Transition(obs, action, zeros, m, next_obs, zeros)
    alternative = ForceContext(obs, action, m[..., None] * w, next_obs)
    return actual, alternative


def teacher_of(t):
    return context_features("MP", t, 1.0, 1.0)


def student_of(c):
    return force_features(c, 1.0, 1.0)


@pytest.mark.parametrize("schedule", ["constant", "cosine"])
def test_distilled_encoder_reproduces_the_teachers_posterior_on_a_synthetic_task(schedule):
    """With f a linear function of m, the student's per-task posteriors (from f) come to match
    the teacher's (from m) on held-out transitions, for tasks the teacher tells apart (at a
    constant learning rate and one decayed to 0)."""
    encoder = ContextEncoder(latent_size=2, hidden=(32, 32))
    means = [-2.0, -0.7, 0.7, 2.0]
    teacher = encoder.init(jax.random.PRNGKey(10), jnp.zeros((1, 2 * OBS + ACT + 1)))
    student = init_student(jax.random.PRNGKey(11), encoder, OBS, ACT)
    actual, alternative = synthetic(jax.random.PRNGKey(12), means, 256)
    config = DistillConfig(num_tasks=4, meta_batch=4, context_batch=32, steps=400,
                           learning_rate=3e-3, lr_schedule=schedule)
    train = make_train_student(encoder, config, teacher_of, student_of)
    trained, metrics = train(jax.random.PRNGKey(13), teacher, student, buffers.filled(actual),
                             buffers.filled(alternative))
    test_actual, test_alt = synthetic(jax.random.PRNGKey(14), means, 32)

    def posteriors(params):
        post_t = product_of_gaussians(*encoder.apply(teacher, teacher_of(test_actual)))
        post_s = product_of_gaussians(*encoder.apply(params, student_of(test_alt)))
        return post_t, post_s

    post_t, before = posteriors(student)
    _, after = posteriors(trained)
    kl_before, kl_after = (np.asarray(gaussian_kl(post_t, p)) for p in (before, after))
    assert np.all(kl_after < 0.05 * kl_before), (kl_before, kl_after)
    spread = np.ptp(np.asarray(post_t.mean), axis=0)  # how far apart the tasks' means are
    error = np.max(np.abs(np.asarray(after.mean - post_t.mean)), axis=0)
    assert np.all(error < 0.1 * spread), (error, spread)
    np.testing.assert_allclose(np.asarray(after.variance), np.asarray(post_t.variance),
                               rtol=0.3)
    assert metrics["loss"].shape == (config.steps,)
    assert float(jnp.mean(metrics["loss"][-20:])) < 0.05 * float(metrics["loss"][0])

    # Control: with f unrelated to m, nothing tells the tasks apart and the match fails.
    blind = alternative._replace(force_torque=jax.random.normal(
        jax.random.PRNGKey(15), alternative.force_torque.shape))
    trained_blind, _ = train(jax.random.PRNGKey(13), teacher, student,
                             buffers.filled(actual), buffers.filled(blind))
    _, after_blind = posteriors(trained_blind)
    assert np.sum(np.asarray(gaussian_kl(post_t, after_blind))) > 10 * np.sum(kl_after)


def test_training_draws_each_transitions_own_flag():
    """teacher_draws='any': the jitted training masks exactly the drawn transitions of
    unknown m: what those hold for m does not change the trained encoder by a bit (two
    different junk values), while flags shifted by one entry let the junk in; all-true flags
    train as no flags (to rounding: the masked product is another XLA program)."""
    encoder = ContextEncoder(latent_size=2, hidden=(16,))
    teacher = encoder.init(jax.random.PRNGKey(20), jnp.zeros((1, 2 * OBS + ACT + 1)))
    student = init_student(jax.random.PRNGKey(21), encoder, OBS, ACT)
    actual, alternative = synthetic(jax.random.PRNGKey(22), [-1.0, 1.0], 64)
    known = np.array(jax.random.bernoulli(jax.random.PRNGKey(23), 0.5, (2, 64)))
    known[:, 0] = True
    config = DistillConfig(num_tasks=2, meta_batch=2, context_batch=16, steps=30,
                           learning_rate=1e-3, teacher_draws="any")
    train = make_train_student(encoder, config, teacher_of, student_of)
    key, alt = jax.random.PRNGKey(24), buffers.filled(alternative)

    def trained(junk, flags):
        poisoned = buffers.filled(actual._replace(
            motion=jnp.where(jnp.asarray(known), actual.motion, junk)))
        params, _ = train(key, teacher, student, poisoned, alt, known_buffer(flags, poisoned))
        return [np.asarray(x) for x in jax.tree.leaves(params)]

    def same(a, b):
        return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))

    assert same(trained(5.0, known), trained(-5.0, known))
    shifted = np.roll(known, 1, axis=1)
    assert not same(trained(5.0, shifted), trained(-5.0, shifted))
    clean = buffers.filled(actual)
    with_flags, _ = train(key, teacher, student, clean, alt,
                          known_buffer(np.ones((2, 64), bool), clean))
    without, _ = train(key, teacher, student, clean, alt)
    for x, y in zip(jax.tree.leaves(with_flags), jax.tree.leaves(without), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-7)


def fake_step(m, f):
    """A state pair as the env produces (only the fields contexts read)."""
    state = SimpleNamespace(obs=jnp.array([0.001, -0.002, 0.004]))
    nxt = SimpleNamespace(obs=jnp.array([0.002, -0.001, 0.003]), reward=jnp.float32(-0.01),
                          info={"motion_to_hole": jnp.float32(m), "force_torque": jnp.asarray(f),
                                "success": jnp.float32(0.0)})
    return state, nxt


def test_force_context_holds_f_and_not_m():
    """The F/T encoder's input from an env step changes with f and not with m; the m
    encoder's input is the other way round."""
    config = EnvConfig()
    scale = force_scale(config)
    action = jnp.array([0.5, -0.3, -1.0])
    f = np.array([0.1, -0.2, 3.5, 0.004, -0.01, 0.001], np.float32)

    def inputs(m, f):
        state, nxt = fake_step(m, f)
        alt = force_features(force_context(state, action, nxt), 500.0, scale)
        act = context_features("MP", transition(state, action, nxt, "motion_to_hole"), 500.0,
                               500.0)
        return np.asarray(alt), np.asarray(act)

    alt, act = inputs(0.001, f)
    alt_m, act_m = inputs(-0.002, f)
    f2 = f.copy()
    f2[3] += 0.01
    alt_f, act_f = inputs(0.001, f2)
    np.testing.assert_array_equal(alt, alt_m)
    assert not np.array_equal(alt, alt_f)
    assert not np.array_equal(act, act_m)
    np.testing.assert_array_equal(act, act_f)
    np.testing.assert_allclose(alt[-6:], f * scale, rtol=1e-6)
    assert alt.shape == (2 * 3 + 3 + 6,)


def test_force_scale_brings_the_servo_push_to_one():
    config = EnvConfig()
    scale = force_scale(config)
    push = config.servo_kp * config.max_step_mm * 1e-3
    np.testing.assert_allclose(scale[:3] * push, 1.0, rtol=1e-6)
    np.testing.assert_allclose(scale[3:] * push * config.peg_size_mm * 1e-3 / 2, 1.0, rtol=1e-6)


@pytest.mark.parametrize("fields, match", [
    ({"samples": 0}, "samples"), ({"posterior_episodes": -1}, "posterior_episodes"),
    ({"meta_batch": 11}, "meta_batch"), ({"learning_rate": 0.0}, "learning_rate"),
    ({"motion_source": "lidar"}, "motion_source"), ({"steps": 1.5}, "steps"),
    ({"lr_schedule": "step"}, "lr_schedule"), ({"teacher_draws": "all"}, "teacher_draws"),
])
def test_config_rejects_bad_fields(fields, match):
    with pytest.raises(ValueError, match=match):
        DistillConfig(**fields)


def test_budget_must_be_whole_episodes():
    config = DistillConfig(samples=1500, num_tasks=10)
    assert DistillConfig(samples=2000, num_tasks=10).envs_per_task(50) == 2
    with pytest.raises(ValueError, match="samples=1500"):
        config.envs_per_task(50)


@pytest.mark.slow
def test_tiny_distillation_on_the_env_freezes_the_policy_and_uses_f():
    """Collection on the real env fills both buffers with the same steps (f the env's
    reading); distillation returns the teacher's policy and m encoder bit for bit and a
    trained F/T encoder that adaptation with context_source='force' runs on."""
    env = PegInHoleEnv(EnvConfig(episode_length=4))
    pearl = PearlConfig(num_train_tasks=2, meta_batch=2, hidden=(16, 16), envs_per_task=1)
    train_tasks = np.array([[0.002, -0.001, 0.0], [-0.003, 0.002, 0.0]], np.float32)
    trainer = make_trainer(env, pearl, train_tasks)
    state = trainer.init(jax.random.PRNGKey(0))
    params = state.params
    before = jax.tree.map(np.array, params)
    config = DistillConfig(samples=2 * 2 * 2 * 4, num_tasks=2, meta_batch=2, context_batch=8,
                           steps=20, learning_rate=1e-3)
    out, data, metrics = distill(trainer, params, train_tasks, jax.random.PRNGKey(1), config)

    for name in ("policy", "encoder", "q"):
        jax.tree.map(np.testing.assert_array_equal, before[name],
                     jax.tree.map(np.asarray, out[name]))
    per_task = config.samples // config.num_tasks
    assert int(data.actual.size) == int(data.alternative.size) == per_task
    act, alt = data.actual.data, data.alternative.data
    np.testing.assert_array_equal(np.asarray(act.obs), np.asarray(alt.obs))
    np.testing.assert_array_equal(np.asarray(act.action), np.asarray(alt.action))
    assert alt.force_torque.shape == (2, per_task, 6)
    # In free air f is the sensor's bias plus per-reading noise (std 0.05 N): it varies
    # from step to step and is no copy of m.
    assert float(jnp.min(jnp.std(alt.force_torque[..., :3], axis=1))) > 0.02
    assert not np.allclose(np.asarray(alt.force_torque[..., 0]), np.asarray(act.motion))
    fresh = init_student(jax.random.PRNGKey(2), trainer.networks.encoder, 3, 3)
    assert jax.tree.structure(out[FORCE_ENCODER]) == jax.tree.structure(fresh)
    assert np.all(np.isfinite(np.asarray(metrics["loss"])))

    result = adapt(trainer, out, train_tasks, jax.random.PRNGKey(3), steps=4, mode="single",
                   context_source="force")
    assert result.first_success.shape == (2,)
    assert np.all(np.asarray(result.posterior_updates) == 4)
    with pytest.raises(ValueError, match="force_encoder"):
        adapt(trainer, params, train_tasks, jax.random.PRNGKey(3), steps=4, mode="single",
              context_source="force")
    with pytest.raises(ValueError, match="context_source"):
        adapt(trainer, params, train_tasks, jax.random.PRNGKey(3), steps=4, mode="single",
              context_source="sonar")


def test_collection_checks_the_task_count():
    env = PegInHoleEnv(EnvConfig(episode_length=4))
    pearl = PearlConfig(num_train_tasks=2, meta_batch=2, hidden=(8,))
    tasks = np.zeros((2, 3), np.float32)
    trainer = make_trainer(env, pearl, tasks)
    config = dataclasses.replace(DistillConfig(num_tasks=3, meta_batch=3), samples=3 * 2 * 4)
    with pytest.raises(ValueError, match="num_tasks=3"):
        distill(trainer, trainer.init(jax.random.PRNGKey(0)).params, tasks,
                jax.random.PRNGKey(1), config)


def test_flagged_draws_are_distinct_flagged_filled_entries():
    """``sample_flagged`` draws each task's flagged entries of the filled part without
    repeats; where a task has fewer than n, the mask says which draws count."""
    values = jnp.arange(12.0).reshape(2, 6)
    partial = buffers.TaskBuffers(values, jnp.array(5), jnp.array(5))  # entry 5 not filled
    flags = jnp.array([[True, False, True, True, False, True],
                       [False, False, False, False, True, True]])
    for seed in range(5):
        data, mask = buffers.sample_flagged(partial, flags, jax.random.PRNGKey(seed),
                                            jnp.array([0, 1]), 4)
        assert data.shape == mask.shape == (2, 4)
        np.testing.assert_array_equal(np.asarray(mask), [[1, 1, 1, 0], [1, 0, 0, 0]])
        assert sorted(np.asarray(data[0])[:3].tolist()) == [0.0, 2.0, 3.0]
        assert float(data[1, 0]) == 10.0
    full, _ = buffers.sample_flagged(buffers.filled(values), jnp.ones((2, 6), bool),
                                     jax.random.PRNGKey(0), jnp.array([1]), 9)
    assert sorted(np.asarray(full[0]).tolist()) == list(range(6, 12))  # n capped, all once
    with pytest.raises(ValueError, match="flags of shape"):
        buffers.sample_flagged(partial, flags[:, :5], jax.random.PRNGKey(0), jnp.array([0]), 2)


def test_known_draws_give_the_teacher_the_product_over_every_known_move():
    """teacher_draws='known': a task with no more known moves than context_batch gets the
    teacher's posterior over exactly those moves (its std, hand-computed from the encoder
    outputs), and the unknown moves' m does not change the trained encoder by a bit; with
    'any' fewer known moves enter, so the teacher is broader."""
    encoder = ContextEncoder(latent_size=2, hidden=(16,))
    teacher = encoder.init(jax.random.PRNGKey(40), jnp.zeros((1, 2 * OBS + ACT + 1)))
    student = init_student(jax.random.PRNGKey(41), encoder, OBS, ACT)
    actual, alternative = synthetic(jax.random.PRNGKey(42), [-1.0, 1.0], 64)
    known = np.zeros((2, 64), bool)
    known[0, [1, 5, 9, 40]] = True
    known[1, [0, 2, 3, 4, 7, 60]] = True
    config = DistillConfig(num_tasks=2, meta_batch=2, context_batch=16, steps=3,
                           learning_rate=1e-3, teacher_draws="known")
    key, alt = jax.random.PRNGKey(43), buffers.filled(alternative)

    def trained(junk, draws=config):
        poisoned = buffers.filled(actual._replace(
            motion=jnp.where(jnp.asarray(known), actual.motion, junk)))
        return make_train_student(encoder, draws, teacher_of, student_of)(
            key, teacher, student, poisoned, alt, known_buffer(known, poisoned))

    (params_a, metrics), (params_b, _) = trained(5.0), trained(-5.0)
    for x, y in zip(jax.tree.leaves(params_a), jax.tree.leaves(params_b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    stds = []
    for task in range(2):
        moves = jax.tree.map(lambda d, t=task: d[t, np.flatnonzero(known[t])], actual)
        _, var = encoder.apply(teacher, teacher_of(moves))
        stds.append(np.sqrt(1.0 / np.sum(1.0 / np.asarray(var), axis=0)))
    np.testing.assert_allclose(np.asarray(metrics["teacher_std"]), np.mean(stds), rtol=1e-5)
    _, any_metrics = trained(5.0, dataclasses.replace(config, teacher_draws="any"))
    assert np.mean(any_metrics["teacher_std"]) > np.mean(metrics["teacher_std"])


def test_the_two_contexts_are_drawn_independently(monkeypatch):
    """Each step draws the actual and the alternative context with keys of their own (the
    two posteriors see different transitions of a task), the known flags with the actual
    context's key (the flags of the very transitions drawn)."""
    from mjx_pih.pearl import distill

    drawn = []
    sample = distill.buffers.sample

    def spy(buffer, key, *args, **kwargs):
        drawn.append(key)
        return sample(buffer, key, *args, **kwargs)

    monkeypatch.setattr(distill.buffers, "sample", spy)
    encoder = ContextEncoder(latent_size=2, hidden=(8,))
    teacher = encoder.init(jax.random.PRNGKey(30), jnp.zeros((1, 2 * OBS + ACT + 1)))
    student = init_student(jax.random.PRNGKey(31), encoder, OBS, ACT)
    actual, alternative = synthetic(jax.random.PRNGKey(32), [-1.0, 1.0], 16)
    config = DistillConfig(num_tasks=2, meta_batch=2, context_batch=4, steps=2,
                           learning_rate=1e-3, teacher_draws="any")
    train = make_train_student(encoder, config, teacher_of, student_of)
    clean = buffers.filled(actual)
    train(jax.random.PRNGKey(33), teacher, student, clean, buffers.filled(alternative),
          known_buffer(np.ones((2, 16), bool), clean))
    assert len(drawn) == 3  # traced once: actual, alternative, known
    assert drawn[0] is not drawn[1] and drawn[2] is drawn[0]
    # teacher_draws='known': the actual context and its flags under one key, the
    # alternative under its own
    drawn.clear()
    flagged = distill.buffers.sample_flagged

    def spy_flagged(buffer, flags, key, *args, **kwargs):
        drawn.append(key)
        return flagged(buffer, flags, key, *args, **kwargs)

    monkeypatch.setattr(distill.buffers, "sample_flagged", spy_flagged)
    train = make_train_student(encoder, dataclasses.replace(config, teacher_draws="known"),
                               teacher_of, student_of)
    train(jax.random.PRNGKey(33), teacher, student, clean, buffers.filled(alternative),
          known_buffer(np.ones((2, 16), bool), clean))
    assert len(drawn) == 2 and drawn[0] is not drawn[1]


@pytest.mark.slow
def test_camera_m_collection_marks_missed_moves_for_a_privileged_teacher(monkeypatch):
    """With camera m as the actual context, a step whose features were missed in either
    image carries only its z term (|m| = |Δz|) and is marked unknown; a teacher trained on
    privileged m leaves those steps out of its posteriors (the mask reaches the training),
    one trained on camera m takes them as it was trained."""
    from mjx_pih.env_config import CameraConfig
    from mjx_pih.pearl import distill as distill_module

    env = PegInHoleEnv(EnvConfig(episode_length=4, camera=CameraConfig(dropout_prob=0.4)))
    train_tasks = np.array([[0.002, -0.001, 0.0], [-0.003, 0.002, 0.0]], np.float32)
    seen = {}
    train = distill_module.train_from_buffers

    def spy(*args, **kwargs):
        seen["known"] = args[6] if len(args) > 6 else kwargs.get("known")
        return train(*args, **kwargs)

    monkeypatch.setattr(distill_module, "train_from_buffers", spy)
    config = DistillConfig(samples=2 * 4 * 2 * 4, num_tasks=2, meta_batch=2, context_batch=8,
                           steps=5, learning_rate=1e-3, motion_source="camera")
    for source, masked in (("privileged", True), ("camera", False)):
        pearl = PearlConfig(num_train_tasks=2, meta_batch=2, hidden=(16, 16), envs_per_task=1,
                            motion_source=source)
        trainer = make_trainer(env, pearl, train_tasks)
        params = trainer.init(jax.random.PRNGKey(0)).params
        _, data, _ = distill_module.distill(trainer, params, train_tasks,
                                            jax.random.PRNGKey(1), config)
        known = np.asarray(data.known)
        assert known.dtype == bool and known.shape == (2, config.samples // 2)
        assert 0 < known.mean() < 1
        act = data.actual.data
        dz = np.abs(np.asarray(act.next_obs[..., 2] - act.obs[..., 2]))
        np.testing.assert_allclose(np.abs(np.asarray(act.motion))[~known], dz[~known],
                                   rtol=1e-5, atol=1e-9)
        assert (seen["known"] is not None) == masked
        if masked:
            np.testing.assert_array_equal(np.asarray(seen["known"].data), known)


class _BlowingUpPegEnv(PegInHoleEnv):
    """The env, with a physics blow-up restart reported on every third step of an episode."""

    def step(self, state, action):
        nxt = super().step(state, action)
        blown = (nxt.info["step_count"] % 3 == 0).astype(jnp.float32)
        return nxt.replace(metrics={**nxt.metrics, "nonfinite_reset": blown})


@pytest.mark.slow
def test_collection_counts_its_physics_blow_up_restarts():
    from mjx_pih.pearl import distill as distill_module

    train_tasks = np.array([[0.002, -0.001, 0.0], [-0.003, 0.002, 0.0]], np.float32)
    config = DistillConfig(samples=2 * 4 * 2 * 4, num_tasks=2, meta_batch=2, context_batch=8,
                           steps=1)  # 4 envs a task, a prior and a posterior episode of 4
    pearl = PearlConfig(num_train_tasks=2, meta_batch=2, hidden=(16, 16), envs_per_task=1)
    for env, expected in ((PegInHoleEnv(EnvConfig(episode_length=4)), 0),
                          (_BlowingUpPegEnv(EnvConfig(episode_length=4)), 2 * 4 * 2)):
        trainer = make_trainer(env, pearl, train_tasks)
        params = trainer.init(jax.random.PRNGKey(0)).params
        data = distill_module.collect(trainer, params, jnp.asarray(train_tasks),
                                      jax.random.PRNGKey(1), config)
        assert int(data.nonfinite_resets) == expected
