"""Which SAC form: target twin Q (modern SAC) or oyster's V network + target V?

Both forms share everything else (learned temperature, encoder trained by critic + KL, the
same networks, data and seeds); they differ only in where the critic's bootstrap comes from.
Seeds train in one compile (``vmap``). Success after single-transition adaptation is
measured every ``--eval-every`` iterations on the training tasks.

* ``--env probe``: the hidden-goal point robot (CPU-cheap; the same task as the learning test).
* ``--env cpsh``: peg-in-hole with a PearlConfig preset (GPU-sized with ``--preset paper``).

  python -m benchmarks.sac_form --env probe --seeds 3 --out benchmarks/results/record/learner/sac_form_probe.json
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih.pearl import loop
from mjx_pih.pearl.adaptation import adapt
from mjx_pih.pearl.config import SAC_FORMS, PearlConfig, preset

# The probe's settings are those of tests/test_learning.py's hidden-goal test.
PROBE = {"envs_per_task": 4, "grad_steps": 200, "batch_size": 128, "context_batch": 32,
         "replay_capacity": 4000, "hidden": (64, 64), "reward_scale": 1.0, "gamma": 0.9,
         "num_train_tasks": 4, "meta_batch": 4, "iterations": 50}


def _setup(args):
    if args.env == "probe":
        from mjx_pih.probe import PointConfig, PointGoalEnv

        env = PointGoalEnv(PointConfig(success_radius=0.2))
        base = PearlConfig(variant="MP", **PROBE)
        tasks = env.tasks(base.num_train_tasks)
        steps = 40
    else:
        from mjx_pih.env import PegInHoleEnv
        from mjx_pih.env_config import EnvConfig

        env = PegInHoleEnv(EnvConfig())
        base = preset(args.preset)
        tasks = base.training_tasks(env.config)
        steps = 100
    if args.iterations:
        base = dataclasses.replace(base, iterations=args.iterations)
    return env, base, np.asarray(tasks), steps


def run_form(env, config, tasks, steps, seeds, eval_every, trials):
    t0 = time.perf_counter()

    def evaluator(trainer, instances):
        def success(params, key):
            result = adapt(trainer, params, jnp.asarray(tasks), key, steps, "single", trials)
            return jnp.mean(result.first_success <= steps)

        batch = jax.jit(jax.vmap(success))

        def evaluate(params, done, last):
            keys = jax.random.split(jax.random.PRNGKey(99 + done), seeds)
            rate = np.asarray(batch(params, keys))
            print(f"  {config.sac_form} iter {done}: success {np.round(rate, 3).tolist()} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
            return {"success_per_seed": rate}

        return loop.Evaluator(evaluate, "success_per_seed")

    run = loop.run(env, config, seeds=seeds, keys=jax.random.split(jax.random.PRNGKey(0), seeds),
                   train_tasks=tasks, evaluator=evaluator,
                   options=loop.LoopOptions(eval_every=eval_every, progress=False))
    curve = [{"iteration": r["iteration"], "success_per_seed": r["success_per_seed"].tolist()}
             for r in run.rows if "success_per_seed" in r]
    return {"curve": curve, "seconds": time.perf_counter() - t0}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=["probe", "cpsh"], default="probe")
    parser.add_argument("--preset", default="smoke", help="PearlConfig preset (cpsh only)")
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--eval-every", type=int, default=10)
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/sac_form_probe.json")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.eval_every < 1 or args.trials < 1:
        parser.error("--seeds, --eval-every and --trials must be >= 1")
    env, base, tasks, steps = _setup(args)
    forms = {}
    for form in SAC_FORMS:
        print(f"{form}: {args.env}, {args.seeds} seeds, {base.iterations} iterations", flush=True)
        forms[form] = run_form(env, dataclasses.replace(base, sac_form=form), tasks, steps,
                               args.seeds, args.eval_every, args.trials)
    final = {f: float(np.mean(r["curve"][-1]["success_per_seed"])) for f, r in forms.items()}
    area = {f: float(np.mean([np.mean(c["success_per_seed"]) for c in r["curve"]]))
            for f, r in forms.items()}
    spread = {f: float(np.std(r["curve"][-1]["success_per_seed"])) for f, r in forms.items()}
    best = max(SAC_FORMS, key=lambda f: (final[f], area[f]))
    other = next(f for f in SAC_FORMS if f != best)
    # A form is chosen only when its lead exceeds the seeds' spread; otherwise it is a tie.
    decisive = final[best] - final[other] > max(spread.values())
    chosen = best if decisive else "tie"
    result = {
        **run_header("sac_form", "benchmarks.sac_form", argv, args.commit),
        "env": args.env, "pearl_config": dataclasses.asdict(base), "seeds": args.seeds,
        "adapt_steps": steps, "trials_per_task": args.trials, "forms": forms,
        "final_success_mean": final, "final_success_std_over_seeds": spread,
        "mean_success_over_curve": area, "chosen": chosen,
    }
    print(f"final success: {final}; mean over the curve: {area}; chosen: {chosen}")
    write_result(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
