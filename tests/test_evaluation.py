"""Evaluation suite: curves over seeds, JSON schema round-trip, figures, mismatch errors."""

import json
from dataclasses import replace

import jax
import numpy as np
import pytest

from eval import plots
from mjx_pih.evaluation import (
    adaptation_curves,
    check_run_matches,
    joint_adaptation_curves,
    load_curves,
    save_curves,
    steps_to_reach,
)
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.train import make_trainer
from mjx_pih.probe import PointGoalEnv

TINY = PearlConfig(num_train_tasks=4, envs_per_task=2, grad_steps=5, meta_batch=4,
                   batch_size=32, context_batch=16, replay_capacity=1000, hidden=(32, 32),
                   reward_scale=1.0)


@pytest.fixture(scope="module")
def trained():
    env = PointGoalEnv()
    tasks = env.tasks(4)
    trainer = make_trainer(env, TINY, tasks)
    states = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.PRNGKey(0), 2))
    states, _ = jax.jit(jax.vmap(trainer.iteration))(states)
    return env, tasks, states.params


@pytest.fixture(scope="module")
def curves(trained):
    env, tasks, params = trained
    trainer = make_trainer(env, TINY, tasks)
    return adaptation_curves(trainer, params, {"training": tasks,
                                               "test": env.tasks(3, seed=5)},
                             steps=25, trials=2, key=jax.random.PRNGKey(1))


def test_joint_curves_equal_one_call_per_variant(trained):
    """Two variants' runs in one rollout (the variant a traced code) give each variant the
    curves of its own call; the same params under OP and MP give other curves, so the code
    reaches the context."""
    env, tasks, params = trained
    sets = {"training": tasks}
    both = jax.tree.map(lambda x: np.concatenate([x, x]), params)  # OP's 2 seeds, MP's 2
    trainer = make_trainer(env, TINY, tasks)
    joint = joint_adaptation_curves(trainer, both, ["OP", "MP"], sets, 15, 2,
                                    jax.random.PRNGKey(1))
    for variant in ("OP", "MP"):
        alone = adaptation_curves(make_trainer(env, replace(TINY, variant=variant), tasks),
                                  params, sets, 15, 2, jax.random.PRNGKey(1))
        assert joint[variant]["variant"] == variant
        for mode in ("single", "trajectory"):
            a, b = alone["sets"]["training"][mode], joint[variant]["sets"]["training"][mode]
            np.testing.assert_allclose(a["per_seed"], b["per_seed"])
            np.testing.assert_allclose(a["mean_return"], b["mean_return"], rtol=1e-5)
    returns = [joint[v]["sets"]["training"]["single"]["mean_return"] for v in ("OP", "MP")]
    assert abs(returns[0] - returns[1]) > 1e-6
    with pytest.raises(ValueError, match="do not split"):
        joint_adaptation_curves(trainer, both, ["OP", "MP", "MR"], sets, 15, 2,
                                jax.random.PRNGKey(1))


def test_one_mode_alone_gives_that_modes_curves(trained, curves):
    """A call for the trajectory mode alone draws what the call for both modes drew."""
    env, tasks, params = trained
    alone = adaptation_curves(make_trainer(env, TINY, tasks), params, {"training": tasks},
                              steps=25, trials=2, key=jax.random.PRNGKey(1),
                              modes=("trajectory",))
    assert "single" not in alone["sets"]["training"]
    np.testing.assert_allclose(alone["sets"]["training"]["trajectory"]["per_seed"],
                               curves["sets"]["training"]["trajectory"]["per_seed"])
    with pytest.raises(ValueError, match="adaptation modes"):
        adaptation_curves(make_trainer(env, TINY, tasks), params, {"training": tasks},
                          steps=25, trials=2, key=jax.random.PRNGKey(1), modes=("spiral",))


def test_curves_shapes_and_ranges(curves):
    assert curves["seeds"] == 2 and curves["steps"] == 25
    for name in ("training", "test"):
        for mode in ("single", "trajectory"):
            entry = curves["sets"][name][mode]
            mean, std = np.asarray(entry["mean"]), np.asarray(entry["std"])
            assert mean.shape == (25,) and np.all((mean >= 0) & (mean <= 1))
            assert np.all(np.diff(mean) >= -1e-9)  # success is counted once: never decreases
            assert np.all(std >= 0)
            np.testing.assert_allclose(np.mean(entry["per_seed"], 0), mean, atol=1e-6)


def test_curves_json_round_trip_and_schema_errors(curves, tmp_path):
    path = tmp_path / "curves.json"
    save_curves(str(path), curves)
    assert load_curves(str(path)) == json.loads(json.dumps(curves))
    broken = json.loads(json.dumps(curves))
    broken["sets"]["test"]["single"]["mean"] = broken["sets"]["test"]["single"]["mean"][:-1]
    path.write_text(json.dumps(broken))
    with pytest.raises(ValueError, match="points"):
        load_curves(str(path))
    path.write_text(json.dumps(dict(curves, schema_version=0)))
    with pytest.raises(ValueError, match="schema version"):
        load_curves(str(path))


def test_figures_are_written_and_not_blank(curves, tmp_path):
    import matplotlib.image

    rows = [{"iteration": i, "train_return": -30 + i, "test_return": -32 + i} for i in range(5)]
    paths = [
        plots.success_figure({"MP": curves, "OP": curves}, str(tmp_path / "success.png")),
        plots.training_figure({"MP": rows}, str(tmp_path / "training.png")),
        plots.task_layout_figure({"training": np.array([[1.0, 2.0], [-3.0, 0.5]]),
                                  "OOD": np.array([[6.0, -7.0]])},
                                 str(tmp_path / "tasks.png"), 4.0),
    ]
    for path in paths:
        image = matplotlib.image.imread(path)
        assert image.shape[0] > 100 and image.std() > 0.01


def test_steps_to_reach():
    assert steps_to_reach([0.0, 0.5, 0.96, 1.0], 0.95) == 3
    assert steps_to_reach([0.0, 0.5], 0.95) is None


def test_mismatched_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="MP run, not OP"):
        check_run_matches(PearlConfig(variant="MP"), "OP", None)
    with pytest.raises(ValueError, match="latent size 2, not 5"):
        check_run_matches(PearlConfig(), None, 5)
    from eval.cli import parse_args

    with pytest.raises(SystemExit):
        parse_args(["--run-dir", str(tmp_path / "nope"), "--out", str(tmp_path)])
