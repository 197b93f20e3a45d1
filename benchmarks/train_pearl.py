"""PEARL meta-training benchmark: several seeds in one compile, then adaptation success.

Trains ``--seeds`` seeds of one variant with ``vmap`` over seeds (one compile), then measures
the success rate within ``--adapt-steps`` single-transition adaptation steps (``--trials``
trials per task, actions sampled from the policy; also with its mean) on the training and
the in-distribution test tasks, per seed. Records wall-clock (compile included), env steps,
gradient steps and their rates, and the device.

With ``--eval-every``, each seed also keeps its best snapshot: the params of the evaluation
(periodic or final) with the highest score on the training tasks — by default the paper's
test (``evaluation.paper_test``: trajectory-based adaptation, 10 trials × 10 trajectories per
task, average return), ``--select-by single`` for single-transition success. Only training
tasks choose it; it is then evaluated afresh (new keys) on the training and test tasks in
both adaptation modes, beside the final params, and ``--export`` picks which params are
exported (default: best).

Training is ``loop.run`` over the seeds' batch; with ``--run-dir`` it checkpoints there, and
``--resume`` continues a killed run (its history and trace then from the run's metrics.csv).

  python -m benchmarks.train_pearl --preset paper --variant MP --seeds 3 \
      --out benchmarks/results/train_pearl_mp.json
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

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih import overrides
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv
from mjx_pih.env_config import EnvConfig
from mjx_pih.export import export_params
from mjx_pih.pearl import loop
from mjx_pih.pearl.adaptation import adapt
from mjx_pih.pearl.config import preset
from mjx_pih.pearl.loop import Evaluator, paper_selection

TRACED = ("critic_loss", "q_mean", "alpha", "entropy", "kl", "prior_success",
          "posterior_success", "critic_grad_norm")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="smoke")
    parser.add_argument("--variant", default="MP", choices=["OP", "MP", "MR"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument("--grad-steps", type=int, default=None)
    parser.add_argument("--adapt-steps", type=int, default=100)
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--test-tasks", type=int, default=8)
    parser.add_argument("--eval-every", type=int, default=0,
                        help="also evaluate every N iterations (0: only at the end)")
    parser.add_argument("--select-by", default="paper", choices=["paper", "single"],
                        help="what chooses each seed's best snapshot on the training tasks: "
                             "the paper's test (average return of trajectory-based adaptation, "
                             "--paper-trials x --paper-trajectories) or single-transition "
                             "success within --adapt-steps")
    parser.add_argument("--paper-trials", type=int, default=10)
    parser.add_argument("--paper-trajectories", type=int, default=10)
    parser.add_argument("--max-train-s", type=float, default=None,
                        help="stop training after this many training seconds (compile and "
                             "evaluations excluded), then evaluate and record the iterations "
                             "done")
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="PearlConfig overrides, e.g. gamma=0.95 kl_weight=0.05")
    parser.add_argument("--export-dir", default=None,
                        help="also export each seed's params (deploy format) to DIR/seed<i>")
    parser.add_argument("--export", default="best", choices=["best", "final"],
                        help="which params --export-dir gets (best: the best snapshot)")
    parser.add_argument("--run-dir", default=None,
                        help="checkpoint the seeds' batch into DIR (metrics.csv, best/), so "
                             "--resume continues a killed run")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --run-dir from its newest checkpoint")
    parser.add_argument("--checkpoint-every", type=int, default=5)
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/train_pearl.json")
    args = parser.parse_args(argv)
    if args.resume and args.run_dir is None:
        parser.error("--resume needs --run-dir")
    if args.checkpoint_every < 1:
        parser.error("--checkpoint-every must be >= 1")
    fields = {"variant": args.variant}
    if args.iterations is not None:
        fields["iterations"] = args.iterations
    if args.grad_steps is not None:
        fields["grad_steps"] = args.grad_steps
    try:
        config = overrides.apply(preset(args.preset, **fields), args.set)
    except ValueError as err:
        parser.error(str(err))
    if args.seeds < 1 or args.trials < 1 or args.adapt_steps < 1:
        parser.error("--seeds, --trials and --adapt-steps must be >= 1")
    if args.paper_trials < 1 or args.paper_trajectories < 1:
        parser.error("--paper-trials and --paper-trajectories must be >= 1")

    t_start = time.perf_counter()
    env = PegInHoleEnv(EnvConfig())
    train_tasks = config.training_tasks(env.config)
    test_tasks = tasks_lib.test_tasks(env.config, args.test_tasks, config.seed)
    # Training and test tasks in one batch, sampled or mean actions a traced flag: one
    # compile for every evaluation. (Four functions made the first evaluation on an H100
    # take ≈ 60 s more than later ones.)
    all_tasks = jnp.asarray(np.concatenate([train_tasks, test_tasks]))
    n_train = len(train_tasks)
    fns = {}  # the evaluation functions, built once the run has its trainer

    def evaluator(trainer, instances):
        def success(params, tasks, key, deterministic, mode="single"):
            result = adapt(trainer, params, tasks, key, args.adapt_steps, mode, args.trials,
                           deterministic)
            per_task = (result.first_success <= args.adapt_steps).reshape(tasks.shape[0], -1)
            return jnp.mean(per_task, axis=1)  # (tasks,)

        fns["all"] = jax.jit(jax.vmap(success, in_axes=(0, None, 0, None)))
        fns["traj"] = jax.jit(jax.vmap(lambda p, t, k: success(p, t, k, False, "trajectory"),
                                       in_axes=(0, None, 0)))
        fns["paper"] = paper_selection(train_tasks, args.seeds, trials=args.paper_trials,
                                       trajectories=args.paper_trajectories,
                                       seed=config.seed)(trainer, instances).evaluate
        return Evaluator(periodic, "score")

    def evaluate(params, keys, deterministic=False):
        """Per-seed, per-task success (seeds, tasks) on the training and the test tasks."""
        per_task = np.asarray(fns["all"](params, all_tasks, keys, jnp.asarray(deterministic)))
        return per_task[:, :n_train], per_task[:, n_train:]

    def evaluate_trajectory(params, keys):
        """As ``evaluate``, with trajectory-based adaptation."""
        per_task = np.asarray(fns["traj"](params, all_tasks, keys))
        return per_task[:, :n_train], per_task[:, n_train:]

    def paper(params, done):
        """The paper's test on the training tasks per seed: (average return, success)."""
        values = fns["paper"](params, done, False)
        return values["paper_return"], values["paper_success"]

    def periodic(params, done, last):
        """Every --eval-every iterations before the last (the final evaluation follows the
        run): success in both action choices, the paper's test, the selection score."""
        if not (args.eval_every and done % args.eval_every == 0 and done < config.iterations):
            return None
        k = jax.random.split(jax.random.PRNGKey(1000 + done - 1), args.seeds)
        tr, te = (x.mean(1) for x in evaluate(params, k))
        tr_d, te_d = (x.mean(1) for x in evaluate(params, k, True))
        paper_return, paper_success = paper(params, done)
        return {"train_success": tr, "test_success": te, "train_success_mean_actions": tr_d,
                "test_success_mean_actions": te_d, "train_paper_return": paper_return,
                "train_paper_success": paper_success,
                "score": paper_return if args.select_by == "paper" else tr}

    device = jax.devices()[0]
    print(f"device {device.device_kind}; {args.variant} preset={args.preset} seeds={args.seeds} "
          f"iterations={config.iterations} grad_steps={config.grad_steps}", flush=True)
    history = []  # this process's evaluations (the final record: the whole run's)
    trace = {k: [] for k in TRACED}
    header = run_header("train_pearl", "benchmarks.train_pearl", argv, args.commit)

    def progress(p):
        m = p.row
        for k in TRACED:
            trace[k].append(trace_value(m, k))
        if "score" in m:
            history.append(history_entry(m, p.train_s))
            print(f"  eval @ {p.iteration}: train {np.round(m['train_success'], 3).tolist()} "
                  f"test {np.round(m['test_success'], 3).tolist()} (mean actions: train "
                  f"{np.round(m['train_success_mean_actions'], 3).tolist()}); paper test on "
                  f"training tasks: return {np.round(m['train_paper_return'], 4).tolist()}",
                  flush=True)
            # A partial record, so a run killed later still leaves what it measured.
            write_result(args.out, {**header, "complete": False, "variant": args.variant,
                                    "pearl_config": dataclasses.asdict(config),
                                    "compile_s": p.compile_s, "history": history,
                                    "trace": trace})
        if p.iteration % max(1, config.iterations // 10) == 0:
            print(f"iter {p.iteration}/{config.iterations}: critic "
                  f"{float(np.mean(m['critic_loss'])):.3f} q {float(np.mean(m['q_mean'])):.2f} "
                  f"alpha {float(np.mean(m['alpha'])):.3f} kl {float(np.mean(m['kl'])):.2f} "
                  f"prior-success {float(np.mean(m['prior_success'])):.2f} posterior-success "
                  f"{float(np.mean(m.get('posterior_success', np.nan))):.2f} "
                  f"({p.elapsed_s:.0f} s)", flush=True)

    try:
        run = loop.run(env, config, seeds=args.seeds, train_tasks=train_tasks,
                       evaluator=evaluator, run_dir=args.run_dir, resume=args.resume,
                       options=loop.LoopOptions(eval_every=args.eval_every,
                                                checkpoint_every=args.checkpoint_every,
                                                max_train_s=args.max_train_s, progress=True),
                       progress=progress)
    except (loop.RunDirError, loop.CheckpointError, loop.TrainingDiverged,
            FileExistsError) as err:
        print(f"train_pearl: error: {err}", file=sys.stderr)
        return 2
    state, done, train_s, compile_s = run.state, run.done, run.train_s, run.compile_s
    # The whole run's evaluations and trace (a resume's earlier ones from its metrics.csv).
    trace = {k: [trace_value(r, k) for r in run.rows] for k in TRACED}
    history, seconds = [], 0.0
    for r in run.rows:
        seconds += r["iteration_s"]
        if "score" in r:
            history.append(history_entry(r, seconds))
    eval_during_s = run.eval_s
    k = jax.random.split(jax.random.PRNGKey(7), args.seeds)
    t0 = time.perf_counter()
    train_success, test_success = evaluate(state.params, k)
    train_mean, test_mean = evaluate(state.params, k, True)
    train_traj, test_traj = (x.mean(1) for x in evaluate_trajectory(state.params, k))
    final_paper_return, final_paper_success = paper(state.params, done)
    eval_s = time.perf_counter() - t0
    best = run.best
    best.offer(loop.Snapshot(state.params, state.env_steps, state.grad_steps),
               final_paper_return if args.select_by == "paper" else train_success.mean(1), done)
    # The best snapshot, evaluated afresh: its selection score is biased upwards.
    k = jax.random.split(jax.random.PRNGKey(8), args.seeds)
    best_train, best_test = (x.mean(1) for x in evaluate(best.params, k))
    best_train_traj, best_test_traj = (x.mean(1) for x in evaluate_trajectory(best.params, k))
    wall_s = time.perf_counter() - t_start
    env_steps = int(state.env_steps[0]) * args.seeds
    grad_steps = int(state.grad_steps[0]) * args.seeds
    result = {
        **header,
        "complete": True,
        "iterations_done": done,
        "variant": args.variant,
        "preset": args.preset,
        "pearl_config": dataclasses.asdict(config),
        "seeds": args.seeds,
        "adapt_steps": args.adapt_steps,
        "trials_per_task": args.trials,
        "wall_clock_s": wall_s,
        "compile_s": compile_s,
        "train_s": train_s,
        "eval_s": eval_s,
        "eval_during_training_s": eval_during_s,
        "env_steps_all_seeds": env_steps,
        "grad_steps_all_seeds": grad_steps,
        "env_steps_per_s": env_steps / train_s,
        "grad_steps_per_s": grad_steps / train_s,
        "train_success_per_seed": train_success.mean(1).tolist(),
        "test_success_per_seed": test_success.mean(1).tolist(),
        "actions": "sampled from the policy (the *_mean_actions fields: its mean)",
        "train_success_per_seed_mean_actions": train_mean.mean(1).tolist(),
        "test_success_per_seed_mean_actions": test_mean.mean(1).tolist(),
        "train_success_per_seed_trajectory": train_traj.tolist(),
        "test_success_per_seed_trajectory": test_traj.tolist(),
        "final_train_paper_return_per_seed": final_paper_return.tolist(),
        "final_train_paper_success_per_seed": final_paper_success.tolist(),
        "paper_test": {"tasks": "training", "trials": args.paper_trials,
                       "trajectories": args.paper_trajectories},
        "best_selected_by": args.select_by,
        "best_iteration_per_seed": best.iteration.tolist(),
        "best_selection_score_per_seed": best.score.tolist(),
        "best_train_success_per_seed": best_train.tolist(),
        "best_test_success_per_seed": best_test.tolist(),
        "best_train_success_per_seed_trajectory": best_train_traj.tolist(),
        "best_test_success_per_seed_trajectory": best_test_traj.tolist(),
        "best_note": "best snapshot: per seed the evaluation (every --eval-every iterations "
                     "and the final) with the highest score on the training tasks — "
                     + ("the paper's test, average return per trajectory of "
                        "trajectory-based adaptation" if args.select_by == "paper" else
                        "single-transition success within --adapt-steps")
                     + " (test tasks never choose it); its success re-evaluated with new "
                       "keys",
        "train_success_per_task": train_success.tolist(),
        "test_success_per_task": test_success.tolist(),
        "history": history,
        "trace": trace,
    }
    print(f"success within {args.adapt_steps} steps, per seed: train "
          f"{np.round(train_success.mean(1), 3).tolist()} test "
          f"{np.round(test_success.mean(1), 3).tolist()} (mean actions: train "
          f"{np.round(train_mean.mean(1), 3).tolist()} test "
          f"{np.round(test_mean.mean(1), 3).tolist()}); wall {wall_s:.0f} s "
          f"(compile {compile_s:.0f} s), {env_steps / train_s:,.0f} env steps/s, "
          f"{grad_steps / train_s:,.1f} grad steps/s", flush=True)
    print(f"trajectory-based, final: train {np.round(train_traj, 3).tolist()} test "
          f"{np.round(test_traj, 3).tolist()}", flush=True)
    print(f"best snapshot per seed (by {args.select_by}): iteration "
          f"{best.iteration.tolist()}, train {np.round(best_train, 3).tolist()} test "
          f"{np.round(best_test, 3).tolist()}; trajectory-based train "
          f"{np.round(best_train_traj, 3).tolist()} test {np.round(best_test_traj, 3).tolist()}",
          flush=True)
    write_result(args.out, result)
    if args.export_dir:
        chosen = best.params if args.export == "best" else state.params
        for i in range(args.seeds):
            params = jax.tree.map(lambda x, i=i: np.asarray(x[i]), chosen)
            scores = ({"train_success": float(best_train[i]), "test_success": float(best_test[i]),
                       "iteration": int(best.iteration[i])} if args.export == "best" else
                      {"train_success": float(train_success[i].mean()),
                       "test_success": float(test_success[i].mean()), "iteration": done})
            export_params(params, config, env.config, os.path.join(args.export_dir, f"seed{i}"),
                          extra={"checkpoint": args.export, **scores,
                                 **{k: header[k] for k in ("device", "jax", "commit",
                                                           "command")}},
                          train_tasks=train_tasks)
        print(f"exported {args.seeds} seeds' {args.export} params to {args.export_dir}")
    return 0


def trace_value(row, name):
    """A row's metric as the trace keeps it: the mean over seeds (None: not measured), in
    float32 as the metrics are, so rows read back from metrics.csv give the same means."""
    return float(np.mean(np.asarray(row[name], np.float32))) if name in row else None


def history_entry(row, train_seconds):
    """One periodic evaluation of the history, from its metrics row."""
    return {"iteration": int(row["iteration"]), "env_steps": int(row["env_steps"]),
            "train_seconds": train_seconds,
            **{k: np.asarray(row[k]).tolist() for k in (
                "train_success", "test_success", "train_success_mean_actions",
                "test_success_mean_actions", "train_paper_return", "train_paper_success")}}


if __name__ == "__main__":
    sys.exit(main())
