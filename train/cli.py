"""``mjx-pih-train``: meta-train PEARL (OP / MP / MR) on the MJX peg-in-hole env.

  mjx-pih-train --preset smoke --variant MP --run-dir runs/mp_smoke
  mjx-pih-train --preset smoke --variant MP --run-dir runs/mp_smoke --resume
"""

from __future__ import annotations

import argparse
import sys


def parse_args(argv=None):
    parser = argparse.ArgumentParser(prog="mjx-pih-train", description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="smoke", help="smoke (CPU minutes) or paper (GPU)")
    parser.add_argument("--variant", default="MP", choices=["OP", "MP", "MR"])
    parser.add_argument("--env-variant", default="position", choices=["position", "orientation"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=None, help="override the preset")
    parser.add_argument("--run-dir", default=None, help="default: runs/<variant>_<preset>_s<seed>")
    parser.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    parser.add_argument("--checkpoint-every", type=int, default=5)
    parser.add_argument("--eval-every", type=int, default=1)
    parser.add_argument("--distributed", action="store_true",
                        help="call jax.distributed.initialize() first (several hosts)")
    args = parser.parse_args(argv)
    from mjx_pih.pearl.config import preset  # light: no jax work

    overrides = {"variant": args.variant, "seed": args.seed,
                 "latent_size": 5 if args.env_variant == "orientation" else 2}
    if args.iterations is not None:
        overrides["iterations"] = args.iterations
    try:
        config = preset(args.preset, **overrides)
    except ValueError as err:  # bad values answer before any compile
        parser.error(str(err))
    if args.checkpoint_every < 1 or args.eval_every < 1:
        parser.error("--checkpoint-every and --eval-every must be >= 1")
    args.run_dir = args.run_dir or f"runs/{args.variant}_{args.preset}_s{args.seed}"
    return args, config


def main(argv=None) -> int:
    args, config = parse_args(argv)
    import jax

    if args.distributed:
        jax.distributed.initialize()

    from mjx_pih.env import PegInHoleEnv
    from mjx_pih.env_config import EnvConfig
    from mjx_pih.pearl.loop import LoopOptions, TrainingDiverged, train

    env = PegInHoleEnv(EnvConfig(variant=args.env_variant))
    print(f"mjx-pih-train: {args.variant} preset={args.preset} seed={args.seed} "
          f"tasks={config.num_train_tasks}×{config.envs_per_task} envs, "
          f"{config.iterations} iterations, device={jax.devices()[0]}, run dir {args.run_dir}",
          flush=True)
    options = LoopOptions(checkpoint_every=args.checkpoint_every, eval_every=args.eval_every)
    try:
        row = train(env, config, args.run_dir, resume=args.resume, options=options)
    except (TrainingDiverged, FileExistsError) as err:
        print(f"mjx-pih-train: error: {err}", file=sys.stderr)
        return 2
    print(f"done: train success@{options.eval_steps} {row.get('train_success', float('nan')):.2f}, "
          f"test success@{options.eval_steps} {row.get('test_success', float('nan')):.2f}; "
          f"metrics in {args.run_dir}/metrics.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
