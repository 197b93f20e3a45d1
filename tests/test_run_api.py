"""``loop.run``, the one host loop: the same numbers as the plain jitted iterations it
replaced, a batch equal to its instances run alone, resume of a batch, NaN stop, the best
snapshot per instance (on the point-goal probe)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.context import variant_code
from mjx_pih.pearl.loop import (
    LoopOptions,
    RunDirError,
    TrainingDiverged,
    metrics_table,
    restore_params,
    run,
    seed_keys,
    single_transition,
    train,
)
from mjx_pih.pearl.train import make_trainer
from mjx_pih.probe import PointGoalEnv

TINY = PearlConfig(num_train_tasks=4, envs_per_task=2, grad_steps=3, meta_batch=4,
                   batch_size=32, context_batch=16, replay_capacity=1000, hidden=(32, 32),
                   iterations=2, reward_scale=1.0, seed=3)
QUIET = LoopOptions(progress=False, checkpoint_every=1, eval_every=1)
pytestmark = pytest.mark.slow  # each test compiles a trainer (20-30 s on 2 cores)


@pytest.fixture(scope="module")
def env():
    return PointGoalEnv()


@pytest.fixture(scope="module")
def tasks(env):
    return env.tasks(TINY.num_train_tasks)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def _plain(env, tasks, keys=None, codes=None, iterations=TINY.iterations):
    """The loops ``run`` replaced: ``jit(iteration)`` on one key (the CLI's), or
    ``jit(vmap(iteration))`` over keys (the benchmarks'), codes traced if given."""
    trainer = make_trainer(env, TINY, tasks)
    if keys is None:
        state = jax.jit(trainer.init)(jax.random.PRNGKey(TINY.seed))
        step = jax.jit(trainer.iteration)
        for _ in range(iterations):
            state, metrics = step(state)
        return state, metrics
    state = jax.jit(jax.vmap(trainer.init))(keys)
    step = jax.jit(jax.vmap(trainer.iteration))
    for _ in range(iterations):
        state, metrics = step(state) if codes is None else step(state, codes, None)
    return state, metrics


@pytest.fixture(scope="module")
def batch_of_two(env, tasks):
    return run(env, TINY, seeds=2, train_tasks=tasks, options=QUIET)


def test_one_instance_is_the_plain_jitted_loop_bit_for_bit(env, tasks):
    result = run(env, TINY, train_tasks=tasks, options=QUIET)
    state, metrics = _plain(env, tasks)
    assert result.done == TINY.iterations and len(result.rows) == TINY.iterations
    for a, b in zip(_leaves(result.params), _leaves(state.params)):
        np.testing.assert_array_equal(a, b)
    assert result.rows[-1]["critic_loss"] == float(metrics["critic_loss"])
    assert result.best is None  # no evaluator, no best snapshot
    policy = result.make_policy(result.params)
    obs, z = jnp.zeros(env.observation_size), jnp.zeros(TINY.latent_size)
    action = policy(obs, z, jax.random.PRNGKey(0), deterministic=True)
    assert action.shape == (env.action_size,) and np.all(np.abs(np.asarray(action)) <= 1)
    assert not np.allclose(policy(obs, z, jax.random.PRNGKey(0)), action)  # sampled


def test_a_batch_is_the_plain_vmapped_loop_and_equals_its_instances_alone(
        env, tasks, batch_of_two):
    keys = seed_keys(TINY, 2)
    state, metrics = _plain(env, tasks, keys)
    for a, b in zip(_leaves(batch_of_two.params), _leaves(state.params)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(batch_of_two.rows[-1]["critic_loss"],
                                  np.asarray(metrics["critic_loss"]))
    for i in range(2):  # vmap consistency: each instance as a run of its own key
        alone = run(env, TINY, keys=keys[i], train_tasks=tasks, options=QUIET)
        for a, b in zip(_leaves(alone.params), _leaves(batch_of_two.params)):
            np.testing.assert_allclose(a, b[i], rtol=1e-4, atol=1e-6)
    enc = _leaves(batch_of_two.params["encoder"])[0]
    assert not np.allclose(enc[0], enc[1])  # the seeds train apart


def test_variants_are_groups_of_the_same_seed_keys(env, tasks):
    result = run(env, TINY, seeds=1, variants=["OP", "MR"], train_tasks=tasks, options=QUIET)
    codes = jnp.asarray([variant_code("OP"), variant_code("MR")])
    state, _ = _plain(env, tasks, seed_keys(TINY, 1, 2), codes)
    for a, b in zip(_leaves(result.params), _leaves(state.params)):
        np.testing.assert_array_equal(a, b)
    assert result.names == ["OP", "MR"]
    with pytest.raises(ValueError, match="variants must be"):
        run(env, TINY, seeds=1, variants=["XP"], train_tasks=tasks)
    with pytest.raises(ValueError, match="pass seeds"):
        run(env, TINY, variants=["OP"], train_tasks=tasks)


def _evaluated(env, tasks, run_dir, iterations, resume=False, options=QUIET):
    config = dataclasses.replace(TINY, iterations=iterations)
    return run(env, config, seeds=2, train_tasks=tasks, options=options, run_dir=run_dir,
               resume=resume, evaluator=single_transition(tasks, env.tasks(2, seed=1), 10, 1,
                                                          TINY.seed))


def _strip(rows):
    return [{k: np.asarray(v).tolist() for k, v in r.items() if not k.endswith("_s")}
            for r in rows]


def test_a_batch_resumed_equals_it_uninterrupted_best_snapshot_included(env, tasks, tmp_path):
    full = _evaluated(env, tasks, str(tmp_path / "full"), 3)
    _evaluated(env, tasks, str(tmp_path / "cut"), 1)  # "killed" after its checkpoint 1
    resumed = _evaluated(env, tasks, str(tmp_path / "cut"), 3, resume=True)
    for a, b in zip(_leaves(full.state), _leaves(resumed.state)):
        np.testing.assert_array_equal(a, b)
    assert _strip(full.rows) == _strip(resumed.rows)  # the first read back from the table
    assert _strip(metrics_table(str(tmp_path / "full"))) == _strip(
        metrics_table(str(tmp_path / "cut")))
    # Per instance, the best is the first iteration of its highest training-task success.
    success = np.asarray([r["train_success"] for r in full.rows])  # (iterations, instances)
    np.testing.assert_array_equal(full.best.iteration, 1 + np.argmax(success, axis=0))
    np.testing.assert_array_equal(resumed.best.iteration, full.best.iteration)
    for a, b in zip(_leaves(full.best.tree), _leaves(resumed.best.tree)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.asarray(full.best.tree.grad_steps),
                                  full.best.iteration * TINY.grad_steps)
    table = metrics_table(str(tmp_path / "cut"))  # one row per iteration and instance
    assert [(r["iteration"], r["instance"]) for r in table] == [
        (i, k) for i in (1, 2, 3) for k in (0, 1)]
    with pytest.raises(RunDirError, match="batch.seeds: run 2, given 3"):  # another batch size is another run
        run(env, dataclasses.replace(TINY, iterations=4), seeds=3, train_tasks=tasks,
            options=QUIET, run_dir=str(tmp_path / "cut"), resume=True)


def test_nan_stops_a_batch_and_names_the_iteration(env, tasks, tmp_path):
    faulty = dataclasses.replace(QUIET, fault_at_iteration=2)
    with pytest.raises(TrainingDiverged, match="iteration 2 .instances 0, 1.*iteration 1"):
        run(env, TINY, seeds=2, train_tasks=tasks, options=faulty,
            run_dir=str(tmp_path / "nan"))


def test_time_cap_stops_and_the_progress_callback_sees_every_iteration(env, tasks):
    seen = []
    capped = dataclasses.replace(QUIET, max_train_s=1e-9)
    result = run(env, dataclasses.replace(TINY, iterations=5), seeds=2, train_tasks=tasks,
                 options=capped, progress=seen.append)
    assert result.done == 1 and [p.iteration for p in seen] == [1]
    assert seen[0].total == 5 and result.train_s > 0 and result.compile_s > 0


def test_train_with_seeds_writes_a_batch_run_that_restores_per_instance(env, tasks, tmp_path):
    """``train(seeds=2)`` (``mjx-pih-train --seeds 2``): each instance's checkpoint and best
    snapshot restore alone, equal to that instance of the batch."""
    run_dir = str(tmp_path / "batch")
    options = LoopOptions(progress=False, checkpoint_every=1, eval_every=1, eval_steps=10,
                          eval_trials=1)
    row = train(env, TINY, run_dir, options=options, train_tasks=tasks,
                test_tasks=env.tasks(2, seed=1), seeds=2)
    assert np.shape(row["train_success"]) == (2,) and row["iteration"] == TINY.iterations
    _, batch = restore_params(run_dir, env, TINY, tasks)
    for i in range(2):
        _, one = restore_params(run_dir, env, TINY, tasks, instance=i)
        for a, b in zip(_leaves(one.params), _leaves(batch.params)):
            np.testing.assert_array_equal(a, b[i])
        _, best = restore_params(run_dir, env, TINY, tasks, best=True, instance=i)
        assert int(best.grad_steps) % TINY.grad_steps == 0 and int(best.grad_steps) > 0
    with pytest.raises(ValueError, match="instance=2"):
        restore_params(run_dir, env, TINY, tasks, instance=2)


class _Killed(Exception):
    """Stands for a kill after an iteration's saves (the loop seals what it wrote)."""


def _scripted(scores):
    """An evaluator whose per-instance score at iteration i is ``scores[i]`` (the best
    snapshot's choice then known in advance)."""
    from mjx_pih.pearl.loop import Evaluator

    def build(trainer, instances):
        def evaluate(params, iteration, last):
            return {"train_success": np.asarray(scores[iteration], float)}
        return Evaluator(evaluate, "train_success")
    return build


def test_a_best_snapshot_saved_after_the_last_checkpoint_is_not_lost(env, tasks, tmp_path):
    """Killed after a best snapshot newer than the last checkpoint: the resume restores the
    best as of that checkpoint (instance 0's from iteration 1, which a later save of
    instance 1's would otherwise have replaced on disk) and ends as the uninterrupted run."""
    scores = {1: [5, 1], 2: [1, 2], 3: [1, 3], 4: [0, 0]}
    config = dataclasses.replace(TINY, iterations=4)
    options = dataclasses.replace(QUIET, checkpoint_every=2)

    def go(run_dir, resume=False, progress=None):
        return run(env, config, seeds=2, train_tasks=tasks, options=options, run_dir=run_dir,
                   resume=resume, evaluator=_scripted(scores), progress=progress)

    full = go(str(tmp_path / "full"))
    np.testing.assert_array_equal(full.best.iteration, [1, 3])

    def kill_at_3(p):
        if p.iteration == 3:
            raise _Killed

    with pytest.raises(_Killed):
        go(str(tmp_path / "cut"), progress=kill_at_3)
    resumed = go(str(tmp_path / "cut"), resume=True)
    np.testing.assert_array_equal(resumed.best.iteration, [1, 3])
    for a, b in zip(_leaves(full.best.tree), _leaves(resumed.best.tree)):
        np.testing.assert_array_equal(a, b)
    # the run's training seconds: the resumed process's iterations and the earlier ones
    assert resumed.train_s == pytest.approx(sum(r["iteration_s"] for r in resumed.rows))
    assert [r["iteration"] for r in resumed.rows] == [1, 2, 3, 4]
