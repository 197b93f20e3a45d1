"""OOD latent ascent against plain adaptation on holes 10–40 mm away, for exported agents.

For every export: holes at ``--radii`` mm (``tasks.ood_adaptation_tasks``, ``--per-radius``
random directions each) and ``--ood-holes`` holes of the 5–8 mm OOD set
(``tasks.ood_tasks``), ``--trials`` trials per hole, with the latent ascent
(``pearl.ood.ood_adapt``: one jitted program for all holes) and with plain single-transition
MP adaptation (``pearl.adaptation.adapt``) for the same cumulative steps. Reports the success
rate against cumulative adaptation steps per distance, the steps to 100 %, whether each
ascent success is an insertion (peg within the clearance of its hole, not a peg gone off the
plate), and the posterior-mean path of a few trials. ``--reach`` first measures where the
policy sends the peg as a function of z (a grid out to ``--reach-extent``, the policy's mean
action, one episode with the hole out of the way): if no z carries the peg 30–40 mm out, the
ascent cannot reach holes there either.

The runs of record (``benchmarks/results/record/ood/``: the H100 learner run's three MP
exports, 20 trials a hole, 4 050 steps, one H200) are two commands, each in its file's
``command``: the ascent at three settings (the default and ``--sweep`` with α₂ = 1, with and
without a 0.9 decay; 322 s; run as ``--methods ascent plain --max-s 280``, which skipped
plain, so that file is marked ``partial``), then ``--methods plain`` on the same holes
(218 s); ``--plot-from`` draws them together. docs/decisions.md, "OOD latent ascent: the defaults".

All exports (alike: one env, one network shape) run as one batch: the ascent of every
export, setting, hole and trial is one program, plain adaptation another — on a GPU the env
step's latency (~35–50 ms per batched step at 1–4 k envs, record/env/env_throughput_h100.json),
not the batch, bounds them (measured at 4 050 steps: 322 s for the ascent's 4 320 trials,
218 s for plain adaptation's 1 440). ``--max-s`` is checked between programs (reach maps,
ascent, plain adaptation); the JSON is written after each, marked ``partial`` until the end.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import record
from benchmarks.common import (
    check_at_least,
    check_exports,
    default_commit,
    run_header,
    write_result,
)
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv
from mjx_pih.evaluation import steps_to_reach
from mjx_pih.export import load_export
from mjx_pih.insertion import CONTACT_GIVE_MM
from mjx_pih.ood_config import OODConfig
from mjx_pih.pearl import ood
from mjx_pih.pearl.adaptation import NEVER, adapt
from mjx_pih.pearl.train import make_trainer

MM = 1e-3
CURVE_EVERY = 50  # steps between stored curve points
PATH_TRIALS = 2  # posterior-mean paths stored per radius (first hole's first trials)


def reach_config(config):
    """The env config of the reach map: the hole out of one episode's reach, on a plate that
    covers all of it. A task's plate spans the hole ± (max_offset + peg/2 + margin), so the
    training config's corner hole (−max_offset, −max_offset) leaves 15 mm of plate past the
    start on the + sides, and a peg driven further falls off the edge and stops against
    it (ends piled up at y = 20 mm)."""
    reach_mm = config.episode_length * config.max_step_mm  # farthest one episode can go
    hole_mm = reach_mm + config.peg_size_mm + config.clearance_mm  # never under the peg
    return dataclasses.replace(config, max_offset_mm=hole_mm + reach_mm), hole_mm


def reach_map(trainer, params, extent: float, grid: int) -> dict:
    """Final and farthest peg xy [mm] of one episode per z on a ``grid`` × ``grid`` square.

    The policy's mean action (no sampling noise), on the plate of ``reach_config``: the
    hole beyond reach, so the peg neither drops into it nor off the plate on its way."""
    config, hole_mm = reach_config(trainer.env.config)
    env = PegInHoleEnv(config)
    axis = np.linspace(-extent, extent, grid)
    z = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2).astype(np.float32)
    corner = -hole_mm * MM
    task = jnp.asarray([corner, corner, 0.0], jnp.float32)
    scale = trainer.scales["obs"]

    def run(z, key):
        state = env.reset_task(key, task)

        def body(state, _):
            mean, _ = trainer.networks.policy.apply(params["policy"], state.obs * scale, z)
            state = env.step(state, jnp.tanh(mean))
            return state, state.obs[:2]

        _, xy = jax.lax.scan(body, state, None, length=env.config.episode_length)
        return xy

    keys = jax.random.split(jax.random.PRNGKey(0), z.shape[0])
    xy = np.asarray(jax.jit(jax.vmap(run))(jnp.asarray(z), keys)) / MM  # (grid², steps, 2)
    far = np.linalg.norm(xy, axis=-1).max(axis=1)
    final = xy[:, -1]
    return {"extent": extent, "grid": grid, "z": z.tolist(), "final_xy_mm": final.tolist(),
            "farthest_mm": far.tolist(), "max_farthest_mm": float(far.max()),
            "max_final_mm": float(np.linalg.norm(final, axis=-1).max()),
            "path_xy_mm": xy}  # popped before writing: (grid², steps, 2)


def reach_of_holes(reach: dict, holes_mm: np.ndarray, key: str = "final_xy_mm") -> list[float]:
    """Per hole, the distance [mm] from it to the nearest peg xy over the z grid: of the
    final positions, or (``key="path_xy_mm"``) of every step of the episodes."""
    points = np.asarray(reach[key]).reshape(-1, 2)
    return [float(np.min(np.linalg.norm(points - h, axis=-1))) for h in holes_mm]


def hole_sets(env_config, radii, per_radius: int, ood_holes: int, seed: int):
    """Named hole sets: "r10", "r20", ... and "ood_5_8"; (holes, 3) each."""
    tasks, radius = tasks_lib.ood_adaptation_tasks(env_config, tuple(radii), per_radius, seed)
    sets = {f"r{r:g}": tasks[radius == np.float32(r)] for r in radii}
    if ood_holes:
        sets["ood_5_8"] = tasks_lib.ood_tasks(env_config, ood_holes, seed)
    return sets


def curves(first_success, sets: dict, trials: int, total: int) -> dict:
    """Per set: success at every CURVE_EVERY steps, the final rate, steps to 100 %."""
    out, start = {}, 0
    k = np.arange(1, total + 1)
    for name, holes in sets.items():
        rows = first_success[start:start + len(holes) * trials]
        start += len(holes) * trials
        curve = np.mean(rows[None, :] <= k[:, None], axis=1)
        out[name] = {"trials": int(rows.size), "success": float(curve[-1]),
                     "steps_to_100": steps_to_reach(curve, 1.0),
                     "steps_to_50": steps_to_reach(curve, 0.5),
                     "curve_steps": k[CURVE_EVERY - 1::CURVE_EVERY].tolist(),
                     "curve": curve[CURVE_EVERY - 1::CURVE_EVERY].tolist()}
    return out


def check_alike(loaded: list, exports: list) -> None:
    """All exports must share the env and the networks' shapes, to run as one batch."""
    _, pearl0, env0 = loaded[0]
    for export, (_, pearl, env_config) in zip(exports[1:], loaded[1:]):
        if dataclasses.asdict(env_config) != dataclasses.asdict(env0):
            raise ValueError(f"{export}: another env config than {exports[0]}")
        for field in ("variant", "motion_source", "latent_size", "hidden", "use_context"):
            if getattr(pearl, field) != getattr(pearl0, field):
                raise ValueError(f"{export}: {field} {getattr(pearl, field)!r} differs from "
                                 f"{exports[0]}'s {getattr(pearl0, field)!r}")


def measure(exports: list, loaded: list, args, config: OODConfig, sweep: list,
            deadline: float, result: dict, key: jax.Array) -> list:
    """Reach maps, ascent and plain adaptation of all exports (``load_export`` tuples, alike:
    ``check_alike``); each of ascent and plain is one program over every export, setting,
    hole and trial, since the env step's latency, not its batch, bounds a GPU here."""
    _, pearl, env_config = loaded[0]
    params = jax.tree.map(lambda *x: jnp.stack(x), *[p for p, _, _ in loaded])
    env = PegInHoleEnv(env_config)
    trainer = make_trainer(env, pearl, pearl.training_tasks(env_config))
    sets = hole_sets(env_config, args.radii, args.per_radius, args.ood_holes, args.seed)
    holes = np.concatenate(list(sets.values()))
    explore = env_config.episode_length
    total = ood.total_steps(config, explore)
    agents = [{"export": export, "variant": p.variant, "latent_size": p.latent_size,
               "sets": {name: {"holes_mm": (h[:, :2] / MM).tolist()}
                        for name, h in sets.items()},
               "total_steps": total, "timings_s": {}}
              for export, (_, p, _) in zip(exports, loaded)]
    result["agents"] = agents

    def save():  # the figures with it, so a run killed later keeps both
        write_result(args.out, result)
        if args.plot:
            plot(result, args.plot)

    save()  # the holes and settings, before the first long program
    if args.reach:
        for i, agent in enumerate(agents):
            start = time.perf_counter()
            reach = reach_map(trainer, loaded[i][0], args.reach_extent, args.reach_grid)
            reach["nearest_final_mm"] = {
                name: reach_of_holes(reach, h[:, :2] / MM) for name, h in sets.items()}
            # a peg that passes over a hole drops in: the nearest any step came, too
            reach["nearest_path_mm"] = {
                name: reach_of_holes(reach, h[:, :2] / MM, "path_xy_mm")
                for name, h in sets.items()}
            reach.pop("path_xy_mm")
            agent["reach"] = reach
            agent["timings_s"]["reach"] = time.perf_counter() - start
            print(f"{agent['export']}: reach — farthest peg {reach['max_farthest_mm']:.1f} mm, "
                  f"final {reach['max_final_mm']:.1f} mm over |z| <= {args.reach_extent}",
                  flush=True)
        save()
    keys = jax.random.split(key, 2 * len(exports)).reshape(len(exports), 2, -1)
    tasks = jnp.asarray(holes)
    for method in () if args.reach_only else args.methods:
        if time.perf_counter() > deadline:
            print(f"--max-s reached: {method} skipped", flush=True)
            result["skipped_methods"] = [m for m in args.methods if m not in agents[0]]
            return agents
        start = time.perf_counter()
        if method == "ascent":
            # the flags' setting first, then the sweep's: the same random draws for each
            stacked = jax.tree.map(lambda *w: jnp.stack(w),
                                   *[ood.weights_of(c) for c in [config, *sweep]])

            def one(p, k, stacked=stacked):
                return jax.vmap(lambda w: ood.ood_adapt(trainer, p, tasks, k, config,
                                                        args.trials, weights=w))(stacked)

            out = jax.block_until_ready(jax.jit(jax.vmap(one))(params, keys[:, 0]))
            for i, agent in enumerate(agents):
                summaries = [ascent_summary(
                    jax.tree.map(lambda x, i=i, j=j: np.asarray(x[i, j]), out), holes, sets,
                    args.trials, total, env_config.clearance_mm * MM, explore, config.samples)
                    for j in range(1 + len(sweep))]
                agent["ascent"] = summaries[0]
                if sweep:
                    agent["sweep"] = [{"weights": weights_dict(c), **summary}
                                      for c, summary in zip(sweep, summaries[1:])]
        else:
            out = jax.block_until_ready(jax.jit(jax.vmap(
                lambda p, k: adapt(trainer, p, tasks, k, total, "single", args.trials)))(
                    params, keys[:, 1]))
            for i, agent in enumerate(agents):
                first = np.asarray(out.first_success[i])
                agent["plain"] = {"sets": curves(first, sets, args.trials, total),
                                  "first_success": _steps_or_none(first)}
        seconds = time.perf_counter() - start
        for agent in agents:
            agent["timings_s"][method] = seconds  # one program for all agents
            rows = [("", agent[method])] + [(f" sweep {r['weights']}", r)
                                            for r in agent.get("sweep", [])
                                            if method == "ascent"]
            for label, row in rows:
                line = ", ".join(f"{n} {100 * v['success']:.0f} %"
                                 for n, v in row["sets"].items())
                print(f"{agent['export']}: {method}{label} within {total} steps: {line}",
                      flush=True)
        print(f"{method}: {seconds:.0f} s for {len(agents)} agents", flush=True)
        save()
    return agents


def weights_dict(config: OODConfig) -> dict:
    return {f: getattr(config, f) for f in ood.OODWeights._fields}


SWEEP_FORMAT = "A1,A2,A3,LR[,BASELINE 0|1[,PROB_FORM[,POSTERIOR_CONTEXT[,A2_DECAY]]]]"


def ascent_summary(out, holes, sets: dict, trials: int, total: int, clearance: float,
                   explore: int, samples: int) -> dict:
    """Curves, insertion check, loss terms and a few posterior-mean paths of one setting."""
    first = np.asarray(out.first_success)
    hole_xy = np.repeat(holes[:, :2], trials, axis=0)
    solved = first <= total
    # per axis: an inserted peg sits within the clearance of the hole's axis (plus the
    # contacts' give), so up to √2 · clearance off it at a corner
    miss = np.abs(np.asarray(out.success_obs)[:, :2] - hole_xy).max(axis=1)
    path_rows, begin = [], 0
    for h in sets.values():  # the first trials of each set's first hole
        path_rows += list(range(begin, begin + min(PATH_TRIALS, trials)))
        begin += len(h) * trials
    terms = np.asarray(out.loss_terms)  # (trials, rounds, first / last step, 3)
    return {"sets": curves(first, sets, trials, total),
            "first_success": _steps_or_none(first),
            # the env's own success allows the contacts' give past the clearance
            "insertions": int(np.sum(solved & (miss <= clearance + CONTACT_GIVE_MM * MM))),
            "successes": int(solved.sum()),
            "success_offset_from_hole_mm_per_axis_max": (miss[solved] / MM).tolist(),
            # per round, the median over the trials it updated: how the α weigh the terms,
            # at the round's first and last gradient step
            "loss_terms_median": {"names": ["ascent", "width", "anchor"],
                                  "steps": ["first", "last"],
                                  "per_round": [_median(terms[first > explore + (i + 1)
                                                              * samples, i])
                                                for i in range(terms.shape[1])]},
            "mean_paths": {"trials": path_rows,
                           "mean": np.asarray(out.mean_path)[path_rows].tolist(),
                           "variance": np.asarray(out.variance_path)[path_rows].tolist()}}


def _steps_or_none(first: np.ndarray) -> list[int | None]:
    """Each trial's first-success step for the JSON, null for a trial without one."""
    return [None if int(f) == NEVER else int(f) for f in first]


def _median(rows: np.ndarray) -> list[float] | None:
    return np.median(rows, axis=0).tolist() if len(rows) else None


def parse_sweep(items, base: OODConfig) -> list[OODConfig]:
    """SWEEP_FORMAT strings → configs (the base's N, steps, budget and any field left out);
    ValueError if bad."""
    out = []
    for item in items or []:
        parts = item.split(",")
        try:
            values = [float(v) for v in parts[:5]]
        except ValueError:
            values = []
        try:
            decay = [float(v) for v in parts[7:]]
        except ValueError:
            decay = None
        if not 4 <= len(parts) <= 8 or len(values) < min(len(parts), 5) or (
                len(values) == 5 and values[4] not in (0.0, 1.0)) or decay is None:
            raise ValueError(f"--sweep entry {item!r} is not {SWEEP_FORMAT}")
        fields = dict(zip(("alpha_1", "alpha_2", "alpha_3", "learning_rate"), values))
        if len(values) == 5:
            fields["baseline"] = bool(values[4])
        fields.update(zip(("prob_form", "posterior_context"), parts[5:7]))
        fields.update(zip(("alpha_2_decay",), decay))
        out.append(dataclasses.replace(base, **fields))  # OODConfig checks the names
    return out


METHOD_KEYS = ("ascent", "sweep", "plain", "reach")


def merge_results(results: list[dict], names: list[str]) -> dict:
    """One result from several runs of the same exports and holes, each method from the run
    that measured it; runs of other exports or holes, or a method in two runs, are refused."""
    for result, name in zip(results, names):
        if not (isinstance(result, dict) and isinstance(result.get("agents"), list) and all(
                isinstance(a, dict) and "export" in a and "sets" in a
                for a in result["agents"])):
            raise ValueError(f"{name}: not an ood_ascent result (no agents with export, sets)")
    merged = {**results[0], "agents": [dict(a) for a in results[0]["agents"]],
              "merged_from": list(names)}
    for result, name in zip(results[1:], names[1:]):
        agents = result["agents"]
        if [(a["export"], a["sets"]) for a in agents] != [
                (a["export"], a["sets"]) for a in merged["agents"]]:
            raise ValueError(f"{name}: other exports or holes than {names[0]}")
        for into, agent in zip(merged["agents"], agents):
            for key in METHOD_KEYS:
                if key in agent:
                    if key in into:
                        raise ValueError(f"{name}: {key} is in two of the files")
                    into[key] = agent[key]
    return merged


def plot(result: dict, prefix: str) -> None:
    """``prefix``_success.png (success vs steps per distance) and ``prefix``_paths.png."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    agents = [a for a in result["agents"] if "ascent" in a]
    if not agents:
        return
    names = list(agents[0]["ascent"]["sets"])
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(names)))
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, colour in zip(names, colours):
        for method, style in (("ascent", "-"), ("plain", "--")):
            rows = [a[method]["sets"][name] for a in agents if method in a]
            if not rows:
                continue
            curve = 100 * np.mean([r["curve"] for r in rows], axis=0)
            ax.plot(rows[0]["curve_steps"], curve, style, color=colour,
                    label=f"{name} {method}")
    ax.set_xlabel("cumulative adaptation steps")
    ax.set_ylabel(f"success [%] (mean of {len(agents)} agents)")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(f"{prefix}_success.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 5))
    paths = agents[0]["ascent"]["mean_paths"]
    per_set = len(paths["trials"]) // len(names)
    for i, trial in enumerate(paths["trials"]):
        path = np.asarray(paths["mean"][i])
        colour = colours[min(i // max(per_set, 1), len(names) - 1)]
        ax.plot(path[:, 0], path[:, 1], "-", color=colour, lw=1,
                label=names[i // max(per_set, 1)] if i % max(per_set, 1) == 0 else None)
        ax.plot(path[0, 0], path[0, 1], "o", color=colour, ms=4)
        ax.plot(path[-1, 0], path[-1, 1], "x", color=colour, ms=6)
    ax.set_xlabel("posterior mean z₁")
    ax.set_ylabel("posterior mean z₂")
    ax.set_title("posterior mean per round (o start, x end)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(f"{prefix}_paths.png", dpi=120)
    plt.close(fig)
    print(f"wrote {prefix}_success.png, {prefix}_paths.png")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("exports", nargs="*", help="export directories (mjx-pih-export)")
    parser.add_argument("--radii", type=float, nargs="+", default=[10.0, 20.0, 30.0, 40.0])
    parser.add_argument("--per-radius", type=int, default=4, help="holes per radius")
    parser.add_argument("--ood-holes", type=int, default=8,
                        help="holes of the 5–8 mm OOD set (0: none)")
    parser.add_argument("--trials", type=int, default=20, help="trials per hole")
    defaults = OODConfig()
    parser.add_argument("--budget", type=int, default=defaults.step_budget,
                        help="cumulative steps per trial, exploration included")
    parser.add_argument("--samples", type=int, default=defaults.samples, help="N per round")
    parser.add_argument("--alphas", type=float, nargs=3,
                        default=[defaults.alpha_1, defaults.alpha_2, defaults.alpha_3])
    parser.add_argument("--alpha-2-decay", type=float, default=defaults.alpha_2_decay,
                        help="α₂'s factor per round (OODConfig.alpha_2_decay; 1: constant)")
    parser.add_argument("--lr", type=float, default=defaults.learning_rate)
    parser.add_argument("--grad-steps", type=int, default=defaults.grad_steps)
    parser.add_argument("--baseline", action="store_true",
                        help="subtract the round's mean m in L_OOD (OODConfig.baseline)")
    parser.add_argument("--prob-form", default=defaults.prob_form,
                        help="OODConfig.prob_form: density (paper), log or normalised")
    parser.add_argument("--posterior-context", default=defaults.posterior_context,
                        help="OODConfig.posterior_context: round (paper), sampled or explored")
    parser.add_argument("--sweep", nargs="+", metavar="SETTING",
                        help=f"more settings {SWEEP_FORMAT}, run in the same program as the "
                             "flags' one (results under 'sweep')")
    parser.add_argument("--methods", nargs="+", choices=["ascent", "plain"],
                        default=["ascent", "plain"],
                        help="what to run (each is one program; split them over device "
                             "commands that have a time limit)")
    parser.add_argument("--reach", action="store_true", help="measure the reach map first")
    parser.add_argument("--reach-only", action="store_true",
                        help="the reach map alone (implies --reach)")
    parser.add_argument("--reach-extent", type=float, default=10.0, help="|z| per axis")
    parser.add_argument("--reach-grid", type=int, default=21)
    parser.add_argument("--max-s", type=float, default=None,
                        help="stop starting new programs after this many seconds")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", help="result JSON (required unless --plot-from)")
    parser.add_argument("--plot", help="figure path prefix")
    parser.add_argument("--plot-from", nargs="+", metavar="JSON",
                        help="draw --plot from result files of the same holes (e.g. the "
                             "ascent's and plain adaptation's, run as two commands); no run")
    args = parser.parse_args(argv)
    if args.plot_from:
        if args.exports or args.out or not args.plot:
            parser.error("--plot-from takes result files and --plot, not exports or --out")
        try:
            merged = merge_results([record.load(f) for f in args.plot_from], args.plot_from)
        except (OSError, ValueError) as err:
            parser.error(str(err))
        if not any("ascent" in a for a in merged["agents"]):
            parser.error("--plot-from: no file holds an ascent to draw")
        plot(merged, args.plot)
        return
    if not args.exports or not args.out:
        parser.error("give export directories and --out (or --plot-from result files)")
    check_at_least(parser, args, 1, "per_radius", "trials", "reach_grid")
    check_at_least(parser, args, 0, "ood_holes")
    args.reach = args.reach or args.reach_only
    try:
        config = OODConfig(alpha_1=args.alphas[0], alpha_2=args.alphas[1],
                           alpha_3=args.alphas[2], alpha_2_decay=args.alpha_2_decay,
                           samples=args.samples,
                           learning_rate=args.lr, grad_steps=args.grad_steps,
                           step_budget=args.budget, baseline=args.baseline,
                           prob_form=args.prob_form,
                           posterior_context=args.posterior_context)
        sweep = parse_sweep(args.sweep, config)
    except ValueError as err:
        parser.error(str(err))
    loaded = []
    check_exports(parser, args.exports)
    for export in args.exports:
        loaded.append(load_export(export))
        env_config = loaded[-1][2]
        try:
            config.rounds(env_config.episode_length)
            hole_sets(env_config, args.radii, args.per_radius, args.ood_holes, args.seed)
        except ValueError as err:
            parser.error(f"{export}: {err}")
    try:
        check_alike(loaded, args.exports)
    except ValueError as err:
        parser.error(str(err))

    deadline = time.perf_counter() + (args.max_s if args.max_s else float("inf"))
    result = {**run_header("ood_ascent", "benchmarks.ood_ascent", argv, args.commit),
              "ood_config": dataclasses.asdict(config),
              "trials_per_hole": args.trials, "radii_mm": args.radii,
              "per_radius": args.per_radius, "ood_holes": args.ood_holes,
              "mode_plain": "single", "partial": True, "agents": []}
    agents = measure(args.exports, loaded, args, config, sweep, deadline, result,
                     jax.random.PRNGKey(args.seed))
    result["partial"] = not args.reach_only and any(
        m not in a for a in agents for m in args.methods)
    write_result(args.out, result)
    if args.plot:
        plot(result, args.plot)


if __name__ == "__main__":
    main(sys.argv[1:])
