"""Adaptation to a task from its own context (paper §V-A), as one batched, jitted rollout.

* trajectory-based: the first trajectory uses z ~ prior; after each trajectory ends
  (success or episode length) the posterior is recomputed from all context so far and z
  resampled;
* single-transition: the posterior is recomputed (and z resampled) after every step.

``prior_segment=k`` (trajectory-based only) draws a new z from the prior every k steps of the
first trajectory, so that trajectory explores k-step legs towards several places, not one
line; the posterior still comes after the trajectory. A deviation from PEARL's one z per
trajectory, measured in ``benchmarks.trajectory_budget`` (docs/decisions.md, "Prior
trajectory in segments").

Actions are sampled from the policy by default, as in collection; ``deterministic=True`` takes
its mean. Measured on CPSH (``benchmarks/results/archive/train_pearl_mp_cpu_kl0001.json``): the same
MP agent succeeds in 79 % of training-task trials with sampled actions and 7.5 % with its
mean — a deterministic policy pressing on one spot of the plate repeats itself, while
sampling keeps probing. Every trial's first success step is returned,
so success rate against cumulative adaptation steps is ``mean(first_success <= k)``.

``context_source="force"`` adapts with the distilled F/T encoder (``params["force_encoder"]``,
``mjx_pih.pearl.distill``) on the alternative context (o, a, o′, f) instead of the m encoder
on (o, a, o′, m).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_pih.deploy.runner import check_prior_segment
from mjx_pih.pearl.context import context_features
from mjx_pih.pearl.force_context import (
    FORCE_ENCODER,
    check_context_source,
    force_context,
    force_features,
    force_scale,
)
from mjx_pih.pearl.networks import sample_action
from mjx_pih.pearl.posterior import prior, product_of_gaussians, sample
from mjx_pih.pearl.rollout import MOTION_KEYS, auto_reset, reset_batch, transition
from mjx_pih.tasks import check_batch

MODES = ("single", "trajectory")
# first_success of a trial that never succeeded: past any step count, so a success curve
# asked for more steps than were run cannot count it
NEVER = 2**31 - 1


class AdaptationResult(NamedTuple):
    first_success: jax.Array  # (trials,) cumulative step of the first success; NEVER if none
    posterior_updates: jax.Array  # (trials,) how often the posterior was recomputed
    returns: jax.Array  # (trials,) sum of rewards r over all (counted) steps
    posterior_std: jax.Array  # (trials, latent) σ of the last posterior (1: the prior)
    trajectories_done: jax.Array  # (trials,) trajectories (episodes) ended


def adapt(trainer, params, tasks: jax.Array, key: jax.Array, steps: int, mode: str,
          trials_per_task: int = 1, deterministic=False, variant=None,
          trajectories: int | None = None,
          context_source: str = "motion", prior_segment: int | None = None) -> AdaptationResult:
    """Run ``trials_per_task`` adaptation trials of ``steps`` cumulative steps per task.

    ``variant``: None for ``trainer.config.variant``, or a context variant's name or code
    (``context.variant_code``, may be traced: one compile evaluates OP, MP and MR).
    ``trajectories``: a trial ends once that many trajectories (episodes: success or
    episode length) have ended — later steps add no context, no posterior, no return and
    no success; None: all ``steps`` count. ``steps`` ≥ trajectories · episode length lets
    every trial reach its last trajectory's end.
    ``context_source``: 'motion' (the variant's context, ``params["encoder"]``) or 'force'
    (f in place of m, ``params["force_encoder"]``).
    ``prior_segment``: trajectory mode, a new z ~ prior every that many steps of the first
    trajectory (None: one z, PEARL's)."""
    variant = trainer.config.variant if variant is None else variant
    tasks = check_batch(trainer.env.config, tasks)  # bad input named before anything else
    if mode not in MODES:
        raise ValueError(f"unknown adaptation mode {mode!r}; expected one of {MODES}")
    if trajectories is not None and trajectories < 1:
        raise ValueError(f"trajectories must be >= 1 or None, got {trajectories}")
    check_prior_segment(prior_segment, mode)
    use_force = check_context_source(context_source) == "force"
    if use_force and FORCE_ENCODER not in params:
        raise ValueError(f"context_source='force' needs params[{FORCE_ENCODER!r}] "
                         "(mjx_pih.pearl.distill)")
    encoder_params = params[FORCE_ENCODER if use_force else "encoder"]
    # Only the peg-in-hole env has an F/T sensor (the probe envs' configs have no servo).
    ft_scale = force_scale(trainer.env.config) if use_force else None
    env, config, scales = trainer.env, trainer.config, trainer.scales
    motion_key = MOTION_KEYS[config.motion_source]
    env_tasks = jnp.repeat(jnp.asarray(tasks, jnp.float32), trials_per_task, axis=0)
    n = env_tasks.shape[0]
    k_reset, k_z, k_scan = jax.random.split(key, 3)
    first = reset_batch(env, k_reset, env_tasks)
    # The encoder is per transition: each step's factor is computed once and kept.
    latent = config.latent_size
    factors = (jnp.zeros((n, steps, latent)), jnp.ones((n, steps, latent)))
    z = sample(k_z, prior(config.latent_size, (n,)))
    if not config.use_context:  # SAC / no-context baseline: z is always 0
        z = jnp.zeros_like(z)
    zeros = jnp.zeros((n,), jnp.int32)

    def body(carry, inputs):
        state, (f_mean, f_var), mask, z, first_success, updates, returns, post_var, ended = carry
        t, k = inputs
        active = jnp.ones((n,), bool) if trajectories is None else ended < trajectories
        k_z, k_a = jax.random.split(k)
        mean, log_std = trainer.networks.policy.apply(params["policy"],
                                                      state.obs * scales["obs"], z)
        # A where, not an if: ``deterministic`` may be traced (one compile for both).
        action = jnp.where(deterministic, jnp.tanh(mean), sample_action(k_a, mean, log_std)[0])
        nxt = jax.vmap(env.step)(state, action)
        if use_force:
            features = force_features(force_context(state, action, nxt), scales["obs"],
                                      ft_scale)
        else:
            features = context_features(variant, transition(state, action, nxt, motion_key),
                                        scales["obs"], scales["signal"])
        new_mean, new_var = trainer.networks.encoder.apply(encoder_params, features)
        f_mean, f_var = f_mean.at[:, t].set(new_mean), f_var.at[:, t].set(new_var)
        mask = mask.at[:, t].set(active.astype(mask.dtype))
        update = jnp.ones((n,), bool) if mode == "single" else nxt.done > 0
        update = update & config.use_context & active
        post = product_of_gaussians(f_mean, f_var, mask)
        z = jnp.where(update[:, None], sample(k_z, post), z)
        if prior_segment is not None:  # (a Python branch: the default draws stay as they were)
            redraw = prior_redraw(t, ended, update, prior_segment) & config.use_context
            z = jnp.where(redraw[:, None],
                          sample(jax.random.fold_in(k_z, 1), prior(latent, (n,))), z)
        post_var = jnp.where(update[:, None], post.variance, post_var)
        solved = (nxt.info["success"] > 0) & (first_success == NEVER) & active
        first_success = jnp.where(solved, t + 1, first_success)
        ended = ended + ((nxt.done > 0) & active).astype(jnp.int32)
        carry = (auto_reset(first, nxt), (f_mean, f_var), mask, z, first_success,
                 updates + update.astype(jnp.int32), returns + jnp.where(active, nxt.reward, 0),
                 post_var, ended)
        return carry, None

    init = (first, factors, jnp.zeros((n, steps)), z, jnp.full((n,), NEVER, jnp.int32),
            zeros, jnp.zeros((n,)), jnp.ones((n, latent)), zeros)
    (_, _, _, _, first_success, updates, returns, post_var, ended), _ = jax.lax.scan(
        body, init, (jnp.arange(steps), jax.random.split(k_scan, steps)))
    return AdaptationResult(first_success, updates, returns, jnp.sqrt(post_var), ended)


def prior_redraw(t, ended, update, prior_segment: int):
    """Whether step ``t`` (0-based, cumulative) draws a new z ~ prior: after every
    ``prior_segment``-th move of the first trajectory (``ended == 0`` trajectories ended
    before this step), never on a step whose posterior update draws z anyway."""
    return (ended == 0) & ((t + 1) % prior_segment == 0) & ~update


def success_curve(result: AdaptationResult, steps: int) -> jax.Array:
    """Success rate after k = 1..steps cumulative adaptation steps."""
    k = jnp.arange(1, steps + 1)
    return jnp.mean(result.first_success[None, :] <= k[:, None], axis=1)
