"""Success against the number of adaptation trajectories, for exported agents.

The claims table counts trajectory-based adaptation within 100 steps: the z ~ prior
trajectory and one posterior trajectory. The paper tests its agents with 10 successive
adaptation trajectories per trial. This measures, on the export's training tasks and on
fresh test tasks, ``--trials`` trials each (``pearl.adaptation.adapt``, one batched rollout
per mode), success within k trajectories for k = 1..``--trajectories`` (a failed trajectory
runs the full episode, so k trajectories are k · episode length steps), beside
single-transition adaptation over the same steps (``--modes``); and each mode's last
posterior σ. On a CPU, a subset (``--train-tasks``, ``--trials``) keeps it to minutes.
``--prior-segments 0 10`` runs trajectory mode as PEARL does (0: one z ~ prior for the first
trajectory) and with a new z ~ prior every 10 steps of it (``adapt``'s ``prior_segment``).

  python -m benchmarks.trajectory_budget benchmarks/results/record/exports/mp_paper_h100/seed{0,1,2} \\
      --out benchmarks/results/record/comparison/trajectory_budget.json \\
      --plot benchmarks/results/record/comparison/trajectory_budget.png
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import (
    check_at_least,
    check_exports,
    default_commit,
    run_header,
    write_result,
)
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv
from mjx_pih.export import load_export
from mjx_pih.pearl.adaptation import MODES, adapt
from mjx_pih.pearl.train import make_trainer


def within_trajectories(first_success: np.ndarray, episode_length: int,
                        trajectories: int) -> list[float]:
    """Success rate within k = 1..``trajectories`` trajectories (k · episode length steps)."""
    return [float(np.mean(first_success <= k * episode_length))
            for k in range(1, trajectories + 1)]


def run_name(mode: str, prior_segment: int | None) -> str:
    """A run's key in ``modes``: the mode, with ``_seg<k>`` for a prior trajectory in k-step
    segments (``adaptation.adapt``'s ``prior_segment``)."""
    return mode if prior_segment is None else f"{mode}_seg{prior_segment}"


def measure(export: str, loaded: tuple, train_tasks: int | None, test_tasks: int, trials: int,
            trajectories: int, modes: list[str], key: jax.Array,
            prior_segments: tuple = (None,)) -> dict:
    """``modes`` on the first ``train_tasks`` of the export's training tasks (None: all) and
    ``test_tasks`` fresh ones; trajectory mode once per ``prior_segments`` value."""
    params, pearl, env_config = loaded
    env = PegInHoleEnv(env_config)
    training = pearl.training_tasks(env_config)
    trainer = make_trainer(env, pearl, training)
    sets = {"train": np.asarray(training)[:train_tasks],
            "test": np.asarray(tasks_lib.test_tasks(env_config, test_tasks, pearl.seed))}
    episode_length = env_config.episode_length
    steps = trajectories * episode_length
    tasks = jnp.asarray(np.concatenate(list(sets.values())), jnp.float32)
    out = {"export": export, "variant": pearl.variant, "episode_length": episode_length,
           "steps": steps, "modes": {}}
    runs = [(mode, seg) for mode in modes
            for seg in (prior_segments if mode == "trajectory" else (None,))]
    for mode, seg in runs:
        key, k = jax.random.split(key)
        start = time.perf_counter()
        result = jax.block_until_ready(jax.jit(
            lambda k, mode=mode, seg=seg: adapt(trainer, params, tasks, k, steps, mode,
                                                trials_per_task=trials,
                                                prior_segment=seg))(k))
        seconds = time.perf_counter() - start
        first = np.asarray(result.first_success)
        std = np.asarray(result.posterior_std).mean(axis=1)
        per_set, row = {}, 0
        for name, set_tasks in sets.items():
            n = len(set_tasks) * trials  # trials are task-major
            rows = slice(row, row + n)
            per_set[name] = {"tasks": len(set_tasks), "trials": n,
                             "within_trajectories": within_trajectories(
                                 first[rows], episode_length, trajectories),
                             "posterior_std_mean": float(std[rows].mean())}
            row += n
        out["modes"][run_name(mode, seg)] = {**per_set, "prior_segment": seg,
                                             "rollout_s_with_compile": seconds}
    return out


def plot(result: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for ax, name in zip(axes, ("train", "test"), strict=True):
        for agent in result["agents"]:
            label = os.path.basename(agent["export"].rstrip("/"))
            for mode in agent["modes"]:
                style = "s--" if mode == "single" else "o-" if mode == "trajectory" else "^:"
                curve = agent["modes"][mode][name]["within_trajectories"]
                ax.plot(range(1, len(curve) + 1), [100 * c for c in curve], style, ms=3,
                        label=f"{label}, {mode}")
        ax.set_title(f"{name} tasks")
        ax.set_xlabel(f"adaptation trajectories ({result['agents'][0]['episode_length']} "
                      "steps each)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success [%]")
    axes[0].set_ylim(-3, 103)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("exports", nargs="+", help="export directories (mjx-pih-export)")
    parser.add_argument("--trajectories", type=int, default=10)
    parser.add_argument("--trials", type=int, default=10, help="trials per task")
    parser.add_argument("--train-tasks", type=int, default=None,
                        help="the first N of the export's training tasks (default: all)")
    parser.add_argument("--test-tasks", type=int, default=16)
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--prior-segments", nargs="+", type=int, default=[0],
                        help="trajectory mode once per value: a new z ~ prior every K steps "
                             "of the first trajectory (0: one z, PEARL's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", required=True)
    parser.add_argument("--plot")
    args = parser.parse_args(argv)
    check_at_least(parser, args, 1, "trajectories", "trials", "test_tasks")
    if args.train_tasks is not None:
        check_at_least(parser, args, 1, "train_tasks")
    if any(k < 0 for k in args.prior_segments) or len(set(args.prior_segments)) != len(
            args.prior_segments):
        parser.error(f"--prior-segments must be distinct values >= 0, got {args.prior_segments}")
    segments = tuple(k or None for k in args.prior_segments)
    check_exports(parser, args.exports)
    loaded = [(export, load_export(export)) for export in args.exports]  # all checked first

    result = {**run_header("trajectory_budget", "benchmarks.trajectory_budget", argv,
                           args.commit),
              "trials_per_task": args.trials, "trajectories": args.trajectories,
              "actions": "sampled", "agents": []}
    key = jax.random.PRNGKey(args.seed)
    for export, agent_loaded in loaded:
        key, k = jax.random.split(key)
        agent = measure(export, agent_loaded, args.train_tasks, args.test_tasks, args.trials,
                        args.trajectories, args.modes, k, segments)
        result["agents"].append(agent)
        shown = sorted({k for k in (1, 2, 5, args.trajectories) if k <= args.trajectories})
        for mode, sets in agent["modes"].items():
            line = "; ".join(
                f"{name} " + " / ".join(f"{100 * sets[name]['within_trajectories'][k - 1]:.0f}"
                                        for k in shown)
                for name in ("train", "test"))
            print(f"{export} {mode}: success within {' / '.join(map(str, shown))} "
                  f"trajectories (%): {line} ({sets['rollout_s_with_compile']:.0f} s)",
                  flush=True)
        write_result(args.out, result)  # after each agent: a crash keeps the finished ones
    if args.plot:
        plot(result, args.plot)


if __name__ == "__main__":
    main(sys.argv[1:])
