"""OP / MP / MR (× seeds) and SAC from scratch on CPSH, with the paper's claims table.

One setting per call (``--setting position`` or ``orientation``); merge settings with
``--merge``. For each variant: meta-train all seeds in one compile (``vmap``), then adaptation
curves (both modes) on the training, in-distribution test and OOD task sets. SAC from scratch
(m as reward, the paper's baseline) trains on each of ``--sac-tasks`` test tasks and records
success against its own env steps. The blind spiral search (``mjx_pih.scripted``, pitch
``--spiral-pitch``, 0 skips it) runs one episode of ``--adapt-steps`` steps per task of every
task set, a floor beside the curves; SAC and the spiral are the success figure's baselines.
Writes ``compare_<setting>.json``, figures, and prints the claims table with the measured value
beside each claim.

With ``--eval-every N`` the runs also take the paper's test every N iterations (trajectory-
based adaptation, 10 trials × 10 trajectories per training task, average return) and keep
each seed's best instance by it, chosen on the training tasks only; its curves
(``curves_best``) stand beside the final params' (``curves``), and the claims table has a
'final' and a 'best' row per claim, the best's iteration named.

With ``--sweep FIELD=V1,V2 ...`` (``kl_weight``, ``context_mix``: ``train.Hyper``'s fields)
one variant trains the grid of points × seeds in one compile (``vmap``; the values are
traced), and each point records its curves, the posterior σ after 100 single transitions
and after one prior trajectory, and a summary (``settings.<setting>.sweep``).

With ``--joint`` all variants train in that one compile as well (``vmap`` over variant and
seed; the variant is a traced code, ``context.variant_code``): on a GPU one seed leaves the
device mostly idle (benchmarks/README.md, "The GPU learner run"), so the variants share it.

  python -m benchmarks.compare_variants --setting position --preset paper --seeds 3 \
      --out-dir benchmarks/results/compare
  python -m benchmarks.compare_variants --setting position --preset paper --seeds 3 --joint \
      --sac-tasks 0 --max-train-s 300 --out-dir benchmarks/results/compare
  python -m benchmarks.compare_variants --setting position --preset paper --seeds 2 \
      --variants MP --set context_sampling=mixed --sweep kl_weight=0.001,0.01,0.1 \
      --sac-tasks 0 --max-train-s 270 --out-dir benchmarks/results/compare --tag _sweep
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
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import check_at_least, default_commit, run_header, write_result
from mjx_pih import compile_cache, overrides
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv
from mjx_pih.env_config import EnvConfig
from mjx_pih.evaluation import (
    grouped_adaptation_curves,
    make_posterior_spread,
    steps_to_reach,
)
from mjx_pih.export import write_run_provenance
from mjx_pih.pearl import loop
from mjx_pih.pearl.adaptation import MODES, adapt
from mjx_pih.pearl.config import VARIANTS, preset, sac_from_scratch
from mjx_pih.pearl.context import variant_code
from mjx_pih.scripted import spiral_search


class TrainRun(NamedTuple):
    """What ``train_variant`` returns."""

    trainer: Any
    state: Any  # final TrainingState, a leading axis of runs (group-major)
    train_s: float  # training seconds (the compile included), the paper tests excluded
    done: int  # iterations done
    best: loop.BestSnapshot | None  # per run, the best paper test's Snapshot (eval_every > 0)
    paper_test: list  # one entry per paper test: iteration, per-run return and success
    paper_test_s: float  # seconds of the paper tests during training


def train_variant(env, config, seeds, train_tasks, log, max_train_s=None, variants=None,
                  points=None, eval_every=0, paper_trials=10, paper_trajectories=10,
                  run_dir=None, resume=False, provenance=None):
    """Meta-train all seeds in one compile (``loop.run``); stop once ``max_train_s`` of
    training has passed.

    With ``variants``, every variant's seeds train in that one compile too: the runs are
    vmapped over (variant code, seed), each variant with the seed keys of its own run, so
    the results equal separate runs (tests/test_pearl_train.py). The state's leading axis
    is then variant-major: ``variants[k]``'s seeds are ``k · seeds … (k + 1) · seeds − 1``.
    With ``points`` (configs that differ in ``train.Hyper``'s fields), the groups are those
    hyperparameter points instead, all of ``config.variant``, vmapped over (point, seed).
    Neither: the groups are ``[config.variant]``, its code traced as well.

    ``eval_every`` > 0: every that many iterations, and after the last, the paper's test
    (``loop.paper_selection``) of every run on the TRAINING tasks, and per run the best
    instance by its average return (test tasks never choose it). ``run_dir``: checkpoint
    there; ``resume``: continue from its newest checkpoint (a finished run restores at
    once); ``provenance``: the command's header, written into ``run_dir`` after the first
    iteration (the loop has checked the run dir by then), for ``mjx-pih-export`` to copy.
    Returns a ``TrainRun``.
    """
    if variants is None and points is None:
        variants = [config.variant]
    names, codes, _ = loop.instance_groups(config, seeds, variants, points)
    groups = len(names)
    evaluator = (loop.paper_selection(train_tasks, seeds, groups, codes, paper_trials,
                                      paper_trajectories, config.seed) if eval_every else None)
    previous_eval_s = [0.0]
    unrecorded = [run_dir is not None and provenance is not None]

    def progress(p):
        if unrecorded[0]:
            write_run_provenance(run_dir, provenance)
            unrecorded[0] = False
        if "paper_return" in p.row:
            per = p.row["paper_return"].reshape(groups, seeds)
            log(f"  paper test @ {p.iteration} ({p.eval_s - previous_eval_s[0]:.0f} s; "
                "training tasks, return per trajectory): "
                + "; ".join(f"{name} {np.round(per[j], 4).tolist()}"
                            for j, name in enumerate(names)))
            previous_eval_s[0] = p.eval_s
        if p.iteration % max(1, config.iterations // 5) == 0:
            per = {k: np.asarray(v).reshape(groups, seeds).mean(1)
                   for k, v in p.row.items() if k in ("critic_loss", "posterior_success")}
            for j, name in enumerate(names):
                log(f"  {name} iter {p.iteration}/{config.iterations} critic "
                    f"{per['critic_loss'][j]:.3f} posterior-success "
                    f"{per.get('posterior_success', [np.nan] * groups)[j]:.2f} "
                    f"({p.elapsed_s:.0f} s)")

    run = loop.run(env, config, seeds=seeds, variants=None if points else variants,
                   points=points, train_tasks=train_tasks, evaluator=evaluator,
                   options=loop.LoopOptions(eval_every=eval_every, max_train_s=max_train_s,
                                            progress=False),
                   progress=progress, run_dir=run_dir, resume=resume)
    # The whole run's paper tests (a resume's earlier ones from its metrics.csv).
    history = [{"iteration": int(r["iteration"]),
                "average_return": np.asarray(r["paper_return"]).tolist(),
                "success": np.asarray(r["paper_success"]).tolist()}
               for r in run.rows if "paper_return" in r]
    return TrainRun(run.trainer, run.state, run.train_s + run.compile_s, run.done, run.best,
                    history, run.eval_s)


SWEEPABLE = loop.SWEEPABLE
"""The PearlConfig fields ``--sweep`` may take (``train.Hyper``'s: traced, one compile)."""


def sweep_points(base, items) -> list:
    """``["kl_weight=0.001,0.01", "context_mix=1:1:1,0:0:1"]`` → the configs of the grid
    (their product, the first field varying slowest); mixes are normalised to sum 1.
    ValueError names a bad item."""
    axes = {}
    for item in items:
        field, sep, values = item.partition("=")
        if not sep or not values:
            raise ValueError(f"--sweep takes FIELD=V1,V2,..., got {item!r}")
        if field not in SWEEPABLE:
            raise ValueError(f"--sweep: {field!r} cannot be swept in one compile; choose "
                             f"from {list(SWEEPABLE)}")
        if field in axes:
            raise ValueError(f"--sweep: {field} given twice")
        try:
            if field == "kl_weight":
                axes[field] = [float(v) for v in values.split(",")]
            else:
                mixes = [np.asarray([float(x) for x in v.split(":")]) for v in values.split(",")]
                axes[field] = [tuple(float(x) for x in m / m.sum()) for m in mixes]
        except (ValueError, ZeroDivisionError):
            raise ValueError(f"--sweep: cannot read {item!r} (kl_weight=0.001,0.01 or "
                             "context_mix=w:p:o,...)") from None
    if "context_mix" in axes and base.context_sampling != "mixed":
        raise ValueError("--sweep context_mix needs context_sampling=mixed (--set "
                         f"context_sampling=mixed), the run has {base.context_sampling!r}")
    grid = [{}]
    for field, values in axes.items():
        grid = [{**g, field: v} for g in grid for v in values]
    return [dataclasses.replace(base, **g) for g in grid]


point_name = loop.point_name


def rates(state, run: int, done: int, train_s: float) -> dict:
    """Iterations, env steps and gradient steps of one seed (``run``: its index on the
    state's leading axis), and their rates over the training seconds."""
    env_steps, grad_steps = int(state.env_steps[run]), int(state.grad_steps[run])
    return {"iterations_done": done, "env_steps_per_seed": env_steps,
            "grad_steps_per_seed": grad_steps, "env_steps_per_s_per_seed": env_steps / train_s,
            "grad_steps_per_s_per_seed": grad_steps / train_s}


SAC_REWARDS = {"m": ("sac", ""), "r": ("sac_r", " (reward r)")}
"""SAC from scratch's reward → where a setting keeps its runs and its claim's suffix."""


def sac_curve(env, base, task, iterations, trials, key, reward="m"):
    """SAC from scratch on one task with reward ``reward`` (m or r): success after each
    iteration, actions sampled from the policy as in the comparison's other curves."""
    config = dataclasses.replace(sac_from_scratch(reward, **base), iterations=iterations)
    length = env.config.episode_length
    tasks = jnp.asarray(task)[None]

    def evaluator(trainer, instances):
        success = jax.jit(lambda p, k: jnp.mean(
            adapt(trainer, p, tasks, k, length, "single", trials).first_success <= length))
        return loop.Evaluator(lambda p, done, last: {"success": float(success(
            p, jax.random.fold_in(key, done - 1)))}, "success")

    run = loop.run(env, config, keys=key, train_tasks=np.asarray(task)[None],
                   evaluator=evaluator, options=loop.LoopOptions(eval_every=1, progress=False),
                   shard_tasks=False)
    return [int(r["env_steps"]) for r in run.rows], [r["success"] for r in run.rows]


def spiral_curves(env, task_sets, steps, pitch_mm, key) -> dict:
    """The spiral search's success after each of the first ``steps`` env steps of one episode
    per task: {task set: curve}, all sets in one jitted rollout."""
    names = list(task_sets)
    arrays = [np.asarray(task_sets[n], np.float32) for n in names]
    bounds = np.cumsum([0] + [len(a) for a in arrays])
    stats = jax.jit(lambda t, k: spiral_search(env, t, k, pitch_mm))(
        jnp.asarray(np.concatenate(arrays)), key)
    first, done = np.asarray(stats.steps_to_success), np.asarray(stats.success) > 0
    within = np.arange(1, min(steps, env.config.episode_length) + 1)
    solved = done[:, None] & (first[:, None] <= within[None])
    return {n: solved[a:b].mean(0).tolist() for n, a, b in zip(names, bounds[:-1], bounds[1:])}


def figure_baselines(setting: dict) -> dict:
    """The success figure's baselines a setting has: the spiral search (one episode's steps)
    and SAC from scratch per reward (training env steps, on the test tasks)."""
    baselines = {}
    if "spiral" in setting:
        baselines["spiral"] = {"x": "episode_steps", "sets": setting["spiral"]["sets"]}
    for key, suffix in SAC_REWARDS.values():
        if setting.get(key):
            baselines[f"SAC{suffix}"] = {"x": "training_env_steps",
                                         "sets": {"test": setting[key]}}
    return baselines


INSTANCES = (("final", "curves"), ("best", "curves_best"))
"""Which agent a claim row measures: the final params, or each seed's best instance by the
paper's test on the training tasks (``train_variant``'s ``eval_every``), and where its curves
are kept in a setting."""
OP_FAILS = 0.2
"""The OOD claim's "OP fails": OP's success at the last step at most this."""


def claims(result: dict, level: float = 0.95) -> list[dict]:
    """The paper's simulation claims beside the measured values, one row per claim and
    instance ('final'; 'best' too where the setting has its curves). A 'best' row names the
    best instance's iteration per seed of the variants it measures."""
    rows = []
    for setting, data in result["settings"].items():
        for instance, field in INSTANCES:
            if data.get(field):
                rows += _claims(setting, data, data[field], instance, level)
    for row in rows:  # numpy scalars from the comparisons: plain JSON values
        row["reached"] = bool(row["reached"])
    return rows


def _claims(setting, data, curves, instance, level):
    rows = []
    k = min(100, data["adapt_steps"])

    def at(variant, task_set, mode, step=k):
        entry = curves.get(variant, {}).get("sets", {}).get(task_set, {}).get(mode)
        return None if entry is None else entry["mean"][step - 1]

    def row(claim, measured, reached, variants, steps=k):
        entry = {"setting": setting, "instance": instance, "claim": claim,
                 "measured": measured, "reached": reached}
        if steps is not None:  # the adaptation steps the measured value stands at
            entry["steps"] = steps
        if instance == "best":
            entry["best_iteration_per_seed"] = {
                v: data["best"][v].get("iteration_per_seed") for v in variants
                if v in data.get("best", {})}
        return entry

    if setting == "position":
        for task_set in ("training", "test"):
            for mode in ("trajectory", "single"):
                v = at("MP", task_set, mode)
                rows.append(row(f"MP 100% on {task_set} tasks within ~100 steps ({mode})", v,
                                v is not None and v >= level, ["MP"]))
        last = data["adapt_steps"]
        mp, op = at("MP", "OOD", "single", last), at("OP", "OOD", "single", last)
        rows.append(row("MP >= 80% on OOD tasks where OP fails", {"MP": mp, "OP": op},
                        mp is not None and op is not None and mp >= 0.8
                        and op <= OP_FAILS, ["MP", "OP"], steps=last))
        mr, mpv = at("MR", "test", "single"), at("MP", "test", "single")
        rows.append(row("MR below MP (test, single, 100 steps)", {"MR": mr, "MP": mpv},
                        mr is not None and mpv is not None and mr < mpv, ["MR", "MP"]))
        for key, suffix in SAC_REWARDS.values():
            sac = data.get(key)
            if not (sac and "MP" in curves):
                continue
            mp_steps = steps_to_reach(curves["MP"]["sets"]["test"]["single"]["mean"], 0.9)
            sac_steps = [steps_to_reach(s, 0.9) for s in sac["success"]]
            reached = [s for s in sac_steps if s is not None]
            sac_env = ([sac["env_steps"][i][s - 1] for i, s in enumerate(sac_steps)
                        if s is not None])
            ratio = float(np.mean(sac_env) / mp_steps) if (sac_env and mp_steps) else None
            # the ratio averages only the tasks that reached 90 %: it says over how many
            rows.append(row(f"SAC from scratch needs >= 5x MP's steps (to 90%){suffix}",
                            {"MP_steps": mp_steps, "SAC_env_steps": sac_env,
                             "SAC_tasks_reaching_90pct": len(reached),
                             "SAC_tasks": len(sac_steps), "ratio": ratio},
                            ratio is not None and ratio >= 5.0
                            or (mp_steps is not None and not reached
                                and min(s[-1] for s in sac["env_steps"]) >= 5 * mp_steps),
                            ["MP"], steps=None))
    else:
        for mode in ("trajectory", "single"):
            mp, op = at("MP", "test", mode), at("OP", "test", mode)
            rows.append(row(f"yaw uncertainty: MP >= 90% (test, {mode}) and OP far lower",
                            {"MP": mp, "OP": op},
                            mp is not None and op is not None and mp >= 0.9
                            and op <= mp - 0.5, ["MP", "OP"]))
    return rows


def print_claims(rows):
    print(f"{'setting':12s} {'instance':9s} {'reached':8s} claim — measured")
    for r in rows:
        measured = r["measured"]
        if isinstance(measured, float):
            measured = f"{100 * measured:.1f}%"
        where = ""
        if r.get("best_iteration_per_seed"):
            where = f" (best at iterations {r['best_iteration_per_seed']})"
        print(f"{r['setting']:12s} {r.get('instance', 'final'):9s} "
              f"{'yes' if r['reached'] else 'NO':8s} {r['claim']} — {measured}{where}")


def summary(curves: dict, k: int = 100) -> dict:
    """Success at step min(k, steps) per set and mode, and at the last step (OOD's claim)."""
    at = min(k, curves["steps"])
    return {name: {mode: {f"at_{at}": entry[mode]["mean"][at - 1],
                          "at_last": entry[mode]["mean"][-1]}
                   for mode in MODES if mode in entry}
            for name, entry in curves["sets"].items()}


def print_sweep(sweep: dict, steps: int) -> None:
    """One line per sweep point: success (mean over seeds) and the posterior σ."""
    at = min(100, steps)
    print(f"sweep of {sweep['variant']}: success at {at} steps (traj / single), OOD at "
          f"{steps}; posterior sigma on training tasks after 100 single / 1 trajectory")
    for point in sweep["points"]:
        for label, key, spread in (("final", "summary", "posterior_std"),
                                   ("best", "summary_best", "posterior_std_best")):
            if key not in point:
                continue
            m = point[key]
            sigma = point[spread]["training"]
            train, test = m["training"], m["test"]
            print(f"  {point['name']:44s} {label:5s} train "
                  f"{train['trajectory'][f'at_{at}']:.2f} / {train['single'][f'at_{at}']:.2f}"
                  f"  test {test['trajectory'][f'at_{at}']:.2f} / "
                  f"{test['single'][f'at_{at}']:.2f}  OOD "
                  f"{m['OOD']['single']['at_last']:.2f}  sigma "
                  f"{np.mean(sigma['single_after_100']):.3f} / "
                  f"{np.mean(sigma['trajectory_after_1']):.3f}")


MERGED = ("curves", "curves_best", "best", "paper_test", "timing_s")
"""A setting's per-variant entries, which ``--merge`` joins over files."""
PER_VARIANT_CONFIG = ("variant", "use_context")
"""The PearlConfig fields merged parts may differ in: the variant's own."""


def check_mergeable(first: dict, with_curves: dict | None, part: dict) -> None:
    """A part of a merge must have been evaluated as the parts before it (``first``, and
    ``with_curves``: the first with learner curves): the same step budget and trials,
    and for curves the same seeds, task sets and learner settings (a field one side does not
    record is unknown, not a difference). Raises ValueError naming what differs."""
    def differs(a, b):
        return a is not None and b is not None and a != b

    for field in ("adapt_steps", "trials"):
        if differs(first.get(field), part.get(field)):
            raise ValueError(f"{field} {part.get(field)} against {first.get(field)}")
    if with_curves is None or not part.get("curves"):
        return  # a baseline-only part (SAC from scratch) has no curves to compare
    if differs(with_curves.get("seeds"), part.get("seeds")):
        raise ValueError(f"seeds {part.get('seeds')} against {with_curves.get('seeds')}")
    try:
        ref = next(iter(with_curves["curves"].values()))["sets"]
        sets = next(iter(part["curves"].values()))["sets"]
    except (KeyError, TypeError, AttributeError):
        raise ValueError("curves without their task sets (not a compare_variants result)") \
            from None
    for name, entry in sets.items():
        if name in ref and differs(ref[name].get("tasks_mm"), entry.get("tasks_mm")):
            raise ValueError(f"other {name} tasks")
    a, b = with_curves.get("pearl_config", {}), part.get("pearl_config", {})
    differ = sorted(k for k in set(a) & set(b)
                    if k not in PER_VARIANT_CONFIG and a[k] != b[k])
    if differ:
        raise ValueError(f"other learner settings: {', '.join(differ)}")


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
    parser.add_argument("--sac-reward", nargs="+", choices=sorted(SAC_REWARDS), default=["m"],
                        help="SAC from scratch's reward: m (the paper's baseline), r, or both")
    parser.add_argument("--spiral-pitch", type=float, default=1.0,
                        help="the spiral search baseline's pitch in mm (position setting; "
                             "0: skip it)")
    parser.add_argument("--max-train-s", type=float, default=None,
                        help="stop each training after this many training seconds (the "
                             "iterations' own time: compile and paper tests excluded)")
    parser.add_argument("--eval-every", type=int, default=0,
                        help="the paper's test (trajectory-based adaptation, --paper-trials x "
                             "--paper-trajectories per training task, average return) every N "
                             "iterations and after the last; each seed's best instance by it "
                             "is evaluated beside the final params (0: final only)")
    parser.add_argument("--paper-trials", type=int, default=10)
    parser.add_argument("--paper-trajectories", type=int, default=10)
    parser.add_argument("--sweep", nargs="*", default=[], metavar="FIELD=V1,V2",
                        help="train the grid of these values (x seeds) in one compile, e.g. "
                             "kl_weight=0.001,0.01,0.1 context_mix=1:1:1,0:0:1 (window:prefix:"
                             "pooled); one variant; records posterior std, curves per point")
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
    parser.add_argument("--run-dir", default=None,
                        help="checkpoint each training into DIR/<variants or sweep>, so "
                             "--resume continues a killed comparison")
    parser.add_argument("--resume", action="store_true",
                        help="continue the trainings in --run-dir (finished ones restore)")
    args = parser.parse_args(argv)
    if args.resume and args.run_dir is None:
        parser.error("--resume needs --run-dir")

    if args.merge is not None:
        files = [f for pattern in args.merge for f in sorted(glob.glob(pattern))]
        if not files:
            parser.error("--merge matched no files")
        parts = []
        for path in files:
            with open(path) as f:
                parts.append(json.load(f))
        settings, firsts, with_curves = {}, {}, {}
        for path, part in zip(files, parts):  # one file per setting, or per variant of one
            for name, setting in part["settings"].items():
                into = settings.setdefault(name, {**setting, **{k: {} for k in MERGED}})
                try:
                    check_mergeable(firsts.setdefault(name, setting),
                                    with_curves.get(name), setting)
                    # older results did not record their env config
                    if "env_config" in setting and into.setdefault(
                            "env_config", setting["env_config"]) != setting["env_config"]:
                        raise ValueError("another env config than the parts before it")
                    if setting.get("curves"):
                        with_curves.setdefault(name, setting)
                except ValueError as err:
                    parser.error(f"--merge: {path}'s {name}: {err}; merge only results "
                                 "of one evaluation")
                for key in MERGED:  # per variant: the parts' variants side by side
                    into[key].update(setting.get(key, {}))
                for key in [k for k, _ in SAC_REWARDS.values()] + ["spiral"]:
                    if key in setting:
                        into[key] = setting[key]
        for name, setting in with_curves.items():  # the learners', not a baseline's
            settings[name].update({k: setting[k] for k in ("seeds", "pearl_config")
                                   if k in setting})
        # each part's own machine, commit and command; the header names this merge
        provenance = [{"file": f, "variants": sorted({v for st in p["settings"].values()
                                                      for v in st.get("curves", {})}),
                       **{k: p.get(k) for k in ("device", "jax", "commit", "command")}}
                      for f, p in zip(files, parts)]
        header = run_header("compare_variants", "benchmarks.compare_variants", argv,
                            args.commit)
        for field in ("platform", "host", "jax", "mujoco", "mujoco_mjx"):  # the parts' own
            header.pop(field, None)
        merged = {**header,  # the commit is the merge's, which computed the claims
                  "device": " + ".join(dict.fromkeys(p["device"] or "unknown"
                                                     for p in provenance)),
                  "settings": settings, "merged_from": files, "parts": provenance,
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
                plots.success_figure(setting["curves"], path, figure_baselines(setting))
                print(f"wrote {path}")
        return 0

    compile_cache.enable()  # a resume, or the next part on the same machine, loads compiles

    def log(line):
        print(line, flush=True)

    t_start = time.perf_counter()

    try:
        env_config = overrides.apply(EnvConfig(variant=args.setting), args.env_set)
    except ValueError as err:
        parser.error(f"--env-set: {err}")
    env = PegInHoleEnv(env_config)
    latent = 5 if args.setting == "orientation" else 2
    fields = {"latent_size": latent}
    if args.iterations is not None:
        fields["iterations"] = args.iterations
    if args.grad_steps is not None:
        fields["grad_steps"] = args.grad_steps

    unknown = sorted(set(args.variants) - set(VARIANTS))
    if unknown:
        parser.error(f"unknown variants {unknown}; choose from {list(VARIANTS)}")
    if not args.variants and not (args.sac_tasks and args.setting == "position"):
        parser.error("nothing to run: no --variants and no SAC from scratch")
    try:
        base = overrides.apply(preset(args.preset, **fields), args.set)
    except ValueError as err:
        parser.error(str(err))
    check_at_least(parser, args, 0, "eval_every", "sac_tasks", "spiral_pitch")
    check_at_least(parser, args, 1, "seeds", "adapt_steps", "trials", "test_tasks", "ood_tasks",
                   "sac_iterations", "paper_trials", "paper_trajectories")
    points = None
    if args.sweep:
        if len(args.variants) != 1:
            parser.error(f"--sweep trains one variant; got --variants {args.variants}")
        try:
            base = dataclasses.replace(base, variant=args.variants[0])
            points = sweep_points(base, args.sweep)
        except ValueError as err:
            parser.error(str(err))
    train_tasks = base.training_tasks(env_config)
    task_sets = {"training": train_tasks,
                 "test": tasks_lib.test_tasks(env_config, args.test_tasks, base.seed),
                 "OOD": tasks_lib.ood_tasks(env_config, args.ood_tasks, base.seed)}
    setting = {"adapt_steps": args.adapt_steps, "trials": args.trials, "seeds": args.seeds,
               "pearl_config": dataclasses.asdict(base), "env_config": dataclasses.asdict(env_config),
               **{k: {} for k in MERGED}}
    if args.eval_every:
        setting["instances"] = ("final: the params after the last iteration; best: per seed "
                                "the instance with the highest paper test on the training "
                                f"tasks, tested every {args.eval_every} iterations and after "
                                "the last")
    set_names = list(task_sets)
    all_tasks = np.concatenate([np.asarray(task_sets[n], np.float32) for n in set_names])
    bounds = np.cumsum([0] + [len(task_sets[n]) for n in set_names])
    spread_fns = {}

    def spread_of(trainer, params, variant):
        """Per task set and run, the posterior σ where adaptation meets it (None: none)."""
        if params is None:
            return None
        if "f" not in spread_fns:  # one compile for final and best
            spread_fns["f"] = make_posterior_spread(trainer, all_tasks, args.trials)
        runs = jax.tree.leaves(params)[0].shape[0]
        keys = jnp.tile(jax.random.split(jax.random.PRNGKey(2), args.seeds),
                        (runs // args.seeds, 1))
        codes = jnp.full((runs,), variant_code(variant))
        single, first = map(np.asarray, spread_fns["f"](params, keys, codes))
        return {name: {"single_after_100": single[:, lo:hi].mean(1),
                       "trajectory_after_1": first[:, lo:hi].mean(1)}
                for name, lo, hi in zip(set_names, bounds[:-1], bounds[1:])}

    def spread_rows(spread, j):
        rows = slice(j * args.seeds, (j + 1) * args.seeds)
        return {name: {k: v[rows].tolist() for k, v in entry.items()}
                for name, entry in spread.items()}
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

    def curves_of(run, groups):
        """Final and (with --eval-every) best-instance curves of a TrainRun's groups
        ({name: variant}, in its runs' order), each in one rollout per mode."""
        t0 = time.perf_counter()
        instances = ["final"] if run.best is None else ["final", "best"]
        # Both instances in one rollout per mode (the runs side by side, the same keys):
        # one compile, not one per instance.
        params = run.state.params if run.best is None else jax.tree.map(
            lambda a, b: jnp.concatenate([a, b]), run.state.params, run.best.params)
        curves = grouped_adaptation_curves(
            run.trainer, params, {f"{i}:{n}": v for i in instances for n, v in groups.items()},
            task_sets, args.adapt_steps, args.trials, jax.random.PRNGKey(1))
        final, best = ({n: curves[f"{i}:{n}"] for n in groups} if i in instances else None
                       for i in ("final", "best"))
        return final, best, time.perf_counter() - t0

    def instance_record(run, j):
        """Group j's best instances and paper tests during training, per seed."""
        rows = slice(j * args.seeds, (j + 1) * args.seeds)
        if run.best is None:
            return {}, {}
        best = {"iteration_per_seed": run.best.iteration[rows].tolist(),
                "selection_average_return_per_seed": run.best.score[rows].tolist(),
                "selection": "the paper's test on the training tasks (trajectory-based "
                             f"adaptation, {args.paper_trials} trials x "
                             f"{args.paper_trajectories} trajectories per task, highest "
                             "average return per trajectory; test tasks never choose it)"}
        paper = {"tasks": "training", "trials": args.paper_trials,
                 "trajectories": args.paper_trajectories,
                 "iterations": [h["iteration"] for h in run.paper_test],
                 "average_return_per_seed": [h["average_return"][rows]
                                             for h in run.paper_test],
                 "success_per_seed": [h["success"][rows] for h in run.paper_test]}
        return best, paper

    def keep_variants(run, variants):
        final, best, eval_s = curves_of(run, {v: v for v in variants})
        for j, variant in enumerate(variants):
            setting["curves"][variant] = final[variant]
            if best is not None:
                setting["curves_best"][variant] = best[variant]
                setting["best"][variant], setting["paper_test"][variant] = instance_record(run, j)
            setting["timing_s"][variant] = {
                "train": run.train_s, "eval_all_variants": eval_s,
                "paper_test_during_training": run.paper_test_s,
                **rates(run.state, j * args.seeds, run.done, run.train_s)}  # group-major
        record(complete=False)

    def train(config, name, **kwargs):
        """train_variant with the command's settings, checkpointed in --run-dir/name."""
        where = None if args.run_dir is None else os.path.join(args.run_dir, name)
        resume = args.resume and where is not None and os.path.isdir(
            os.path.join(where, "checkpoints"))  # a part not begun before starts afresh
        try:
            return train_variant(env, config, args.seeds, train_tasks, log,
                                 max_train_s=args.max_train_s, eval_every=args.eval_every,
                                 paper_trials=args.paper_trials,
                                 paper_trajectories=args.paper_trajectories, run_dir=where,
                                 resume=resume, provenance=run_header(
                                     "compare_variants", "benchmarks.compare_variants", argv,
                                     args.commit), **kwargs)
        except (loop.RunDirError, loop.CheckpointError, loop.TrainingDiverged,
                FileExistsError) as err:
            parser.exit(2, f"compare_variants: error: {err}\n")
    if points:
        log(f"{args.setting}: training {base.variant} at {len(points)} points x {args.seeds} "
            "seeds in one run")
        run = train(base, "sweep", points=points)
        names = [point_name(p) for p in points]
        # the training's paper tests and timing, kept before the long evaluation
        setting["sweep"] = {"variant": base.variant, "fields": list(SWEEPABLE),
                            "points": [{"name": n, "paper_test": instance_record(run, j)[1]}
                                       for j, n in enumerate(names)],
                            "timing_s": {"train": run.train_s,
                                         "paper_test_during_training": run.paper_test_s}}
        record(complete=False)
        final, best, eval_s = curves_of(run, {n: base.variant for n in names})
        spreads = [spread_of(run.trainer, params, base.variant) for params in
                   (run.state.params, None if run.best is None else run.best.params)]
        entries = []
        for j, (name, point) in enumerate(zip(names, points)):
            entry = {"name": name, "kl_weight": point.kl_weight,
                     "context_mix": list(point.context_mix), "curves": final[name],
                     "summary": summary(final[name]),
                     "posterior_std": spread_rows(spreads[0], j)}
            if best is not None:
                entry["best"], entry["paper_test"] = instance_record(run, j)
                entry.update(curves_best=best[name], summary_best=summary(best[name]),
                             posterior_std_best=spread_rows(spreads[1], j))
            entries.append(entry)
        setting["sweep"] = {
            "variant": base.variant, "fields": list(SWEEPABLE), "points": entries,
            "posterior_std_note": "posterior sigma (mean over tasks, trials and latent dims) "
                                  "after 100 single-transition steps and after one prior "
                                  "trajectory (trajectory mode's first posterior), per seed",
            "timing_s": {"train": run.train_s, "eval": eval_s,
                         "paper_test_during_training": run.paper_test_s,
                         **rates(run.state, 0, run.done, run.train_s)}}
        record(complete=False)  # kept even if printing failed
        print_sweep(setting["sweep"], args.adapt_steps)
    elif args.joint and args.variants:
        log(f"{args.setting}: training {' + '.join(args.variants)} × {args.seeds} seeds "
            "in one run")
        run = train(base, "+".join(args.variants), variants=args.variants)
        setting["joint_variants"] = list(args.variants)  # one training wall clock for all
        record(complete=False)  # the training's timing, before the evaluation
        # All variants' curves in one rollout per mode (the variant a traced code): one
        # compile, the same curves as one call per variant (tests/test_evaluation.py).
        keep_variants(run, args.variants)
    else:
        for variant in args.variants:
            log(f"{args.setting}: training {variant} × {args.seeds} seeds")
            keep_variants(train(dataclasses.replace(base, variant=variant), variant),
                          [variant])
    if args.sac_tasks and args.setting == "position":
        sac_base = {k: v for k, v in dataclasses.asdict(base).items()
                    if k not in ("use_context", "variant", "num_train_tasks", "meta_batch",
                                 "iterations")}
        sac_base["hidden"] = tuple(sac_base["hidden"])
        for reward in dict.fromkeys(args.sac_reward):
            runs = []
            for i, task in enumerate(task_sets["test"][: args.sac_tasks]):
                t0 = time.perf_counter()
                runs.append(sac_curve(env, sac_base, task, args.sac_iterations, args.trials,
                                      jax.random.PRNGKey(i), reward))
                log(f"  SAC from scratch, reward {reward}, test task {i + 1}/"
                    f"{args.sac_tasks}: success {' '.join(f'{x:.2f}' for x in runs[-1][1])} "
                    f"({time.perf_counter() - t0:.0f} s)")
            setting[SAC_REWARDS[reward][0]] = {"env_steps": [r[0] for r in runs],
                                               "success": [r[1] for r in runs]}
    if args.spiral_pitch and args.setting == "position":
        t0 = time.perf_counter()
        # One episode as long as the adaptation budget, so both spend the same env steps
        # (the spiral does not reset; adaptation may span several episodes).
        spiral_env = PegInHoleEnv(dataclasses.replace(env_config,
                                                      episode_length=args.adapt_steps))
        setting["spiral"] = {
            "pitch_mm": args.spiral_pitch, "episode_steps": args.adapt_steps,
            "sets": spiral_curves(spiral_env, task_sets, args.adapt_steps, args.spiral_pitch,
                                  jax.random.PRNGKey(base.seed))}
        setting["spiral"]["wall_clock_s"] = time.perf_counter() - t0  # the compile included
        log("  spiral search: " + ", ".join(f"{n} {c[-1]:.0%} within {len(c)} steps"
                                            for n, c in setting["spiral"]["sets"].items())
            + f" ({setting['spiral']['wall_clock_s']:.0f} s)")
    result = record(complete=True)
    if result["claims"]:  # a sweep's points are in its own table, above
        print_claims(result["claims"])
    os.makedirs(args.out_dir, exist_ok=True)
    from eval import plots

    baselines = figure_baselines(setting)
    if baselines:  # for mjx-pih-eval --baselines: the same baselines beside other runs
        write_result(os.path.join(args.out_dir, f"baselines_{args.setting}{args.tag}.json"),
                     baselines)
    if setting["curves"]:
        plots.success_figure(setting["curves"],
                             os.path.join(args.out_dir, f"success_{args.setting}{args.tag}.png"),
                             baselines)
    plots.task_layout_figure({k: np.asarray(v)[:, :2] * 1e3 for k, v in task_sets.items()},
                             os.path.join(args.out_dir, f"tasks_{args.setting}{args.tag}.png"),
                             env_config.train_offset_mm)
    log(f"wall clock {result['wall_clock_s']:.0f} s on {result['device']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
