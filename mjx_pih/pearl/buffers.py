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


def sample_flagged(buffers: TaskBuffers, flags: jax.Array, key: jax.Array,
                   task_ids: jax.Array, n: int) -> tuple[Any, jax.Array]:
    """Up to ``n`` distinct uniform draws from the filled entries whose ``flags`` (tasks,
    capacity) are set, per task of ``task_ids``: (data with leaves (len(task_ids), n', ...),
    mask (len(task_ids), n') of the entries drawn), n' = min(n, capacity); a task with fewer
    flagged entries than n' has its mask's tail unset."""
    shape = jax.tree.leaves(buffers.data)[0].shape[:2]
    if flags.shape != shape:
        raise ValueError(f"flags of shape {flags.shape}, the buffers hold (tasks, capacity) "
                         f"{shape}")
    n = min(n, capacity(buffers))
    ok = flags[task_ids] & (jnp.arange(flags.shape[1]) < buffers.size)
    order = jnp.where(ok, jax.random.uniform(key, ok.shape), 2.0)  # unflagged sort last
    idx = jnp.argsort(order, axis=1)[:, :n]
    mask = jnp.arange(n) < jnp.sum(ok, axis=1, keepdims=True)
    return jax.tree.map(lambda d: d[task_ids[:, None], idx], buffers.data), mask


def sample_window(buffers: TaskBuffers, key: jax.Array, task_ids: jax.Array,
                  window: int) -> Any:
    """One aligned run of ``window`` consecutive entries per task (entries
    ``k · window … (k + 1) · window − 1``, k uniform over the full runs): one env's
    collection window when every env wrote ``window`` steps in a row."""
    runs = jnp.maximum(buffers.size // window, 1)
    start = jax.random.randint(key, (task_ids.shape[0], 1), 0, runs) * window
    idx = start + jnp.arange(window)
    return jax.tree.map(lambda d: d[task_ids[:, None], idx], buffers.data)


WINDOW, PREFIX, POOLED = 0, 1, 2  # the context kinds, as config.CONTEXT_KINDS orders them


def sample_mixed(buffers: TaskBuffers, key: jax.Array, task_ids: jax.Array,
                 mix: jax.Array, window: int, context_batch: int):
    """Per task one context of a kind drawn with probabilities ``mix`` (window, prefix,
    pooled), all in one static shape of n = max(window, context_batch) entries and a mask.

    * window: the aligned run ``sample_window`` takes, its ``window`` entries kept;
    * prefix: ``n`` consecutive entries from an aligned run's start (wrapping over the filled
      entries, so past one env's window into the next), the first k kept, k uniform in
      1 … context_batch;
    * pooled: ``n`` uniform draws, the first ``context_batch`` kept.

    ``mix`` may be traced (it need not be normalised; a zero never draws its kind).
    Returns (data with leaves (len(task_ids), n, ...), mask (len(task_ids), n) bool,
    kind (len(task_ids),) int32).
    """
    n = max(window, context_batch)
    tasks = task_ids.shape[0]
    k_kind, k_start, k_pool, k_len = jax.random.split(key, 4)
    mix = jnp.asarray(mix, jnp.float32)
    kind = jax.random.categorical(k_kind, jnp.log(mix), shape=(tasks,)).astype(jnp.int32)
    size = jnp.maximum(buffers.size, 1)
    runs = jnp.maximum(buffers.size // window, 1)
    start = jax.random.randint(k_start, (tasks, 1), 0, runs) * window
    consecutive = (start + jnp.arange(n)) % size
    pooled = jax.random.randint(k_pool, (tasks, n), 0, size)
    idx = jnp.where((kind == POOLED)[:, None], pooled, consecutive)
    prefix = jax.random.randint(k_len, (tasks,), 1, context_batch + 1)
    kept = jnp.select([kind == WINDOW, kind == PREFIX], [window, prefix], context_batch)
    mask = jnp.arange(n)[None, :] < kept[:, None]
    data = jax.tree.map(lambda d: d[task_ids[:, None], idx], buffers.data)
    return data, mask, kind
