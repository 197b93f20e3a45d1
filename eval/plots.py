"""Figures in the style of the paper's (matplotlib, written to PNG files)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import zlib

import matplotlib.pyplot as plt
import numpy as np

MODE_LABELS = {"trajectory": "trajectory-based", "single": "single-transition"}

# One colour per variant or baseline in every figure, so a reader learns them once.
VARIANT_COLOURS = {
    "OP": "tab:blue",
    "MP": "tab:orange",
    "MR": "tab:green",
    "SAC": "tab:red",
    "spiral": "tab:purple",
    "MP-Force": "tab:brown",
    "ascent": "tab:pink",
}
# Labels of no known variant: a fixed colour from the label itself, none of the above.
OTHER_COLOURS = ("tab:gray", "tab:olive", "tab:cyan", "black")


def variant_colour(label: str) -> str:
    """The fixed colour of the variant a curve label names.

    The label names a variant when it is one, or starts with one followed by a non-letter
    ("MP s0", "mp_seed1", "MP-Force (ft)"), the longest match winning, case-insensitively.

    Args:
      label: a curve's legend label.

    Returns:
      A matplotlib colour; labels of no variant get one of ``OTHER_COLOURS`` by a stable hash.
    """
    low = str(label).lower()
    for name in sorted(VARIANT_COLOURS, key=len, reverse=True):
        key = name.lower()
        if low == key or (low.startswith(key) and not low[len(key)].isalpha()):
            return VARIANT_COLOURS[name]
    return OTHER_COLOURS[zlib.crc32(str(label).encode()) % len(OTHER_COLOURS)]


def success_figure(curves_by_agent: dict[str, dict], path: str,
                   baselines: dict[str, dict] | None = None) -> str:
    """Success rate vs cumulative adaptation steps: one panel per (mode, task set).

    Args:
      curves_by_agent: {label: adaptation curves (``mjx_pih.evaluation``'s JSON)}.
      path: the PNG to write.
      baselines: optional {label: baseline}, drawn dashed in the label's colour; see
        ``success_axes``.

    Returns:
      ``path``.
    """
    return _save(success_axes(curves_by_agent, baselines), path)


BASELINE_LEVEL = 0.9
"""The success level at which a training-steps baseline (SAC from scratch) is annotated."""


def success_axes(curves_by_agent: dict[str, dict], baselines: dict[str, dict] | None = None):
    """The success figure, not yet saved: one panel per (mode, task set).

    A baseline is ``{"x": X, "sets": {task set: data}}`` and is drawn on every mode's panel of
    each task set it names; naming a task set the figure has no panel for is a ValueError.
    ``X`` says what its steps count:

    - ``"episode_steps"``: data is the success rate after each env step of one episode from
      the start (the spiral search), so it shares the adaptation-steps axis: a dashed line.
    - ``"training_env_steps"``: data is ``{"env_steps": [[...] per task], "success": [[...]
      per task]}``, the success after each stretch of training from scratch (SAC). Its steps
      are training steps, not adaptation steps, so no curve: a note of the mean env steps to
      ``BASELINE_LEVEL`` over the tasks that reached it.

    Args:
      curves_by_agent: {label: adaptation curves (``mjx_pih.evaluation``'s JSON)}.
      baselines: optional {label: baseline} as above.

    Returns:
      The matplotlib figure.
    """
    baselines = baselines or {}
    first = next(iter(curves_by_agent.values()))
    sets = list(first["sets"])
    modes = [m for m in ("trajectory", "single") if m in first["sets"][sets[0]]]
    check_baselines(baselines, sets)
    fig, axes = plt.subplots(len(modes), len(sets), figsize=(4 * len(sets), 3 * len(modes)),
                             squeeze=False)
    for i, mode in enumerate(modes):
        for j, name in enumerate(sets):
            ax = axes[i][j]
            for agent, curves in curves_by_agent.items():
                entry = curves["sets"].get(name, {}).get(mode)
                if entry is None:
                    continue
                mean, std = np.asarray(entry["mean"]), np.asarray(entry["std"])
                steps = np.arange(1, mean.size + 1)
                colour = variant_colour(agent)
                ax.plot(steps, 100 * mean, label=agent, color=colour)
                ax.fill_between(steps, 100 * (mean - std), 100 * (mean + std), alpha=0.2,
                                color=colour)
            notes = [_draw_baseline(ax, label, baseline["x"], baseline["sets"][name])
                     for label, baseline in baselines.items() if name in baseline["sets"]]
            for k, note in enumerate(n for n in notes if n):
                # Lower right, above the 0 % line, where the curves seldom are at the end.
                ax.text(0.98, 0.08 + 0.14 * k, note[0], transform=ax.transAxes, ha="right",
                        fontsize=7, color=note[1])
            ax.set_title(f"{name} tasks, {MODE_LABELS[mode]}")
            ax.set_xlabel("cumulative adaptation steps")
            ax.set_ylabel("success rate [%]")
            ax.set_ylim(-2, 102)
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def check_baselines(baselines, sets) -> None:
    """Raise ValueError unless ``baselines`` is {label: baseline} as ``success_axes`` takes,
    each naming only task sets among ``sets``."""
    # ValueError, not TypeError: a baselines JSON file of the wrong shape is bad input.
    if not isinstance(baselines, dict):
        raise ValueError(  # noqa: TRY004
            f"baselines must be a dict label -> baseline, got {type(baselines).__name__}")
    for label, baseline in baselines.items():
        if not isinstance(baseline, dict) or not isinstance(baseline.get("sets"), dict):
            raise ValueError(f"baseline {label!r} lacks its 'sets' dict")  # noqa: TRY004
        if baseline.get("x") not in ("episode_steps", "training_env_steps"):
            raise ValueError(f"baseline {label!r}: x {baseline.get('x')!r}, expected "
                             "'episode_steps' or 'training_env_steps'")
        missing = sorted(set(baseline["sets"]) - set(sets))
        if missing:
            raise ValueError(f"baseline {label!r}: task sets {missing} have no panel; "
                             f"the figure's sets are {list(sets)}")


def _draw_baseline(ax, label, x, data):
    """Draw one baseline on a panel; returns (note, colour) for a training-steps one."""
    colour = variant_colour(label)
    if x == "episode_steps":
        success = np.asarray(data, float)
        ax.plot(np.arange(1, success.size + 1), 100 * success, ls="--", color=colour,
                label=f"{label} (one episode)")
        return None
    # Per task, the env steps of the first evaluation at or above the level.
    reached = [env[hits[0]] for env, s in zip(data["env_steps"], data["success"])
               if (hits := np.nonzero(np.asarray(s) >= BASELINE_LEVEL)[0]).size]
    def pct(x):
        return f"{100 * x:.0f} %"

    level = pct(BASELINE_LEVEL)
    if reached:
        note = (f"{label} from scratch reaches {level}\nafter {np.mean(reached):,.0f} "
                f"training env steps ({len(reached)}/{len(data['success'])} tasks)")
    else:
        most = max(max(s) for s in data["success"]) if data["success"] else 0.0
        seen = max((max(e) for e in data["env_steps"] if e), default=0)
        note = (f"{label} from scratch: below {level} (best {pct(most)})\n"
                f"after {seen:,} training env steps")
    return note, colour


TRAINING_COLUMNS = ("train_return", "test_return", "train_success", "test_success")


def training_figure(rows_by_agent: dict[str, list[dict]], path: str,
                    columns=TRAINING_COLUMNS) -> str:
    """Metrics per training iteration, one panel per column any run logged."""
    logged = {k for rows in rows_by_agent.values() for r in rows for k in r}
    columns = [c for c in columns if c in logged] or ["critic_loss"]
    fig, axes = plt.subplots(1, len(columns), figsize=(4.5 * len(columns), 3), squeeze=False)
    for ax, column in zip(axes[0], columns):
        for agent, rows in rows_by_agent.items():
            data = [(r["iteration"], r[column]) for r in rows if column in r]
            if not data:
                continue
            it, value = np.asarray(data).T
            ax.plot(it, value, label=agent, color=variant_colour(agent))
        ax.set_title(column.replace("_", " "))
        ax.set_xlabel("training iteration")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def task_layout_figure(task_sets_mm: dict[str, np.ndarray], path: str, delta_mm: float) -> str:
    """Actual hole offsets of each task set relative to the estimated hole (paper Fig. 6d)."""
    fig, ax = plt.subplots(figsize=(4, 4))
    for name, tasks in task_sets_mm.items():
        tasks = np.asarray(tasks)
        ax.scatter(tasks[:, 0], tasks[:, 1], s=14, label=name)
    ax.add_patch(plt.Rectangle((-delta_mm, -delta_mm), 2 * delta_mm, 2 * delta_mm, fill=False,
                               ls="--", color="gray", label=f"±{delta_mm:g} mm"))
    ax.scatter([0], [0], marker="+", color="k", s=80, label="estimated hole")
    ax.set_xlabel("dx [mm]")
    ax.set_ylabel("dy [mm]")
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
