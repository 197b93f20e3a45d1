"""``mjx-pih-demo``: a batched rollout of the MJX peg-in-hole env with the spiral-search baseline.

Prints success, steps to success, contact and physics-reset counts, and throughput.
"""

from __future__ import annotations

import argparse
import sys
import time

# 16x the largest batch benchmarks/env_throughput measures (65 536 envs on one GPU):
# refused at parse time rather than by an allocation failure after the compile.
MAX_ENVS = 1 << 20


def parse_args(argv=None) -> argparse.Namespace:
    """Parsed arguments; exits 2 (argparse, one error line) on a bad argument."""
    from mjx_pih.cli_args import parse_arguments

    parser = argparse.ArgumentParser(prog="mjx-pih-demo", description=__doc__)
    parser.add_argument("--variant", default="position", choices=["position", "orientation"])
    parser.add_argument("--tasks", type=int, default=16, help="training tasks (hole offsets)")
    parser.add_argument("--envs-per-task", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parse_arguments(parser, argv)
    from mjx_pih.pearl.config import MAX_SEED  # light: no jax work

    if args.tasks < 1 or args.envs_per_task < 1:
        parser.error("--tasks and --envs-per-task must be >= 1")
    if args.tasks * args.envs_per_task > MAX_ENVS:
        parser.error(f"--tasks × --envs-per-task = {args.tasks * args.envs_per_task} envs "
                     f"exceeds {MAX_ENVS}")
    if not 0 <= args.seed <= MAX_SEED:
        parser.error(f"--seed must be in [0, {MAX_SEED}], got {args.seed}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    import jax  # after parsing, so --help and bad arguments answer at once

    from mjx_pih import tasks as tasks_lib
    from mjx_pih.env import PegInHoleEnv, tile_tasks
    from mjx_pih.env_config import EnvConfig
    from mjx_pih.scripted import spiral_search

    config = EnvConfig(variant=args.variant)
    env = PegInHoleEnv(config)
    tasks = tile_tasks(tasks_lib.training_tasks(config, args.tasks, args.seed), args.envs_per_task)
    n = tasks.shape[0]
    print(f"mjx-pih-demo: {args.tasks} tasks × {args.envs_per_task} envs = {n} envs, "
          f"{config.episode_length} steps, variant={args.variant}, device={jax.devices()[0]}",
          flush=True)
    rollout = jax.jit(lambda t, k: spiral_search(env, t, k))
    t0 = time.perf_counter()
    compiled = rollout.lower(tasks, jax.random.PRNGKey(args.seed)).compile()
    t1 = time.perf_counter()
    print(f"compiled in {t1 - t0:.1f} s; running...", flush=True)
    stats = jax.block_until_ready(compiled(tasks, jax.random.PRNGKey(args.seed)))
    t2 = time.perf_counter()
    success = float(stats.success.mean())
    solved = stats.steps_to_success[stats.success > 0]
    steps = n * config.episode_length
    print(f"spiral search: success {100 * success:.1f}% "
          f"({int(stats.success.sum())}/{n}), mean steps to success "
          f"{float(solved.mean()) if solved.size else float('nan'):.1f}, "
          f"in contact {100 * float(stats.contact_fraction.mean()):.0f}% of steps, "
          f"physics resets {int(stats.nonfinite_resets.sum())}")
    print(f"{steps} agent steps in {t2 - t1:.2f} s = {steps / (t2 - t1):,.0f} agent steps/s "
          f"({2 * config.substeps_per_phase} physics steps each)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
