"""OP / MP / MR (× seeds) and SAC from scratch on CPSH, with the paper's claims table.

One setting per call (``--setting position`` or ``orientation``); merge settings with
``--merge``. For each variant: meta-train all seeds in one compile (``vmap``), then adaptation
curves (both modes) on the training, in-distribution test and OOD task sets. SAC from scratch
(m as reward, the paper's baseline) trains on each of ``--sac-tasks`` test tasks and records
success against its own env steps. Writes ``compare_<setting>.json``, figures, and prints the
claims table (SPEC §4) with the measured value beside each claim.

With ``--joint`` all variants train in that one compile as well (``vmap`` over variant and
seed; the variant is a traced code, ``context.variant_code``): on a GPU one seed leaves the
device mostly idle (benchmarks/README.md, "The GPU learner run"), so the variants share it.

  python -m benchmarks.compare_variants --setting position --preset paper --seeds 3 \
      --out-dir benchmarks/results/compare
  python -m benchmarks.compare_variants --setting position --preset paper --seeds 3 --joint \
      --sac-tasks 0 --max-train-s 300 --out-dir benchmarks/results/compare
  python -m benchmarks.compare_variants --merge benchmarks/results/compare/compare_*.json
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv
from mjx_pih.env_config import EnvConfig
from mjx_pih.evaluation import adaptation_curves, joint_adaptation_curves, steps_to_reach
from mjx_pih.pearl.adaptation import adapt
from mjx_pih.pearl.config import VARIANTS, preset, sac_from_scratch
from mjx_pih.pearl.context import variant_code
from mjx_pih.pearl.train import make_trainer


def train_variant(env, config, seeds, train_tasks, log, max_train_s=None, variants=None):
    """Meta-train all seeds in one compile; stop early once ``max_train_s`` has passed.

    With ``variants``, every variant's seeds train in that one compile too: the runs are
    vmapped over (variant code, seed), each variant with the seed keys of its own run, so
    the results equal separate runs (tests/test_pearl_train.py). The state's leading axis
    is then variant-major: ``variants[k]``'s seeds are ``k · seeds … (k + 1) · seeds − 1``.
    """
    trainer = make_trainer(env, config, train_tasks)
    keys = jax.random.split(jax.random.PRNGKey(config.seed), seeds)
    names = [config.variant] if variants is None else list(variants)
    codes = jnp.repeat(jnp.asarray([variant_code(v) for v in names]), seeds)
    state = jax.jit(jax.vmap(trainer.init))(jnp.tile(keys, (len(names), 1)))
    step = jax.jit(jax.vmap(trainer.iteration))
    label = "+".join(names)
    t0 = time.perf_counter()
    done = 0
    for i in range(config.iterations):
        state, metrics = step(state, codes)
        done = i + 1
        if max_train_s is not None:
            jax.block_until_ready(metrics)  # dispatch is asynchronous: time the finished work
            if time.perf_counter() - t0 > max_train_s:
                log(f"  {label} stopped after iteration {done}: --max-train-s "
                    f"{max_train_s:.0f} s reached")
                break
        if done % max(1, config.iterations // 5) == 0:
            per = {k: np.asarray(v).reshape(len(names), seeds).mean(1)
                   for k, v in metrics.items() if k in ("critic_loss", "posterior_success")}
            for j, name in enumerate(names):
                log(f"  {name} iter {done}/{config.iterations} critic "
                    f"{per['critic_loss'][j]:.3f} posterior-success "
                    f"{per.get('posterior_success', [np.nan] * len(names))[j]:.2f} "
                    f"({time.perf_counter() - t0:.0f} s)")
    jax.block_until_ready(state)
    return trainer, state, time.perf_counter() - t0, done


def rates(state, run: int, done: int, train_s: float) -> dict:
    """Iterations, env steps and gradient steps of one seed (``run``: its index on the
    state's leading axis), and their rates over the training seconds."""
    env_steps, grad_steps = int(state.env_steps[run]), int(state.grad_steps[run])
    return {"iterations_done": done, "env_steps_per_seed": env_steps,
            "grad_steps_per_seed": grad_steps, "env_steps_per_s_per_seed": env_steps / train_s,
            "grad_steps_per_s_per_seed": grad_steps / train_s}


def sac_curve(env, base, task, iterations, trials, key):
    """SAC from scratch on one task: success of the deterministic policy after each iteration."""
    config = sac_from_scratch("m", **base)
    trainer = make_trainer(env, config, np.asarray(task)[None])
    state = jax.jit(trainer.init)(key)
    step = jax.jit(trainer.iteration)
    length = env.config.episode_length
    evaluate = jax.jit(lambda p, k: jnp.mean(
        adapt(trainer, p, jnp.asarray(task)[None], k, length, "single", trials).first_success
        <= length))
    env_steps, success = [], []
    for i in range(iterations):
        state, _ = step(state)
        env_steps.append(int(state.env_steps))
        success.append(float(evaluate(state.params, jax.random.fold_in(key, i))))
    return env_steps, success


def claims(result: dict, level: float = 0.95) -> list[dict]:
    """The paper's simulation claims (SPEC §4) beside the measured values."""
    rows = []
    for setting, data in result["settings"].items():
        curves = data["curves"]
        k = min(100, data["adapt_steps"])

        def at(variant, task_set, mode, step=k, curves=curves):
            entry = curves.get(variant, {}).get("sets", {}).get(task_set, {}).get(mode)
            return None if entry is None else entry["mean"][step - 1]

        if setting == "position":
            for task_set in ("training", "test"):
                for mode in ("trajectory", "single"):
                    v = at("MP", task_set, mode)
                    rows.append({"setting": setting,
                                 "claim": f"MP 100% on {task_set} tasks within ~100 steps "
                                          f"({mode})",
                                 "measured": v, "reached": v is not None and v >= level})
            last = data["adapt_steps"]
            mp, op = at("MP", "OOD", "single", last), at("OP", "OOD", "single", last)
            rows.append({"setting": setting, "claim": "MP >= 80% on OOD tasks where OP fails",
                         "measured": {"MP": mp, "OP": op},
                         "reached": mp is not None and op is not None and mp >= 0.8 and op < mp})
            mr, mpv = at("MR", "test", "single"), at("MP", "test", "single")
            rows.append({"setting": setting, "claim": "MR below MP (test, single, 100 steps)",
                         "measured": {"MR": mr, "MP": mpv},
                         "reached": mr is not None and mpv is not None and mr < mpv})
            sac = data.get("sac")
            if sac and "MP" in curves:
                mp_steps = steps_to_reach(curves["MP"]["sets"]["test"]["single"]["mean"], 0.9)
                sac_steps = [steps_to_reach(s, 0.9) for s in sac["success"]]
                reached = [s for s in sac_steps if s is not None]
                sac_env = ([sac["env_steps"][i][s - 1] for i, s in enumerate(sac_steps)
                            if s is not None])
                ratio = float(np.mean(sac_env) / mp_steps) if (sac_env and mp_steps) else None
                rows.append({"setting": setting,
                             "claim": "SAC from scratch needs >= 5x MP's steps (to 90%)",
                             "measured": {"MP_steps": mp_steps, "SAC_env_steps": sac_env,
                                          "SAC_tasks_reaching_90pct": len(reached),
                                          "ratio": ratio},
                             "reached": ratio is not None and ratio >= 5.0
                             or (mp_steps is not None and not reached)})
        else:
            for mode in ("trajectory", "single"):
                mp, op = at("MP", "test", mode), at("OP", "test", mode)
                rows.append({"setting": setting,
                             "claim": f"yaw uncertainty: MP >= 90% (test, {mode}) and OP far "
                                      "lower",
                             "measured": {"MP": mp, "OP": op},
                             "reached": mp is not None and op is not None and mp >= 0.9
                             and op <= mp - 0.5})
    for row in rows:  # numpy scalars from the comparisons: plain JSON values
        row["reached"] = bool(row["reached"])
    return rows


def print_claims(rows):
    print(f"{'setting':12s} {'reached':8s} claim — measured")
    for r in rows:
        measured = r["measured"]
        if isinstance(measured, float):
            measured = f"{100 * measured:.1f}%"
        print(f"{r['setting']:12s} {'yes' if r['reached'] else 'NO':8s} {r['claim']} — "
              f"{measured}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--setting", default="position", choices=["position", "orientation"])
    parser.add_argument("--variants", nargs="*", default=["OP", "MP", "MR"],
                        help="none: only SAC from scratch (split runs)")
    parser.add_argument("--preset", default="smoke")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument("--grad-steps", type=int, default=None)
    parser.add_argument("--adapt-steps", type=int, default=150)
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--test-tasks", type=int, default=16)
    parser.add_argument("--ood-tasks", type=int, default=16)
    parser.add_argument("--sac-tasks", type=int, default=4, help="0: skip SAC from scratch")
    parser.add_argument("--sac-iterations", type=int, default=30)
    parser.add_argument("--max-train-s", type=float, default=None,
                        help="stop each variant's training after this many seconds")
    parser.add_argument("--joint", action="store_true",
                        help="train all --variants in one compiled run (vmap over variant "
                             "and seed), not one after another; same results, one wall clock")
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="PearlConfig overrides, e.g. kl_weight=0.01")
    parser.add_argument("--env-set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="EnvConfig overrides, e.g. yaw_reward=false")
    parser.add_argument("--tag", default="", help="suffix of the output files (split runs)")
    parser.add_argument("--merge", nargs="*", default=None, help="merge result JSONs instead")
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out-dir", default="benchmarks/results/compare")
    args = parser.parse_args(argv)

    if args.merge is not None:
        files = [f for pattern in args.merge for f in sorted(glob.glob(pattern))]
        if not files:
            parser.error("--merge matched no files")
        parts = []
        for path in files:
            with open(path) as f:
                parts.append(json.load(f))
        settings = {}
        for path, part in zip(files, parts):  # one file per setting, or per variant of one
            for name, setting in part["settings"].items():
                into = settings.setdefault(name, {**setting, "curves": {}, "timing_s": {}})
                # Results from before the field was recorded carry no env_config.
                if "env_config" in setting and into.setdefault(
                        "env_config", setting["env_config"]) != setting["env_config"]:
                    parser.error(f"--merge: {path} ran {name} on another env config than "
                                 "the files before it; merge only one env's results")
                into["curves"].update(setting["curves"])
                into["timing_s"].update(setting["timing_s"])
                if "sac" in setting:
                    into["sac"] = setting["sac"]
        merged = {**parts[0], "settings": settings, "merged_from": files,
                  "wall_clock_s_parts": [p.get("wall_clock_s") for p in parts],
                  "devices": sorted({p.get("device") for p in parts}),
                  "complete": all(p.get("complete", True) for p in parts)}
        merged["claims"] = claims(merged)
        print_claims(merged["claims"])
        write_result(os.path.join(args.out_dir, "compare_merged.json"), merged)
        from eval import plots

        for name, setting in settings.items():  # every variant of a setting in one figure
            if setting["curves"]:
                path = os.path.join(args.out_dir, f"success_{name}_merged.png")
                plots.success_figure(setting["curves"], path)
                print(f"wrote {path}")
        return 0

    def log(line):
        print(line, flush=True)

    t_start = time.perf_counter()
    from benchmarks.train_pearl import parse_overrides

    try:
        env_config = EnvConfig(**{**parse_overrides(args.env_set), "variant": args.setting})
    except (TypeError, ValueError) as err:
        parser.error(f"--env-set: {err}")
    env = PegInHoleEnv(env_config)
    latent = 5 if args.setting == "orientation" else 2
    overrides = {"latent_size": latent}
    if args.iterations is not None:
        overrides["iterations"] = args.iterations
    if args.grad_steps is not None:
        overrides["grad_steps"] = args.grad_steps

    unknown = sorted(set(args.variants) - set(VARIANTS))
    if unknown:
        parser.error(f"unknown variants {unknown}; choose from {list(VARIANTS)}")
    if not args.variants and not (args.sac_tasks and args.setting == "position"):
        parser.error("nothing to run: no --variants and no SAC from scratch")
    try:
        overrides.update(parse_overrides(args.set))
        base = preset(args.preset, **overrides)
    except ValueError as err:
        parser.error(str(err))
    train_tasks = base.training_tasks(env_config)
    task_sets = {"training": train_tasks,
                 "test": tasks_lib.test_tasks(env_config, args.test_tasks, base.seed),
                 "OOD": tasks_lib.ood_tasks(env_config, args.ood_tasks, base.seed)}
    setting = {"adapt_steps": args.adapt_steps, "trials": args.trials, "seeds": args.seeds,
               "pearl_config": dataclasses.asdict(base), "env_config": dataclasses.asdict(env_config),
               "curves": {}, "timing_s": {}}
    out_json = os.path.join(args.out_dir, f"compare_{args.setting}{args.tag}.json")

    def record(complete: bool) -> dict:
        """Write the result so far: after each variant, so a run cut off keeps those."""
        result = {**run_header("compare_variants", "benchmarks.compare_variants", argv,
                               args.commit),
                  "complete": complete, "settings": {args.setting: setting},
                  "wall_clock_s": time.perf_counter() - t_start}
        result["claims"] = claims(result)
        write_result(out_json, result)
        return result

    def evaluate(variant, trainer, state, train_s, done):
        t0 = time.perf_counter()
        setting["curves"][variant] = adaptation_curves(
            trainer, state.params, task_sets, args.adapt_steps, args.trials,
            jax.random.PRNGKey(1))
        setting["timing_s"][variant] = {"train": train_s, "eval": time.perf_counter() - t0,
                                        **rates(state, 0, done, train_s)}
        record(complete=False)

    if args.joint and args.variants:
        log(f"{args.setting}: training {' + '.join(args.variants)} × {args.seeds} seeds "
            "in one run")
        trainer, state, train_s, done = train_variant(env, base, args.seeds, train_tasks, log,
                                                      args.max_train_s, variants=args.variants)
        setting["joint_variants"] = list(args.variants)  # one training wall clock for all
        record(complete=False)  # the training's timing, before the evaluation
        # All variants' curves in one rollout per mode (the variant a traced code): one
        # compile, the same curves as one call per variant (tests/test_evaluation.py).
        t0 = time.perf_counter()
        curves = joint_adaptation_curves(trainer, state.params, args.variants, task_sets,
                                         args.adapt_steps, args.trials, jax.random.PRNGKey(1))
        eval_s = time.perf_counter() - t0
        for k, variant in enumerate(args.variants):
            setting["curves"][variant] = curves[variant]
            setting["timing_s"][variant] = {
                "train": train_s, "eval_all_variants": eval_s,
                **rates(state, k * args.seeds, done, train_s)}  # variant-major
    else:
        for variant in args.variants:
            config = dataclasses.replace(base, variant=variant)
            log(f"{args.setting}: training {variant} × {args.seeds} seeds")
            trainer, state, train_s, done = train_variant(env, config, args.seeds,
                                                          train_tasks, log, args.max_train_s)
            evaluate(variant, trainer, state, train_s, done)
    if args.sac_tasks and args.setting == "position":
        sac_base = {k: v for k, v in dataclasses.asdict(base).items()
                    if k not in ("use_context", "variant", "num_train_tasks", "meta_batch",
                                 "iterations")}
        sac_base["hidden"] = tuple(sac_base["hidden"])
        runs = []
        for i, task in enumerate(task_sets["test"][: args.sac_tasks]):
            t0 = time.perf_counter()
            runs.append(sac_curve(env, sac_base, task, args.sac_iterations, args.trials,
                                  jax.random.PRNGKey(i)))
            log(f"  SAC from scratch, test task {i + 1}/{args.sac_tasks}: success "
                f"{' '.join(f'{x:.2f}' for x in runs[-1][1])} "
                f"({time.perf_counter() - t0:.0f} s)")
        setting["sac"] = {"env_steps": [r[0] for r in runs], "success": [r[1] for r in runs]}
    result = record(complete=True)
    print_claims(result["claims"])
    os.makedirs(args.out_dir, exist_ok=True)
    from eval import plots

    if setting["curves"]:
        plots.success_figure(setting["curves"],
                             os.path.join(args.out_dir, f"success_{args.setting}{args.tag}.png"))
    plots.task_layout_figure({k: np.asarray(v)[:, :2] * 1e3 for k, v in task_sets.items()},
                             os.path.join(args.out_dir, f"tasks_{args.setting}{args.tag}.png"),
                             env_config.train_offset_mm)
    log(f"wall clock {result['wall_clock_s']:.0f} s on {result['device']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
