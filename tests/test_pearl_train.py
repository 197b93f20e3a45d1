"""PEARL training loop on the point-goal probe: no retrace, resume, NaN stop, adaptation modes."""

import collections
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mjx_pih.pearl.adaptation import NEVER, adapt, success_curve
from mjx_pih.pearl.config import PearlConfig, preset
from mjx_pih.pearl.loop import LoopOptions, TrainingDiverged, metrics_table, train
from mjx_pih.pearl.train import make_trainer
from mjx_pih.probe import PointConfig, PointGoalEnv

TINY = PearlConfig(num_train_tasks=4, envs_per_task=2, grad_steps=5, meta_batch=4,
                   batch_size=32, context_batch=16, replay_capacity=1000, hidden=(32, 32),
                   iterations=4, reward_scale=1.0)
OPTIONS = LoopOptions(checkpoint_every=2, eval_steps=20, eval_trials=1, num_test_tasks=2,
                      progress=False)


@pytest.fixture(scope="module")
def env():
    return PointGoalEnv()


def test_iteration_is_traced_once(env):
    trainer = make_trainer(env, TINY, env.tasks(TINY.num_train_tasks))
    traces = collections.Counter()

    def counted(state):
        traces["iteration"] += 1
        return trainer.iteration(state)

    step = jax.jit(counted)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    for _ in range(3):
        state, metrics = step(state)
    assert traces["iteration"] == 1
    assert int(state.grad_steps) == 3 * TINY.grad_steps
    per_iter = TINY.num_train_tasks * TINY.envs_per_task * 2 * env.config.episode_length
    assert int(state.env_steps) == 3 * per_iter
    assert all(np.isfinite(float(v)) for v in metrics.values())


class _BlowingUpEnv(PointGoalEnv):
    """The probe, with a physics blow-up restart reported on every third step."""

    def reset_task(self, rng, task):
        return super().reset_task(rng, task).replace(metrics={"nonfinite_reset": jnp.zeros(())})

    def step(self, state, action):
        nxt = super().step(state, action)
        blown = (nxt.info["step_count"] % 3 == 0).astype(jnp.float32)
        return nxt.replace(metrics={"nonfinite_reset": blown})


@pytest.mark.parametrize("concurrent", [False, True])
def test_an_iteration_counts_its_physics_blow_up_restarts(env, concurrent):
    config = dataclasses.replace(TINY, grad_steps=1, concurrent_collection=concurrent)
    envs = config.num_train_tasks * config.envs_per_task
    per_env = 2 * (env.config.episode_length // 3)  # a prior and a posterior episode
    for probe, expected in ((env, 0), (_BlowingUpEnv(), envs * per_env)):
        trainer = make_trainer(probe, config, probe.tasks(config.num_train_tasks))
        _, metrics = jax.jit(trainer.iteration)(trainer.init(jax.random.PRNGKey(0)))
        assert float(metrics["nonfinite_resets"]) == expected


def test_progress_line_shows_blow_ups_only_when_there_are_some():
    from mjx_pih.pearl.loop import Progress, progress_line

    def line(resets):
        return progress_line(Progress(3, 10, 0, 1.0, 2.0, 100.0, 0.5, 0.0,
                                      {"nonfinite_resets": np.array(resets)}, None, []))
    assert "blow-ups" not in line([0.0, 0.0])
    assert "blow-ups 3" in line([1.0, 2.0])  # summed over instances


def test_posterior_episodes_act_on_a_pooled_context_whatever_the_encoder_trains_on(env):
    """context_sampling changes the encoder's training input only: with the same keys, the
    first iteration collects the same episodes under each sampling."""
    buffers = []
    for sampling in ("pooled", "window", "mixed"):
        config = dataclasses.replace(TINY, grad_steps=1, context_sampling=sampling)
        trainer = make_trainer(env, config, env.tasks(config.num_train_tasks))
        state, _ = jax.jit(trainer.iteration)(trainer.init(jax.random.PRNGKey(0)))
        buffers.append(state.rl_buffer.data)
    for other in buffers[1:]:
        jax.tree.map(np.testing.assert_array_equal, buffers[0], other)


@pytest.mark.parametrize("encoder_posterior", [False, True])
def test_encoder_buffer_holds_prior_or_both_episodes(env, encoder_posterior):
    """The encoder buffer holds this iteration's prior episodes, and with encoder_posterior
    the posterior episodes after them: the same transitions the RL buffer received."""
    config = dataclasses.replace(TINY, grad_steps=1, encoder_posterior=encoder_posterior)
    trainer = make_trainer(env, config, env.tasks(config.num_train_tasks))
    state = trainer.init(jax.random.PRNGKey(0))
    state, _ = jax.jit(trainer.iteration)(state)
    n_prior = config.envs_per_task * env.config.episode_length
    n = 2 * n_prior if encoder_posterior else n_prior
    enc, rl = state.encoder_buffer, state.rl_buffer
    assert int(enc.size) == n and jax.tree.leaves(enc.data)[0].shape[1] == n
    assert int(rl.size) == 2 * n_prior
    for e, r in zip(jax.tree.leaves(enc.data), jax.tree.leaves(rl.data)):
        np.testing.assert_array_equal(np.asarray(e), np.asarray(r[:, :n]))


@pytest.mark.parametrize("concurrent", [False, True])
def test_posterior_episodes_use_this_or_the_last_iterations_context(env, concurrent):
    """Sequential collection infers the posterior from this iteration's prior episodes, so
    the encoder buffer carried in the state does not touch what is collected; concurrent
    collection infers it from that carried buffer (z ~ prior while it is empty), so emptying
    it changes the posterior episodes and leaves the prior episodes as they were."""
    config = dataclasses.replace(TINY, grad_steps=1, concurrent_collection=concurrent)
    trainer = make_trainer(env, config, env.tasks(config.num_train_tasks))
    step = jax.jit(trainer.iteration)
    state, _ = step(trainer.init(jax.random.PRNGKey(0)))
    emptied = state._replace(encoder_buffer=state.encoder_buffer._replace(
        size=jnp.zeros_like(state.encoder_buffer.size)))
    n = config.envs_per_task * env.config.episode_length
    start = int(state.rl_buffer.insert)
    new = [jax.tree.map(lambda x: np.asarray(x[:, start:start + 2 * n]), s.rl_buffer.data)
           for s, _ in (step(state), step(emptied))]
    assert int(step(state)[0].env_steps) == 2 * int(state.env_steps)
    for a, b in zip(jax.tree.leaves(new[0]), jax.tree.leaves(new[1])):
        np.testing.assert_array_equal(a[:, :n], b[:, :n])  # prior episodes
        if not concurrent:
            np.testing.assert_array_equal(a[:, n:], b[:, n:])
    if concurrent:
        assert not np.array_equal(new[0].action[:, n:], new[1].action[:, n:])


def test_window_context_is_one_envs_consecutive_steps(env):
    """context_sampling='window': a context is one env's run of consecutive transitions
    (each next observation is the following observation, but where an episode ended), and
    the iteration trains on it; pooled draws do not chain so."""
    from mjx_pih.pearl import buffers

    config = dataclasses.replace(TINY, grad_steps=2, context_sampling="window")
    trainer = make_trainer(env, config, env.tasks(config.num_train_tasks))
    state, metrics = jax.jit(trainer.iteration)(trainer.init(jax.random.PRNGKey(0)))
    assert all(np.isfinite(float(v)) for v in metrics.values())
    ids = jnp.arange(config.num_train_tasks)

    def chained(ctx):
        following = np.asarray(ctx.next_obs[:, :-1]) == np.asarray(ctx.obs[:, 1:])
        return np.all(following.all(-1) | (np.asarray(ctx.done[:, :-1]) > 0))

    window = buffers.sample_window(state.encoder_buffer, jax.random.PRNGKey(1), ids,
                                   env.config.episode_length)
    assert chained(window)
    assert not chained(buffers.sample(state.encoder_buffer, jax.random.PRNGKey(1), ids,
                                      env.config.episode_length))


@pytest.mark.slow
def test_joint_variants_equal_separate_runs(env):
    """One vmapped iteration over variant codes trains OP, MP and MR exactly as three runs
    with the variant fixed in the config (same keys, same start)."""
    from mjx_pih.pearl.context import VARIANTS, variant_code

    config = dataclasses.replace(TINY, grad_steps=3)
    tasks = env.tasks(config.num_train_tasks)
    joint = make_trainer(env, config, tasks)
    keys = jax.random.split(jax.random.PRNGKey(3), len(VARIANTS))
    states = jax.vmap(joint.init)(keys)
    codes = jnp.asarray([variant_code(v) for v in VARIANTS])
    joint_states, joint_metrics = jax.jit(jax.vmap(joint.iteration))(states, codes)
    losses = []
    for i, variant in enumerate(VARIANTS):
        trainer = make_trainer(env, dataclasses.replace(config, variant=variant), tasks)
        state, metrics = jax.jit(trainer.iteration)(trainer.init(keys[i]))
        mine = jax.tree.map(lambda x, i=i: x[i], joint_states.params)
        for a, b in zip(jax.tree.leaves(state.params), jax.tree.leaves(mine)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(metrics["critic_loss"]),
                                   float(joint_metrics["critic_loss"][i]), rtol=1e-5)
        losses.append(float(metrics["critic_loss"]))
    assert losses[1] != losses[2]  # MR's reward is m: its critic sees other targets than MP's


def test_gradient_clipping_bounds_what_adam_sees(env):
    """Adam's step is about ±lr per weight whatever the gradient's size, so check the
    gradients Adam received: with a tiny max_grad_norm each is clipped to the limit, so
    their running mean (Adam's first moment) is within it, while the logged
    critic_grad_norm is the raw norm, above it."""
    clipped = dataclasses.replace(TINY, max_grad_norm=1e-3)
    trainer = make_trainer(env, clipped, env.tasks(TINY.num_train_tasks))
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    state, metrics = jax.jit(trainer.iteration)(state)  # TINY.grad_steps updates
    assert float(metrics["critic_grad_norm"]) > 1e-3
    adam_state = state.opt_critic[1][0]  # the chain's state: (clip, (Adam, …))
    mu_norm = float(optax.global_norm(adam_state.mu))
    assert 0 < mu_norm <= 1e-3 * (1 + 1e-5)
    plain = make_trainer(env, TINY, env.tasks(TINY.num_train_tasks))
    plain_state = jax.jit(plain.init)(jax.random.PRNGKey(0))
    assert isinstance(plain_state.opt_critic[0], optax.ScaleByAdamState)  # no clip stage
    with pytest.raises(ValueError, match="max_grad_norm"):
        PearlConfig(max_grad_norm=-1.0)


@pytest.mark.slow
@pytest.mark.parametrize("sac_form", ["target_q", "v_network"])
def test_flat_optimizer_and_unroll_make_the_same_updates(env, sac_form):
    """flat_optimizer (one Adam over a flattened vector) and update_unroll change how the
    update runs, not what it computes: same params as the plain update; and the flat
    optimizer state is one vector per network group."""
    base = dataclasses.replace(TINY, sac_form=sac_form, max_grad_norm=1.0)
    tasks = env.tasks(base.num_train_tasks)
    results = {}
    for name, fields in {"plain": {}, "flat": {"flat_optimizer": True},
                         "flat_unroll": {"flat_optimizer": True, "update_unroll": 2}}.items():
        trainer = make_trainer(env, dataclasses.replace(base, **fields), tasks)
        state, _ = jax.jit(trainer.iteration)(trainer.init(jax.random.PRNGKey(0)))
        results[name] = state
    for name in ("flat", "flat_unroll"):
        for a, b in zip(jax.tree.leaves(results["plain"].params),
                        jax.tree.leaves(results[name].params)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)
    flat_mu = results["flat"].opt_critic[1][0].mu  # (clip, (Adam, …)) over one vector
    assert flat_mu.ndim == 1  # encoder and twin Q: one vector
    assert flat_mu.size == sum(x.size for x in jax.tree.leaves(
        {"e": results["flat"].params["encoder"], "q": results["flat"].params["q"]}))
    with pytest.raises(ValueError, match="update_unroll"):
        PearlConfig(update_unroll=0)


def test_seeds_as_a_batch(env):
    trainer = make_trainer(env, TINY, env.tasks(TINY.num_train_tasks))
    states = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.PRNGKey(0), 2))
    states, metrics = jax.jit(jax.vmap(trainer.iteration))(states)
    assert metrics["critic_loss"].shape == (2,)
    enc = jax.tree.leaves(states.params["encoder"])[0]
    assert not np.allclose(enc[0], enc[1])  # the two seeds train apart


def _train(env, config, run_dir, **kwargs):
    return train(env, config, run_dir, train_tasks=env.tasks(config.num_train_tasks),
                 test_tasks=env.tasks(2, seed=1), **{"options": OPTIONS, **kwargs})


def _strip(rows):
    return [{k: v for k, v in r.items() if not k.endswith("_s")} for r in rows]


def test_resume_equals_uninterrupted(env, tmp_path):
    full = _train(env, TINY, str(tmp_path / "full"))
    # "Killed" after iteration 2 (its last checkpoint), then resumed to the end.
    _train(env, dataclasses.replace(TINY, iterations=2), str(tmp_path / "cut"))
    resumed = _train(env, TINY, str(tmp_path / "cut"), resume=True)
    assert _strip([full]) == _strip([resumed])
    assert _strip(metrics_table(str(tmp_path / "full"))) == _strip(
        metrics_table(str(tmp_path / "cut")))
    from mjx_pih.pearl.loop import restore_params

    tasks = env.tasks(TINY.num_train_tasks)
    _, a = restore_params(str(tmp_path / "full"), env, TINY, tasks)
    _, b = restore_params(str(tmp_path / "cut"), env, TINY, tasks)
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # The best snapshot: the first iteration with the highest training-task success, the
    # same in the resumed run, and restored with that iteration's gradient steps.
    from mjx_pih.pearl.loop import best_iteration

    rows = metrics_table(str(tmp_path / "full"))
    success = [r["train_success"] for r in rows]
    expected = int(rows[int(np.argmax(success))]["iteration"])
    assert best_iteration(str(tmp_path / "full")) == expected
    assert best_iteration(str(tmp_path / "cut")) == expected
    _, best = restore_params(str(tmp_path / "cut"), env, TINY, tasks, best=True)
    assert int(best.grad_steps) == expected * TINY.grad_steps
    # It holds params and step counts, not the replay buffers a checkpoint carries.
    assert _disk_bytes(tmp_path / "cut" / "best") < _disk_bytes(tmp_path / "cut" / "checkpoints"
                                                                / "4") / 2
    with pytest.raises(ValueError, match="either step or best"):
        restore_params(str(tmp_path / "cut"), env, TINY, tasks, step=2, best=True)
    # TensorBoard gets the configs as hparams beside the final metrics
    assert list((tmp_path / "full" / "tb" / "hparams").glob("events.out.tfevents.*"))


def test_hparams_are_flat_scalars_of_both_configs(env):
    from mjx_pih.pearl.loop import hparams

    flat = hparams(TINY, env.config)
    assert flat["pearl.grad_steps"] == TINY.grad_steps
    assert flat["pearl.hidden"] == "[32, 32]"
    assert any(k.startswith("env.") for k in flat)
    assert all(isinstance(v, (bool, int, float, str)) for v in flat.values())


def _disk_bytes(path):
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


@pytest.mark.slow
def test_time_cap_stops_with_a_checkpoint_and_resume_finishes(env, tmp_path):
    """The cap counts the whole run: a resume with the same cap trains nothing more (as the
    uninterrupted run would not), one without it finishes."""
    run = str(tmp_path / "capped")
    capped = dataclasses.replace(OPTIONS, max_train_s=1e-9)  # stops after its first iteration
    row = _train(env, TINY, run, options=capped)
    assert row["iteration"] == 1
    assert _train(env, TINY, run, resume=True, options=capped)["iteration"] == 1
    assert [r["iteration"] for r in metrics_table(run)] == [1]
    row = _train(env, TINY, run, resume=True)
    assert row["iteration"] == TINY.iterations


def test_existing_run_dir_needs_resume(env, tmp_path):
    cfg = dataclasses.replace(TINY, iterations=2)
    _train(env, cfg, str(tmp_path / "r"))
    with pytest.raises(FileExistsError, match="resume"):
        _train(env, cfg, str(tmp_path / "r"))


@pytest.mark.slow
def test_nan_stops_with_iteration_and_last_good_checkpoint_resumes(env, tmp_path):
    run = str(tmp_path / "nan")
    faulty = dataclasses.replace(OPTIONS, fault_at_iteration=3)
    with pytest.raises(TrainingDiverged, match="iteration 3.*iteration 2"):
        _train(env, TINY, run, options=faulty)
    row = _train(env, TINY, run, resume=True)
    assert row["iteration"] == 4 and np.isfinite(row["critic_loss"])


def _trained_params(env):
    trainer = make_trainer(env, TINY, env.tasks(TINY.num_train_tasks))
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    state, _ = jax.jit(trainer.iteration)(state)
    return trainer, state.params


@pytest.mark.parametrize("success_radius, mode, updates, first", [
    (5.0, "trajectory", 30, 1),  # every step succeeds: each ends a trajectory
    (1e-9, "trajectory", 1, NEVER),  # never succeeds: one trajectory end in 30
    (1e-9, "single", 30, NEVER),  # posterior after every step
])
def test_adaptation_updates_at_stated_moments(success_radius, mode, updates, first):
    env = PointGoalEnv(PointConfig(success_radius=success_radius))
    trainer, params = _trained_params(env)
    result = adapt(trainer, params, jnp.asarray(env.tasks(3)), jax.random.PRNGKey(0), 30, mode,
                   trials_per_task=2)
    np.testing.assert_array_equal(np.asarray(result.posterior_updates), updates)
    np.testing.assert_array_equal(np.asarray(result.first_success), first)
    curve = success_curve(result, 60)  # past the run's 30 steps: a failure still never counts
    assert curve.shape == (60,) and float(curve[-1]) == (1.0 if first <= 30 else 0.0)


def test_mean_actions_flag_may_be_traced():
    """One compile serves sampled and mean actions (``mjx_pih.pearl.result``): the traced
    flag gives what the Python flag gives, and the two action choices differ."""
    env = PointGoalEnv(PointConfig(success_radius=1e-9))
    trainer, params = _trained_params(env)
    tasks, key = jnp.asarray(env.tasks(3)), jax.random.PRNGKey(3)
    traced = jax.jit(lambda flag: adapt(trainer, params, tasks, key, 10, "single", 2,
                                        flag).returns)
    for flag in (False, True):
        static = adapt(trainer, params, tasks, key, 10, "single", 2, flag).returns
        np.testing.assert_allclose(traced(jnp.asarray(flag)), static, rtol=1e-5, atol=1e-6)
    assert not np.allclose(traced(jnp.asarray(True)), traced(jnp.asarray(False)))


def test_bad_config_and_cli_errors_before_compile():
    from train.cli import parse_args

    for argv in (["--preset", "nope"], ["--iterations", "0"], ["--variant", "XP"],
                 ["--checkpoint-every", "0"]):
        with pytest.raises(SystemExit):
            parse_args(argv)
    with pytest.raises(ValueError, match="unknown PearlConfig fields"):
        preset("smoke", learning_rat=1e-3)
    with pytest.raises(ValueError, match="meta_batch"):
        PearlConfig(num_train_tasks=4, meta_batch=8)
    with pytest.raises(ValueError, match="motion_source"):
        PearlConfig(motion_source="lidar")
    with pytest.raises(ValueError, match="context_sampling"):
        PearlConfig(context_sampling="recent")
    with pytest.raises(ValueError, match="concurrent_collection"):
        PearlConfig(concurrent_collection=True, posterior_episodes=2)
    with pytest.raises(ValueError, match="mode"):
        trainer, params = _trained_params(PointGoalEnv())
        adapt(trainer, params, jnp.zeros((1, 3)), jax.random.PRNGKey(0), 5, "episode")


def test_best_snapshot_keeps_each_seeds_best_params():
    from mjx_pih.pearl.loop import BestSnapshot

    def params(a, b):  # two seeds' params: a leading seed axis, like a vmapped state
        return {"w": jnp.array([[a, a], [b, b]]), "b": jnp.array([a, b])}

    best = BestSnapshot(params(0.0, 0.0), instances=2)
    best.offer(params(1.0, 1.0), [0.5, 0.2], iteration=10)
    best.offer(params(2.0, 2.0), [0.4, 0.6], iteration=20)  # seed 1 improves, seed 0 not
    best.offer(params(3.0, 3.0), [0.5, 0.6], iteration=30)  # ties keep the earlier
    np.testing.assert_array_equal(best.iteration, [10, 20])
    np.testing.assert_allclose(best.score, [0.5, 0.6])
    np.testing.assert_array_equal(best.params["w"], [[1.0, 1.0], [2.0, 2.0]])
    np.testing.assert_array_equal(best.params["b"], [1.0, 2.0])
