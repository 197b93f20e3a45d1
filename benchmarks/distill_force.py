"""MP-Force in simulation: success of an F/T encoder distilled from an exported MP agent
against the number of distillation samples (paper §IV-C, §V-C: 16,000 per configuration).

For each sample budget the exported agent collects the actual (o, a, o′, m) and the
alternative (o, a, o′, f) context on ``--tasks`` holes (a spread of its training holes; z ~
prior, then z ~ its posterior: ``mjx_pih.pearl.distill``), a fresh F/T encoder is trained by
``--steps`` gradient steps, and the agent then adapts with it alone (context_source 'force',
no m) on training and test holes, single-transition and trajectory-based, ``--adapt-steps``
cumulative steps per trial. The teacher itself (m encoder, the same trials) is measured once
beside it, and a fresh, undistilled F/T encoder as the floor. Success = the share of trials that succeeded within ``--adapt-steps``.

The GPU run (all budgets, 10 distillation holes, 64 / 64 evaluation holes, 8 trials):

  python -m benchmarks.distill_force \\
      --export benchmarks/results/record/exports/mp_paper_h100/seed0 \\
      --budgets 1000 2000 4000 8000 16000 --tasks 10 --steps 5000 \\
      --eval-tasks 64 --trials 8 \\
      --out benchmarks/results/distill_force_gpu.json \\
      --figure benchmarks/results/distill_force_gpu.png \\
      --export-out benchmarks/results/exports/mp_force_h100/seed0

and, to deploy MP-Force on the simulated robot with F/T only (``mjx-pih-deploy``; the CPU
run of benchmarks/results/archive/distill_force_cpu/deploy_sim_cpu_mp_force_4000.json):

  python -m benchmarks.distill_force \\
      --export benchmarks/results/record/exports/mp_paper_h100/seed0 \\
      --budgets 4000 --tasks 10 --steps 3000 --lr 1e-3 --eval-tasks 2 --trials 2 \\
      --modes single --export-out runs/mp_force_cpu/seed0 \\
      --floor-export-out runs/mp_force_cpu/floor \\
      --out benchmarks/results/archive/distill_force_cpu/distill_force_cpu_for_deploy.json
  python -m benchmarks.deploy_sim runs/mp_force_cpu/seed0 --episodes 60 \\
      --out benchmarks/results/archive/distill_force_cpu/deploy_sim_cpu_mp_force_4000.json

(a budget is a whole number of env sets: holes × (1 prior + 1 posterior episode) × 50 steps,
1,000 samples with 10 holes). The CPU run of benchmarks/results/archive/distill_force_cpu/distill_force_cpu.json:

  python -m benchmarks.distill_force \\
      --export benchmarks/results/record/exports/mp_paper_h100/seed0 \\
      --budgets 1000 2000 4000 --tasks 10 --steps 500 --eval-tasks 4 --trials 2 \\
      --out benchmarks/results/archive/distill_force_cpu/distill_force_cpu.json \\
      --figure benchmarks/results/archive/distill_force_cpu/distill_force_cpu.png

and with ``--budgets 1000 4000 --steps 3000 --lr 1e-3`` (…_cpu_3000steps.json: the same
collections, lower loss). On CPU (8 trials per point) no budget is clearly above the
undistilled encoder's floor yet; the GPU run above is the measurement.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import check_at_least, default_commit, run_header, write_result
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv
from mjx_pih.export import export_params, load_export
from mjx_pih.pearl import buffers
from mjx_pih.pearl.adaptation import MODES, adapt
from mjx_pih.pearl.distill import (
    TEACHER_DRAWS,
    DistillConfig,
    collect,
    init_student,
    make_train_student,
    teacher_known,
    trainer_features,
    with_force_encoder,
)
from mjx_pih.pearl.force_context import force_scale
from mjx_pih.pearl.train import make_trainer

BUDGETS = (1000, 2000, 4000, 8000, 16000)


def spread(tasks: np.ndarray, n: int) -> np.ndarray:
    """``n`` of ``tasks`` at evenly spaced indices (the stratified layout is grid-ordered)."""
    if n > len(tasks):
        raise ValueError(f"asked for {n} of {len(tasks)} training holes")
    return tasks[np.linspace(0, len(tasks) - 1, n).round().astype(int)]


def pad(data: buffers.TaskBuffers, capacity: int) -> buffers.TaskBuffers:
    """The same transitions in buffers of ``capacity``, so one compiled training serves every
    budget (draws stay within the filled part)."""
    num_tasks = jax.tree.leaves(data.data)[0].shape[0]
    example = jax.tree.map(lambda x: x[0, 0], data.data)
    return buffers.add(buffers.init(example, num_tasks, capacity), data.data)


def run(args) -> dict:
    params, pearl, env_config = load_export(args.export)
    env = PegInHoleEnv(env_config)
    agent_tasks = pearl.training_tasks(env_config)
    trainer = make_trainer(env, pearl, agent_tasks)
    distill_tasks = spread(agent_tasks, args.tasks)
    eval_sets = {"train": spread(agent_tasks, args.eval_tasks),
                 "test": tasks_lib.test_tasks(env_config, args.eval_tasks, pearl.seed)}
    base = DistillConfig(num_tasks=args.tasks, meta_batch=min(args.tasks, args.meta_batch),
                         context_batch=args.context_batch, steps=args.steps,
                         learning_rate=args.lr, motion_source=args.motion_source,
                         teacher_draws=args.teacher_draws)
    configs = [dataclasses.replace(base, samples=b) for b in args.budgets]
    for config in configs:
        config.envs_per_task(env_config.episode_length)  # every budget fits, before any run
    capacity = max(configs, key=lambda c: c.samples).samples // args.tasks
    encoder = trainer.networks.encoder
    train = make_train_student(encoder, base, *trainer_features(trainer))

    adapt_fns = {(mode, source): jax.jit(
        lambda a, t, k, mode=mode, source=source: adapt(
            trainer, a, t, k, args.adapt_steps, mode, args.trials, context_source=source))
        for mode in args.modes for source in ("motion", "force")}

    def rates(agent, source, key):
        out = {}
        for j, (name, tasks) in enumerate(eval_sets.items()):
            for i, mode in enumerate(args.modes):
                res = adapt_fns[(mode, source)](agent, jnp.asarray(tasks, jnp.float32),
                                                jax.random.fold_in(key, 10 * j + i))
                out[f"{name}_{mode}"] = float(jnp.mean(res.first_success <= args.adapt_steps))
        return out

    key = jax.random.PRNGKey(args.seed)
    t0 = time.perf_counter()
    teacher = rates(params, "motion", jax.random.fold_in(key, 0))
    print(f"teacher (m): {teacher} ({time.perf_counter() - t0:.0f} s)", flush=True)
    # Reference: the F/T encoder before any distillation (what the policy does on its z).
    floor = with_force_encoder(params, init_student(
        jax.random.fold_in(key, 1), encoder, env.observation_size, env.action_size))
    untrained = rates(floor, "force", jax.random.fold_in(key, 2))
    print(f"untrained F/T encoder: {untrained}", flush=True)
    if args.floor_export_out:  # the same floor on a robot (mjx-pih-deploy)
        export_params(floor, pearl, env_config, args.floor_export_out, sensor="force",
                      train_tasks=agent_tasks,
                      extra={"source_export": os.path.abspath(args.export),
                             "distill_samples": 0})
        print(f"exported the undistilled F/T agent to {args.floor_export_out}")
    rows = []
    for config in configs:
        t0 = time.perf_counter()
        keys = jax.random.split(jax.random.fold_in(key, config.samples), 4)
        k_collect, k_init, k_train, k_eval = keys
        # Each budget has its own number of envs, so its own compiled collection.
        collect_fn = jax.jit(lambda p, t, k, config=config: collect(trainer, p, t, k, config))
        data = collect_fn(params, jnp.asarray(distill_tasks, jnp.float32), k_collect)
        student = init_student(k_init, encoder, env.observation_size, env.action_size)
        known = teacher_known(trainer, config, data)  # camera m's missed moves, if left out
        known = None if known is None else pad(known, capacity)
        student, metrics = train(k_train, params["encoder"], student,
                                 pad(data.actual, capacity), pad(data.alternative, capacity),
                                 known)
        agent = with_force_encoder(params, student)
        row = {"samples": config.samples,
               "envs_per_task": config.envs_per_task(env_config.episode_length),
               "collection_prior_success": float(data.prior_success),
               "collection_posterior_success": float(data.posterior_success),
               "known_m_fraction": float(jnp.mean(data.known)),  # both detections (1: privileged m)
               "collection_nonfinite_resets": int(data.nonfinite_resets),
               "final_loss": float(jnp.mean(metrics["loss"][-50:])),
               "final_mean_error": float(jnp.mean(metrics["mean_error"][-50:])),
               "final_teacher_std": float(jnp.mean(metrics["teacher_std"][-50:])),
               "final_student_std": float(jnp.mean(metrics["student_std"][-50:])),
               "success": rates(agent, "force", k_eval)}
        row["seconds"] = time.perf_counter() - t0
        print(f"{config.samples} samples: {row['success']}, loss {row['final_loss']:.3f} "
              f"({row['seconds']:.0f} s)", flush=True)
        rows.append(row)
        if args.export_out and config is configs[-1]:
            export_params(agent, pearl, env_config, args.export_out, sensor="force",
                          train_tasks=agent_tasks,
                          extra={"source_export": os.path.abspath(args.export),
                                 "distill_samples": config.samples,
                                 "distill_tasks": distill_tasks.tolist()})
            print(f"exported the {config.samples}-sample F/T agent to {args.export_out}")
    return {"export": args.export, "variant": pearl.variant, "teacher_success": teacher,
            "untrained_student_success": untrained,
            "distill_config": {k: v for k, v in dataclasses.asdict(base).items()
                               if k != "samples"},  # samples: per run
            "force_scale": force_scale(
                env_config).tolist(), "distill_tasks": distill_tasks.tolist(),
            "eval_tasks": {k: v.tolist() for k, v in eval_sets.items()},
            "trials_per_task": args.trials, "adapt_steps": args.adapt_steps, "runs": rows}



def plot(result: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    samples = [row["samples"] for row in result["runs"]]
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    styles = {"single": "-", "trajectory": "--"}
    colours = {"train": "tab:blue", "test": "tab:orange"}
    for name in result["runs"][0]["success"]:
        tasks, mode = name.split("_", 1)
        ax.plot(samples, [100 * row["success"][name] for row in result["runs"]], marker="o",
                linestyle=styles[mode], color=colours[tasks],
                label=f"MP-Force {tasks}, {mode}")
        ax.axhline(100 * result["teacher_success"][name], linestyle=styles[mode],
                   color=colours[tasks], alpha=0.35, linewidth=1)
    ax.axvline(16_000, color="grey", linestyle=":", linewidth=1, label="paper: 16,000")
    ax.set_xscale("log")
    ax.set_xticks(samples, [f"{s // 1000:g}k" if s % 1000 == 0 else str(s) for s in samples])
    ax.set_xlabel("distillation samples")
    ax.set_ylabel(f"success within {result['adapt_steps']} steps (%)")
    ax.set_ylim(-3, 103)
    trials = len(result["eval_tasks"]["train"]) * result["trials_per_task"]
    ax.set_title(f"F/T encoder distilled from MP ({result['device']}, {trials} trials per "
                 "point); faint: MP with m", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--export", required=True, help="an exported MP agent")
    parser.add_argument("--budgets", type=int, nargs="+", default=list(BUDGETS),
                        help="distillation samples per configuration")
    parser.add_argument("--tasks", type=int, default=10, help="holes collected on")
    parser.add_argument("--steps", type=int, default=2000, help="distillation gradient steps")
    parser.add_argument("--meta-batch", type=int, default=10, help="tasks per gradient step")
    parser.add_argument("--context-batch", type=int, default=100,
                        help="transitions per posterior")
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--motion-source", default="privileged",
                        choices=("privileged", "camera"), help="m of the actual context")
    parser.add_argument("--teacher-draws", choices=list(TEACHER_DRAWS),
                        default=DistillConfig.teacher_draws,
                        help="camera m: the teacher's context from all moves with the "
                             "unknown left out (any), or from the moves of known m (known)")
    parser.add_argument("--eval-tasks", type=int, default=16,
                        help="training and test holes evaluated on (each)")
    parser.add_argument("--trials", type=int, default=4, help="adaptation trials per hole")
    parser.add_argument("--adapt-steps", type=int, default=150)
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/distill_force.json")
    parser.add_argument("--figure", default=None, help="PNG of success against samples")
    parser.add_argument("--export-out", default=None,
                        help="write the last budget's agent as a force export here")
    parser.add_argument("--floor-export-out", default=None,
                        help="write the undistilled F/T agent (the floor) as a force export")
    args = parser.parse_args(argv)
    if not os.path.isdir(args.export):
        parser.error(f"no export directory {args.export}")
    check_at_least(parser, args, 1, "budgets", "tasks", "steps", "meta_batch", "context_batch",
                   "eval_tasks", "trials", "adapt_steps")
    if not args.lr > 0:
        parser.error("--lr must be > 0")
    header = run_header("distill_force", "benchmarks.distill_force", argv, args.commit)
    try:
        result = {**header, **run(args)}
    except ValueError as err:  # a budget that is no whole number of episodes, too many holes
        parser.error(str(err))
    write_result(args.out, result)
    if args.figure:
        plot(result, args.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
