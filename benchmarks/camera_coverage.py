"""Where the eye-in-hand camera sees the hole: detection by the hole's offset from the peg tip.

For each camera mount, puts the hole at every offset (dx, dy) of a grid around the peg tip
(the tip resting ``--height-mm`` above the plate), renders the frame on the simulated robot
(a new random camera each frame, as in deployment) and runs the OpenCV detector
(``mjx_pih.deploy.vision``). Each cell records which of the hole's two edge directions were
found: both (camera m has both horizontal signs), the x edges only, the y edges only, or
neither. Summaries by distance ring (hole centre to tip axis) for each mount, and for every
pair of mounts used together (seen if either camera sees both directions).

Deployed privileged-m agents saw the features on under a fifth of their moves; this map says
where the peg hides the hole, and whether another mount or a second camera would help.

  python -m benchmarks.camera_coverage \\
      --out benchmarks/results/record/deployment/camera_coverage.json --plot benchmarks/results/record/deployment/camera_coverage.png
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
import time

import numpy as np

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih.env_config import EnvConfig

MM = 1e-3
NONE, X_ONLY, Y_ONLY, BOTH = 0, 1, 2, 3
RINGS_MM = ((0.0, 2.0), (2.0, 4.0), (4.0, 6.0), (6.0, 8.5))


def parse_mount(text: str) -> tuple[float, float, float]:
    try:
        mount = tuple(float(v) for v in text.split(","))
    except ValueError:
        mount = ()
    if len(mount) != 3:
        raise argparse.ArgumentTypeError(f"a mount is 'x,y,z' in mm, got {text!r}")
    return mount


def coverage_map(mount, offsets_mm, height_mm: float, seed: int) -> np.ndarray:
    """(len(offsets), len(offsets)) codes: rows dy, columns dx (hole centre − tip, mm)."""
    from mjx_pih.deploy.sim_robot import SimRobot
    from mjx_pih.deploy.vision import detect

    base = EnvConfig()
    config = dataclasses.replace(base, camera=dataclasses.replace(base.camera,
                                                                  mount_offset_mm=mount))
    robot = SimRobot(config, seed=seed)
    codes = np.zeros((len(offsets_mm), len(offsets_mm)), np.int8)
    for i, dy in enumerate(offsets_mm):
        for j, dx in enumerate(offsets_mm):
            robot.reset(np.zeros(3))  # hole at the origin, a new camera
            robot.place_tip([-dx * MM, -dy * MM, height_mm * MM])
            found = detect(robot.grab_image(), height_mm * MM)
            x_edges, y_edges = found.hole_edges
            codes[i, j] = BOTH if found.valid else X_ONLY * x_edges + Y_ONLY * y_edges
    return codes


def ring_summary(codes: np.ndarray, offsets_mm) -> list[dict]:
    dx, dy = np.meshgrid(offsets_mm, offsets_mm)
    radius = np.hypot(dx, dy)
    rows = []
    for lo, hi in RINGS_MM:
        cells = (radius >= lo) & (radius < hi)
        c = codes[cells]
        row = {"ring_mm": [lo, hi], "cells": int(cells.sum())}
        for key, hit in (("both", c == BOTH), ("x_only", c == X_ONLY), ("y_only", c == Y_ONLY),
                         ("at_least_one", c != NONE)):
            row[key] = float(np.mean(hit)) if c.size else None  # a ring past the grid: None
        rows.append(row)
    return rows


def _ring_text(rings: list[dict]) -> str:
    return "both seen " + ", ".join(
        f"{r['ring_mm'][0]:g}-{r['ring_mm'][1]:g} mm {100 * r['both']:.0f} %" for r in rings
        if r["both"] is not None)


def plot(path: str, names: list[str], maps: list[np.ndarray], offsets_mm) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Circle, Patch

    colours = ["#d9d9d9", "#f4a261", "#2a9d8f", "#264653"]
    labels = ["neither", "x edges only", "y edges only", "both (camera m)"]
    fig, axes = plt.subplots(1, len(maps), figsize=(3.6 * len(maps), 3.9), squeeze=False)
    step = offsets_mm[1] - offsets_mm[0]
    extent = [offsets_mm[0] - step / 2, offsets_mm[-1] + step / 2] * 2
    for ax, name, codes in zip(axes[0], names, maps):
        ax.imshow(codes, origin="lower", extent=extent, cmap=ListedColormap(colours),
                  vmin=0, vmax=3, interpolation="nearest")
        ax.add_patch(Circle((0, 0), 0.6, fill=False, color="white", lw=1.2))
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("hole − tip, x (mm)")
        ax.set_ylabel("hole − tip, y (mm)")
    fig.legend(handles=[Patch(color=c, label=n) for c, n in zip(colours, labels)],
               loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle("Hole detection by offset (white circle: 0.6 mm capture range)", fontsize=10)
    fig.tight_layout(rect=(0, 0.1, 1, 0.95))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mounts", nargs="+", type=parse_mount,
                        default=[(0.0, -10.0, 130.0), (0.0, 10.0, 130.0), (0.0, -60.0, 110.0)],
                        help="camera positions in the peg-tip frame, 'x,y,z' mm (the first "
                             "is the default mount); each looks at the tip")
    parser.add_argument("--extent-mm", type=float, default=6.0, help="grid half-width")
    parser.add_argument("--step-mm", type=float, default=0.5)
    parser.add_argument("--height-mm", type=float, default=0.0,
                        help="tip height above the plate (0: resting on it, where deployed "
                             "agents spend most moves)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/camera_coverage.json")
    parser.add_argument("--plot", default=None, help="write the maps as a PNG here")
    args = parser.parse_args(argv)
    if args.extent_mm <= 0 or args.step_mm <= 0 or args.height_mm < 0:
        parser.error("--extent-mm and --step-mm must be > 0, --height-mm >= 0")
    offsets = np.round(np.arange(-args.extent_mm, args.extent_mm + 1e-9, args.step_mm), 6)

    t0 = time.perf_counter()
    names, all_codes, mounts = [], [], []
    for k, mount in enumerate(args.mounts):
        codes = coverage_map(mount, offsets, args.height_mm, args.seed + k)
        name = "mount ({:g}, {:g}, {:g}) mm".format(*mount)
        names.append(name)
        all_codes.append(codes)
        rings = ring_summary(codes, offsets)
        mounts.append({"mount_mm": list(mount), "codes": codes.tolist(), "rings": rings})
        print(f"{name}: {_ring_text(rings)}", flush=True)
    pairs = []
    for (a, codes_a), (b, codes_b) in itertools.combinations(enumerate(all_codes), 2):
        union = np.where((codes_a == BOTH) | (codes_b == BOTH), BOTH, NONE)
        rings = ring_summary(union, offsets)
        pairs.append({"mounts_mm": [mounts[a]["mount_mm"], mounts[b]["mount_mm"]],
                      "rings": rings})
        print(f"mounts {a} + {b} together: {_ring_text(rings)}", flush=True)
    result = {
        **run_header("camera_coverage", "benchmarks.camera_coverage", argv, args.commit),
        "offsets_mm": offsets.tolist(),
        "height_mm": args.height_mm,
        "codes": {"none": NONE, "x_only": X_ONLY, "y_only": Y_ONLY, "both": BOTH},
        "note": "rows dy, columns dx of hole centre − peg tip; a new random camera per cell",
        "mounts": mounts,
        "mount_pairs": pairs,
        "wall_clock_s": time.perf_counter() - t0,
    }
    write_result(args.out, result)
    if args.plot:
        plot(args.plot, names, all_codes, offsets)
    return 0


if __name__ == "__main__":
    sys.exit(main())
