"""``mjx-pih-train``: meta-train PEARL (OP / MP / MR) on the MJX peg-in-hole env.

  mjx-pih-train --preset smoke --variant MP --run-dir runs/mp_smoke
  mjx-pih-train --preset smoke --variant MP --run-dir runs/mp_smoke --resume
  mjx-pih-train --preset smoke --variant MP --seeds 3 --run-dir runs/mp_smoke_3seeds
  mjx-pih-train --preset paper --set grad_steps=500 motion_source=camera \
      --env-set camera.pixel_noise_px=1 --max-train-s 300 --export exports/mp

A preset is a named base (``PearlConfig`` presets); ``--set`` changes any of its fields and
``--env-set`` any ``EnvConfig`` field (``mjx_pih.overrides``: each value parsed by its field's
type, nested fields through a dot).

``--seeds N`` trains N instances in one compile (``jax.vmap``), their init keys split from
``PRNGKey(seed)`` as ``benchmarks.train_pearl --seeds N`` splits them: the same instances.
``--seeds 1`` (the default) is one instance from ``PRNGKey(seed)`` with no batch axis.

Every argument and the run dir are checked before any compile; a user error answers with
one ``mjx-pih-train: error:`` line and exit status 2.
"""

from __future__ import annotations

import argparse
import os
import sys


def parse_args(argv=None):
    """Parsed arguments and the PearlConfig; exits 2 (argparse) on a bad argument."""
    parser = argparse.ArgumentParser(prog="mjx-pih-train", description=__doc__.splitlines()[0])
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
    parser.add_argument("--eval-every", type=int, default=1)
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="PearlConfig fields over the preset, e.g. kl_weight=0.01 "
                             "grad_steps=50 context_sampling=mixed")
    parser.add_argument("--env-set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="EnvConfig fields, e.g. yaw_reward=false camera.pixel_noise_px=1")
    parser.add_argument("--max-train-s", type=float, default=None,
                        help="stop (evaluated, with a checkpoint) after the iteration that "
                             "passes this many training seconds (compile and evaluations "
                             "excluded); --resume continues")
    parser.add_argument("--export", default=None, metavar="DIR",
                        help="export the final params for the NumPy runner into DIR")
    parser.add_argument("--distributed", action="store_true",
                        help="call jax.distributed.initialize() first (several hosts)")
    args = parser.parse_args(argv)
    from mjx_pih import overrides  # light: no jax work
    from mjx_pih.env_config import EnvConfig
    from mjx_pih.pearl.config import preset

    fields = {"variant": args.variant, "seed": args.seed,
              "latent_size": 5 if args.env_variant == "orientation" else 2}
    if args.iterations is not None:
        fields["iterations"] = args.iterations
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
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    if args.checkpoint_every < 1 or args.eval_every < 1:
        parser.error("--checkpoint-every and --eval-every must be >= 1")
    if args.run_dir is not None and not args.run_dir.strip():
        parser.error("--run-dir must not be empty")
    batch = f"x{args.seeds}" if args.seeds > 1 else ""
    args.run_dir = args.run_dir or f"runs/{args.variant}_{args.preset}_s{args.seed}{batch}"
    return args, config


def _error(message: str) -> int:
    print(f"mjx-pih-train: error: {message}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    """Run the CLI; returns the exit status (2 for a user error, with one line on stderr)."""
    args, config = parse_args(argv)
    from mjx_pih.pearl.loop import (
        CheckpointError,
        LoopOptions,
        RunDirError,
        TrainingDiverged,
        batch_of,
        check_run_dir,
        train,
    )

    seeds = args.seeds if args.seeds > 1 else None
    try:  # the run dir is checked before any compile (and again by train)
        check_run_dir(args.run_dir, config, args.env_config, args.resume, args.override_config,
                      batch=batch_of(config, seeds))
    except (RunDirError, FileExistsError) as err:
        return _error(str(err))
    import jax
    import numpy as np

    if args.distributed:
        try:
            jax.distributed.initialize()
        except (ValueError, RuntimeError) as err:
            return _error(f"--distributed: no cluster to join "
                          f"({str(err).splitlines()[0] if str(err) else type(err).__name__})")

    from mjx_pih.env import PegInHoleEnv

    env = PegInHoleEnv(args.env_config)
    print(f"mjx-pih-train: {args.variant} preset={args.preset} seed={args.seed} "
          f"{f'seeds={args.seeds} ' if seeds else ''}"
          f"tasks={config.num_train_tasks}×{config.envs_per_task} envs, "
          f"{config.iterations} iterations, device={jax.devices()[0]}, run dir {args.run_dir}",
          flush=True)
    options = LoopOptions(checkpoint_every=args.checkpoint_every, eval_every=args.eval_every,
                          max_train_s=args.max_train_s)
    try:
        row = train(env, config, args.run_dir, resume=args.resume, options=options,
                    override_config=args.override_config, seeds=seeds)
    except (TrainingDiverged, FileExistsError, RunDirError, CheckpointError) as err:
        return _error(str(err))
    except OSError as err:  # the disk filled or the run dir vanished mid-run
        return _error(f"{type(err).__name__}: {err}")
    if args.export is not None:
        from mjx_pih.deploy.export_format import ExportError
        from mjx_pih.export import export_run

        print(f"exporting the final params to {args.export} ...", flush=True)
        try:
            if seeds is None:
                export_run(args.run_dir, args.export, overwrite=False)
            for i in range(seeds or 0):
                export_run(args.run_dir, os.path.join(args.export, f"seed{i}"),
                           overwrite=False, instance=i)
        except (ExportError, OSError) as err:
            return _error(f"--export: {err} (the run itself is complete in {args.run_dir})")
    def value(name):  # one instance's number, or a batch's per instance
        v = np.asarray(row.get(name, np.nan), float)
        return f"{v:.2f}" if v.ndim == 0 else str(np.round(v, 2).tolist())

    print(f"done: train success@{options.eval_steps} {value('train_success')}, "
          f"test success@{options.eval_steps} {value('test_success')}; "
          f"metrics in {args.run_dir}/metrics.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
