"""Learning on probe tasks within a CPU budget (the point-goal robot, cheap to simulate)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.pearl.adaptation import adapt
from mjx_pih.pearl.config import PearlConfig, sac_from_scratch
from mjx_pih.pearl.train import make_trainer
from mjx_pih.probe import PointConfig, PointGoalEnv

COMMON = {"envs_per_task": 4, "grad_steps": 200, "batch_size": 128, "context_batch": 32,
              "replay_capacity": 4000, "hidden": (64, 64), "reward_scale": 1.0, "gamma": 0.9}


def _train_and_adapt(env, config, tasks, iterations, steps=40, trials=8, deterministic=False):
    trainer = make_trainer(env, config, tasks)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    iteration = jax.jit(trainer.iteration)
    for _ in range(iterations):
        state, _ = iteration(state)
    result = jax.jit(lambda p: adapt(trainer, p, jnp.asarray(tasks), jax.random.PRNGKey(1),
                                     steps, "single", trials, deterministic))(state.params)
    return float(jnp.mean(result.first_success <= steps))


@pytest.mark.slow
def test_sac_learns_single_goal_reaching():
    env = PointGoalEnv()
    tasks = np.array([[1.0, 0.0, 0.0]], np.float32)
    # One known goal: the policy's mean is the learned behaviour (no need to keep probing).
    untrained = _train_and_adapt(env, sac_from_scratch("r", **COMMON), tasks, iterations=1,
                                 deterministic=True)
    trained = _train_and_adapt(env, sac_from_scratch("r", **COMMON), tasks, iterations=25,
                               deterministic=True)
    assert untrained == 0.0
    assert trained >= 0.9


@pytest.fixture(scope="module")
def hidden_goal_results():
    env = PointGoalEnv(PointConfig(success_radius=0.2))
    tasks = env.tasks(4)
    base = dict(num_train_tasks=4, meta_batch=4, **COMMON)
    return {name: _train_and_adapt(env, PearlConfig(variant="MP", use_context=ctx, **base),
                                   tasks, iterations=50)
            for name, ctx in (("pearl", True), ("no_context", False))}


@pytest.mark.slow
def test_pearl_infers_hidden_goal_above_no_context(hidden_goal_results):
    # The observation is the same for every goal: only the context tells them apart.
    pearl, baseline = hidden_goal_results["pearl"], hidden_goal_results["no_context"]
    assert pearl >= 0.7, hidden_goal_results
    assert pearl >= baseline + 0.2, hidden_goal_results
