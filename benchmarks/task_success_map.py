"""Where on the hole square a trained agent fails: per-task success of learner runs.

Reads learner result JSONs (``mjx-pih-train``'s ``result.json``, or the older
``train_pearl`` ones: their ``train_success_per_task``), rebuilds the training holes from
each run's ``pearl_config`` and ``env_config`` (default: the default env config), and per
seed gives the success
in 1 mm rings of the hole's ∞-norm distance from the centre, and the holes under
``--below``. With ``--plot``, a map of the holes coloured by success, one panel per seed.

  python -m benchmarks.task_success_map benchmarks/results/archive/train_pearl_mp_paper_h100_60it.json \\
      --out benchmarks/results/archive/task_success_map_h100_60it.json \\
      --plot benchmarks/results/archive/task_success_map_h100_60it.png
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from benchmarks.common import command_line, write_result
from mjx_pih.env_config import EnvConfig
from mjx_pih.export import pearl_config_from_dict

LEARNER_RESULTS = ("mjx-pih-train", "train_pearl")  # the latter: results from before the CLI


def rings(holes_mm: np.ndarray, success: np.ndarray, width_mm: float = 1.0) -> list[dict]:
    """Mean success of the tasks in each ring [k·width, (k+1)·width) of ∞-norm distance."""
    radius = np.abs(holes_mm).max(axis=1)
    out = []
    for k in range(int(np.ceil(radius.max() / width_mm + 1e-9))):
        lo, hi = k * width_mm, (k + 1) * width_mm
        inside = (radius >= lo) & (radius < hi)
        out.append({"from_mm": lo, "to_mm": hi, "tasks": int(inside.sum()),
                    "success_rate": float(success[inside].mean()) if inside.any() else None})
    return out


def analyse(result: dict, below: float) -> dict:
    """Per seed: success by ring and the holes with success under ``below``."""
    if result.get("benchmark") not in LEARNER_RESULTS or "train_success_per_task" not in result:
        raise ValueError(f"not a learner result ({' or '.join(LEARNER_RESULTS)}) with "
                         "per-task success")
    config = pearl_config_from_dict(result["pearl_config"])
    env_config = EnvConfig.from_dict(dict(result["env_config"])) if "env_config" in result \
        else EnvConfig()
    holes = np.asarray(config.training_tasks(env_config))[:, :2] * 1e3
    success = np.asarray(result["train_success_per_task"], np.float64)
    if success.shape[1] != len(holes):
        raise ValueError(f"{success.shape[1]} per-task rates for {len(holes)} training holes")
    seeds = []
    for s in success:
        weak = np.flatnonzero(s < below)
        seeds.append({"success_rate": float(s.mean()), "by_ring": rings(holes, s),
                      "below": [{"hole_mm": holes[t].round(2).tolist(),
                                 "success_rate": float(s[t])} for t in weak]})
    return {"device": result.get("device"), "commit": result.get("commit"),
            "iterations_done": result.get("iterations_done"), "below_threshold": below,
            "holes_mm": holes.round(3).tolist(), "success": success.tolist(), "seeds": seeds}


def plot(rows: dict, path: str, offset_mm: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(name, i, row) for name, row in rows.items() for i in range(len(row["seeds"]))]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.2), squeeze=False)
    for ax, (name, i, row) in zip(axes[0], panels):
        holes = np.asarray(row["holes_mm"])
        dots = ax.scatter(holes[:, 0], holes[:, 1], c=row["success"][i], cmap="RdYlGn",
                          vmin=0.0, vmax=1.0, s=40, edgecolors="k", linewidths=0.3)
        ax.set_title(f"seed {i}: {100 * row['seeds'][i]['success_rate']:.1f} %", fontsize=9)
        ax.set_xlim(-offset_mm - 0.5, offset_mm + 0.5)
        ax.set_ylim(-offset_mm - 0.5, offset_mm + 0.5)
        ax.set_aspect("equal")
        ax.set_xlabel("hole x [mm]")
    axes[0][0].set_ylabel("hole y [mm]")
    fig.colorbar(dots, ax=axes[0].tolist(), label="success within 100 steps")
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    print(f"wrote {path}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", help="learner result JSONs (mjx-pih-train's result.json)")
    parser.add_argument("--below", type=float, default=0.9,
                        help="list the holes whose success is under this")
    parser.add_argument("--out", default="benchmarks/results/task_success_map.json")
    parser.add_argument("--plot", default=None, help="also draw the map to this PNG")
    args = parser.parse_args(argv)
    if not 0.0 < args.below <= 1.0:
        parser.error("--below must be in (0, 1]")
    rows = {}
    for path in args.results:
        with open(path) as f:
            try:
                rows[os.path.basename(path)] = analyse(json.load(f), args.below)
            except ValueError as err:
                parser.error(f"{path}: {err}")
        for i, seed in enumerate(rows[os.path.basename(path)]["seeds"]):
            ring_text = " / ".join("-" if r["success_rate"] is None else
                                   f"{100 * r['success_rate']:.0f}" for r in seed["by_ring"])
            print(f"{os.path.basename(path)} seed {i}: {100 * seed['success_rate']:.1f} %, "
                  f"by 1 mm ring {ring_text} %, {len(seed['below'])} holes under "
                  f"{100 * args.below:.0f} %")
    write_result(args.out, {"benchmark": "task_success_map",
                            "command": command_line("benchmarks.task_success_map", argv),
                            "results": rows})
    if args.plot:
        plot(rows, args.plot, EnvConfig().train_offset_mm)
    return 0


if __name__ == "__main__":
    sys.exit(main())
