"""The paper's three peg / hole shapes on the simulated robot: renders and capture ranges.

For each shape (``mjx_pih.deploy.shapes``: CPSH, GPGH, GPCS) the peg starts above the
estimated hole and is pressed down (``--moves`` full 2 mm steps) onto a hole offset by each
of ``--offsets-mm`` in ``--directions`` directions over the shapes' common 45° symmetry.
Each press ends inserted (``SimRobot.success``), on top (tip within 0.2 mm of the top
surface), or neither (jammed part way, or thrown off the plate). The offset up to which every
press goes in, and from which every press stays on top, bound the capture range: the
clearance, plus what soft contacts let a peg slide in by compliance. Also the classic-MuJoCo
cost of one move per shape (this CPU, one core), and a PNG of the three shapes (the peg from
below, the hole from above, the peg above its hole) rendered offscreen.

  python -m benchmarks.peg_shapes \\
      --out benchmarks/results/record/deployment/peg_shapes.json \\
      --plot benchmarks/results/record/deployment/peg_shapes.png
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih.env_config import EnvConfig

MM = 1e-3
ON_TOP_MM = 0.2
"""A press ends on top when the tip is within this of the top surface (a pressing step can
end up to ~0.2 mm in, ``EnvConfig``'s docstring)."""


def capture(name: str, offsets_mm, directions: int, moves: int) -> dict:
    """Outcome counts per offset of pressing the ``name`` peg onto offset holes."""
    from mjx_pih.deploy.sim_robot import SimRobot

    config = EnvConfig()
    robot = SimRobot(config, seed=0, render=False, shape=name)
    angles = np.linspace(0.0, math.pi / 4, directions, endpoint=False)
    rows, move_s, n_moves = [], 0.0, 0
    for offset in offsets_mm:
        counts = {"inserted": 0, "on_top": 0, "neither": 0}
        for angle in angles:
            robot.reset(np.array([offset * MM * math.cos(angle),
                                  offset * MM * math.sin(angle), 0.0]))
            t = time.perf_counter()
            for _ in range(moves):
                robot.move(np.array([0.0, 0.0, -config.max_step_mm * MM]))
            move_s += time.perf_counter() - t
            n_moves += moves
            if robot.success():
                counts["inserted"] += 1
            elif abs(robot.read_pose()[2]) <= ON_TOP_MM * MM:
                counts["on_top"] += 1
            else:
                counts["neither"] += 1
        rows.append({"offset_mm": float(offset), **counts})
    clearance = robot.shape.clearance_mm(config)
    all_in = [r["offset_mm"] for r in rows if r["inserted"] == directions]
    all_top = [r["offset_mm"] for r in rows if r["on_top"] == directions]
    return {
        "shape": name, "clearance_mm": clearance, "directions": directions, "rows": rows,
        "all_inserted_up_to_mm": max(all_in) if all_in else None,
        "all_on_top_from_mm": min(all_top) if all_top else None,
        "ms_per_move": 1e3 * move_s / n_moves,
        "solver_iterations": int(robot.model.opt.iterations),
    }


def plot(path: str, names) -> None:
    """Per shape: the peg from below (moved off the plate), the hole from above (the peg
    moved aside) and an oblique view with the peg 6 mm above its hole. Shadows are off: the
    seams between the hole's pieces show in the shadow map as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mujoco

    from mjx_pih.deploy import shapes

    config = EnvConfig()
    views = (  # title, camera elevation (deg), distance (m), look-at, peg tip
        ("peg from below", 89.0, 0.04, [0.1, 0.0, 0.02], [0.1, 0.0, 0.02]),
        ("hole from above", -89.0, 0.045, [0.0, 0.0, 0.0], [0.04, 0.0, 0.0]),
        ("peg above its hole", -30.0, 0.08, [0.0, 0.0, 0.008], [0.0, 0.0, 6 * MM]))
    fig, axes = plt.subplots(len(views), len(names), figsize=(3.2 * len(names), 9.6))
    for j, name in enumerate(names):
        model = shapes.scene_model(config, name)
        data = mujoco.MjData(model)
        renderer = mujoco.Renderer(model, 360, 360)
        for i, (title, elevation, distance, lookat, tip) in enumerate(views):
            data.qpos[:3] = tip
            mujoco.mj_forward(model, data)
            camera = mujoco.MjvCamera()
            camera.lookat[:] = lookat
            camera.distance, camera.elevation, camera.azimuth = distance, elevation, 90.0
            renderer.update_scene(data, camera)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            axes[i, j].imshow(renderer.render())
            axes[i, j].set_axis_off()
            axes[i, j].set_title(f"{name}: {title}", fontsize=9)
        renderer.close()
    fig.suptitle("The paper's peg / hole shapes on the simulated robot (classic MuJoCo)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")


def main(argv=None) -> int:
    from mjx_pih.deploy.shapes import SHAPES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", nargs="+", choices=sorted(SHAPES), default=list(SHAPES))
    parser.add_argument("--offsets-mm", type=float, nargs="+",
                        default=[0.0, 0.3, 0.5, 0.6, 0.7, 0.8, 1.0, 1.25, 1.5, 2.0, 3.0])
    parser.add_argument("--directions", type=int, default=9,
                        help="press directions in [0°, 45°)")
    parser.add_argument("--moves", type=int, default=10, help="2 mm presses per trial")
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/peg_shapes.json")
    parser.add_argument("--plot", default=None, help="write the renders as a PNG here")
    args = parser.parse_args(argv)
    if args.directions < 1 or args.moves < 1 or min(args.offsets_mm) < 0:
        parser.error("--directions and --moves must be >= 1, --offsets-mm >= 0")
    t0 = time.perf_counter()
    results = []
    for name in args.shapes:
        row = capture(name, sorted(args.offsets_mm), args.directions, args.moves)
        results.append(row)
        print(f"{name}: clearance {row['clearance_mm']} mm; every press in up to "
              f"{row['all_inserted_up_to_mm']} mm off, every press on top from "
              f"{row['all_on_top_from_mm']} mm; {row['ms_per_move']:.2f} ms/move", flush=True)
    result = {**run_header("peg_shapes", "benchmarks.peg_shapes", argv, args.commit),
              "on_top_mm": ON_TOP_MM, "shapes": results,
              "wall_clock_s": time.perf_counter() - t0}
    write_result(args.out, result)
    if args.plot:
        plot(args.plot, args.shapes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
