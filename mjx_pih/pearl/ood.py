"""OOD latent ascent (paper §IV-D): adapt to holes far outside the training range.

Per trial: one exploration episode on z ~ N(0, I) gives the first posterior; then rounds of
N transitions, each step with its own zₙ drawn from the current posterior, followed by Adam
steps on the trial's own copy of the context encoder that minimise

L_OOD = −α₁ Σₙ prob(zₙ)·mₙ + α₂ Σ_d 1/σ_d² + α₃ Σ_d (μ_d − sg(μᵢ,d))²,

μ, σ² the posterior of the copy over the round's N transitions, μᵢ the mean the round's zₙ
were drawn from. The updated copy's posterior over those N transitions (over the exploration
episode with ``posterior_context="explored"``) is the next round's.
Measured deviations, named in OODConfig (docs/decisions.md): ``posterior_context`` infers
L_OOD's posterior from the context the zₙ's posterior came from (at a round's first step
prob(zₙ) is then their sampling density) or always from the exploration episode, and
``prob_form`` puts the log-density or the self-normalised density (the default, measured
best) in the first term in place of the paper's density;
``alpha_2_decay`` lowers the width term's weight round by round.
A trial stops at its first success (its encoder and posterior freeze; later successes do not
count). Tasks × trials run as one ``lax.scan`` over rounds with the encoder copies and their
Adam states batched, so one compile serves any task set of the same size.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from mjx_pih.ood_config import (
    POSTERIOR_CONTEXTS,
    PROB_FORMS,
    OODConfig,
    check_next_mask,
    sample_mask_of,
)
from mjx_pih.pearl.adaptation import NEVER
from mjx_pih.pearl.context import context_features
from mjx_pih.pearl.networks import sample_action
from mjx_pih.pearl.posterior import (
    Gaussian,
    log_density,
    prior,
    product_of_gaussians,
    sample,
)
from mjx_pih.pearl.rollout import MOTION_KEYS, auto_reset, reset_batch, select, transition

__all__ = [
    "OODConfig",
    "OODResult",
    "OODWeights",
    "ood_adapt",
    "ood_loss",
    "optimizer",
    "round_update",
    "round_weights",
    "success_curve",
    "total_steps",
    "weights_of",
]


class OODResult(NamedTuple):
    first_success: jax.Array  # (trials,) step of the first success; adaptation.NEVER if none
    mean_path: jax.Array  # (trials, rounds + 1, latent) posterior mean after exploration, rounds
    variance_path: jax.Array  # (trials, rounds + 1, latent) the same posteriors' variances
    loss_terms: jax.Array  # (trials, rounds, 2, 3) L_OOD's three weighted terms at each round's
    # first and last gradient step: ascent −α₁ Σ prob·m, width α₂ Σ 1/σ², anchor α₃ Σ (μ − μᵢ)²
    success_obs: jax.Array  # (trials, obs) the observation at the first success (0 if none)


class OODWeights(NamedTuple):
    """α₁, α₂, α₃, the learning rate and the baseline (0 or 1) as arrays: traced, so
    ``jax.vmap`` over stacked weights sweeps settings in one program (the other fields of
    OODConfig fix shapes)."""

    alpha_1: jax.Array
    alpha_2: jax.Array
    alpha_3: jax.Array
    alpha_2_decay: jax.Array
    learning_rate: jax.Array
    baseline: jax.Array
    prob_form: jax.Array  # index into PROB_FORMS
    posterior_context: jax.Array  # index into POSTERIOR_CONTEXTS


def _code(config, name: str, choices: tuple[str, ...]):
    """A choice field as its index (an OODConfig's name, or OODWeights' traced code)."""
    value = getattr(config, name)
    return choices.index(value) if isinstance(value, str) else value


def weights_of(config: OODConfig) -> OODWeights:
    """The config's weights, learning rate, baseline and choices as float32 arrays."""
    codes = {"prob_form": _code(config, "prob_form", PROB_FORMS),
             "posterior_context": _code(config, "posterior_context", POSTERIOR_CONTEXTS)}
    return OODWeights(*(jnp.float32(codes.get(f, getattr(config, f, None)))
                        for f in OODWeights._fields))


def round_weights(weights: OODWeights, round_index) -> OODWeights:
    """The weights of round ``round_index`` (may be traced): α₂ · decay^r
    (``OODConfig.alpha_2_at``)."""
    return weights._replace(alpha_2=weights.alpha_2 * weights.alpha_2_decay ** round_index)


def optimizer(config: OODConfig | OODWeights) -> optax.GradientTransformation:
    """Adam on the encoder copy (optax defaults: β = (0.9, 0.999), ε = 1e-8)."""
    return optax.adam(config.learning_rate)


def posterior_of(encoder_apply, encoder_params, context, mask=None) -> Gaussian:
    """Product-of-Gaussians posterior of (n, feat) context features under ``encoder_params``."""
    mean, var = encoder_apply(encoder_params, context)
    return product_of_gaussians(mean, var, mask)


def ood_loss(encoder_params, encoder_apply, context, z, m, anchor_mean,
             config: OODConfig | OODWeights, mask=None, sample_mask=None):
    """L_OOD of one trial's round.

    Args:
      encoder_params: the trial's encoder copy.
      encoder_apply: ``(params, context) -> (mean, variance)`` per transition.
      context: (L, feat) context features the posterior is inferred from (the round's N
        transitions, or another context: ``OODConfig.posterior_context``).
      z: (N, latent) the latent each of the round's transitions acted on.
      m: (N,) their motion towards the hole, on the context's scale.
      anchor_mean: (latent,) μᵢ, the mean the zₙ were drawn from (held fixed).
      config: an OODConfig, or OODWeights (the α, the baseline and prob_form are read).
      mask: optional (L,) weights in {0, 1} of the context's transitions.
      sample_mask: optional (N,) weights of the samples in the first term; defaults to
        ``mask`` when the context is the round's (L = N; another length is refused).
        Masked transitions count in no term.
    Returns:
      (loss, (posterior, terms)) — the scalar L_OOD, the copy's posterior over the context
      and the (3,) weighted terms (ascent, width, anchor) that sum to the loss.
    """
    post = posterior_of(encoder_apply, encoder_params, context, mask)
    sample_mask = sample_mask_of(mask, sample_mask, m.shape[0])
    weight = jnp.ones_like(m) if sample_mask is None else sample_mask
    log_p = log_density(z, post)  # of each zₙ under the current posterior
    # self-normalised: density / Σ density over the round, shifted by the largest log-density
    # so that a posterior far from every zₙ still weighs them (the plain density underflows)
    top = jax.lax.stop_gradient(jnp.max(jnp.where(weight > 0, log_p, -jnp.inf)))
    shifted = weight * jnp.exp(log_p - jnp.where(jnp.isfinite(top), top, 0.0))
    normalised = shifted / jnp.maximum(jnp.sum(shifted), 1e-30)
    form = _code(config, "prob_form", PROB_FORMS)
    # the density's exp only where it is chosen: an unchosen exp that overflows would give
    # 0 · inf = NaN in the gradient
    density = jnp.exp(jnp.where(form == 0, log_p, 0.0))
    prob = jnp.where(form == 0, density, jnp.where(form == 1, log_p, normalised))
    mean_m = jnp.sum(weight * m) / jnp.maximum(jnp.sum(weight), 1.0)
    m = m - config.baseline * mean_m  # the config's bool or a traced 0 / 1
    ascent = -config.alpha_1 * jnp.sum(weight * prob * m)
    width = config.alpha_2 * jnp.sum(1.0 / post.variance)
    anchor = config.alpha_3 * jnp.sum((post.mean - jax.lax.stop_gradient(anchor_mean)) ** 2)
    return ascent + width + anchor, (post, jnp.stack([ascent, width, anchor]))


def round_update(encoder_apply, config: OODConfig, encoder_params, opt_state, context, z, m,
                 anchor_mean, mask=None, weights: OODWeights | None = None, sample_mask=None,
                 next_context=None, next_mask=None):
    """``config.grad_steps`` Adam steps on L_OOD for one trial's round.

    ``weights``: α and learning rate to use instead of the config's (may be traced; without
    them the config's undecayed α₂: ``round_weights`` gives a later round's).
    ``context``/``mask``: what L_OOD's posterior is inferred from (``ood_loss``);
    ``next_context``/``next_mask``: what the returned posterior is inferred from (default:
    the same; with a masked ``context``, a ``next_context`` needs its ``next_mask``). Returns (encoder_params, opt_state, posterior of the updated copy, the (2, 3)
    loss terms at the first and the last step)."""
    check_next_mask(mask, next_context, next_mask)
    weights = config if weights is None else weights
    tx = optimizer(weights)
    grad_fn = jax.value_and_grad(ood_loss, has_aux=True)

    def step(carry, _):
        params, opt = carry
        (_, (_, terms)), grads = grad_fn(params, encoder_apply, context, z, m, anchor_mean,
                                         weights, mask, sample_mask)
        updates, opt = tx.update(grads, opt, params)
        return (optax.apply_updates(params, updates), opt), terms

    (encoder_params, opt_state), terms = jax.lax.scan(
        step, (encoder_params, opt_state), None, length=config.grad_steps)
    if next_context is None:
        next_context, next_mask = context, mask
    post = posterior_of(encoder_apply, encoder_params, next_context, next_mask)
    return encoder_params, opt_state, post, terms[jnp.array([0, -1])]


def ood_adapt(trainer, params, tasks: jax.Array, key: jax.Array, config: OODConfig,
              trials_per_task: int = 1, variant=None,
              weights: OODWeights | None = None) -> OODResult:
    """``trials_per_task`` latent-ascent trials per task; wrap in ``jax.jit``.

    Args:
      trainer: a ``train.make_trainer`` bundle (env, networks, config, scales).
      params: trained params with "encoder" and "policy".
      tasks: (tasks, 3) hole offsets (data: a new set of the same size does not retrace).
      config: the ascent's settings (its budget fixes the number of rounds).
      variant: None for ``trainer.config.variant``, or a context variant's name or code.
      weights: α and learning rate instead of the config's; traced, so ``jax.vmap`` over
        stacked OODWeights runs a sweep in one compile.
    """
    env, pearl, scales = trainer.env, trainer.config, trainer.scales
    if not pearl.use_context:
        raise ValueError("the latent ascent needs an agent with a context encoder "
                         "(PearlConfig.use_context=False has none)")
    variant = pearl.variant if variant is None else variant
    motion_key = MOTION_KEYS[pearl.motion_source]
    explore = env.config.episode_length
    rounds = config.rounds(explore)
    env_tasks = jnp.repeat(jnp.asarray(tasks, jnp.float32), trials_per_task, axis=0)
    n = env_tasks.shape[0]
    encoder_apply = trainer.networks.encoder.apply
    policy = functools.partial(trainer.networks.policy.apply, params["policy"])

    def features(t):
        return context_features(variant, t, scales["obs"], scales["signal"])

    def env_step(state, z, key, t, found, first):
        """One step of every trial on its z; ``found`` = (first success step, its obs) gets
        the trials that succeed for the first time at cumulative step t."""
        first_success, success_obs = found
        mean, log_std = policy(state.obs * scales["obs"], z)
        action, _ = sample_action(key, mean, log_std)
        nxt = jax.vmap(env.step)(state, action)
        solved = (nxt.info["success"] > 0) & (first_success == NEVER)
        found = (jnp.where(solved, t, first_success),
                 jnp.where(solved[:, None], nxt.obs, success_obs))
        return auto_reset(first, nxt), found, transition(state, action, nxt, motion_key)

    k_reset, k_prior, k_explore, k_rounds = jax.random.split(key, 4)
    first = reset_batch(env, k_reset, env_tasks)

    # Exploration: one episode on z ~ prior, then the first posterior with the trained encoder.
    z_prior = sample(k_prior, prior(pearl.latent_size, (n,)))

    def explore_body(carry, inputs):
        state, found = carry
        t, k = inputs
        state, found, step = env_step(state, z_prior, k, t, found, first)
        return (state, found), step

    found = (jnp.full((n,), NEVER, jnp.int32), jnp.zeros_like(first.obs))
    (state, found), explored = jax.lax.scan(
        explore_body, (first, found),
        (jnp.arange(1, explore + 1), jax.random.split(k_explore, explore)))
    explored = jax.tree.map(lambda x: jnp.moveaxis(x, 0, 1), explored)  # (n, steps, ...)
    # Contexts padded to one length L with a mask: the exploration's and the rounds' differ.
    length = max(explore, config.samples)

    def padded(ctx):
        pad = length - ctx.shape[1]
        mask = jnp.concatenate([jnp.ones(ctx.shape[:2]), jnp.zeros((n, pad))], axis=1)
        return jnp.pad(ctx, ((0, 0), (0, pad), (0, 0))), mask

    # the context whose posterior the next round samples from (posterior_context)
    sampled, sampled_mask = padded(features(explored))
    post = jax.vmap(posterior_of, (None, None, 0, 0))(encoder_apply, params["encoder"],
                                                      sampled, sampled_mask)
    code = jnp.asarray(_code(config if weights is None else weights, "posterior_context",
                             POSTERIOR_CONTEXTS))
    # Each trial its own encoder copy and Adam state.
    encoders = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), params["encoder"])
    opt_states = jax.vmap(optimizer(config).init)(encoders)
    weights = weights_of(config) if weights is None else weights

    def round_body(carry, inputs):
        state, encoders, opt_states, post, found, sampled, sampled_mask = carry
        r, k = inputs
        k_z, k_a = jax.random.split(k)

        def collect_body(carry, inputs):
            state, found = carry
            j, kz, ka = inputs
            z = sample(kz, post)  # a fresh zₙ per step, as the loss pairs each zₙ with its mₙ
            t = explore + r * config.samples + j + 1
            state, found, step = env_step(state, z, ka, t, found, first)
            return (state, found), (step, z)

        (state, found), (trans, z) = jax.lax.scan(
            collect_body, (state, found),
            (jnp.arange(config.samples), jax.random.split(k_z, config.samples),
             jax.random.split(k_a, config.samples)))
        trans, z = jax.tree.map(lambda x: jnp.moveaxis(x, 0, 1), (trans, z))
        m = trans.motion * scales["signal"]
        fresh, fresh_mask = padded(features(trans))
        # L_OOD's posterior: the round's new transitions ("round", the paper) or the context
        # the zₙ's posterior came from; the next posterior: the new ones but for "explored"
        loss_ctx, loss_mask = select(code == 0, (fresh, fresh_mask), (sampled, sampled_mask))
        next_ctx, next_mask = select(code == 2, (sampled, sampled_mask), (fresh, fresh_mask))
        update = jax.vmap(functools.partial(round_update, encoder_apply, config,
                                            weights=round_weights(weights, r)))
        new_encoders, new_opt, new_post, terms = update(
            encoders, opt_states, loss_ctx, z, m, post.mean, loss_mask,
            sample_mask=jnp.ones(z.shape[:2]), next_context=next_ctx, next_mask=next_mask)
        active = found[0] == NEVER  # a solved trial keeps what it had
        encoders, opt_states, post, sampled, sampled_mask = select(
            active, (new_encoders, new_opt, new_post, next_ctx, next_mask),
            (encoders, opt_states, post, sampled, sampled_mask))
        return (state, encoders, opt_states, post, found, sampled, sampled_mask), (post, terms)

    (_, _, _, _, (first_success, success_obs), _, _), (posts, terms) = jax.lax.scan(
        round_body, (state, encoders, opt_states, post, found, sampled, sampled_mask),
        (jnp.arange(rounds), jax.random.split(k_rounds, rounds)))
    mean_path = jnp.concatenate([post.mean[:, None], jnp.moveaxis(posts.mean, 0, 1)], axis=1)
    var_path = jnp.concatenate([post.variance[:, None], jnp.moveaxis(posts.variance, 0, 1)],
                               axis=1)
    return OODResult(first_success, mean_path, var_path, jnp.moveaxis(terms, 0, 1),
                     success_obs)


def total_steps(config: OODConfig, explore_steps: int) -> int:
    """Cumulative steps of the whole loop (``OODConfig.total_steps``)."""
    return config.total_steps(explore_steps)


def success_curve(result: OODResult, steps: int) -> jax.Array:
    """Success rate after k = 1..steps cumulative steps, over all trials of ``result``."""
    k = jnp.arange(1, steps + 1)
    return jnp.mean(result.first_success[None, :] <= k[:, None], axis=1)
