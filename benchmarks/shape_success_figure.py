"""Success rate against adaptation steps per peg shape on the simulated robot, as the
paper's real-world figures: MP-Camera, MP-Force and OP on CPSH, GPGH and GPCS.

Reads deployment result JSONs and draws one panel per (shape, task set): for each agent the
fraction of episodes inserted within n cumulative adaptation steps, n = 1 … the run's step
budget, the mean over runs (seeds) with ± one standard deviation shaded. A file is

* a ``benchmarks.deploy_sim`` record (``summaries`` per task set): labelled by its
  summaries — ``OP`` for variant OP (the sparse-success trajectory procedure), ``MP-Force``
  for a force export, ``MP-Camera`` for camera m (privileged m is a diagnosis: skipped);
* a ``benchmarks.distill_shapes`` record: ``MP-Force``, its own encoder's deployments
  (``MP-Force (camera-m teacher)``, dashed, when its collection took camera m,
  ``--motion camera``; drawn where it exists, not named where it does not).

Either needs each episode's success and steps (``per_episode``); a file without them (the
distill_shapes records written before they were kept: rerun them) is listed as skipped. OP is
drawn to ``OP_X_LIMIT`` steps; where its runs went to ``OP_LONG_STEPS`` or more, a dashed
vertical line at the right edge shows its success after ``OP_LONG_STEPS`` steps, as the
paper's. An agent with no result for a panel is named in its legend ("no result file").

  python -m benchmarks.shape_success_figure \\
      --out-png benchmarks/results/record/deployment/shape_success.png \\
      --out-json benchmarks/results/record/deployment/shape_success.json

The numbers plotted (runs, episodes, success at a few step counts) go to ``--out-json``.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
from typing import NamedTuple

import numpy as np

from eval.plots import _save, variant_colour

SHAPES = ("CPSH", "GPGH", "GPCS")
TASK_SETS = ("train", "test")
AGENTS = ("MP-Camera", "MP-Force", "OP")
CAMERA_TAUGHT = "MP-Force (camera-m teacher)"
OPTIONAL_AGENTS = (CAMERA_TAUGHT,)
"""Drawn where a result exists; a panel without one does not name them."""
LINESTYLES = {CAMERA_TAUGHT: "--"}  # MP-Force's colour, another line
OP_LONG_STEPS = 1000
"""The paper reports OP's success after this many adaptation steps (dashed line)."""
OP_X_LIMIT = 500
"""OP's curve is drawn this far (its success at 500 steps is the paper's other figure)."""
REPORT_STEPS = (50, 100, 150, 500, 1000)
DEFAULT_GLOBS = ("benchmarks/results/record/deployment/deploy_sim_cpsh_seed*.json",
                 "benchmarks/results/record/deployment/deploy_sim_gpgh_seed*.json",
                 "benchmarks/results/record/deployment/deploy_sim_gpcs_seed*.json",
                 "benchmarks/results/record/deployment/mp_force/*.json",
                 "benchmarks/results/record/deployment/mp_force_camera/*.json",
                 "benchmarks/results/record/deployment/op_sparse/*.json")
SET_TITLES = {"train": "training holes", "test": "test holes"}
NOTE = ("Mean over runs (one result file each: a seed), ± 1 std shaded. MP-Camera: camera m "
        "from images; MP-Force: F/T only, one distilled encoder per shape (its teacher fed "
        "privileged m, or camera m where marked); OP: the sparse success reward, the "
        "posterior updated after each trajectory.")


class Run(NamedTuple):
    """One deployment set of one file."""

    agent: str  # one of AGENTS (or another variant's "<V>-Camera")
    shape: str
    tasks: str  # the task set: train or test
    budget: int  # adaptation steps each episode had
    source: str  # the file
    episodes: list[tuple[bool, int]]  # (inserted, steps to success or the budget)


def _episodes(per_episode, where: str) -> list[tuple[bool, int]]:
    """(success, steps) of every episode; ValueError naming ``where`` if malformed."""
    out = []
    for i, episode in enumerate(per_episode):
        success, steps = episode.get("success"), episode.get("steps")
        if not isinstance(success, bool) or isinstance(steps, bool) or not isinstance(
                steps, int) or steps < 1:
            raise ValueError(f"{where}: per_episode[{i}] needs a bool success and steps >= 1, "
                             f"got {episode.get('success')!r}, {episode.get('steps')!r}")
        out.append((success, steps))
    if not out:
        raise ValueError(f"{where}: per_episode is empty")
    return out


def _summary_agent(summary: dict) -> str | None:
    """The agent a deploy summary is a run of, or None for a diagnosis (privileged m)."""
    if summary.get("variant") == "OP" and summary.get("sensor") != "force":
        return "OP"
    if summary.get("sensor") == "force":
        return "MP-Force"
    if summary.get("motion") == "camera":
        return f"{summary.get('variant', 'MP')}-Camera"
    return None


class Skip(NamedTuple):
    """A deployment set of a file that is not drawn, and why."""

    source: str
    shape: str
    tasks: str
    agent: str | None  # None: not an agent of the figure
    reason: str


NO_STEPS = "no per-episode steps"
PARTIAL = "a partial run (its test-hole run failed)"


def runs_of(path: str, record: dict) -> tuple[list[Run], list[Skip]]:
    """The runs a result file holds, and the sets of it that are skipped.

    Args:
      path: the file (named in runs and messages).
      record: its parsed JSON.
    Returns:
      ([Run, ...], [Skip, ...]).
    Raises:
      ValueError for a file of neither format or malformed episodes."""
    runs, skipped = [], []
    if not isinstance(record, dict):
        raise ValueError(f"{path}: not a JSON object")  # noqa: TRY004
    if isinstance(record.get("summaries"), dict):  # benchmarks.deploy_sim
        for which, summary in record["summaries"].items():
            agent, shape = _summary_agent(summary), summary.get("shape", "CPSH")
            if record.get("partial"):  # its test-hole run failed: the sets are not a pair
                skipped.append(Skip(path, shape, which, agent, PARTIAL))
            elif agent is None:
                skipped.append(Skip(path, shape, which, None, f"motion "
                                    f"{summary.get('motion')!r} is a diagnosis, not an agent"))
            elif "per_episode" not in summary:
                skipped.append(Skip(path, shape, which, agent, NO_STEPS))
            else:
                runs.append(Run(agent, shape, which, int(summary["steps"]), path,
                                _episodes(summary["per_episode"], f"{path} [{which}]")))
    elif isinstance(record.get("success"), dict) and "shape" in record:  # distill_shapes
        shape = record["shape"]
        agent = ("MP-Force" if record.get("motion_source", "privileged") == "privileged"
                 else CAMERA_TAUGHT)
        for which, rows in record["success"].items():
            row = rows.get("mp_force_own")
            if row is None:
                skipped.append(Skip(path, shape, which, agent, "no mp_force_own row"))
            elif "per_episode" not in row:  # written before distill_shapes kept them
                skipped.append(Skip(path, shape, which, agent, NO_STEPS))
            else:
                runs.append(Run(agent, shape, which, int(record["adapt_steps"]), path,
                                _episodes(row["per_episode"], f"{path} [{which}]")))
    else:
        raise ValueError(f"{path}: neither a deploy_sim nor a distill_shapes record")
    return runs, skipped


def success_curve(episodes, budget: int) -> np.ndarray:
    """(budget,) fraction of episodes inserted within n = 1 … budget steps."""
    steps = np.array([s for ok, s in episodes if ok], int)
    n = np.arange(1, budget + 1)
    return (steps[None, :] <= n[:, None]).sum(axis=1) / len(episodes)


def curves(runs: list[Run]) -> dict:
    """{shape: {task set: {agent: curve}}}: per agent the mean and std over its runs of the
    success curve (to the shortest run's budget), with runs, episodes and sources."""
    grouped: dict = {}
    for run in runs:
        grouped.setdefault((run.shape, run.tasks, run.agent), []).append(run)
    out: dict = {}
    for (shape, which, agent), group in sorted(grouped.items()):
        budget = min(r.budget for r in group)
        per_run = np.array([success_curve(r.episodes, budget) for r in group])
        out.setdefault(shape, {}).setdefault(which, {})[agent] = {
            "budget": budget, "runs": len(group),
            "episodes": [len(r.episodes) for r in group],
            "mean": per_run.mean(axis=0).tolist(), "std": per_run.std(axis=0).tolist(),
            "success_at": {str(n): float(per_run[:, n - 1].mean())
                           for n in REPORT_STEPS if n <= budget},
            "sources": [r.source for r in group]}
    return out


def figure(data: dict, path: str, skipped=(), shapes=SHAPES, task_sets=TASK_SETS,
           agents=AGENTS, optional=OPTIONAL_AGENTS) -> dict:
    """Draw the panels of ``curves``' ``data``; an absent agent's legend entry says whether
    its files lacked per-episode steps (``skipped``) or there was none (``optional`` agents
    are drawn where they exist and not named where they do not).

    Returns:
      {shape: {task set: {"drawn": [agents], "absent": {agent: why}, "x_max": steps,
      "op_long": OP's success after OP_LONG_STEPS or None}}}: what each panel shows."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(shapes), len(task_sets),
                             figsize=(4.2 * len(task_sets), 3.0 * len(shapes)), squeeze=False)
    shown: dict = {}
    for i, shape in enumerate(shapes):
        for j, which in enumerate(task_sets):
            ax = axes[i][j]
            panel = data.get(shape, {}).get(which, {})
            drawn, absent, op_long, right = [], {}, None, 0
            for agent in (*agents, *optional):
                curve = panel.get(agent)
                if curve is None and agent in optional:
                    continue
                if curve is None:
                    lacking = any(s.agent == agent and s.shape == shape and s.tasks == which
                                  and s.reason == NO_STEPS for s in skipped)
                    absent[agent] = NO_STEPS if lacking else "no result file"
                    continue
                limit = min(curve["budget"], OP_X_LIMIT) if agent == "OP" else curve["budget"]
                mean = np.asarray(curve["mean"][:limit])
                std = np.asarray(curve["std"][:limit])
                steps = np.arange(1, limit + 1)
                colour = variant_colour(agent)
                runs, episodes = curve["runs"], sum(curve["episodes"])
                ax.plot(steps, 100 * mean, color=colour, ls=LINESTYLES.get(agent, "-"),
                        label=f"{agent} ({runs} run{'s' if runs > 1 else ''}, "
                              f"{episodes} episodes)")
                ax.fill_between(steps, 100 * (mean - std), 100 * (mean + std), alpha=0.2,
                                color=colour)
                right = max(right, limit)
                drawn.append(agent)
                if agent == "OP" and curve["budget"] >= OP_LONG_STEPS:
                    op_long = curve["success_at"][str(OP_LONG_STEPS)]
            right = right or 150
            if op_long is not None:
                ax.vlines(right, 0, 100 * op_long, colors=variant_colour("OP"), ls="--",
                          label=f"OP after {OP_LONG_STEPS:,} steps: {100 * op_long:.0f} %")
            for agent, why in absent.items():  # in the legend: a missing curve is not silent
                ax.plot([], [], ls="none", label=f"{agent}: {why}")
            ax.set_title(f"{shape}, {SET_TITLES.get(which, which)}")
            ax.set_xlabel("cumulative adaptation steps")
            ax.set_ylabel("success rate [%]")
            ax.set_xlim(0, right * 1.02)
            ax.set_ylim(-2, 102)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6, loc="best")
            shown.setdefault(shape, {})[which] = {"drawn": drawn, "absent": absent,
                                                  "x_max": right, "op_long": op_long}
    fig.suptitle("Simulated robot: success against adaptation steps per peg shape", fontsize=9)
    fig.text(0.5, 0.005, NOTE, ha="center", va="bottom", fontsize=6, wrap=True)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    _save(fig, path)
    return shown


def collect(paths) -> tuple[list[Run], list[Skip]]:
    """Every run of ``paths`` and the skip reasons (files read once each, in order)."""
    runs, skipped = [], []
    for path in dict.fromkeys(paths):
        with open(path) as f:
            try:
                record = json.load(f)
            except ValueError as err:
                raise ValueError(f"{path} is not JSON: {err}") from None
        more, why = runs_of(path, record)
        runs += more
        skipped += why
    return runs, skipped


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="*",
                        help=f"result JSONs (default: {', '.join(DEFAULT_GLOBS)})")
    parser.add_argument("--out-png", default="benchmarks/results/shape_success.png")
    parser.add_argument("--out-json", default=None, help="the plotted numbers (optional)")
    args = parser.parse_args(argv)
    paths = args.paths or sorted(p for g in DEFAULT_GLOBS for p in glob.glob(g))
    missing = [p for p in paths if not os.path.isfile(p)]
    if missing:
        parser.error(f"no such file: {', '.join(missing)}")
    if not paths:
        parser.error("no result files found")
    try:
        runs, skipped = collect(paths)
    except (OSError, ValueError) as err:
        parser.error(str(err))
    data = curves(runs)
    shown = figure(data, args.out_png, skipped)
    for skip in skipped:
        print(f"skipped {skip.source} [{skip.tasks}]: {skip.reason}")
    for shape, sets in shown.items():
        for which, panel in sets.items():
            print(f"{shape} {which}: " + ", ".join(
                f"{a} {100 * data[shape][which][a]['mean'][-1]:.0f} % within "
                f"{data[shape][which][a]['budget']}" for a in panel["drawn"])
                + "".join(f"; {a}: {why}" for a, why in panel["absent"].items()))
    if args.out_json:
        from benchmarks.common import default_commit, run_header, write_result

        write_result(args.out_json, {
            **run_header("shape_success_figure", "benchmarks.shape_success_figure", argv,
                         default_commit()),
            "inputs": paths, "skipped": [s._asdict() for s in skipped], "panels": shown,
            "curves": data})
    print(f"wrote {args.out_png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
