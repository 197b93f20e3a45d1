"""MP-Force on the paper's other peg shapes: one F/T encoder per shape, distilled from data
collected on that shape's simulated robot, then deployed there with F/T only (§V-C).

For each ``--shapes`` S (GPGH, GPCS; CPSH works too) the CPSH-meta-trained export acts on
``SimRobot(shape=S)`` (classic MuJoCo, no camera) on ``--tasks`` of its training holes and
collects the actual context (o, a, o′, m) and the alternative (o, a, o′, f) per task
(``mjx_pih.deploy.collect``: z ~ prior, then z ~ the teacher's posterior; actions sampled by
the NumPy runner). m is the privileged m from S's true hole by default; ``--motion camera``
takes camera m from the wrist images, as the paper did (``mjx_pih.deploy.vision``: the hole,
or GPCS's shaft), the moves whose features were missed handled
as deployment handles them for the teacher (``session.missed_m_for``). A fresh F/T encoder
is trained on those buffers (``mjx_pih.pearl.distill.train_from_buffers``: Σ_tasks
KL(teacher ‖ student)) and written as a force export. ``mjx-pih-deploy EXPORT --shape S`` (the user's command) then runs
``--episodes`` trials on training and on test holes, within ``--adapt-steps``, beside

* the undistilled F/T encoder (the floor: what the policy does on an uninformed z),
* the F/T encoder distilled on CPSH in the MJX env (``distill.distill``, on ``--samples``
  moves, without the DAgger rounds' and without taring, deployed tared as the others):
  transfer to a shape it never saw,
* the teacher itself fed privileged m on S (``--privileged-m``): the ceiling of its policy.

One JSON per shape (``OUT_DIR/S.json``) with device, commit and command. The CPU run of
benchmarks/results/archive/distill_shapes_cpu/:

  python -m benchmarks.distill_shapes \\
      --export benchmarks/results/record/exports/mp_paper_h100/seed0 \\
      --shapes GPGH GPCS --samples 4000 --tasks 10 --steps 3000 --lr 1e-3 --episodes 30 \\
      --export-dir runs/distill_shapes --out-dir benchmarks/results/archive/distill_shapes_cpu

The settings chosen by measurement on CPSH (docs/decisions.md, "F/T distillation on the
robot", "F/T tare before each episode" and "Two DAgger rounds of 1,000"), the runs of
benchmarks/results/record/deployment/mp_force/ (each ``<shape>.json`` renamed
``<shape>_seed<S>.json`` there; ``--seed S --deploy-seed 100+S``: test holes no setting was
chosen on; each shape on its own ``--shapes``):

  python -m benchmarks.distill_shapes \\
      --export benchmarks/results/record/exports/mp_paper_h100/seed0 \\
      --shapes GPGH --samples 2000 --posterior-episodes 0 --dagger-samples 1000 1000 \\
      --tasks 40 --steps 10000 --lr 1e-3 --lr-schedule cosine --ft-tare 10 \\
      --episodes 100 --skip-baselines --seed 0 --deploy-seed 100 \\
      --export-dir runs/distill_shapes_tare_dagger --out-dir runs/distill_shapes_tare_dagger

``--dagger-samples N1 N2 …`` adds one DAgger round per count: the latest encoder deploys on
the same holes (``mjx_pih.deploy.collect.collect_adaptive``), its moves join the data, and a
fresh encoder is trained on all of it. Earlier settings, in the archive: one round of 2,000
(``--dagger-samples 2000``): distill_shapes_dagger2000_cpu/; without the DAgger split,
``--samples 4000``: distill_shapes_t40_cosine_tare_cpu/; without ``--ft-tare`` too:
distill_shapes_t40_cosine_cpu/.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import check_at_least, default_commit, run_header, write_result
from benchmarks.distill_force import spread
from mjx_pih.deploy import cli
from mjx_pih.deploy.collect import (
    collect_adaptive,
    collect_on_robot,
    merge,
    tasks_with_known_m,
)
from mjx_pih.deploy.runner import PearlPolicy
from mjx_pih.deploy.session import missed_m_for
from mjx_pih.deploy.shapes import SHAPES
from mjx_pih.deploy.sim_robot import SimRobot
from mjx_pih.env import PegInHoleEnv
from mjx_pih.export import export_params, load_export
from mjx_pih.pearl.distill import (
    TEACHER_DRAWS,
    DistillConfig,
    distill,
    init_student,
    known_buffer,
    robot_buffers,
    train_from_buffers,
    with_force_encoder,
)
from mjx_pih.pearl.train import make_trainer

MOTION_NOTES = {
    "privileged": "the actual context's m is the privileged m from the shape's true hole; the "
                  "paper used camera m",
    "camera": "the actual context's m is camera m from the wrist images (as the paper's); "
              "moves whose features were missed are left out of a privileged-m teacher's "
              "posteriors (a camera-m teacher's take them with 0 terms, as it was trained)"}


COLLECTION_ROBOT_SEED = 1_000_000
"""Collection robots' seeds start here, apart from the deployment robot's --seed."""


def deploy_seed(args) -> int:
    """The deployment robot's and test holes' seed: ``--deploy-seed``, else ``--seed``."""
    return args.seed if args.deploy_seed is None else args.deploy_seed


def deploy(export_dir: str, shape: str, which: str, args, privileged: bool = False) -> dict:
    """``mjx-pih-deploy`` on ``shape``: the summary's success, steps and stops, and each
    episode's hole, success and steps (the success-against-steps curves need them)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "summary.json")
        rc = cli.main([export_dir, "--shape", shape, "--tasks", which,
                       "--episodes", str(args.episodes), "--steps", str(args.adapt_steps),
                       "--mode", args.mode, "--seed", str(deploy_seed(args)), "--quiet",
                       "--out", path,
                       "--ft-tare", str(args.ft_tare)]
                      + (["--privileged-m"] if privileged else []))
        if rc != 0:
            raise RuntimeError(f"mjx-pih-deploy {export_dir} --shape {shape} exited {rc}")
        with open(path) as f:
            summary = json.load(f)
    row = {k: summary[k] for k in ("success_rate", "success_test", "depth_only_successes",
                                   "mean_steps_to_success", "safety_stops", "episodes",
                                   "wall_clock_s")}
    row["per_episode"] = [{k: e[k] for k in ("task_mm", "success", "steps", "safety_stop",
                                             "depth_only_successes")}
                          for e in summary["per_episode"]]
    return row


def dagger_rounds(samples: list[int]) -> list[int]:
    """The DAgger rounds' move counts in order, the rounds of 0 moves left out."""
    return [n for n in samples if n > 0]


def training_summary(metrics) -> dict:
    """First and last 50 steps' loss and posterior statistics."""
    out = {}
    for name in ("loss", "kl_mean", "mean_error", "teacher_std", "student_std"):
        values = np.asarray(metrics[name])
        out[f"first_{name}"] = float(values[:50].mean())
        out[f"final_{name}"] = float(values[-50:].mean())
    return out


def run(args) -> dict[str, dict]:
    params, pearl, env_config = load_export(args.export)
    env = PegInHoleEnv(env_config)
    agent_tasks = pearl.training_tasks(env_config)
    trainer = make_trainer(env, pearl, agent_tasks)
    distill_tasks = spread(agent_tasks, args.tasks)
    config = DistillConfig(samples=args.samples, num_tasks=args.tasks,
                           meta_batch=min(args.tasks, args.meta_batch),
                           context_batch=args.context_batch, steps=args.steps,
                           learning_rate=args.lr, lr_schedule=args.lr_schedule,
                           prior_episodes=args.prior_episodes,
                           posterior_episodes=args.posterior_episodes,
                           motion_source=args.motion,  # the MJX baseline's m alike
                           teacher_draws=args.teacher_draws)
    config.envs_per_task(env_config.episode_length)  # a whole number of runs, before any work
    key = jax.random.PRNGKey(args.seed)
    source = {"source_export": os.path.abspath(args.export), "distill_samples": args.samples,
              "distill_tasks": distill_tasks.tolist()}

    def write(agent, name, extra):
        path = os.path.join(args.export_dir, name)
        export_params(agent, pearl, env_config, path, sensor="force", train_tasks=agent_tasks,
                      extra=extra)
        return path

    floor = None if args.skip_baselines else write(with_force_encoder(params, init_student(
        jax.random.fold_in(key, 1), trainer.networks.encoder, env.observation_size,
        env.action_size)), "floor", {**source, "distill_samples": 0})
    cpsh, cpsh_row = None, None
    if not args.skip_baselines:
        t0 = time.perf_counter()
        cpsh_agent, cpsh_data, cpsh_metrics = distill(
            trainer, params, jnp.asarray(distill_tasks, jnp.float32),
            jax.random.fold_in(key, 2), config)
        cpsh = write(cpsh_agent, "CPSH_mjx", {**source, "distill_data": "MJX env, CPSH"})
        # the teacher's --samples in MJX (prior, then posterior episodes), untared f: no
        # DAgger rounds, so fewer samples than the own encoder's total when there are rounds
        cpsh_row = {"seconds": time.perf_counter() - t0, "samples": config.samples,
                    "ft_tare": 0,
                    "collection_prior_success": float(cpsh_data.prior_success),
                    "collection_posterior_success": float(cpsh_data.posterior_success),
                    "collection_nonfinite_resets": int(cpsh_data.nonfinite_resets),
                    **training_summary(cpsh_metrics)}
        print(f"CPSH (MJX) encoder: loss {cpsh_row['first_loss']:.2f} → "
              f"{cpsh_row['final_loss']:.2f} ({cpsh_row['seconds']:.0f} s)", flush=True)
    teacher = PearlPolicy.load(args.export)

    def fit(data, key, fit_tasks: list, label: str):
        """A fresh encoder on all the data so far; with camera m on the tasks that give the
        teacher a posterior (their count appended to ``fit_tasks``)."""
        t0 = time.perf_counter()
        camera = args.motion == "camera"
        if camera:
            data, kept = tasks_with_known_m(data)
            fit_tasks.append(len(kept))
        actual, alternative = robot_buffers(data.actual, data.alternative)
        # a camera-m teacher counts every move (0 terms where missed): no flags to draw by
        skips = camera and missed_m_for(teacher.manifest) == "skip"
        known = known_buffer(data.known, actual) if skips else None
        tasks = len(data.known)
        fit_config = dataclasses.replace(config, num_tasks=tasks,
                                         meta_batch=min(config.meta_batch, tasks))
        print(f"{label}: training a fresh F/T encoder, {config.steps:,} steps on "
              f"{data.known.size:,} moves of {tasks} holes ...", flush=True)
        agent, metrics = train_from_buffers(trainer, params, actual, alternative, key,
                                            fit_config, known)
        loss = np.asarray(metrics["loss"])
        print(f"{label}: loss {loss[:50].mean():.2f} → {loss[-50:].mean():.2f} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        return agent, metrics

    rounds = dagger_rounds(args.dagger_samples)
    total = args.samples + sum(rounds)  # the teacher's moves and every round's
    results = {}
    for i, shape in enumerate(args.shapes):
        t0 = time.perf_counter()
        # the collection robot's own stream: not the deployment robot's (mjx-pih-deploy
        # --seed deploy_seed(args)) nor the collection's sampling (seed args.seed + i)
        robot = SimRobot(env_config, seed=COLLECTION_ROBOT_SEED + 100 * args.seed + i,
                         render=args.motion == "camera", shape=shape)
        print(f"{shape}: the teacher collects {args.samples:,} moves on {len(distill_tasks)} "
              f"holes ({args.motion} m) ...", flush=True)
        data = collect_on_robot(teacher, robot, distill_tasks, args.samples,
                                config.prior_episodes, config.posterior_episodes,
                                config.context_batch, seed=args.seed + i,
                                ft_tare=args.ft_tare, motion=args.motion)
        collect_s = time.perf_counter() - t0
        print(f"{shape}: collected in {collect_s:.0f} s (prior success "
              f"{data.prior_success:.0%}, posterior {data.posterior_success:.0%})", flush=True)

        fit_tasks = []  # camera m: the tasks each fit trained on
        agent, metrics = fit(data, jax.random.fold_in(key, 10 + i), fit_tasks, shape)
        extra = {**source, "distill_samples": total,
                 "distill_data": f"SimRobot, {shape}", "distill_motion": MOTION_NOTES[args.motion],
                 "ft_tare": args.ft_tare}  # mjx-pih-deploy tares as the collection did
        dagger = []
        for r, samples in enumerate(rounds):  # the latest encoder acts; its moves join the data
            # round r's seeds 10 apart, past the shape index i: round 0 keeps the one-round runs'
            t1 = time.perf_counter()
            print(f"{shape}: DAgger round {r + 1}: the latest encoder collects {samples:,} "
                  "moves ...", flush=True)
            student = PearlPolicy.load(write(agent, f"{shape}_round{r + 1}", {
                **extra, "distill_samples": args.samples + sum(rounds[:r])}))
            extra_data = collect_adaptive(student, robot, distill_tasks, samples,
                                          args.adapt_steps, seed=args.seed + 100 + i + 10 * r,
                                          ft_tare=args.ft_tare, motion=args.motion)
            data = merge(data, extra_data)
            agent, metrics = fit(data, jax.random.fold_in(key, 20 + i + 10 * r), fit_tasks,
                                 f"{shape} round {r + 1}")
            dagger.append({"samples": samples, "seconds": time.perf_counter() - t1,
                           "trial_success": extra_data.prior_success,
                           "safety_stops": extra_data.safety_stops})
            rate = extra_data.prior_success
            print(f"{shape}: DAgger round {r + 1}'s encoder inserted "
                  + ("no trial ran to its end (the budget cut them)" if rate is None
                     else f"{rate:.0%} of the collection trials that ran to their end"),
                  flush=True)
        own = write(agent, shape, extra)
        ft = np.abs(data.alternative["force_torque"]).reshape(-1, 6)
        row = {"collection_s": collect_s, "distill_s": time.perf_counter() - t0 - collect_s,
               "collection_prior_success": data.prior_success,
               "collection_posterior_success": data.posterior_success,
               "collection_safety_stops": data.safety_stops,
               # moves whose m counts for the teacher (1: privileged m, or a camera-m teacher)
               "known_m_fraction": float(data.known.mean()),
               "fit_tasks": fit_tasks or None,  # camera m: tasks of known m, per fit
               "dagger": dagger,  # one entry per round, in order
               "abs_force_torque_percentiles": {
                   str(q): np.percentile(ft, q, axis=0).tolist() for q in (50, 90, 99, 99.9)},
               **training_summary(metrics)}
        success = {}
        for which in ("train", "test"):
            print(f"{shape} {which}: deploying, {args.episodes} episodes of up to "
                  f"{args.adapt_steps} moves ...", flush=True)
            success[which] = {"mp_force_own": deploy(own, shape, which, args)}
            if not args.skip_baselines:
                success[which].update({
                    "mp_force_cpsh_transfer": deploy(cpsh, shape, which, args),
                    "floor_undistilled": deploy(floor, shape, which, args),
                    "teacher_privileged_m": deploy(args.export, shape, which, args,
                                                   privileged=True)})
            print(f"{shape} {which}: " + ", ".join(
                f"{k} {v['success_rate']:.0%}" for k, v in success[which].items()), flush=True)
        results[shape] = {
            "shape": shape, "shape_params": dataclasses.asdict(SHAPES[shape]),
            "export": args.export, "variant": pearl.variant, "motion_source": args.motion,
            "motion_note": MOTION_NOTES[args.motion],
            "distill_config": dataclasses.asdict(config),
            "distill_samples_total": total,
            "dagger_rounds": rounds,
            "distill_tasks": distill_tasks.tolist(),
            "episodes": args.episodes, "adapt_steps": args.adapt_steps, "mode": args.mode,
            "deploy_seed": deploy_seed(args),
            "ft_tare": args.ft_tare,
            "distillation": row, "cpsh_mjx_distillation": cpsh_row, "success": success,
            "exports": {"own": own, "cpsh_transfer": cpsh, "floor": floor},
        }
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--export", required=True, help="the CPSH-trained MP export")
    parser.add_argument("--shapes", nargs="+", default=["GPGH", "GPCS"], choices=sorted(SHAPES))
    parser.add_argument("--samples", type=int, default=4000, help="distillation moves per shape")
    parser.add_argument("--tasks", type=int, default=10, help="training holes collected on")
    parser.add_argument("--steps", type=int, default=3000, help="distillation gradient steps")
    parser.add_argument("--prior-episodes", type=int, default=1,
                        help="episodes per collection run on z ~ prior")
    parser.add_argument("--posterior-episodes", type=int, default=1,
                        help="episodes per collection run on z ~ the teacher's posterior (0: none)")
    parser.add_argument("--dagger-samples", type=int, nargs="+", default=[0], metavar="N",
                        help="moves of each DAgger round, in order (0: none): the latest "
                             "encoder deploys on the same holes, its moves join the data and "
                             "a fresh encoder is trained on all of it")
    parser.add_argument("--meta-batch", type=int, default=10, help="tasks per gradient step")
    parser.add_argument("--context-batch", type=int, default=100,
                        help="transitions per posterior")
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--lr-schedule", choices=["constant", "cosine"], default="constant")
    parser.add_argument("--episodes", type=int, default=30, help="deployments per set")
    parser.add_argument("--adapt-steps", type=int, default=150)
    parser.add_argument("--mode", choices=["single", "trajectory"], default="single")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--deploy-seed", type=int, default=None,
                        help="mjx-pih-deploy's --seed (its robot and test holes; default "
                             "--seed): a draw of test holes no recipe was chosen on")
    parser.add_argument("--motion", choices=sorted(MOTION_NOTES), default="privileged",
                        help="the actual context's m: the shape's true hole, or camera m from "
                             "the wrist images")
    parser.add_argument("--teacher-draws", choices=list(TEACHER_DRAWS),
                        default=DistillConfig.teacher_draws,
                        help="camera m: the teacher's context from all moves with the "
                             "unknown left out (any), or from the moves of known m (known)")
    parser.add_argument("--ft-tare", type=int, default=0, metavar="N",
                        help="tare the F/T on N readings at the start pose before each episode, "
                             "in the collection and in every deployment (0: no tare)")
    parser.add_argument("--skip-baselines", action="store_true",
                        help="only the own encoder: no floor, CPSH-transfer or teacher rows "
                             "(a sweep over the distillation's settings)")
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--export-dir", default="runs/distill_shapes",
                        help="where the force exports go (per shape, floor, CPSH)")
    parser.add_argument("--out-dir", default="benchmarks/results/distill_shapes",
                        help="one JSON per shape here")
    args = parser.parse_args(argv)
    if not os.path.isdir(args.export):
        parser.error(f"no export directory {args.export}")
    check_at_least(parser, args, 1, "samples", "tasks", "steps", "meta_batch", "context_batch",
                   "episodes", "adapt_steps", "prior_episodes")
    check_at_least(parser, args, 0, "posterior_episodes", "dagger_samples", "ft_tare")
    if args.deploy_seed is not None and args.deploy_seed < 0:
        parser.error(f"--deploy-seed must be >= 0, got {args.deploy_seed}")
    # A DAgger round spreads its moves evenly over the holes (the teacher's collection is
    # checked by DistillConfig): refuse before any collection, not at round 2.
    for count in dagger_rounds(args.dagger_samples):
        if count % args.tasks:
            parser.error(f"--dagger-samples {count} is not a multiple of --tasks {args.tasks}: "
                         "a round takes the same number of moves on every hole")
    if not args.lr > 0:
        parser.error("--lr must be > 0")
    header = run_header("distill_shapes", "benchmarks.distill_shapes", argv, args.commit)
    try:
        results = run(args)
    except ValueError as err:  # a budget that is no whole number of runs, too many holes
        parser.error(str(err))
    for shape, result in results.items():
        write_result(os.path.join(args.out_dir, f"{shape}.json"), {**header, **result})
    return 0


if __name__ == "__main__":
    sys.exit(main())
