"""Host-side training loop (not jitted): runs the jitted iteration, evaluates, logs, checkpoints.

Run directory layout::

    run_dir/config.json       the PearlConfig and EnvConfig of the run
    run_dir/metrics.csv       one row per iteration (training + adaptation metrics)
    run_dir/tb/               TensorBoard events (if tensorboardX is installed)
    run_dir/checkpoints/N/    orbax checkpoints (atomic: written to a temp dir, then renamed)
    run_dir/best/N/           a Snapshot (params and step counts, no buffers) of the
                              iteration N with the highest training-task success so far
                              (selected on training tasks only; test tasks never choose
                              it). Late-training falls then cost nothing.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from mjx_pih import tasks as tasks_lib
from mjx_pih.pearl.adaptation import adapt
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.train import TrainingState, make_trainer, place, task_mesh


class Snapshot(NamedTuple):
    """What the best snapshot keeps of a TrainingState: enough to evaluate and export."""

    params: dict[str, Any]
    env_steps: jax.Array
    grad_steps: jax.Array


def _snapshot(state) -> dict[str, Any]:
    """A state's Snapshot fields, as the dict orbax saves and restores."""
    return Snapshot(state.params, state.env_steps, state.grad_steps)._asdict()


def _best_dir(run_dir: str) -> str:
    return os.path.abspath(os.path.join(run_dir, "best"))


class TrainingDiverged(RuntimeError):
    """Non-finite losses or parameters; the last good checkpoint is kept."""


@dataclasses.dataclass(frozen=True)
class LoopOptions:
    """What the host loop does around the jitted iterations."""

    checkpoint_every: int = 5
    """Save a checkpoint every this many iterations (and after the last)."""
    eval_every: int = 1
    """Evaluate adaptation every this many iterations (and after the last)."""
    eval_steps: int = 100
    """Cumulative adaptation steps of the basic evaluation (single-transition)."""
    eval_trials: int = 2
    """Trials per task of the basic evaluation."""
    num_test_tasks: int = 8
    """In-distribution test tasks evaluated during training."""
    max_to_keep: int = 3
    """Checkpoints kept on disk."""
    progress: bool = True
    """Print a progress line per iteration."""
    fault_at_iteration: int | None = None
    """Testing only: poison the params with NaN after this iteration."""


def _finite(tree) -> bool:
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree)
               if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating))


def _evaluate(trainer, params, tasks, key, options):
    """Success within eval_steps of single-transition adaptation, and the trials' mean return."""
    result = adapt(trainer, params, tasks, key, options.eval_steps, "single",
                   options.eval_trials)
    return jnp.mean(result.first_success <= options.eval_steps), jnp.mean(result.returns)


def default_task_sets(env, config: PearlConfig, num_test_tasks: int):
    """Training and in-distribution test tasks of the peg-in-hole env for ``config.seed``."""
    return (config.training_tasks(env.config),
            tasks_lib.test_tasks(env.config, num_test_tasks, config.seed))


def train(env, config: PearlConfig, run_dir: str, resume: bool = False,
          options: LoopOptions | None = None, train_tasks=None,
          test_tasks=None) -> dict[str, Any]:
    """Meta-train PEARL on ``env``; returns the final metrics row.

    ``train_tasks`` / ``test_tasks`` default to the peg-in-hole sets (``default_task_sets``).

    Raises:
      TrainingDiverged: a loss or parameter became non-finite (names the iteration).
      FileExistsError: ``run_dir`` holds a run and ``resume`` is False.
    """
    options = options or LoopOptions()
    ckpt_dir = os.path.abspath(os.path.join(run_dir, "checkpoints"))
    if not resume and os.path.isdir(ckpt_dir) and os.listdir(ckpt_dir):
        raise FileExistsError(f"{run_dir} already holds a run; pass resume=True (--resume) "
                              "or choose another run dir")
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump({"pearl": dataclasses.asdict(config), "env": dataclasses.asdict(env.config)},
                  f, indent=2)

    if train_tasks is None or test_tasks is None:
        train_tasks, test_tasks = default_task_sets(env, config, options.num_test_tasks)
    test_tasks = jnp.asarray(test_tasks)
    # Several local devices: tasks (envs and buffers) are sharded over them.
    mesh = task_mesh() if jax.local_device_count() > 1 else None
    trainer = make_trainer(env, config, train_tasks, mesh=mesh)
    init = jax.jit(trainer.init)
    iteration = jax.jit(trainer.iteration)
    evaluate = jax.jit(lambda p, t, k: _evaluate(trainer, p, t, k, options))

    manager = ocp.CheckpointManager(
        ckpt_dir, options=ocp.CheckpointManagerOptions(max_to_keep=options.max_to_keep))
    best_manager = ocp.CheckpointManager(
        _best_dir(run_dir), options=ocp.CheckpointManagerOptions(max_to_keep=1))
    state = init(jax.random.PRNGKey(config.seed))
    if mesh is not None:
        state = place(state, mesh)
        _log(options, f"sharding {config.num_train_tasks} tasks over {mesh.size} devices")
    start = 0
    if resume and manager.latest_step() is not None:
        start = manager.latest_step()
        state = _restore(manager, start, state)
        _log(options, f"resumed from iteration {start} in {ckpt_dir}")
    rows = _read_rows(run_dir, upto=start)
    # A best snapshot from past the resumed checkpoint belongs to the lost part of the run.
    for step in best_manager.all_steps():
        if step > start:
            best_manager.delete(step)
    best_success = max((r["train_success"] for r in rows
                        if math.isfinite(r.get("train_success", math.nan))), default=-1.0)
    writer = _tensorboard(run_dir)
    eval_key = jax.random.PRNGKey(config.seed + 10_000)
    row: dict[str, Any] = rows[-1] if rows else {}
    t_start = time.perf_counter()
    for i in range(start, config.iterations):
        t0 = time.perf_counter()
        new_state, metrics = iteration(state)
        metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
        if options.fault_at_iteration is not None and i + 1 == options.fault_at_iteration:
            new_state = new_state._replace(params=jax.tree.map(
                lambda x: x * jnp.nan, new_state.params))
        if not (all(math.isfinite(v) for v in metrics.values()) and _finite(new_state.params)):
            manager.wait_until_finished()
            raise TrainingDiverged(
                f"non-finite loss or parameters at iteration {i + 1}; the last good checkpoint "
                f"(iteration {manager.latest_step()}) is kept in {ckpt_dir}; resume from it "
                "with --resume after fixing the cause")
        state = new_state
        step = i + 1
        row = {"iteration": step, "env_steps": int(state.env_steps),
               "grad_steps": int(state.grad_steps), "iteration_s": time.perf_counter() - t0,
               **metrics}
        if step % options.eval_every == 0 or step == config.iterations:
            k = jax.random.fold_in(eval_key, step)
            for name, tasks in (("train", jnp.asarray(train_tasks)), ("test", test_tasks)):
                success, ret = evaluate(state.params, tasks, k)
                row[f"{name}_success"], row[f"{name}_return"] = float(success), float(ret)
            if row["train_success"] > best_success:
                best_success = row["train_success"]
                best_manager.save(step, args=ocp.args.StandardSave(_snapshot(state)))
        rows.append(row)
        _write_rows(run_dir, rows)
        if writer is not None:
            for name, value in row.items():
                writer.add_scalar(name, value, step)
            writer.flush()
        if step % options.checkpoint_every == 0 or step == config.iterations:
            manager.save(step, args=ocp.args.StandardSave(state))
        _log(options, _progress(step, config.iterations, row, time.perf_counter() - t_start))
    for m in (manager, best_manager):
        m.wait_until_finished()
        m.close()
    if writer is not None:
        writer.close()
    return row


def restore_params(run_dir: str, env, config: PearlConfig, train_tasks=None,
                   step: int | None = None, best: bool = False):
    """Trainer and training state of a run's checkpoint (latest by default).

    ``best``: the Snapshot (params, env_steps, grad_steps) of the iteration with the highest
    training-task success instead (``run_dir/best``); ``step`` must then be None.
    """
    if best and step is not None:
        raise ValueError("pass either step or best, not both")
    if train_tasks is None:
        train_tasks = default_task_sets(env, config, 1)[0]
    trainer = make_trainer(env, config, train_tasks)
    abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    where = _best_dir(run_dir) if best else os.path.abspath(os.path.join(run_dir, "checkpoints"))
    manager = ocp.CheckpointManager(where)
    step = manager.latest_step() if step is None else step
    if step is None:
        raise FileNotFoundError(f"no {'best snapshot' if best else 'checkpoint'} in {run_dir}")
    if best:
        restored = manager.restore(step, args=ocp.args.StandardRestore(_snapshot(abstract)))
        return trainer, Snapshot(**restored)
    return trainer, _restore(manager, step, abstract)


def best_iteration(run_dir: str) -> int | None:
    """The iteration of the run's best snapshot (None if it has none)."""
    where = _best_dir(run_dir)
    if not os.path.isdir(where):
        return None
    return ocp.CheckpointManager(where).latest_step()


def _restore(manager, step: int, target) -> TrainingState:
    """Checkpoint ``step`` restored onto ``target``'s structure, as a TrainingState."""
    state = manager.restore(step, args=ocp.args.StandardRestore(target))
    return state if isinstance(state, TrainingState) else TrainingState(*state)


def _progress(step, total, row, elapsed):
    width = 20
    filled = int(width * step / total)
    bar = "#" * filled + "-" * (width - filled)
    parts = [f"[{bar}] {step}/{total}", f"{elapsed:6.0f}s", f"env {row['env_steps']:,}",
             f"critic {row.get('critic_loss', float('nan')):.3f}",
             f"kl {row.get('kl', float('nan')):.2f}",
             f"prior {row.get('prior_success', float('nan')):.2f}",
             f"post {row.get('posterior_success', float('nan')):.2f}"]
    if "train_success" in row:
        parts.append(f"train@K {row['train_success']:.2f} test@K {row['test_success']:.2f}")
    return " | ".join(parts)


def _log(options, line):
    if options.progress:
        print(line, flush=True, file=sys.stdout)


def _read_rows(run_dir, upto):
    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path) or upto == 0:
        return []
    with open(path) as f:
        rows = [{k: float(v) if v != "" else float("nan") for k, v in r.items()}
                for r in csv.DictReader(f)]
    return [r for r in rows if r["iteration"] <= upto]


def _write_rows(run_dir, rows):
    keys = sorted({k for r in rows for k in r}, key=lambda k: (k != "iteration", k))
    tmp = os.path.join(run_dir, "metrics.csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    os.replace(tmp, os.path.join(run_dir, "metrics.csv"))


def _tensorboard(run_dir):
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(os.path.join(run_dir, "tb"))


def metrics_table(run_dir: str) -> list[dict[str, float]]:
    """The metrics rows of a run (for plots and tests)."""
    return _read_rows(run_dir, upto=np.inf)
