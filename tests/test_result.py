"""``result.LearnerEvaluation``, the evaluation of ``mjx-pih-train``'s result: the numbers
the separate learner script computed (its evaluation written out here as it ran it: a
periodic evaluator inside ``loop.run``, the final evaluation after it), bit for bit, and a
resumed finished run gives the same result (on the point-goal probe)."""

import dataclasses
import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.pearl.adaptation import adapt
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.loop import (
    BestSnapshot,
    LoopOptions,
    RunDirError,
    Snapshot,
    batch_of,
    check_run_dir,
    metrics_table,
    paper_selection,
    restore_params,
    run,
)
from mjx_pih.pearl.result import PERIODIC, EvalSpec, LearnerEvaluation, run_summary, spec_record
from mjx_pih.probe import PointConfig, PointGoalEnv

TINY = PearlConfig(num_train_tasks=4, envs_per_task=2, grad_steps=3, meta_batch=4,
                   batch_size=32, context_batch=16, replay_capacity=1000, hidden=(32, 32),
                   iterations=3, reward_scale=1.0, seed=3)
SPEC = EvalSpec(adapt_steps=20, trials=3, eval_every=2, paper_trials=2, paper_trajectories=2)
SEEDS = 2


@pytest.fixture(scope="module")
def env():
    # a wide success radius, so that success rates are neither all 0 nor all 1
    return PointGoalEnv(PointConfig(goal_radius=0.25, success_radius=0.15))


@pytest.fixture(scope="module")
def task_sets(env):
    return env.tasks(TINY.num_train_tasks), env.tasks(3, seed=1)


@pytest.fixture(scope="module")
def recorded(env, task_sets, tmp_path_factory):
    """A run evaluated by LearnerEvaluation, with the params after every iteration."""
    run_dir = str(tmp_path_factory.mktemp("result") / "run")
    params = {}
    evaluation = LearnerEvaluation(*task_sets, SPEC, TINY.iterations, TINY.seed)
    result = run(env, TINY, seeds=SEEDS, train_tasks=task_sets[0], evaluator=evaluation,
                 options=LoopOptions(progress=False, eval_every=SPEC.eval_every),
                 run_dir=run_dir, progress=lambda p: params.update({p.iteration: p.state}))
    return result, evaluation.final(result), params, run_dir


def _reference(trainer, states, train_tasks, test_tasks, done):
    """The learner script's evaluation of a run's states by iteration, as it computed them."""
    all_tasks = jnp.asarray(np.concatenate([train_tasks, test_tasks]))
    n = len(train_tasks)

    def success(params, tasks, key, deterministic, mode="single"):
        result = adapt(trainer, params, tasks, key, SPEC.adapt_steps, mode, SPEC.trials,
                       deterministic)
        per_task = (result.first_success <= SPEC.adapt_steps).reshape(tasks.shape[0], -1)
        return jnp.mean(per_task, axis=1)

    single = jax.jit(jax.vmap(success, in_axes=(0, None, 0, None)))
    traj = jax.jit(jax.vmap(lambda p, t, k: success(p, t, k, False, "trajectory"),
                            in_axes=(0, None, 0)))
    paper = paper_selection(train_tasks, SEEDS, trials=SPEC.paper_trials,
                            trajectories=SPEC.paper_trajectories,
                            seed=TINY.seed)(trainer, SEEDS).evaluate

    def evaluate(params, keys, deterministic=False):
        per_task = np.asarray(single(params, all_tasks, keys, jnp.asarray(deterministic)))
        return per_task[:, :n], per_task[:, n:]

    best = BestSnapshot(Snapshot(states[1].params, states[1].env_steps,
                                 states[1].grad_steps), SEEDS)
    periodic = {}
    for it in range(SPEC.eval_every, done, SPEC.eval_every):  # before the last
        k = jax.random.split(jax.random.PRNGKey(1000 + it - 1), SEEDS)
        tr, te = (x.mean(1) for x in evaluate(states[it].params, k))
        paper_return = paper(states[it].params, it, False)["paper_return"]
        periodic[it] = (tr, te, paper_return)
        best.offer(Snapshot(states[it].params, states[it].env_steps, states[it].grad_steps),
                   paper_return, it)
    final = states[done]
    k = jax.random.split(jax.random.PRNGKey(7), SEEDS)
    train_success, test_success = evaluate(final.params, k)
    train_mean, test_mean = evaluate(final.params, k, True)
    train_traj = np.asarray(traj(final.params, all_tasks, k))[:, :n].mean(1)
    paper_final = paper(final.params, done, False)
    best.offer(Snapshot(final.params, final.env_steps, final.grad_steps),
               paper_final["paper_return"], done)
    k = jax.random.split(jax.random.PRNGKey(8), SEEDS)
    best_train, best_test = (x.mean(1) for x in evaluate(best.params, k))
    return {"train_success_per_task": train_success.tolist(),
            "test_success_per_task": test_success.tolist(),
            "train_success_per_seed": train_success.mean(1).tolist(),
            "test_success_per_seed": test_success.mean(1).tolist(),
            "train_success_per_seed_mean_actions": train_mean.mean(1).tolist(),
            "test_success_per_seed_mean_actions": test_mean.mean(1).tolist(),
            "train_success_per_seed_trajectory": train_traj.tolist(),
            "final_train_paper_return_per_seed": paper_final["paper_return"].tolist(),
            "final_train_paper_success_per_seed": paper_final["paper_success"].tolist(),
            "best_iteration_per_seed": best.iteration.tolist(),
            "best_selection_score_per_seed": best.score.tolist(),
            "best_train_success_per_seed": best_train.tolist(),
            "best_test_success_per_seed": best_test.tolist()}, periodic


@pytest.mark.slow  # these three compile a trainer and the evaluations
def test_the_result_is_the_learner_scripts_evaluation_bit_for_bit(recorded, task_sets):
    result, final, states, _ = recorded
    expected, periodic = _reference(result.trainer, states, *task_sets, result.done)
    for name, value in expected.items():
        assert final.fields[name] == value, name
    rates = np.concatenate([expected["train_success_per_task"],
                            expected["test_success_per_task"]], axis=1)
    assert 0 < rates.mean() < 1  # the comparison is not one of zeros
    summary = run_summary(result)
    assert [h["iteration"] for h in summary["history"]] == list(periodic)
    for h in summary["history"]:
        tr, te, paper_return = periodic[h["iteration"]]
        assert h["train_success"] == tr.tolist() and h["test_success"] == te.tolist()
        assert h["train_paper_return"] == paper_return.tolist()
    assert summary["iterations_done"] == TINY.iterations and summary["seeds"] == SEEDS
    assert summary["env_steps_all_seeds"] == SEEDS * int(result.state.env_steps[0])
    assert len(summary["trace"]["critic_loss"]) == TINY.iterations
    json.dumps({**summary, **final.fields})  # all JSON values


@pytest.mark.slow
def test_the_run_dir_keeps_the_best_snapshot_the_result_names(env, task_sets, recorded):
    """The last metrics row holds the final evaluation, so run_dir/best has the best
    snapshot the result names, the final params included where they scored highest."""
    _, final, states, run_dir = recorded
    last = [r for r in metrics_table(run_dir) if r["iteration"] == TINY.iterations]
    assert [r["final_train_paper_return"] for r in last] == final.fields[
        "final_train_paper_return_per_seed"]
    assert [r["final_train_success"] for r in last] == final.fields["train_success_per_seed"]
    _, saved = restore_params(run_dir, env, TINY, task_sets[0], best=True)
    for a, b in zip(jax.tree.leaves(final.best.params), jax.tree.leaves(saved.params)):
        np.testing.assert_array_equal(a, b)
    for i, it in enumerate(final.fields["best_iteration_per_seed"]):
        for a, b in zip(jax.tree.leaves(saved.params), jax.tree.leaves(states[it].params)):
            np.testing.assert_array_equal(a[i], b[i])


@pytest.mark.slow
def test_a_resumed_finished_run_evaluates_afresh_to_the_same_result(env, task_sets, recorded):
    result, final, _, run_dir = recorded
    evaluation = LearnerEvaluation(*task_sets, SPEC, TINY.iterations, TINY.seed)
    again = run(env, TINY, seeds=SEEDS, train_tasks=task_sets[0], evaluator=evaluation,
                options=LoopOptions(progress=False, eval_every=SPEC.eval_every),
                run_dir=run_dir, resume=True)
    assert again.done == result.done and again.compile_s == 0  # nothing left to train
    fields = evaluation.final(again).fields
    for name, value in final.fields.items():
        if not name.endswith("_s"):
            assert fields[name] == value, name
    # The summary is the whole run's, its earlier rows read back from metrics.csv: the same
    # evaluations (none where none ran: eval_every 2), seconds and rates.
    first, resumed = run_summary(result), run_summary(again)
    assert resumed["history"] == first["history"] and len(first["history"]) < result.done
    assert again.train_s == pytest.approx(result.train_s)
    assert resumed["env_steps_per_s"] == pytest.approx(first["env_steps_per_s"])


@pytest.mark.slow
def test_a_resume_with_another_evaluation_is_refused_by_name(env, task_sets, recorded,
                                                            tmp_path):
    """The evaluation chooses the best snapshot and makes the history: a resume with other
    trials or test tasks would mix two evaluations silently."""
    _, _, _, run_dir = recorded
    with open(os.path.join(run_dir, "config.json")) as f:
        stored = json.load(f)
    assert stored["evaluation"] == spec_record(SPEC, len(task_sets[1]))
    for spec, tasks, field in [(dataclasses.replace(SPEC, trials=SPEC.trials + 1),
                                task_sets[1], "evaluation.trials"),
                               (SPEC, task_sets[1][:-1], "evaluation.test_tasks")]:
        evaluation = LearnerEvaluation(task_sets[0], tasks, spec, TINY.iterations, TINY.seed)
        with pytest.raises(RunDirError, match=field):
            run(env, TINY, seeds=SEEDS, train_tasks=task_sets[0], evaluator=evaluation,
                options=LoopOptions(progress=False), run_dir=run_dir, resume=True)
    # A run dir written before runs recorded their evaluation: one line that says so.
    legacy = tmp_path / "legacy"
    shutil.copytree(run_dir, legacy)
    with open(legacy / "config.json", "w") as f:
        json.dump({k: v for k, v in stored.items() if k != "evaluation"}, f)
    with pytest.raises(RunDirError, match="evaluation: not recorded in this run's config.json"):
        check_run_dir(str(legacy), TINY, env.config, resume=True, batch=batch_of(TINY, SEEDS),
                      evaluation=spec_record(SPEC, len(task_sets[1])))
    # When it evaluates is not what it is (as iterations): no difference.
    often = dataclasses.replace(SPEC, eval_every=SPEC.eval_every + 1)
    assert check_run_dir(run_dir, TINY, env.config, resume=True,
                         batch=batch_of(TINY, SEEDS),
                         evaluation=spec_record(often, len(task_sets[1]))) == []


@pytest.mark.parametrize("field, value", [("adapt_steps", 0), ("trials", -1),
                                          ("eval_every", -1), ("select_by", "best"),
                                          ("paper_trials", 1.5)])
def test_bad_spec_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        EvalSpec(**{field: value})


def test_final_needs_the_run_it_evaluated():
    with pytest.raises(ValueError, match="evaluator"):
        LearnerEvaluation(np.zeros((1, 3)), np.zeros((1, 3)), SPEC, 1, 0).final(None)



@pytest.mark.slow
def test_one_instance_without_a_batch_axis(env, task_sets, tmp_path):
    """A run of one instance (``mjx-pih-train --seeds 1``): floats in the metrics rows,
    per-seed lists of one in the result, the final evaluation there as in the last row."""
    spec = dataclasses.replace(SPEC, eval_every=1, select_by="single")
    config = dataclasses.replace(TINY, iterations=2)
    evaluation = LearnerEvaluation(*task_sets, spec, config.iterations, config.seed)
    result = run(env, config, train_tasks=task_sets[0], evaluator=evaluation,
                 options=LoopOptions(progress=False, eval_every=1),
                 run_dir=str(tmp_path / "one"))
    rows = metrics_table(str(tmp_path / "one"))
    assert isinstance(result.rows[0]["train_success"], float) and "instance" not in rows[0]
    fields = evaluation.final(result).fields
    assert fields["train_success_per_seed"] == [rows[-1]["final_train_success"]]
    assert len(fields["best_iteration_per_seed"]) == 1
    scores = [rows[0]["train_success"], rows[-1]["final_train_success"]]  # by "single"
    assert fields["best_iteration_per_seed"] == [1 + int(np.argmax(scores))]
    summary = run_summary(result)
    assert summary["seeds"] == 1 and len(summary["history"][0]["train_success"]) == 1


def test_rows_read_back_leave_out_what_was_not_measured(tmp_path):
    """metrics.csv cells of iterations without an evaluation read back as absent keys (not
    NaN), so the history of a resumed run lists only the evaluations that ran."""
    from mjx_pih.pearl.loop import _write_rows
    from mjx_pih.pearl.result import rows_summary

    rows = [{"iteration": 1, "env_steps": 10, "iteration_s": 0.5, "critic_loss": 1.0},
            {"iteration": 2, "env_steps": 20, "iteration_s": 0.25, "critic_loss": 2.0,
             **{k: 0.5 for k in PERIODIC}}]
    _write_rows(str(tmp_path), rows)
    back = metrics_table(str(tmp_path))
    assert back == [{k: float(v) for k, v in r.items()} for r in rows]
    summary = rows_summary(back)
    assert [h["iteration"] for h in summary["history"]] == [2]
    assert summary["history"][0]["train_seconds"] == 0.75
    assert summary["trace"]["critic_loss"] == [1.0, 2.0]
    assert summary["trace"]["kl"] == [None, None]


class _Manager:
    def __init__(self, steps):
        self.steps = list(steps)

    def all_steps(self):
        return list(self.steps)

    def delete(self, step):
        self.steps.remove(step)


class _Saver:
    def __init__(self, steps, pending=None):
        self.manager, self.pending = _Manager(steps), pending


@pytest.mark.parametrize("best, checkpoints, pending, kept", [
    ([1, 2, 3], [2], None, [2, 3]),  # a resume from 2 restores best 2; 3 may yet be kept
    ([1, 3, 7], [5, 10], None, [3, 7]),  # from 5: best 3; from 10: best 7
    ([1, 2], [], None, [1, 2]),  # no checkpoint yet: nothing is known to be unneeded
    ([1, 2, 6], [5], 6, [1, 2, 6]),  # a save in progress: left for the next iteration
    ([4], [5, 10], None, [4]),
])
def test_best_snapshots_are_kept_while_a_checkpoint_may_resume_to_them(best, checkpoints,
                                                                       pending, kept):
    from mjx_pih.pearl.loop import _prune_best

    best_saver = _Saver(best, pending)
    _prune_best(best_saver, _Saver(checkpoints))
    assert best_saver.manager.all_steps() == kept
