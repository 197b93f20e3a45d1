"""Task sets: actual hole offsets (dx, dy) and yaw error dθ relative to the estimated hole.

A task set is a float32 array of shape ``(n_tasks, 3)`` holding ``(dx [m], dy [m], dθ [rad])``
(dθ = 0 in the position variant). Sets are built on the host, deterministically from a seed,
and passed to the env as data, so one compiled step serves any set.
"""

from __future__ import annotations

import sys

import numpy as np

from mjx_pih.env_config import EnvConfig

MM = 1e-3
TASK_DIM = 3

# Seed streams, so that train / test / OOD sets from one seed never share draws.
_TRAIN, _TEST, _OOD, _OOD_ADAPT = 0, 1, 2, 3


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream])


def _yaw(config: EnvConfig, rng: np.random.Generator, n: int) -> np.ndarray:
    if not config.orientation:
        return np.zeros(n)
    return np.deg2rad(rng.uniform(-config.yaw_range_deg, config.yaw_range_deg, n))


def _in_distribution(config: EnvConfig, n: int, seed: int, stream: int) -> np.ndarray:
    rng = _rng(seed, stream)
    xy = rng.uniform(-config.train_offset_mm, config.train_offset_mm, (n, 2)) * MM
    return np.column_stack([xy, _yaw(config, rng, n)]).astype(np.float32)


def _stratified(config: EnvConfig, n: int, seed: int, stream: int) -> np.ndarray:
    """``n`` offsets, one per cell of a near-square grid over [-δ, δ]², uniform in its cell.

    The grid has ⌈√n⌉ columns and just enough rows; when it has spare cells, a random
    subset of n cells is used. Yaw (orientation variant) is stratified the same way in n bins.
    """
    rng = _rng(seed, stream)
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    cells = rng.permutation(cols * rows)[:n]
    unit = (np.column_stack([cells % cols, cells // cols]) + rng.uniform(0.0, 1.0, (n, 2)))
    xy = (2.0 * unit / np.array([cols, rows]) - 1.0) * config.train_offset_mm * MM
    yaw = np.zeros(n)
    if config.orientation:
        bins = (rng.permutation(n) + rng.uniform(0.0, 1.0, n)) / n
        yaw = np.deg2rad((2.0 * bins - 1.0) * config.yaw_range_deg)
    return np.column_stack([xy, yaw]).astype(np.float32)


TASK_LAYOUTS = ("stratified", "uniform")


def training_tasks(config: EnvConfig, n: int, seed: int = 0,
                   layout: str = "stratified") -> np.ndarray:
    """``n`` training tasks with offsets in [-δ, δ]² (δ = config.train_offset_mm).

    ``layout="stratified"`` (default) puts one task in each cell of a grid over the square,
    so that few tasks still cover it: 8 uniform draws can leave half of it empty, and test
    holes there fail (``benchmarks/README.md``, deployment). Every task is still uniform
    within its cell. ``"uniform"``: i.i.d. uniform draws (runs before this option existed).
    """
    n = _positive(n)
    if layout == "stratified":
        return _stratified(config, n, seed, _TRAIN)
    if layout == "uniform":
        return _in_distribution(config, n, seed, _TRAIN)
    raise ValueError(f"unknown task layout {layout!r}; expected one of {TASK_LAYOUTS}")


def test_tasks(config: EnvConfig, n: int, seed: int = 0) -> np.ndarray:
    """``n`` in-distribution test tasks: same distribution as training, other draws."""
    return _in_distribution(config, _positive(n), seed, _TEST)


test_tasks.__test__ = False  # a task-set builder, not a pytest test


def ood_tasks(
    config: EnvConfig, n: int, seed: int = 0, low_mm: float = 5.0, high_mm: float = 8.0
) -> np.ndarray:
    """``n`` out-of-distribution tasks with max(|dx|, |dy|) uniform in [low_mm, high_mm].

    The max-norm keeps every task outside the training square [-δ, δ]² when low_mm > δ.
    """
    if not config.train_offset_mm < low_mm <= high_mm <= config.max_offset_mm:
        raise ValueError(
            f"OOD range must satisfy train_offset_mm={config.train_offset_mm} < low_mm <= "
            f"high_mm <= max_offset_mm={config.max_offset_mm}; got [{low_mm}, {high_mm}]")
    rng = _rng(seed, _OOD)
    n = _positive(n)
    radius = rng.uniform(low_mm, high_mm, n)
    along = rng.uniform(-1.0, 1.0, n) * radius
    side = rng.integers(0, 4, n)  # which side of the square ring: +x, -x, +y, -y
    sign = np.where(side % 2 == 0, 1.0, -1.0)
    dx = np.where(side < 2, sign * radius, along)
    dy = np.where(side < 2, along, sign * radius)
    return np.column_stack([dx * MM, dy * MM, _yaw(config, rng, n)]).astype(np.float32)


def ood_adaptation_tasks(
    config: EnvConfig,
    radii_mm: tuple[float, ...] = (10.0, 20.0, 30.0, 40.0),
    per_radius: int = 4,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Tasks at Euclidean offsets ``radii_mm`` from the estimated hole, random directions.

    A radius must pass the training square's corner (``train_offset_mm``·√2), so that no
    direction lands a hole inside the training distribution.

    Returns:
      tasks: ``(len(radii_mm) * per_radius, 3)``.
      radius_mm: ``(len(radii_mm) * per_radius,)`` the radius of each task.
    """
    radii = np.asarray(radii_mm, dtype=np.float64)
    corner = config.train_offset_mm * np.sqrt(2.0)
    if not np.all((radii > corner) & (radii <= config.max_offset_mm)):  # NaN too
        raise ValueError(
            f"OOD adaptation radii must lie in ({corner:.2f}, {config.max_offset_mm}] mm "
            f"(beyond the ±{config.train_offset_mm} mm training square's corner, within "
            f"max_offset_mm); got {radii_mm}")
    rng = _rng(seed, _OOD_ADAPT)
    radius = np.repeat(radii, _positive(per_radius))
    angle = rng.uniform(0.0, 2 * np.pi, radius.size)
    tasks = np.column_stack([
        radius * np.cos(angle) * MM, radius * np.sin(angle) * MM,
        _yaw(config, rng, radius.size)])
    return tasks.astype(np.float32), radius.astype(np.float32)


def check_tasks(config: EnvConfig, tasks) -> np.ndarray:
    """Validate a concrete task set on the host; returns it as float32 ``(n, 3)``.

    Raises:
      ValueError: wrong shape, non-finite values, an offset beyond ``config.max_offset_mm``
        (the plate would not cover it), or a yaw error in the position variant.
    """
    tasks = np.asarray(tasks, dtype=np.float32)
    if tasks.ndim != 2 or tasks.shape[1] != TASK_DIM:
        raise ValueError(f"tasks must have shape (n_tasks, {TASK_DIM}), got {tasks.shape}")
    if not np.all(np.isfinite(tasks)):
        raise ValueError("tasks contain non-finite values")
    worst = float(np.max(np.abs(tasks[:, :2]), initial=0.0)) / MM
    if worst > config.max_offset_mm * (1 + 1e-5):
        raise ValueError(
            f"a task's hole offset of {worst:.2f} mm lies beyond max_offset_mm="
            f"{config.max_offset_mm} (the plate is not built for it; raise max_offset_mm)")
    if not config.orientation and np.any(tasks[:, 2] != 0):
        raise ValueError("tasks carry a yaw error but the env variant is 'position'")
    if np.any(np.abs(tasks[:, 2]) >= np.pi / 4):
        raise ValueError("a task's yaw error is >= 45° (the square hole is 90° symmetric)")
    reach = plate_reach_mm(config, tasks)
    solid = config.plate_half_extent_mm - config.plate_margin_mm
    if np.any(reach > solid * (1 + 1e-5)):
        i = int(np.argmax(reach))
        raise ValueError(
            f"task {i} (yaw {np.degrees(tasks[i, 2]):.1f}°) puts the peg {reach[i]:.2f} mm "
            f"from the turned plate's centre, past its solid {solid:.2f} mm (yaw beyond "
            f"yaw_range_deg={config.yaw_range_deg}?); raise max_offset_mm or the yaw range")
    return tasks


def plate_reach_mm(config: EnvConfig, tasks: np.ndarray) -> np.ndarray:
    """How far the peg's footprint at the start reaches from the hole plate's centre along
    the plate's own axes (the plate turns with the task's yaw), per task, mm."""
    dx, dy, yaw = (tasks[:, i].astype(np.float64) for i in range(3))
    c, s = np.abs(np.cos(yaw)), np.abs(np.sin(yaw))
    # the start (the origin) in the plate's frame: R(-yaw) · (-d)
    along = np.maximum(np.abs(np.cos(yaw) * dx + np.sin(yaw) * dy),
                       np.abs(-np.sin(yaw) * dx + np.cos(yaw) * dy)) / MM
    return along + config.peg_size_mm / 2 * (c + s)


def check_batch(config, tasks):
    """``check_tasks`` where it can run: a concrete task set of the peg-in-hole env.

    Entry points that build a batch of envs call it on the host. Traced task sets (inside
    ``jit`` / ``vmap``) and tasks of other envs (``config`` not an EnvConfig, e.g. the probe)
    pass through unchanged, so a traced call compiles as before.

    Returns:
      ``tasks``, unchanged.

    Raises:
      ValueError: see ``check_tasks``.
    """
    jax = sys.modules.get("jax")  # no jax imported: no tracer (the robot side stays jax-free)
    traced = jax is not None and isinstance(tasks, jax.core.Tracer)
    if isinstance(config, EnvConfig) and not traced:
        check_tasks(config, tasks)
    return tasks


def _positive(n: int) -> int:
    if int(n) < 1:
        raise ValueError(f"number of tasks must be >= 1, got {n}")
    return int(n)
