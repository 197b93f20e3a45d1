"""Test-hole success against the distance to the nearest training hole, from deploy_sim runs.

A deployed agent that fails on test holes but not on training holes either adapts badly or
never met holes like them. This reads ``deploy_sim`` result JSONs, rebuilds each agent's
training holes from its export manifest (its ``pearl_config`` with the default env config;
checked against the training episodes, which must sit on them), and bins every test episode
by its hole's distance to the nearest training hole. Beside it, for training sets of other
sizes (``--coverage-tasks``), how many in-distribution test holes lie that near one.

  python -m benchmarks.generalisation_gap benchmarks/results/archive/deploy_sim_*.json \\
      --out benchmarks/results/archive/generalisation_gap.json --plot benchmarks/results/archive/generalisation_gap.png
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys

import numpy as np

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih import tasks as tasks_lib
from mjx_pih.env_config import EnvConfig
from mjx_pih.export import pearl_config_from_dict

BIN_EDGES_MM = (0.0, 1.0, 1.5, 2.0, 3.0, 5.0)
ON_TASK_MM = 0.05  # a training episode's hole lies on a training hole (rounding only)


def training_holes_mm(manifest: dict) -> np.ndarray:
    """The agent's training holes (x, y) in mm, from its manifest's pearl_config."""
    pearl = pearl_config_from_dict(manifest["pearl_config"])
    return np.asarray(pearl.training_tasks(EnvConfig()))[:, :2] * 1e3


def nearest_mm(holes: np.ndarray, train: np.ndarray) -> np.ndarray:
    return np.min(np.linalg.norm(holes[:, None] - train[None], axis=-1), axis=1)


def episodes(result: dict, which: str) -> tuple[np.ndarray, np.ndarray]:
    per_episode = result["summaries"][which]["per_episode"]
    holes = np.array([e["task_mm"][:2] for e in per_episode], np.float64)
    return holes, np.array([bool(e["success"]) for e in per_episode])


def by_distance(distance: np.ndarray, success: np.ndarray) -> list[dict]:
    bins = []
    for lo, hi in itertools.pairwise(BIN_EDGES_MM):
        inside = (distance >= lo) & (distance < hi)
        bins.append({"from_mm": lo, "to_mm": hi, "episodes": int(inside.sum()),
                     "success_rate": float(success[inside].mean()) if inside.any() else None})
    return bins


def analyse(path: str) -> dict:
    with open(path) as f:
        result = json.load(f)
    if result.get("benchmark") != "deploy_sim":
        raise ValueError(f"{path} is not a deploy_sim result")
    if "test" not in result["summaries"]:
        raise ValueError(f"{path} is a partial deploy_sim result (its test-hole run did not "
                         "finish); rerun benchmarks.deploy_sim")
    train = training_holes_mm(result["export_manifest"])
    train_holes, _ = episodes(result, "train")
    off = nearest_mm(train_holes, train).max()
    if off > ON_TASK_MM:
        raise ValueError(f"{path}: a training episode's hole is {off:.2f} mm from every "
                         "training hole rebuilt from its manifest; its env config was not "
                         "the default, so this analysis does not apply")
    holes, success = episodes(result, "test")
    distance = nearest_mm(holes, train)
    return {
        "file": os.path.basename(path), "device": result["device"],
        "commit": result["commit"], "motion": result.get("motion"),
        "num_train_tasks": len(train), "train_success_rate": result["success_rate"]["train"],
        "test_success_rate": result["success_rate"]["test"],
        "test_nearest_train_mm": distance.round(3).tolist(), "test_success": success.tolist(),
        "success_by_distance": by_distance(distance, success),
        "max_success_distance_mm": float(distance[success].max()) if success.any() else None,
        "min_failure_distance_mm": float(distance[~success].min()) if (~success).any() else None,
    }


def coverage(sizes: list[int], holes: int = 4000) -> list[dict]:
    """Per training-set size (stratified, seed 0): test holes' nearest-training-hole spread."""
    config = EnvConfig()
    test = np.asarray(tasks_lib.test_tasks(config, holes, seed=0))[:, :2] * 1e3
    rows = []
    for n in sizes:
        train = np.asarray(tasks_lib.training_tasks(config, n, 0, "stratified"))[:, :2] * 1e3
        distance = nearest_mm(test, train)
        rows.append({"num_train_tasks": n, "test_holes": holes,
                     **{f"within_{edge:g}_mm": float(np.mean(distance < edge))
                        for edge in BIN_EDGES_MM[1:4]},
                     "median_mm": float(np.median(distance)), "max_mm": float(distance.max())})
    return rows


def percent(rate: float | None) -> str:
    return "–" if rate is None else f"{100 * rate:.0f} %"


def plot(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.2 + 0.25 * len(rows)))
    for i, row in enumerate(rows):
        d = np.asarray(row["test_nearest_train_mm"])
        ok = np.asarray(row["test_success"], bool)
        ax.scatter(d[ok], np.full(ok.sum(), i), marker="o", color="tab:green", s=28)
        ax.scatter(d[~ok], np.full((~ok).sum(), i), marker="x", color="tab:red", s=36)
    ax.set_yticks(range(len(rows)),
                  [f"{r['file'].removeprefix('deploy_sim_').removesuffix('.json')}\n"
                   f"test {100 * r['test_success_rate']:.0f} %" for r in rows], fontsize=7)
    ax.set_xlabel("test hole's distance to the nearest training hole (mm)")
    ax.set_title("deployed test episodes: success (o) and failure (x)")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", help="deploy_sim result JSONs")
    parser.add_argument("--out", default="benchmarks/results/generalisation_gap.json")
    parser.add_argument("--plot", default=None, help="PNG of every episode (optional)")
    parser.add_argument("--coverage-tasks", type=int, nargs="*", default=[8, 16, 64],
                        help="training-set sizes whose test-hole coverage to report")
    parser.add_argument("--commit", default=default_commit())
    args = parser.parse_args(argv)
    missing = [p for p in args.results if not os.path.isfile(p)]
    if missing:
        parser.error(f"no such file: {', '.join(missing)}")
    if any(n < 1 for n in args.coverage_tasks):
        parser.error("--coverage-tasks must be >= 1")
    rows = [analyse(p) for p in args.results]
    pooled = by_distance(np.concatenate([r["test_nearest_train_mm"] for r in rows]),
                         np.concatenate([r["test_success"] for r in rows]).astype(bool))
    for name, bins in [*((r["file"], r["success_by_distance"]) for r in rows),
                       ("all runs pooled", pooled)]:
        text = ", ".join(f"{b['from_mm']:g}–{b['to_mm']:g} mm {percent(b['success_rate'])} "
                         f"({b['episodes']})" for b in bins)
        print(f"{name}: {text}")
    spread = coverage(args.coverage_tasks)
    for row in spread:
        print(f"{row['num_train_tasks']} training holes: test holes within 1 / 1.5 / 2 mm "
              f"{percent(row['within_1_mm'])} / {percent(row['within_1.5_mm'])} / "
              f"{percent(row['within_2_mm'])}, max {row['max_mm']:.2f} mm")
    # The header's device is where this ran (the coverage); each run keeps its own.
    header = run_header("generalisation_gap", "benchmarks.generalisation_gap", argv,
                        args.commit)
    write_result(args.out, {**header, "bin_edges_mm": list(BIN_EDGES_MM),
                            "pooled_success_by_distance": pooled, "coverage": spread,
                            "runs": rows})
    if args.plot:
        plot(rows, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
