"""OOD success against how far the hole lies outside the training square, for exported agents.

The comparison's OOD set (``tasks.ood_tasks``: ∞-norm offset uniform in 5–8 mm) gives one
number per agent. This splits it: per 1 mm ring of the hole's ∞-norm offset beyond the
training square (±``train_offset_mm``), ``--per-ring`` holes drawn as ``ood_tasks`` draws
them, ``--trials`` single-transition adaptation trials each (``pearl.adaptation.adapt``, one
batched rollout of every ring's trials), and success within 50 / 100 / 150 steps. A success
rate that falls off ring by ring says the agent extrapolates a little past what it was
trained on; one flat at a low level says it does not locate holes out there at all.

  python -m benchmarks.ood_distance benchmarks/results/record/exports/mp_paper_h100/seed0 \\
      --out benchmarks/results/record/comparison/ood_distance_h100.json \\
      --plot benchmarks/results/record/comparison/ood_distance_h100.png
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import (
    check_at_least,
    check_exports,
    default_commit,
    run_header,
    write_result,
)
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv
from mjx_pih.export import load_export
from mjx_pih.pearl.adaptation import adapt, success_curve
from mjx_pih.pearl.train import make_trainer

REPORT_STEPS = (50, 100, 150)
EDGE_MM = 1e-3  # the first ring starts just outside the training square


def rings_mm(train_offset_mm: float, outer_mm: float, width_mm: float) -> list[tuple]:
    """The (low, high) ∞-norm bounds of each ring from the training square out."""
    if not outer_mm > train_offset_mm:
        raise ValueError(f"--outer-mm {outer_mm} must exceed the training square's "
                         f"{train_offset_mm} mm")
    if width_mm <= 0:
        raise ValueError(f"--ring-mm must be positive, got {width_mm}")
    edges = np.arange(train_offset_mm, outer_mm + 1e-9, width_mm)
    edges = edges if np.isclose(edges[-1], outer_mm) else np.append(edges, outer_mm)
    return [(float(lo) + (EDGE_MM if i == 0 else 0.0), float(hi))
            for i, (lo, hi) in enumerate(itertools.pairwise(edges))]


def measure(export: str, loaded: tuple, rings: list[tuple], per_ring: int, trials: int,
            steps: int, key: jax.Array) -> dict:
    """``loaded``: the export's ``load_export`` tuple."""
    params, pearl, env_config = loaded
    env = PegInHoleEnv(env_config)
    trainer = make_trainer(env, pearl, pearl.training_tasks(env_config))
    # Each ring its own draw (seeded by the ring's index), all rings in one rollout.
    tasks = np.concatenate([tasks_lib.ood_tasks(env_config, per_ring, pearl.seed + 1000 * i,
                                                low_mm=lo, high_mm=hi)
                            for i, (lo, hi) in enumerate(rings)])
    run = jax.jit(lambda k: adapt(trainer, params, jnp.asarray(tasks), k, steps, "single",
                                  trials_per_task=trials))
    start = time.perf_counter()
    result = jax.block_until_ready(run(key))
    seconds = time.perf_counter() - start
    # trials are task-major and tasks ring-major: ring i's trials are row i
    by_ring = jax.tree.map(lambda x: x.reshape(len(rings), per_ring * trials), result)
    out = []
    for i, (lo, hi) in enumerate(rings):
        curve = np.asarray(success_curve(jax.tree.map(lambda x, i=i: x[i], by_ring), steps))
        out.append({"from_mm": round(lo, 3), "to_mm": hi, "holes": per_ring,
                    "trials": per_ring * trials,
                    **{f"success_within_{k}": float(curve[k - 1]) for k in REPORT_STEPS
                       if k <= steps},
                    "curve": curve.tolist()})
    return {"export": export, "variant": pearl.variant, "latent_size": pearl.latent_size,
            "train_offset_mm": env_config.train_offset_mm, "rings": out,
            "rollout_s_with_compile": seconds}


def plot(result: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eval.plots import variant_colour

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for agent in result["agents"]:
        mids = [(r["from_mm"] + r["to_mm"]) / 2 for r in agent["rings"]]
        label = os.path.basename(agent["export"].rstrip("/"))
        ax.plot(mids, [100 * r["success_within_100"] for r in agent["rings"]], "o-",
                label=label, color=variant_colour(label))
    ax.axvline(result["agents"][0]["train_offset_mm"], color="0.5", ls="--", lw=1)
    ax.set_xlabel("hole offset, ∞-norm [mm] (training square to the dashed line)")
    ax.set_ylabel("success within 100 steps [%]")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("exports", nargs="+", help="export directories (mjx-pih-export)")
    parser.add_argument("--outer-mm", type=float, default=10.0)
    parser.add_argument("--ring-mm", type=float, default=1.0)
    parser.add_argument("--per-ring", type=int, default=8, help="holes per ring")
    parser.add_argument("--trials", type=int, default=10, help="trials per hole")
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", required=True)
    parser.add_argument("--plot")
    args = parser.parse_args(argv)
    check_at_least(parser, args, 1, "per_ring", "trials", "steps")
    if args.steps < 100:
        parser.error("--steps must be >= 100 (the report is success within 100 steps)")
    check_exports(parser, args.exports)
    # Each export loaded once, its rings from its own training square, all checked before
    # the first compile.
    agents = []
    for export in args.exports:
        loaded = load_export(export)
        try:
            rings = rings_mm(loaded[2].train_offset_mm, args.outer_mm, args.ring_mm)
        except ValueError as err:
            parser.error(f"{export}: {err}")
        agents.append((export, loaded, rings))

    result = {**run_header("ood_distance", "benchmarks.ood_distance", argv, args.commit),
              "per_ring": args.per_ring, "trials_per_hole": args.trials, "steps": args.steps,
              "mode": "single", "agents": []}
    key = jax.random.PRNGKey(args.seed)
    for export, loaded, rings in agents:
        key, k = jax.random.split(key)
        agent = measure(export, loaded, rings, args.per_ring, args.trials, args.steps, k)
        result["agents"].append(agent)
        line = " / ".join(f"{100 * r['success_within_100']:.0f}" for r in agent["rings"])
        spans = ", ".join(f"{r['from_mm']:.0f}-{r['to_mm']:.0f}" for r in agent["rings"])
        print(f"{export}: success within 100 steps by ring ({spans} mm): {line} % "
              f"({agent['rollout_s_with_compile']:.0f} s)", flush=True)
        write_result(args.out, result)  # after each agent: a crash keeps the finished ones
    if args.plot:
        plot(result, args.plot)


if __name__ == "__main__":
    main(sys.argv[1:])
