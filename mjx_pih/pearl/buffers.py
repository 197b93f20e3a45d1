"""Per-task replay buffers on device: leaves shaped (tasks, capacity, ...), one shared cursor.

Every task receives the same number of transitions per iteration (all tasks collect at
once), so one insert position and one size serve all tasks.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class TaskBuffers(NamedTuple):
    data: Any  # pytree, leaves (tasks, capacity, ...)
    insert: jax.Array  # () next write position
    size: jax.Array  # () filled entries per task


def init(example: Any, num_tasks: int, capacity: int) -> TaskBuffers:
    """Empty buffers shaped after ``example`` (a pytree of one transition's leaves)."""
    data = jax.tree.map(
        lambda x: jnp.zeros((num_tasks, capacity, *jnp.shape(x)), jnp.asarray(x).dtype),
        example)
    return TaskBuffers(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def filled(data: Any) -> TaskBuffers:
    """Buffers holding exactly ``data`` (leaves (tasks, n, ...)): full, next write at 0."""
    n = jax.tree.leaves(data)[0].shape[1]
    return TaskBuffers(data, jnp.zeros((), jnp.int32), jnp.full((), n, jnp.int32))


def capacity(buffers: TaskBuffers) -> int:
    return jax.tree.leaves(buffers.data)[0].shape[1]


def add(buffers: TaskBuffers, batch: Any) -> TaskBuffers:
    """Append ``batch`` (leaves (tasks, n, ...)) to every task's ring buffer."""
    cap = capacity(buffers)
    n = jax.tree.leaves(batch)[0].shape[1]
    if n > cap:
        raise ValueError(f"adding {n} transitions to a buffer of capacity {cap}")
    positions = (buffers.insert + jnp.arange(n)) % cap
    data = jax.tree.map(lambda d, x: d.at[:, positions].set(x), buffers.data, batch)
    return TaskBuffers(data, (buffers.insert + n) % cap, jnp.minimum(buffers.size + n, cap))


def sample(buffers: TaskBuffers, key: jax.Array, task_ids: jax.Array, n: int) -> Any:
    """``n`` uniform draws from each of the tasks ``task_ids``: leaves (len(task_ids), n, ...)."""
    idx = jax.random.randint(key, (task_ids.shape[0], n), 0, jnp.maximum(buffers.size, 1))
    return jax.tree.map(lambda d: d[task_ids[:, None], idx], buffers.data)


def sample_window(buffers: TaskBuffers, key: jax.Array, task_ids: jax.Array,
                  window: int) -> Any:
    """One aligned run of ``window`` consecutive entries per task (entries
    ``k · window … (k + 1) · window − 1``, k uniform over the full runs): one env's
    collection window when every env wrote ``window`` steps in a row."""
    runs = jnp.maximum(buffers.size // window, 1)
    start = jax.random.randint(key, (task_ids.shape[0], 1), 0, runs) * window
    idx = start + jnp.arange(window)
    return jax.tree.map(lambda d: d[task_ids[:, None], idx], buffers.data)
