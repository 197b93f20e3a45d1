"""``mjx-pih-train``: meta-train PEARL (OP / MP / MR) on the MJX peg-in-hole env.

  mjx-pih-train --preset smoke --variant MP --run-dir runs/mp_smoke
  mjx-pih-train --preset smoke --variant MP --run-dir runs/mp_smoke --resume
  mjx-pih-train --preset smoke --variant MP --seeds 3 --run-dir runs/mp_smoke_3seeds
  mjx-pih-train --preset paper --set grad_steps=500 motion_source=camera \
      --env-set camera.pixel_noise_px=1 --max-train-s 300 --export exports/mp

The learner run of record (3 seeds, exports of each seed's best snapshot):

  mjx-pih-train --preset paper --variant MP --seeds 3 --eval-every 20 --test-tasks 16 \
      --max-train-s 330 --run-dir runs/mp_paper --export exports/mp_paper \
      --export-snapshot best --out benchmarks/results/learner_mp_paper.json

A preset is a named base (``PearlConfig`` presets); ``--set`` changes any of its fields and
``--env-set`` any ``EnvConfig`` field (``mjx_pih.overrides``: each value parsed by its field's
type, nested fields through a dot).

``--seeds N`` trains N instances in one compile (``jax.vmap``), their init keys split from
``PRNGKey(seed)`` (``loop.seed_keys``). ``--seeds 1`` (the default) is one instance from
``PRNGKey(seed)`` with no batch axis.

The run evaluates itself (``mjx_pih.pearl.result``): every ``--eval-every`` iterations and
after the last, success within ``--adapt-steps`` single-transition steps (``--trials`` per
task) on the training and ``--test-tasks`` test tasks, and the paper's test on the training
tasks, which chooses each seed's best snapshot (``--select-by``). The trials default to the
preset's (``result.EVAL_PRESETS``: the record's 20 per task at ``paper``, 2 at ``smoke``). It writes
``<run_dir>/result.json`` (and ``--out``): per-seed success (final and best snapshot, both
adaptation modes, sampled and mean actions), wall clock, compile, training and evaluation
seconds, env steps/s, updates/s, device, versions, commit and command; a partial one after
every periodic evaluation, so a killed run leaves what it measured.

Every argument and the run dir are checked before any compile; a user error answers with
one ``mjx-pih-train: error:`` line and exit status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

PROG = "mjx-pih-train"
MAX_COUNT = 100_000


def parse_args(argv=None):
    """Parsed arguments and the PearlConfig; exits 2 (argparse) on a bad argument."""
    from mjx_pih.cli_args import bounded_int, parse_arguments

    count = bounded_int(1, MAX_COUNT)
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="smoke", help="smoke (CPU minutes) or paper (GPU)")
    parser.add_argument("--variant", default="MP", choices=["OP", "MP", "MR"])
    parser.add_argument("--env-variant", default="position", choices=["position", "orientation"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, default=1,
                        help="instances trained together in one compile (default 1)")
    parser.add_argument("--iterations", type=int, default=None, help="override the preset")
    parser.add_argument("--run-dir", default=None, help="default: runs/<variant>_<preset>_s<seed>")
    parser.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    parser.add_argument("--override-config", action="store_true",
                        help="accept a config that differs from the run's config.json "
                             "(recorded in config_overrides.json)")
    parser.add_argument("--checkpoint-every", type=int, default=5)
    parser.add_argument("--eval-every", type=bounded_int(0, MAX_COUNT), default=0,
                        help="also evaluate every N iterations before the last (default 0: "
                             "only after the last)")
    parser.add_argument("--adapt-steps", type=count, default=100,
                        help="single-transition steps within which a trial must succeed")
    parser.add_argument("--trials", type=count, default=None,
                        help="trials per task (default: the preset's, 20 for paper, 2 for "
                             "smoke)")
    parser.add_argument("--test-tasks", type=count, default=8,
                        help="held-out tasks of the training distribution evaluated")
    parser.add_argument("--select-by", default="paper", choices=["paper", "single"],
                        help="what chooses each seed's best snapshot on the training tasks: "
                             "the paper's test (average return of trajectory-based adaptation, "
                             "--paper-trials x --paper-trajectories) or single-transition "
                             "success within --adapt-steps")
    parser.add_argument("--paper-trials", type=count, default=None,
                        help="the paper test's trials per task (default: the preset's, 10 "
                             "for paper, 2 for smoke)")
    parser.add_argument("--paper-trajectories", type=count, default=None,
                        help="and trajectories per trial (10 for paper, 2 for smoke)")
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="PearlConfig fields over the preset, e.g. kl_weight=0.01 "
                             "grad_steps=50 context_sampling=mixed")
    parser.add_argument("--env-set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="EnvConfig fields, e.g. yaw_reward=false camera.pixel_noise_px=1")
    parser.add_argument("--max-train-s", type=float, default=None,
                        help="stop (evaluated, with a checkpoint) after the iteration that "
                             "passes this many training seconds of the run, a resume's "
                             "earlier ones included (compile and evaluations excluded); "
                             "--resume with a larger cap continues")
    parser.add_argument("--export", default=None, metavar="DIR",
                        help="export params for the NumPy runner into DIR (a batch: "
                             "DIR/seed<i>)")
    parser.add_argument("--export-snapshot", default="final", choices=["final", "best"],
                        help="which params --export writes: the final ones or the best "
                             "snapshot (default final)")
    parser.add_argument("--out", default=None, metavar="FILE",
                        help="also write the result JSON to FILE (replaced)")
    parser.add_argument("--distributed", action="store_true",
                        help="call jax.distributed.initialize() first (several hosts)")
    args = parse_arguments(parser, argv)
    from mjx_pih import overrides  # light: no jax work
    from mjx_pih.cli_args import output_file_problem
    from mjx_pih.env_config import EnvConfig
    from mjx_pih.pearl.config import preset
    from mjx_pih.pearl.result import eval_preset

    fields = {"variant": args.variant, "seed": args.seed,
              "latent_size": 5 if args.env_variant == "orientation" else 2}
    if args.iterations is not None:
        fields["iterations"] = args.iterations
    try:
        named = overrides.parse(args.set)
    except ValueError as err:
        parser.error(f"--set: {err}")
    for name, flag in (("variant", "--variant"), ("seed", "--seed")):
        if name in named:  # the flag also names the run dir and the result
            parser.error(f"--set: set the {name} with {flag}")
    try:
        config = overrides.apply(preset(args.preset, **fields), args.set)
    except ValueError as err:  # bad values answer before any compile
        parser.error(f"--set: {err}" if args.set else str(err))
    try:
        args.env_config = overrides.apply(EnvConfig(variant=args.env_variant), args.env_set)
    except ValueError as err:
        parser.error(f"--env-set: {err}")
    if args.env_config.variant != args.env_variant:
        parser.error("--env-set: set the variant with --env-variant")
    if args.max_train_s is not None and not args.max_train_s > 0:
        parser.error("--max-train-s must be > 0")
    if args.export is not None:  # checked now, not after the training
        from mjx_pih.deploy import export_format

        try:
            export_format.check_destination(args.export, overwrite=False)
        except export_format.ExportError as err:
            parser.error(f"--export: {err}")
        if not config.use_context:  # the export would refuse it after the training
            parser.error("--export: an agent trained without context (use_context=false) "
                         "has no encoder to deploy")
    if args.out is not None:  # its folder made now, so the write is tried, not inferred
        try:
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        except OSError as err:
            parser.error(f"--out: cannot create the folder of {args.out} ({err.strerror})")
        problem = output_file_problem(args.out, force=True)
        if problem:
            parser.error(f"--out: {problem}")
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    if args.checkpoint_every < 1:
        parser.error("--checkpoint-every must be >= 1")
    if args.run_dir is not None and not args.run_dir.strip():
        parser.error("--run-dir must not be empty")
    given = {k: getattr(args, k) for k in ("trials", "paper_trials", "paper_trajectories")
             if getattr(args, k) is not None}
    args.spec = eval_preset(args.preset, adapt_steps=args.adapt_steps,
                            eval_every=args.eval_every, select_by=args.select_by, **given)
    batch = f"x{args.seeds}" if args.seeds > 1 else ""
    args.run_dir = args.run_dir or f"runs/{args.variant}_{args.preset}_s{args.seed}{batch}"
    return args, config


def _error(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    """Run the CLI; returns the exit status (2 for a user error, with one line on stderr)."""
    args, config = parse_args(argv)
    from mjx_pih.pearl import loop
    from mjx_pih.pearl.result import spec_record

    seeds = args.seeds if args.seeds > 1 else None
    try:  # the run dir is checked before any compile (and again by run)
        loop.check_run_dir(args.run_dir, config, args.env_config, args.resume,
                           args.override_config, batch=loop.batch_of(config, seeds),
                           evaluation=spec_record(args.spec, args.test_tasks))
    except (loop.RunDirError, FileExistsError) as err:
        return _error(str(err))
    from mjx_pih import compile_cache

    cached = compile_cache.enable() is not None  # a resume loads the first process's compiles
    import jax

    if args.distributed:
        try:
            jax.distributed.initialize()
        except (ValueError, RuntimeError) as err:
            return _error(f"--distributed: no cluster to join "
                          f"({str(err).splitlines()[0] if str(err) else type(err).__name__})")

    from mjx_pih import provenance
    from mjx_pih import tasks as tasks_lib
    from mjx_pih.env import PegInHoleEnv
    from mjx_pih.pearl.result import LearnerEvaluation, rows_summary, run_summary

    t_start = time.perf_counter()  # the wall clock: env, compiles, training, evaluations
    env = PegInHoleEnv(args.env_config)
    train_tasks = config.training_tasks(env.config)
    test_tasks = tasks_lib.test_tasks(env.config, args.test_tasks, config.seed)
    evaluation = LearnerEvaluation(train_tasks, test_tasks, args.spec, config.iterations,
                                   config.seed, say=lambda line: print(line, flush=True))
    header = provenance.run_header(PROG, provenance.command_line(PROG, argv),
                                   provenance.default_commit())
    about = {"complete": False, "variant": args.variant, "preset": args.preset,
             "run_dir": os.path.abspath(args.run_dir), "pearl_config": _asdict(config),
             "env_config": _asdict(env.config), "compile_cache": cached}
    print(f"{PROG}: {args.variant} preset={args.preset} seed={args.seed} "
          f"{f'seeds={args.seeds} ' if seeds else ''}"
          f"tasks={config.num_train_tasks}×{config.envs_per_task} envs, "
          f"{config.iterations} iterations (grad_steps={config.grad_steps}), "
          f"device={header['device']}, run dir {args.run_dir}", flush=True)

    def progress(p):
        print(loop.progress_line(p), flush=True)
        if "train_success" in p.row:
            m = p.row
            print(f"  eval @ {p.iteration}: train {_rounded(m['train_success'])} test "
                  f"{_rounded(m['test_success'])} (mean actions: train "
                  f"{_rounded(m['train_success_mean_actions'])}); paper test on training "
                  f"tasks: return {_rounded(m['train_paper_return'], 4)}", flush=True)
            # A partial record of the whole run so far (a resume's earlier iterations
            # included), so a run killed later still leaves what it measured.
            _write(args, {**header, **about, "iterations_done": p.iteration,
                          "compile_s": p.compile_s, "train_s": p.train_s,
                          **rows_summary(p.rows)})

    options = loop.LoopOptions(checkpoint_every=args.checkpoint_every,
                               eval_every=args.eval_every, max_train_s=args.max_train_s)
    try:
        run = loop.run(env, config, seeds=seeds, train_tasks=train_tasks, evaluator=evaluation,
                       options=options, run_dir=args.run_dir, resume=args.resume,
                       override_config=args.override_config, progress=progress)
        final = evaluation.final(run)
    except (loop.TrainingDiverged, FileExistsError, loop.RunDirError,
            loop.CheckpointError) as err:
        return _error(str(err))
    except OSError as err:  # the disk filled or the run dir vanished mid-run
        return _error(f"{type(err).__name__}: {err}")
    summary = run_summary(run)
    wall_s = time.perf_counter() - t_start
    result = {**header, **about, "complete": True, **summary, "wall_clock_s": wall_s,
              **final.fields}
    _report(result)
    try:
        _write(args, result)
    except OSError as err:
        return _error(f"writing the result: {err}")
    if args.export is not None:
        from mjx_pih.deploy.export_format import ExportError

        try:
            _export(args, config, env, train_tasks, run, final, header)
        except (ExportError, OSError) as err:
            return _error(f"--export: {err} (the run itself is complete in {args.run_dir})")
    print(f"done: success within {args.adapt_steps} steps, train "
          f"{_rounded(result['train_success_per_seed'], 2)}, test "
          f"{_rounded(result['test_success_per_seed'], 2)}; result in "
          f"{os.path.join(args.run_dir, 'result.json')}", flush=True)
    return 0


def _asdict(config) -> dict:
    import dataclasses

    return dataclasses.asdict(config)


def _rounded(values, digits: int = 3) -> list:
    import numpy as np

    return np.round(np.atleast_1d(np.asarray(values, float)), digits).tolist()


def _write(args, result: dict) -> None:
    """The result into the run dir (and --out); one process of several writes it."""
    import jax

    from mjx_pih.provenance import write_json

    if jax.process_index() != 0:
        return
    write_json(os.path.join(args.run_dir, "result.json"), result)
    if args.out is not None:
        write_json(args.out, result)


def _report(r: dict) -> None:
    """The result's lines on stdout."""
    rate = (f"{r['env_steps_per_s']:,.0f} env steps/s, {r['grad_steps_per_s']:,.1f} updates/s"
            if r["train_s"] else "nothing left to train")
    print(f"success within {r['adapt_steps']} steps, per seed: train "
          f"{_rounded(r['train_success_per_seed'])} test {_rounded(r['test_success_per_seed'])} "
          f"(mean actions: train {_rounded(r['train_success_per_seed_mean_actions'])} test "
          f"{_rounded(r['test_success_per_seed_mean_actions'])}); wall "
          f"{r['wall_clock_s']:.0f} s (compile {r['compile_s']:.0f} s), {rate}", flush=True)
    print(f"trajectory-based, final: train {_rounded(r['train_success_per_seed_trajectory'])} "
          f"test {_rounded(r['test_success_per_seed_trajectory'])}", flush=True)
    print(f"best snapshot per seed (by {r['best_selected_by']}): iteration "
          f"{r['best_iteration_per_seed']}, train {_rounded(r['best_train_success_per_seed'])} "
          f"test {_rounded(r['best_test_success_per_seed'])}; trajectory-based train "
          f"{_rounded(r['best_train_success_per_seed_trajectory'])} test "
          f"{_rounded(r['best_test_success_per_seed_trajectory'])}", flush=True)


def _export(args, config, env, train_tasks, run, final, header) -> None:
    """Each seed's final or best params (deploy format) into --export (a batch: seed<i>)."""
    import jax
    import numpy as np

    from mjx_pih.export import PROVENANCE, export_params

    best = args.export_snapshot == "best"
    chosen = final.best.params if best else run.state.params
    f = final.fields
    print(f"exporting the {args.export_snapshot} params to {args.export} ...", flush=True)
    batched = args.seeds > 1
    for i in range(args.seeds):
        params = jax.tree.map(lambda x, i=i: np.asarray(x[i] if batched else x), chosen)
        scores = ({"train_success": f["best_train_success_per_seed"][i],
                   "test_success": f["best_test_success_per_seed"][i],
                   "iteration": f["best_iteration_per_seed"][i]} if best else
                  {"train_success": f["train_success_per_seed"][i],
                   "test_success": f["test_success_per_seed"][i], "iteration": run.done})
        export_params(params, config, env.config,
                      os.path.join(args.export, f"seed{i}") if batched else args.export,
                      extra={"checkpoint": args.export_snapshot, **scores,
                             "run_dir": os.path.abspath(args.run_dir),
                             **({"instance": i} if batched else {}),
                             **{k: header[k] for k in PROVENANCE}},
                      train_tasks=train_tasks, overwrite=False)


if __name__ == "__main__":
    sys.exit(main())
