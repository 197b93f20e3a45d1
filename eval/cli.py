"""``mjx-pih-eval``: adaptation curves of trained runs, as JSON and figures.

Each ``--run-dir`` is one seed of the same variant, or a run of several seeds
(``mjx-pih-train --seeds N``: each of its seeds counts); their curves are averaged (std bands).

  mjx-pih-eval --run-dir runs/mp_paper --out results/mp --variant MP
"""

from __future__ import annotations

import argparse
import os
import sys

MAX_STEPS = 100_000
MAX_TRIALS = 10_000
MAX_TASKS = 10_000
TASK_SETS = ("training", "test", "OOD")  # the task sets evaluated, each a figure panel


def parse_args(argv=None):
    """The checked arguments: numbers bounded, run configs readable, --out writable."""
    from mjx_pih.cli_args import bounded_int, output_dir_problem, parse_arguments
    from mjx_pih.deploy.export_format import VARIANTS

    parser = argparse.ArgumentParser(prog="mjx-pih-eval", description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", nargs="+", required=True, help="one run dir per seed")
    parser.add_argument("--out", required=True)
    parser.add_argument("--force", action="store_true",
                        help="replace the curves already in --out")
    parser.add_argument("--steps", type=bounded_int(1, MAX_STEPS), default=150)
    parser.add_argument("--trials", type=bounded_int(1, MAX_TRIALS), default=20)
    parser.add_argument("--test-tasks", type=bounded_int(1, MAX_TASKS), default=16)
    parser.add_argument("--ood-tasks", type=bounded_int(1, MAX_TASKS), default=16)
    parser.add_argument("--variant", default=None, choices=VARIANTS,
                        help="expected variant (checked)")
    parser.add_argument("--latent-size", type=bounded_int(1, 1024), default=None,
                        help="expected (checked)")
    parser.add_argument("--best", action="store_true",
                        help="evaluate each run's best snapshot (the best training-task "
                             "evaluation, by the run's --select-by) instead of its latest "
                             "checkpoint")
    parser.add_argument("--baselines", default=None, metavar="FILE",
                        help="baselines for the success figure: a JSON {label: baseline} as "
                             "benchmarks/compare_variants writes (baselines_<setting>.json)")
    args = parse_arguments(parser, argv)
    args.baseline_curves = None
    if args.baselines is not None:
        import json

        from eval.plots import check_baselines

        try:
            with open(args.baselines) as f:
                args.baseline_curves = json.load(f)
            check_baselines(args.baseline_curves, TASK_SETS)
        except (OSError, ValueError) as err:
            parser.error(f"--baselines: {err}")
    problem = output_dir_problem(args.out, args.force, "curves.json")
    if problem:
        parser.error(f"--out: {problem}")
    from mjx_pih.export import load_run_configs

    args.configs = []
    for run in args.run_dir:
        try:
            args.configs.append(load_run_configs(run))
        except ValueError as err:
            parser.error(f"--run-dir: {err}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    from mjx_pih import compile_cache

    compile_cache.enable()
    import jax
    import numpy as np

    from eval import plots
    from mjx_pih import tasks as tasks_lib
    from mjx_pih.env import PegInHoleEnv
    from mjx_pih.evaluation import adaptation_curves, check_run_matches, save_curves
    from mjx_pih.pearl.loop import metrics_table, restore_params, run_batch

    configs = args.configs
    pearl, env_config = configs[0]
    try:
        for run_pearl, _ in configs:
            check_run_matches(run_pearl, args.variant, args.latent_size)
            check_run_matches(run_pearl, pearl.variant, pearl.latent_size)
    except ValueError as err:
        print(f"mjx-pih-eval: error: {err}", file=sys.stderr)
        return 2
    batches = [run_batch(run) for run in args.run_dir]
    for run, batch in zip(args.run_dir, batches):
        if batch is not None and len(batch["groups"]) > 1:
            print(f"mjx-pih-eval: error: {run} trains {len(batch['groups'])} variants or "
                  "points side by side; compare them with benchmarks.compare_variants",
                  file=sys.stderr)
            return 2
    env = PegInHoleEnv(env_config)
    try:
        restored = [restore_params(run, env, cfg, best=args.best)
                    for run, (cfg, _) in zip(args.run_dir, configs)]
    except FileNotFoundError as err:
        print(f"mjx-pih-eval: error: {err}", file=sys.stderr)
        return 2
    trainer = restored[0][0]
    # one seed's params get a seed axis; a run of several seeds has one already
    params = jax.tree.map(lambda *xs: np.concatenate(xs), *[
        state.params if batch is not None
        else jax.tree.map(lambda x: np.asarray(x)[None], state.params)
        for batch, (_, state) in zip(batches, restored)])
    task_sets = dict(zip(TASK_SETS, (
        pearl.training_tasks(env_config),
        tasks_lib.test_tasks(env_config, args.test_tasks, pearl.seed),
        tasks_lib.ood_tasks(env_config, args.ood_tasks, pearl.seed),
    )))
    curves = adaptation_curves(trainer, params, task_sets, args.steps, args.trials,
                               jax.random.PRNGKey(0))
    os.makedirs(args.out, exist_ok=True)
    save_curves(os.path.join(args.out, "curves.json"), curves)
    label = pearl.variant
    plots.success_figure({label: curves}, os.path.join(args.out, "success.png"),
                         args.baseline_curves)
    plots.training_figure({f"{label} s{i}": metrics_table(run)
                           for i, run in enumerate(args.run_dir)},
                          os.path.join(args.out, "training.png"))
    plots.task_layout_figure({k: np.asarray(v)[:, :2] * 1e3 for k, v in task_sets.items()},
                             os.path.join(args.out, "tasks.png"), env_config.train_offset_mm)
    for name, entry in curves["sets"].items():
        for mode in ("trajectory", "single"):
            print(f"{name:9s} {mode:10s}: success after {args.steps} steps "
                  f"{100 * entry[mode]['mean'][-1]:5.1f}% ± {100 * entry[mode]['std'][-1]:.1f}")
    print(f"wrote {args.out}/curves.json, success.png, training.png, tasks.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
