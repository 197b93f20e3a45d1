"""Batched episodes of a z-conditioned policy on a task-as-data env, with auto-reset.

The env needs the PegInHoleEnv interface: ``reset_task(key, task)``, ``step(state, action)``
and ``state.info`` holding ``success`` and the motion-towards-the-hole keys.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from mjx_pih.pearl.context import Transition
from mjx_pih.pearl.networks import sample_action

MOTION_KEYS = {"privileged": "motion_to_hole", "camera": "camera_motion_to_hole"}


def select(mask: jax.Array, on_true: Any, on_false: Any) -> Any:
    """Per-env ``where`` over two batched pytrees (mask shape (batch,))."""
    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)

    return jax.tree.map(pick, on_true, on_false)


def auto_reset(first, state):
    """Envs whose episode ended restart from their first state (brax AutoResetWrapper)."""
    restarted = select(state.done > 0, first, state)
    info = dict(restarted.info, rng=state.info["rng"])
    return restarted.replace(info=info)


def transition(state, action, next_state, motion_key: str) -> Transition:
    return Transition(obs=state.obs, action=action, reward=next_state.reward,
                      motion=next_state.info[motion_key], next_obs=next_state.obs,
                      done=next_state.info["success"])


def nonfinite_reset(state) -> jax.Array:
    """Whether each env's last step restarted after a physics blow-up (the env's
    ``nonfinite_reset`` metric; 0 for an env without one)."""
    return state.metrics.get("nonfinite_reset", jnp.zeros_like(state.info["success"]))


def reset_batch(env, key: jax.Array, tasks: jax.Array):
    return jax.vmap(env.reset_task)(jax.random.split(key, tasks.shape[0]), tasks)


def policy_rollout(env, policy, first, z, keys: jax.Array, motion_key: str,
                   obs_scale, constrain=lambda state: state):
    """One step per key of every env acting on its own fixed z with actions sampled from
    ``policy(obs · obs_scale, z) -> (mean, log_std)``, auto-resetting to ``first``.
    ``constrain`` is applied to every stepped state (a sharding constraint). Returns the
    transitions, the success flags and the physics blow-up restarts (``nonfinite_reset``),
    leaves (steps, envs, ...)."""
    def body(state, k):
        mean, log_std = policy(state.obs * obs_scale, z)
        action, _ = sample_action(k, mean, log_std)
        nxt = constrain(jax.vmap(env.step)(state, action))
        return auto_reset(first, nxt), (transition(state, action, nxt, motion_key),
                                        nxt.info["success"], nonfinite_reset(nxt))

    _, out = jax.lax.scan(body, first, keys)
    return out
