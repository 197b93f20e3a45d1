"""Why trajectory-based adaptation lags single-transition adaptation: the context of one
prior trajectory against the context training infers posteriors from.

Trajectory-based adaptation infers z after the first, z ~ prior, trajectory from
that trajectory's transitions alone. Training infers the posterior episodes' z from
``context_batch`` transitions drawn from all of the task's prior episodes of the iteration
(``envs_per_task`` of them, each with its own z ~ prior). For an exported agent this
measures, on test tasks, with ``--episodes`` prior episodes per task:

* the prior episodes' success, and how straight each one moves in the plane
  (|Σ a_xy| / Σ |a_xy|: 1 for a straight line; m of a straight line is the same cosine at
  every step, so the posterior cannot tell the hole from its mirror image about the line);
* the success of one 50-step episode acting on z from (a) the env's own prior trajectory
  (all its transitions, as trajectory-based adaptation), (b) as many transitions drawn
  from all the task's prior episodes (the same count, other places on the plate) and (c)
  ``context_batch`` transitions drawn so (as training); z sampled, and z = the posterior
  mean; and the posteriors' mean standard deviation.

  python -m benchmarks.trajectory_context \\
      --exports benchmarks/results/archive/exports/mp_paper_h200_g1000/seed0 \\
      --out benchmarks/results/record/comparison/trajectory_context.json
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time

import jax
import jax.numpy as jnp

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv
from mjx_pih.export import load_export
from mjx_pih.pearl.context import context_features
from mjx_pih.pearl.posterior import product_of_gaussians, sample
from mjx_pih.pearl.rollout import MOTION_KEYS, policy_rollout, reset_batch
from mjx_pih.pearl.train import make_trainer


def measure(export: str, num_tasks: int, episodes: int, key) -> dict:
    params, pearl, env_config = load_export(export)
    env = PegInHoleEnv(env_config)
    trainer = make_trainer(env, pearl, pearl.training_tasks(env_config))
    scales, length = trainer.scales, env_config.episode_length
    motion_key = MOTION_KEYS[pearl.motion_source]
    tasks = jnp.asarray(tasks_lib.test_tasks(env_config, num_tasks, pearl.seed), jnp.float32)
    env_tasks = jnp.repeat(tasks, episodes, axis=0)  # task-major: (tasks · episodes, 3)
    n = env_tasks.shape[0]

    def episode(k, z):
        """One episode of every env with its own fixed z: transitions (steps, n), success."""
        k_reset, k_scan = jax.random.split(k)
        trans, success, _ = policy_rollout(
            env, functools.partial(trainer.networks.policy.apply, params["policy"]),
            reset_batch(env, k_reset, env_tasks), z, jax.random.split(k_scan, length),
            motion_key, scales["obs"])
        return trans, jnp.mean(jnp.any(success > 0, axis=0))

    @jax.jit
    def run(k):
        k_z, k_prior, k_ctx, k_post_z, k_post = jax.random.split(k, 5)
        trans, prior_success = episode(k_prior, jax.random.normal(k_z, (n, pearl.latent_size)))
        feats = context_features(pearl.variant, trans, scales["obs"], scales["signal"])
        f_mean, f_var = (jnp.swapaxes(x, 0, 1) for x in trainer.networks.encoder.apply(
            params["encoder"], feats))  # (n, steps, latent)
        xy = jnp.swapaxes(trans.action[..., :2], 0, 1)  # (n, steps, 2)
        straight = jnp.linalg.norm(xy.sum(1), axis=-1) / jnp.linalg.norm(xy, axis=-1).sum(1)
        own = product_of_gaussians(f_mean, f_var, jnp.ones(f_mean.shape[:2]))
        def pooled(k, size):
            """Per task, ``size`` transitions drawn from all its prior episodes."""
            pool = num_tasks, episodes * length, pearl.latent_size
            idx = jax.random.randint(k, (num_tasks, size, 1), 0, pool[1])
            post = product_of_gaussians(
                *(jnp.take_along_axis(x.reshape(pool), idx, axis=1) for x in (f_mean, f_var)),
                jnp.ones((num_tasks, size)))
            return jax.tree.map(lambda x: jnp.repeat(x, episodes, axis=0), post)

        out = {"prior_episode_success": prior_success,
               "prior_straightness_mean": jnp.mean(straight),
               "prior_straightness_median": jnp.median(straight)}
        # pooled_<length>: as many transitions as one trajectory has, but from all the
        # task's episodes: what differs from own_trajectory is only where they come from
        for name, post in (("own_trajectory", own),
                           (f"pooled_{length}", pooled(k_ctx, length)),
                           (f"pooled_{pearl.context_batch}",
                            pooled(jax.random.fold_in(k_ctx, 1), pearl.context_batch))):
            out[f"{name}_success"] = episode(k_post, sample(k_post_z, post))[1]
            out[f"{name}_success_mean_z"] = episode(k_post, post[0])[1]
            out[f"{name}_posterior_std"] = jnp.mean(jnp.sqrt(post[1]))
        return out

    t0 = time.perf_counter()
    result = {k: float(v) for k, v in jax.device_get(run(key)).items()}
    result.update(export=export, variant=pearl.variant, seed=pearl.seed,
                  context_batch=pearl.context_batch, length=length, seconds=time.perf_counter() - t0)
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--exports", nargs="+", required=True)
    parser.add_argument("--tasks", type=int, default=16, help="test tasks")
    parser.add_argument("--episodes", type=int, default=16,
                        help="prior episodes per task (the paper preset's envs_per_task)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/trajectory_context.json")
    args = parser.parse_args(argv)
    if args.tasks < 1 or args.episodes < 1:
        parser.error("--tasks and --episodes must be >= 1")
    for export in args.exports:
        if not os.path.isdir(export):
            parser.error(f"no export directory {export}")
    result = run_header("trajectory_context", "benchmarks.trajectory_context", argv,
                        args.commit)
    result.update(tasks=args.tasks, episodes=args.episodes, runs=[])
    for i, export in enumerate(args.exports):
        row = measure(export, args.tasks, args.episodes, jax.random.PRNGKey(args.seed + i))
        same, batch = (row[f"pooled_{n}_success"] for n in (row["length"], row["context_batch"]))
        print(f"{export}: prior {row['prior_episode_success']:.0%} (straightness "
              f"{row['prior_straightness_median']:.2f}); posterior episode from its own "
              f"trajectory {row['own_trajectory_success']:.0%}, from as many pooled "
              f"transitions {same:.0%}, from {row['context_batch']} pooled {batch:.0%} "
              f"({row['seconds']:.0f} s)")
        result["runs"].append(row)
        write_result(args.out, result)  # after every export: nothing lost on a crash
    return 0


if __name__ == "__main__":
    sys.exit(main())
