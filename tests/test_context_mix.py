"""Mixed training contexts, the masked posterior, hyperparameters as a batch axis, and the
paper's per-epoch test (on the point-goal probe)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.evaluation import make_paper_test, make_posterior_spread, paper_test
from mjx_pih.pearl import buffers
from mjx_pih.pearl.adaptation import adapt
from mjx_pih.pearl.config import CONTEXT_KINDS, PearlConfig
from mjx_pih.pearl.posterior import product_of_gaussians
from mjx_pih.pearl.train import make_trainer, stack_hypers
from mjx_pih.probe import PointConfig, PointGoalEnv

TINY = PearlConfig(num_train_tasks=4, envs_per_task=2, grad_steps=3, meta_batch=4,
                   batch_size=32, context_batch=16, replay_capacity=1000, hidden=(32, 32),
                   reward_scale=1.0, context_sampling="mixed")


def test_masked_product_is_the_product_over_the_kept_transitions():
    """The masked product equals the unmasked product of the kept subset, whatever the
    dropped factors hold (here also inf and NaN means, a zero variance)."""
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(5, 9, 3)).astype(np.float32)
    var = rng.uniform(0.01, 2.0, size=(5, 9, 3)).astype(np.float32)
    mask = rng.uniform(size=(5, 9)) < 0.5
    mask[:, 0] = True
    mean[~mask] = np.array([np.inf, np.nan, 1e30], np.float32)
    var[~mask] = 0.0
    post = product_of_gaussians(jnp.asarray(mean), jnp.asarray(var), jnp.asarray(mask))
    for t in range(5):
        kept = product_of_gaussians(jnp.asarray(mean[t, mask[t]]), jnp.asarray(var[t, mask[t]]))
        np.testing.assert_allclose(post.mean[t], kept.mean, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(post.variance[t], kept.variance, rtol=1e-5)
    # float 0 / 1 masks (as adaptation keeps) mean the same
    as_float = product_of_gaussians(jnp.asarray(mean), jnp.asarray(var),
                                    jnp.asarray(mask, jnp.float32))
    np.testing.assert_array_equal(as_float.mean, post.mean)


def test_mixed_contexts_are_of_the_three_kinds_at_their_frequencies():
    """Entries numbered by position (4 env windows of 10 in a task): a window is one aligned
    window, a prefix the first k of a run from an aligned start (into the next window, k in
    1 … context_batch, uniform), pooled ``context_batch`` draws; kinds at ``mix``."""
    window, batch, size = 10, 16, 40
    buf = buffers.filled({"i": jnp.arange(2 * size).reshape(2, size) % size})
    mix = jnp.array([0.2, 0.5, 0.3])
    draws = 20_000
    data, mask, kind = jax.jit(buffers.sample_mixed, static_argnums=(4, 5))(
        buf, jax.random.PRNGKey(0), jnp.ones(draws, jnp.int32), mix, window, batch)
    idx, mask, kind = map(np.asarray, (data["i"], mask, kind))
    assert idx.shape == mask.shape == (draws, max(window, batch))
    freq = np.bincount(kind, minlength=3) / draws
    np.testing.assert_allclose(freq, mix, atol=0.015)
    kept = mask.sum(1)
    assert not np.any(mask[:, 1:] & ~mask[:, :-1])  # the kept entries come first
    w, p, o = (kind == CONTEXT_KINDS.index(k) for k in ("window", "prefix", "pooled"))
    assert np.all(kept[w] == window) and np.all(kept[o] == batch)
    np.testing.assert_array_equal(np.unique(kept[p]), np.arange(1, batch + 1))
    assert abs(kept[p].mean() - (batch + 1) / 2) < 0.2
    for rows in (w, p):  # runs from an aligned start, wrapping over the task's entries
        assert np.all(idx[rows, 0] % window == 0)
        np.testing.assert_array_equal(idx[rows], (idx[rows, :1] + np.arange(idx.shape[1]))
                                      % size)
    assert np.any(kept[p] > window)  # prefixes run on into the next env's window
    assert not np.all(np.diff(idx[o], axis=1) % size == 1)  # pooled draws do not chain
    # A zero probability never draws its kind.
    _, _, kind = buffers.sample_mixed(buf, jax.random.PRNGKey(1), jnp.ones(2000, jnp.int32),
                                      jnp.array([0.0, 1.0, 0.0]), window, batch)
    assert np.all(np.asarray(kind) == 1)


def test_context_mix_config_errors_and_cli_form():
    assert PearlConfig(context_mix="2:0:2").context_mix == (0.5, 0.0, 0.5)
    assert PearlConfig(context_mix=[0.5, 0.5, 0.0]).context_mix == (0.5, 0.5, 0.0)
    assert PearlConfig(context_mix=(1, 1, 2)).context_mix == (0.25, 0.25, 0.5)  # weights
    for bad in ((0.5, 0.5), (0.5, 0.6, -0.1), (0.0, float("nan"), 1.0), (1.0, float("inf"), 0.0),
                "a:b:c", "0:0:0", None):
        with pytest.raises(ValueError, match="context_mix"):
            PearlConfig(context_mix=bad)


@pytest.fixture(scope="module")
def env():
    return PointGoalEnv()


@pytest.mark.slow
def test_sweep_points_as_a_batch_equal_separate_runs(env):
    """One vmapped iteration over (kl_weight, context_mix) points trains each exactly as a
    run with those values in its config (same keys); the points differ."""
    tasks = env.tasks(TINY.num_train_tasks)
    points = [dataclasses.replace(TINY, kl_weight=0.001),
              dataclasses.replace(TINY, kl_weight=0.5, context_mix=(0.0, 0.2, 0.8))]
    trainer = make_trainer(env, TINY, tasks)
    keys = jax.random.split(jax.random.PRNGKey(4), len(points))
    step = jax.jit(jax.vmap(trainer.iteration, in_axes=(0, None, 0)))
    states = jax.vmap(trainer.init)(keys)
    for _ in range(2):  # the second iteration's posterior episodes use the mix too
        states, joint_metrics = step(states, None, stack_hypers(points))
    for i, config in enumerate(points):
        alone = make_trainer(env, config, tasks)
        state = alone.init(keys[i])
        one = jax.jit(alone.iteration)
        for _ in range(2):
            state, metrics = one(state)
        mine = jax.tree.map(lambda x, i=i: x[i], states.params)
        for a, b in zip(jax.tree.leaves(state.params), jax.tree.leaves(mine)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(metrics["kl"]), float(joint_metrics["kl"][i]),
                                   rtol=1e-5)
    enc = jax.tree.leaves(states.params["encoder"])[0]
    assert not np.allclose(enc[0], enc[1])


@pytest.fixture(scope="module")
def trained(env):
    trainer = make_trainer(env, TINY, env.tasks(TINY.num_train_tasks))
    state, _ = jax.jit(trainer.iteration)(trainer.init(jax.random.PRNGKey(0)))
    return state.params


@pytest.mark.slow
@pytest.mark.parametrize("success_radius, steps_each", [(1e-9, 20), (5.0, 1)])
def test_trials_end_after_their_trajectories(trained, success_radius, steps_each):
    """``trajectories``: a trial stops after that many trajectories (20 steps without
    success, 1 when every step succeeds): posterior updates and the return stop there."""
    env = PointGoalEnv(PointConfig(success_radius=success_radius))
    trainer = make_trainer(env, TINY, env.tasks(TINY.num_train_tasks))
    tasks, key = jnp.asarray(env.tasks(3)), jax.random.PRNGKey(2)
    limited = adapt(trainer, trained, tasks, key, 60, "trajectory", 2, trajectories=2)
    np.testing.assert_array_equal(limited.trajectories_done, 2)
    np.testing.assert_array_equal(limited.posterior_updates, 2)
    full = adapt(trainer, trained, tasks, key, 60, "trajectory", 2)
    np.testing.assert_array_equal(full.trajectories_done, 60 // steps_each)
    three = adapt(trainer, trained, tasks, key, 60, "trajectory", 2, trajectories=3)
    # the steps before the limit are the same steps: returns grow with the trajectories
    assert np.all(np.asarray(limited.returns) > np.asarray(three.returns))
    if steps_each == 20:  # three trajectories fill the 60 steps: no step is left out
        np.testing.assert_allclose(three.returns, full.returns, rtol=1e-6)
        result = paper_test(trainer, trained, tasks, key, trials=2, trajectories=3)
        np.testing.assert_allclose(result.average_return,
                                   np.asarray(full.returns).reshape(3, 2).mean(1) / 3,
                                   rtol=1e-6)
        np.testing.assert_array_equal(result.success, 0.0)
    else:
        result = paper_test(trainer, trained, tasks, key, trials=2, trajectories=3)
        np.testing.assert_array_equal(result.success, 1.0)
    std = np.asarray(limited.posterior_std)
    assert std.shape == (6, TINY.latent_size) and np.all((std > 0) & (std < 1))
    # Before any trajectory has ended the posterior is the prior's.
    early = adapt(trainer, trained, tasks, key, 10, "trajectory", 2)
    if steps_each == 20:
        np.testing.assert_array_equal(early.posterior_std, 1.0)


@pytest.mark.slow
def test_jitted_paper_test_and_spread_over_runs(env, trained):
    """Over a run axis (two copies of one agent, two variant codes), the jitted tests give
    each run what one call gives it."""
    trainer = make_trainer(env, TINY, env.tasks(TINY.num_train_tasks))
    tasks = jnp.asarray(env.tasks(3, seed=1))
    params = jax.tree.map(lambda x: jnp.stack([x, x]), trained)
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    codes = jnp.array([0, 1])
    runs = make_paper_test(trainer, tasks, trials=2, trajectories=2)(params, keys, codes)
    assert runs.average_return.shape == (2, 3)
    for i in range(2):
        one = paper_test(trainer, trained, tasks, keys[i], 2, 2, variant=int(codes[i]))
        np.testing.assert_allclose(runs.average_return[i], one.average_return, rtol=1e-5)
    single, first = make_posterior_spread(trainer, tasks, trials=2, single_steps=30)(
        params, keys, codes)
    assert single.shape == first.shape == (2, 3)
    assert np.all((np.asarray(single) > 0) & (np.asarray(single) < 1))
    assert np.all((np.asarray(first) > 0) & (np.asarray(first) < 1))


@pytest.mark.slow
def test_train_variant_keeps_each_runs_best_paper_test(env):
    """compare_variants.train_variant with eval_every: a paper test of every run (here 2
    points × 2 seeds) after each iteration on the training tasks, and per run the best
    instance is the iteration of its highest average return (the first of equals)."""
    from benchmarks.compare_variants import train_variant

    config = dataclasses.replace(TINY, iterations=3, grad_steps=2)
    points = [config, dataclasses.replace(config, kl_weight=0.5)]
    run = train_variant(env, config, 2, env.tasks(config.num_train_tasks), lambda line: None,
                        points=points, eval_every=1, paper_trials=2, paper_trajectories=2)
    assert run.done == 3 and [h["iteration"] for h in run.paper_test] == [1, 2, 3]
    scores = np.asarray([h["average_return"] for h in run.paper_test])  # (evals, runs)
    assert scores.shape == (3, 4) and np.all(scores < 0)
    np.testing.assert_array_equal(run.best.iteration, 1 + np.argmax(scores, axis=0))
    np.testing.assert_allclose(run.best.score, scores.max(0))
    assert int(run.state.grad_steps[0]) == 3 * config.grad_steps


@pytest.mark.slow
def test_train_variant_records_provenance_once_the_loop_accepts_the_run_dir(env, tmp_path):
    """compare_variants --run-dir: the command's provenance goes into the run dir after the
    loop has accepted it (for mjx-pih-export to copy); a second command refused there (the
    run has trained, no resume) leaves the trained run's record as it was."""
    from benchmarks.compare_variants import train_variant
    from mjx_pih.export import run_provenance

    config = dataclasses.replace(TINY, iterations=1, grad_steps=1)
    tasks = env.tasks(config.num_train_tasks)
    header = {"benchmark": "compare_variants", "device": "GPU A", "jax": "0.11.2",
              "commit": "abc1234", "command": "first"}
    where = str(tmp_path / "OP")
    train_variant(env, config, 1, tasks, lambda line: None, run_dir=where, provenance=header)
    assert run_provenance(where) == {k: header[k] for k in ("device", "jax", "commit", "command")}
    with pytest.raises(FileExistsError):
        train_variant(env, config, 1, tasks, lambda line: None, run_dir=where,
                      provenance={**header, "device": "GPU B", "command": "second"})
    assert run_provenance(where)["command"] == "first"


@pytest.mark.parametrize("k, ends", [(2, (4, 9)), (3, (5, 11)), (5, (2, 9))])
def test_prior_redraw_schedule_is_the_runners(k, ends):
    """The JAX loop's redraw steps (``prior_redraw``) are the NumPy Adapter's: after moves
    k, 2k, ... of the first trajectory, not on its last move (a multiple of k or not, the
    posterior's z comes then), never later."""
    from mjx_pih.deploy.runner import Adapter
    from mjx_pih.pearl.adaptation import prior_redraw

    steps = 14
    ended = np.cumsum([0] + [t in ends for t in range(steps - 1)])  # ended before step t
    update = np.array([t in ends for t in range(steps)])
    jax_steps = [t for t in range(steps)
                 if bool(prior_redraw(jnp.int32(t), jnp.int32(ended[t]), update[t], k))]
    expected = [t for t in range(ends[0]) if (t + 1) % k == 0]
    assert jax_steps == expected
    policy = _RunnerStub()
    ad = Adapter(policy, "trajectory", seed=1, prior_segment=k)
    changed = []
    for t in range(steps):
        before = ad.z.copy()
        ad.observe(None, None, None, 0.0, episode_ended=bool(update[t]))
        if not np.array_equal(before, ad.z) and not update[t]:
            changed.append(t)
    assert changed == jax_steps


class _RunnerStub:
    """The runner Adapter's view of a policy: a 2-D latent and a unit factor per move."""

    latent_size = 2

    def context_features(self, *args):
        return None

    def encode(self, features):
        return np.zeros(2), np.ones(2)

    def posterior(self, means, variances):
        return means.mean(axis=0), np.full(2, 0.5)


def test_prior_segments_redraw_z_in_the_first_trajectory_only(trained):
    """``prior_segment``: the z ~ prior trajectory is split into legs with a new prior z
    each; no posterior update more, nothing changes before the first redraw or after the
    first trajectory's draws, and bad values are refused."""
    env = PointGoalEnv(PointConfig(success_radius=1e-9))  # never succeeds: 20-step trajectories
    trainer = make_trainer(env, TINY, env.tasks(TINY.num_train_tasks))
    tasks, key = jnp.asarray(env.tasks(3)), jax.random.PRNGKey(2)
    plain = adapt(trainer, trained, tasks, key, 40, "trajectory", 2)
    legs = adapt(trainer, trained, tasks, key, 40, "trajectory", 2, prior_segment=5)
    np.testing.assert_array_equal(legs.posterior_updates, plain.posterior_updates)
    assert not np.allclose(legs.returns, plain.returns)  # other z, other moves
    # the first 5 steps act on the same z ~ prior: the same steps, the same return
    first5 = [adapt(trainer, trained, tasks, key, 5, "trajectory", 2, prior_segment=k).returns
              for k in (None, 5)]
    np.testing.assert_allclose(first5[0], first5[1], rtol=1e-6)
    for bad in (0, -2, True, 2.5):
        with pytest.raises(ValueError, match="prior_segment must be"):
            adapt(trainer, trained, tasks, key, 10, "trajectory", 2, prior_segment=bad)
    with pytest.raises(ValueError, match="mode 'single' has none"):
        adapt(trainer, trained, tasks, key, 10, "single", 2, prior_segment=5)
