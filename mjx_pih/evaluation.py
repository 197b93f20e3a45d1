"""Adaptation evaluation: success rate against cumulative adaptation steps (paper §V-A), and
the paper's per-epoch test (``paper_test``: average return of trajectory-based adaptation).

For every task set and both adaptation modes, all trials of all tasks (and all seeds) run as
one batched, jitted rollout (``vmap`` over seeds of ``pearl.adaptation.adapt``). Curves are
saved as a versioned JSON; ``load_curves`` checks it.
"""

from __future__ import annotations

import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_pih.pearl.adaptation import MODES, adapt
from mjx_pih.pearl.context import variant_code
from mjx_pih.tasks import check_batch

SCHEMA_VERSION = 1


def adaptation_curves(trainer, params, task_sets: dict[str, np.ndarray], steps: int,
                      trials: int, key: jax.Array, modes=MODES) -> dict:
    """Success-vs-steps curves; ``params`` has a leading seed axis.

    All sets are concatenated (tasks are data), so each mode is one jitted rollout of every
    trial of every task for all seeds. Returns a JSON-ready dict: per set and mode the mean
    and std across seeds, the per-seed curves, and the mean return of the trials.
    """
    return joint_adaptation_curves(trainer, params, [trainer.config.variant], task_sets,
                                   steps, trials, key, modes)[trainer.config.variant]


def joint_adaptation_curves(trainer, params, variants, task_sets: dict[str, np.ndarray],
                            steps: int, trials: int, key: jax.Array, modes=MODES) -> dict:
    """``adaptation_curves`` of several context variants' runs in one rollout per mode.

    ``params`` has a leading axis of ``len(variants) · seeds`` runs, variant-major (as
    ``benchmarks/compare_variants --joint`` trains them); the variant is a traced code, so
    all variants share one compile. Every variant gets the seed keys a call of
    ``adaptation_curves`` for it alone would use, so the curves equal separate calls.
    Returns {variant: curves}."""
    return grouped_adaptation_curves(trainer, params, {v: v for v in variants}, task_sets,
                                     steps, trials, key, modes)


def grouped_adaptation_curves(trainer, params, groups: dict[str, str],
                              task_sets: dict[str, np.ndarray], steps: int, trials: int,
                              key: jax.Array, modes=MODES) -> dict:
    """Curves of equal groups of runs (variants, or hyperparameter points) in one rollout
    per mode.

    Args:
      params: a leading axis of ``len(groups) · seeds`` runs, group-major.
      groups: {name: context variant of its runs}, in the runs' order.
    Returns {name: curves}; every group gets the seed keys of ``adaptation_curves``."""
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise ValueError(f"adaptation modes {unknown}: not among {MODES}")
    runs = jax.tree.leaves(params)[0].shape[0]
    if runs % len(groups):
        raise ValueError(f"{runs} runs do not split into {len(groups)} groups")
    seeds = runs // len(groups)
    codes = jnp.repeat(jnp.asarray([variant_code(v) for v in groups.values()]), seeds)
    names = list(task_sets)
    arrays = [np.asarray(check_batch(trainer.env.config, task_sets[name]), np.float32)
              for name in names]
    bounds = np.cumsum([0] + [a.shape[0] * trials for a in arrays])
    all_tasks = jnp.asarray(np.concatenate(arrays))
    curves = {g: {"schema_version": SCHEMA_VERSION, "variant": v,
                  "latent_size": trainer.config.latent_size, "steps": steps,
                  "trials_per_task": trials, "seeds": seeds,
                  "sets": {name: {"tasks_mm": (a[:, :2] * 1e3).tolist()}
                           for name, a in zip(names, arrays)}}
              for g, v in groups.items()}
    for mode in modes:
        def one(p, k, code, mode=mode):
            result = adapt(trainer, p, all_tasks, k, steps, mode, trials, variant=code)
            return result.first_success, result.returns

        # a mode's keys by the mode, not its place in `modes`: a call for one mode alone
        # gives that mode's curves of the call for all
        keys = jnp.tile(jax.random.split(jax.random.fold_in(key, MODES.index(mode)), seeds),
                        (len(groups), 1))
        first, returns = map(np.asarray, jax.jit(jax.vmap(one))(params, keys, codes))
        k = np.arange(1, steps + 1)
        for j, group in enumerate(groups):
            rows = slice(j * seeds, (j + 1) * seeds)
            for name, lo, hi in zip(names, bounds[:-1], bounds[1:]):
                # (seeds, steps)
                curve = np.mean(first[rows, None, lo:hi] <= k[None, :, None], axis=2)
                curves[group]["sets"][name][mode] = {
                    "mean": curve.mean(0).tolist(), "std": curve.std(0).tolist(),
                    "per_seed": curve.tolist(),
                    "mean_return": float(returns[rows, lo:hi].mean())}
    return curves


class PaperTest(NamedTuple):
    """The paper's test of one agent (per task: mean over its trials)."""

    average_return: jax.Array  # (tasks,) return per trajectory, mean over the trajectories
    success: jax.Array  # (tasks,) fraction of trials that succeeded within the trajectories


def paper_test(trainer, params, tasks: jax.Array, key: jax.Array, trials: int = 10,
               trajectories: int = 10, variant=None) -> PaperTest:
    """The paper's test after each epoch (§V-A): per task ``trials`` trials of
    ``trajectories`` successive trajectory-based adaptation trajectories (the posterior
    after each, the first on z ~ prior), and their average return Σ r per trajectory.

    A trajectory ends at success or the episode length, so a trial runs
    ``trajectories · episode_length`` steps and counts only its first ``trajectories``
    trajectories. Pure (jit it, or use ``make_paper_test``); ``variant`` as in ``adapt``."""
    steps = trajectories * trainer.env.config.episode_length
    result = adapt(trainer, params, tasks, key, steps, "trajectory", trials, variant=variant,
                   trajectories=trajectories)
    per_trial = result.returns / trajectories
    return PaperTest(jnp.mean(per_trial.reshape(tasks.shape[0], trials), axis=1),
                     jnp.mean((result.first_success <= steps).reshape(tasks.shape[0], trials),
                              axis=1))


def make_paper_test(trainer, tasks, trials: int = 10, trajectories: int = 10):
    """``paper_test`` on ``tasks`` of many runs at once, jitted: ``f(params, keys, codes)``
    with a leading run axis on all three (codes: ``context.variant_code``) returns a
    PaperTest with leaves (runs, tasks)."""
    tasks = jnp.asarray(tasks, jnp.float32)
    return jax.jit(jax.vmap(lambda p, k, code: paper_test(trainer, p, tasks, k, trials,
                                                          trajectories, code)))


def make_posterior_spread(trainer, tasks, trials: int, single_steps: int = 100):
    """How sure the posterior is where adaptation meets it, jitted over runs like
    ``make_paper_test``: ``f(params, keys, codes)`` returns (runs, tasks) × 2, the
    posterior σ (mean over the task's trials and the latent dims) after ``single_steps``
    single-transition steps and after one prior trajectory (trajectory mode's first
    posterior)."""
    tasks = jnp.asarray(tasks, jnp.float32)
    length = trainer.env.config.episode_length

    def one(p, k, code):
        k_single, k_traj = jax.random.split(k)
        single = adapt(trainer, p, tasks, k_single, single_steps, "single", trials,
                       variant=code)
        first = adapt(trainer, p, tasks, k_traj, length, "trajectory", trials, variant=code,
                      trajectories=1)
        per_task = lambda r: jnp.mean(r.posterior_std.reshape(tasks.shape[0], -1), axis=1)
        return per_task(single), per_task(first)

    return jax.jit(jax.vmap(one))


def steps_to_reach(curve, level: float) -> int | None:
    """First cumulative step at which a success curve reaches ``level`` (None if never)."""
    hits = np.nonzero(np.asarray(curve) >= level)[0]
    return int(hits[0]) + 1 if hits.size else None


def save_curves(path: str, curves: dict) -> None:
    _check(curves)
    with open(path, "w") as f:
        json.dump(curves, f, indent=1)


def load_curves(path: str) -> dict:
    with open(path) as f:
        curves = json.load(f)
    _check(curves)
    return curves


def _check(curves: dict) -> None:
    if curves.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"curves schema version {curves.get('schema_version')!r}, expected "
                         f"{SCHEMA_VERSION}")
    for key in ("variant", "latent_size", "steps", "trials_per_task", "seeds", "sets"):
        if key not in curves:
            raise ValueError(f"curves JSON lacks {key!r}")
    for name, entry in curves["sets"].items():
        for mode in (m for m in MODES if m in entry):
            for field in ("mean", "std"):
                if len(entry[mode][field]) != curves["steps"]:
                    raise ValueError(f"{name}/{mode}/{field} has {len(entry[mode][field])} "
                                     f"points, expected {curves['steps']}")
            if len(entry[mode]["per_seed"]) != curves["seeds"]:
                raise ValueError(f"{name}/{mode} has curves for "
                                 f"{len(entry[mode]['per_seed'])} seeds, expected "
                                 f"{curves['seeds']}")


def check_run_matches(pearl_config, variant: str | None, latent_size: int | None) -> None:
    """Clear error when a checkpoint is evaluated as another variant or latent size."""
    if variant is not None and variant != pearl_config.variant:
        raise ValueError(f"the checkpoint is a {pearl_config.variant} run, not {variant}")
    if latent_size is not None and latent_size != pearl_config.latent_size:
        raise ValueError(f"the checkpoint has latent size {pearl_config.latent_size}, not "
                         f"{latent_size}")
