"""Fully jitted PEARL meta-training: ``make_trainer`` returns pure ``init`` and ``iteration``.

One iteration = collection for all training tasks at once (z ~ prior, then z ~ posterior;
or both in one scan with ``concurrent_collection``) followed by ``grad_steps`` updates, all
inside one ``jit``; ``sgd_step`` is scanned as in
brax's SAC. Seeds are a batch: ``jax.vmap(iteration)`` over stacked states trains several
seeds with one compile. The host loop (``loop.run``) only logs, evaluates and checkpoints.

``make_trainer`` composes three pieces, each built for one set of modes: the collection
(``make_collector``: which z the envs act on and their episodes; ``make_collection``: the
sequential or the concurrent order of one iteration's episodes), and the update
(``make_update``: one gradient step, the SAC form's targets chosen once).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_pih import tasks as tasks_lib
from mjx_pih.pearl import buffers
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.context import Transition, context_features, context_size, reward_signal
from mjx_pih.pearl.losses import make_losses
from mjx_pih.pearl.networks import make_networks
from mjx_pih.pearl.posterior import sample
from mjx_pih.pearl.rollout import MOTION_KEYS, policy_rollout, reset_batch


class TrainingState(NamedTuple):
    params: dict[str, Any]  # encoder, policy, q (and v in the V-network form)
    target_q: Any  # target twin Q ({} in the V-network form)
    target_v: Any  # target V ({} in the target-Q form)
    log_alpha: jax.Array
    opt_critic: Any  # over {"encoder", "q"}
    opt_policy: Any
    opt_alpha: Any
    opt_value: Any  # over params["v"] ({} in the target-Q form)
    rl_buffer: buffers.TaskBuffers
    encoder_buffer: buffers.TaskBuffers
    key: jax.Array
    env_steps: jax.Array
    grad_steps: jax.Array


class Hyper(NamedTuple):
    """Hyperparameters that may be traced, so ``jax.vmap(iteration)(states, codes, hypers)``
    trains a grid of them (× seeds) in one compile. ``hyper_of`` gives a config's values."""

    kl_weight: jax.Array  # () weight of the KL term in the encoder loss
    context_mix: jax.Array  # (3,) probabilities of the context kinds ("mixed" sampling)


def hyper_of(config: PearlConfig) -> Hyper:
    """``config``'s values of the traceable hyperparameters."""
    return Hyper(jnp.asarray(config.kl_weight, jnp.float32),
                 jnp.asarray(config.context_mix, jnp.float32))


def stack_hypers(configs) -> Hyper:
    """The ``Hyper`` of several configs, stacked on a leading axis (one row per run)."""
    return jax.tree.map(lambda *x: jnp.stack(x), *[hyper_of(c) for c in configs])


class Trainer(NamedTuple):
    init: Any  # key -> TrainingState
    iteration: Any  # (TrainingState, variant code, Hyper; None: config's) -> (state, metrics)
    update: Any  # (TrainingState, key, variant code, Hyper; None: config's) -> (state, metrics)
    networks: Any
    scales: dict[str, Any]  # obs: (obs,) per-dimension; signal, reward: floats
    config: PearlConfig
    env: Any
    bellman_target: Any  # the critic's soft Bellman target (losses.make_losses), for analysis


def task_mesh(devices=None) -> jax.sharding.Mesh:
    """A 1-D mesh over ``devices`` (default: all local devices) whose axis shards tasks."""
    devices = jax.local_devices() if devices is None else devices
    return jax.sharding.Mesh(np.asarray(devices), ("tasks",))


def input_scales(obs_units, unit: float, config: PearlConfig) -> dict[str, Any]:
    """What o, the context signal and the reward are multiplied by before the networks.

    o per dimension by its own action step ``obs_units`` (``config.obs_scaling``), m and r
    by the position step ``unit``, so a full action step is 1 in each; the reward by
    ``reward_scale``."""
    obs_units = np.asarray(obs_units, np.float32)
    if config.obs_scaling == "uniform":
        obs_units = np.full_like(obs_units, unit)
    return {"obs": 1.0 / obs_units, "signal": 1.0 / unit, "reward": config.reward_scale}


class Layout(NamedTuple):
    """How many envs and steps one iteration collects, and what the buffers hold."""

    num_tasks: int
    envs_per_task: int
    envs: int  # num_tasks · envs_per_task, task-major
    length: int  # env steps of an episode
    prior_steps: int  # per env: prior_episodes · length
    posterior_steps: int  # per env: posterior_episodes · length
    encoder_steps: int  # transitions per task in the encoder buffer


def layout(config: PearlConfig, num_tasks: int, length: int) -> Layout:
    """An iteration's sizes; ValueError if one iteration overflows the replay buffer."""
    prior_steps = config.prior_episodes * length
    posterior_steps = config.posterior_episodes * length
    per_iter = config.envs_per_task * (prior_steps + posterior_steps)
    if per_iter > config.replay_capacity:
        raise ValueError(f"one iteration adds {per_iter} transitions per task, more than "
                         f"replay_capacity={config.replay_capacity}")
    encoder_steps = config.envs_per_task * (
        prior_steps + (posterior_steps if config.encoder_posterior else 0))
    return Layout(num_tasks, config.envs_per_task, num_tasks * config.envs_per_task, length,
                  prior_steps, posterior_steps, encoder_steps)


def task_sharding(mesh):
    """A function splitting the leading (tasks / envs) axis of every leaf over ``mesh``
    (the identity without one)."""
    if mesh is None:
        return lambda tree: tree
    spec = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("tasks"))
    return lambda tree: jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, spec), tree)


def optimizers(config: PearlConfig):
    """(optimizer, value optimizer): Adam, clipped by ``max_grad_norm`` when > 0, flattened
    with ``flat_optimizer``; the value optimizer stays unflattened without a V network."""
    optimizer = optax.adam(config.learning_rate)
    if config.max_grad_norm > 0:  # off: plain Adam, so older checkpoints' state still fits
        optimizer = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optimizer)
    # Without a V network its optimizer's state (over {}) is never updated, and
    # optax.flatten cannot flatten nothing: it keeps the unflattened optimizer.
    value_optimizer = optimizer
    if config.flat_optimizer:
        optimizer = optax.flatten(optimizer)
        if config.sac_form == "v_network":
            value_optimizer = optimizer
    return optimizer, value_optimizer


def context_sampler(config: PearlConfig, length: int):
    """``config.context_sampling``'s draw of the tasks' contexts: f(encoder_buffer, key,
    task_ids, hyper) -> (leaves (tasks, n, ...), mask (tasks, n) of the transitions that
    count, or None: all)."""
    if config.context_sampling == "window":
        return lambda buf, key, task_ids, hyper: (
            buffers.sample_window(buf, key, task_ids, length), None)
    if config.context_sampling == "mixed":
        def mixed(buf, key, task_ids, hyper):
            data, mask, _ = buffers.sample_mixed(buf, key, task_ids, hyper.context_mix, length,
                                                 config.context_batch)
            return data, mask
        return mixed
    return lambda buf, key, task_ids, hyper: (
        buffers.sample(buf, key, task_ids, config.context_batch), None)


class Collector(NamedTuple):
    """The acting half of PEARL: which z the envs act on, and their episodes."""

    prior_z: Any  # key -> z (envs, latent) ~ N(0, I) (0 without context)
    posterior_z: Any  # (params, encoder_buffer, k_ctx, k_z, variant, hyper) -> z per env
    collect: Any  # (params, z, key, steps, copies) -> [(transitions, success, blow-ups)] per group


def make_collector(env, config: PearlConfig, train_tasks, lay: Layout, networks, scales,
                   posterior_fn, context, features, shard) -> Collector:
    """Episodes of every training task's envs on their z, and the z they act on."""
    motion_key = MOTION_KEYS[config.motion_source]

    def collect(params, z, key, steps, copies=1):
        """``steps`` env steps of every env with its own z (copies · envs, latent). The envs
        are task-major, each task's ``copies`` groups of ``envs_per_task`` side by side.
        Returns per group its transitions (tasks, envs_per_task · steps, ...), its
        fraction of envs that succeeded and its count of physics blow-up restarts."""
        k_reset, k_scan = jax.random.split(key)
        tasks_rep = jnp.repeat(train_tasks, copies * lay.envs_per_task, axis=0)
        first = shard(reset_batch(env, k_reset, tasks_rep))
        policy = functools.partial(networks.policy.apply, params["policy"])
        trans, success, blowup = policy_rollout(
            env, policy, first, z, jax.random.split(k_scan, steps), motion_key, scales["obs"],
            constrain=shard)
        solved = jnp.any(success > 0, axis=0).astype(jnp.float32)  # per env, within window
        solved = solved.reshape(lay.num_tasks, copies, lay.envs_per_task).mean(axis=(0, 2))
        blowups = jnp.sum(blowup, axis=0).reshape(lay.num_tasks, copies, -1).sum(axis=(0, 2))

        def group(x, c):  # (steps, envs · copies, ...) → group c: (tasks, ept · steps, ...)
            x = x.reshape(steps, lay.num_tasks, copies, lay.envs_per_task, *x.shape[2:])
            x = jnp.moveaxis(x[:, :, c], 0, 2)
            return x.reshape(lay.num_tasks, -1, *x.shape[3:])

        return [(shard(jax.tree.map(lambda x, c=c: group(x, c), trans)), solved[c],
                 blowups[c]) for c in range(copies)]

    def prior_z(key):
        z = jax.random.normal(key, (lay.envs, config.latent_size))
        return z if config.use_context else jnp.zeros_like(z)

    def posterior_z(params, encoder_buffer, k_ctx, k_z, variant, hyper):
        """z per env, drawn from its task's posterior over a context of the buffer."""
        ctx, mask = context(encoder_buffer, k_ctx, jnp.arange(lay.num_tasks), hyper)
        post = posterior_fn(params["encoder"], features(ctx, variant), mask)
        return sample(k_z, jax.tree.map(
            lambda x: jnp.repeat(x, lay.envs_per_task, axis=0), post))

    return Collector(prior_z, posterior_z, collect)


def make_collection(config: PearlConfig, lay: Layout, collector: Collector, shard):
    """One iteration's collection: f(state, keys (5,), variant, hyper) -> (state with the new
    transitions in its buffers and its env steps counted, metrics).

    Sequential (default): prior episodes, then posterior episodes on z inferred from them.
    Concurrent: both groups of envs in one scan, the posterior from the state's encoder
    buffer (the last iteration's); the first iteration has none: z ~ prior there too."""
    def store(state, prior, posterior, metrics):
        """The transitions into the RL buffer; the prior's (and with ``encoder_posterior``
        the posterior's) become the encoder buffer."""
        (prior_trans, prior_success, blowups) = prior
        rl_buffer = buffers.add(state.rl_buffer, prior_trans)
        rl_buffer = rl_buffer._replace(data=shard(rl_buffer.data))
        encoder_buffer = buffers.filled(prior_trans)
        metrics["prior_success"] = prior_success
        env_steps = state.env_steps + lay.envs * lay.prior_steps
        if posterior is not None:
            post_trans, post_success, post_blowups = posterior
            blowups = blowups + post_blowups
            rl_buffer = buffers.add(rl_buffer, post_trans)
            if config.encoder_posterior:
                encoder_buffer = buffers.filled(shard(jax.tree.map(
                    lambda a, b: jnp.concatenate([a, b], axis=1), prior_trans, post_trans)))
            metrics["posterior_success"] = post_success
            env_steps = env_steps + lay.envs * lay.posterior_steps
        # restarts after a physics blow-up: their transitions enter the buffers as ordinary
        # ones (next_obs the fresh start), so how many there are is logged
        metrics["nonfinite_resets"] = blowups
        return state._replace(rl_buffer=rl_buffer, encoder_buffer=encoder_buffer,
                              env_steps=env_steps), metrics

    def sequential(state, keys, variant, hyper):
        k_prior_z, k_prior, k_ctx, k_post_z, k_post = keys
        params = state.params
        z_prior = collector.prior_z(k_prior_z)
        (prior,) = collector.collect(params, z_prior, k_prior, lay.prior_steps)
        posterior = None
        if lay.posterior_steps:
            encoder_buffer = buffers.filled(prior[0])
            z_task = collector.posterior_z(params, encoder_buffer, k_ctx, k_post_z, variant,
                                           hyper)
            (posterior,) = collector.collect(params, z_task, k_post, lay.posterior_steps)
        return store(state, prior, posterior, {})

    def concurrent(state, keys, variant, hyper):
        k_prior_z, k_prior, k_ctx, k_post_z, k_post = keys
        params = state.params
        z_prior = collector.prior_z(k_prior_z)
        z_task = jnp.where(state.encoder_buffer.size > 0,
                           collector.posterior_z(params, state.encoder_buffer, k_ctx, k_post_z,
                                                 variant, hyper),
                           collector.prior_z(k_post))
        z_both = jnp.stack([z.reshape(lay.num_tasks, lay.envs_per_task, -1)
                            for z in (z_prior, z_task)], axis=1).reshape(2 * lay.envs, -1)
        prior, posterior = collector.collect(params, z_both, k_prior, lay.prior_steps, copies=2)
        return store(state, prior, posterior, {})

    return concurrent if config.concurrent_collection else sequential


def make_update(config: PearlConfig, lay: Layout, networks, scales, losses, context,
                features):
    """The learning half: ``init_optimization(params)`` -> the optimizer states and targets
    of a TrainingState, and ``sgd_step(state, key, variant, hyper)`` -> (state, metrics),
    one gradient step of encoder + twin Q, policy, α, and the SAC form's targets."""
    _, critic_loss, actor_loss, alpha_loss, value_loss, _ = losses
    optimizer, value_optimizer = optimizers(config)
    value_form = config.sac_form == "v_network"

    def init_optimization(params, log_alpha):
        critic_params = {"encoder": params["encoder"], "q": params["q"]}
        v_params = params.get("v", {})
        return {"target_q": {} if value_form else params["q"], "target_v": v_params,
                "opt_critic": optimizer.init(critic_params),
                "opt_policy": optimizer.init(params["policy"]),
                "opt_alpha": optimizer.init(log_alpha),
                "opt_value": value_optimizer.init(v_params)}

    def v_network_targets(state, params, critic_params, batch, z, key):
        """oyster: V regresses on min Q − α log π; target V tracks V; no target Q."""
        (_, v_metrics), v_grad = jax.value_and_grad(value_loss, has_aux=True)(
            params["v"], critic_params["q"], params["policy"], state.log_alpha,
            batch.obs, z, key)
        v_updates, opt_value = value_optimizer.update(v_grad, state.opt_value)
        v = optax.apply_updates(params["v"], v_updates)
        return {"v": v, "opt_value": opt_value, "target_q": state.target_q,
                "target_v": optax.incremental_update(v, state.target_v, config.tau)}, v_metrics

    def target_q_targets(state, params, critic_params, batch, z, key):
        """The target twin Q tracks the twin Q; nothing else learns."""
        return {"opt_value": state.opt_value, "target_v": state.target_v,
                "target_q": optax.incremental_update(critic_params["q"], state.target_q,
                                                     config.tau)}, {}

    targets = v_network_targets if value_form else target_q_targets

    def sgd_step(state: TrainingState, key, variant, hyper):
        k_tasks, k_ctx, k_rl, k_critic, k_actor, k_value = jax.random.split(key, 6)
        task_ids = jax.random.choice(k_tasks, lay.num_tasks, (config.meta_batch,),
                                     replace=False)
        ctx, ctx_mask = context(state.encoder_buffer, k_ctx, task_ids, hyper)
        ctx = features(ctx, variant)
        raw = buffers.sample(state.rl_buffer, k_rl, task_ids, config.batch_size)
        batch = raw._replace(obs=raw.obs * scales["obs"], next_obs=raw.next_obs * scales["obs"],
                             reward=reward_signal(variant, raw) * scales["reward"])
        params = state.params
        critic_params = {"encoder": params["encoder"], "q": params["q"]}
        target = state.target_v if value_form else state.target_q
        (_, c_metrics), c_grad = jax.value_and_grad(critic_loss, has_aux=True)(
            critic_params, target, params["policy"], state.log_alpha, ctx, batch, k_critic,
            ctx_mask, hyper.kl_weight)
        c_updates, opt_critic = optimizer.update(c_grad, state.opt_critic)
        critic_params = optax.apply_updates(critic_params, c_updates)
        (_, a_metrics), a_grad = jax.value_and_grad(actor_loss, has_aux=True)(
            params["policy"], critic_params["q"], state.log_alpha, batch.obs, c_metrics["z"],
            k_actor)
        p_updates, opt_policy = optimizer.update(a_grad, state.opt_policy)
        policy = optax.apply_updates(params["policy"], p_updates)
        t_grad = jax.grad(alpha_loss)(state.log_alpha, a_metrics["log_prob"])
        t_updates, opt_alpha = optimizer.update(t_grad, state.opt_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, t_updates)
        new_params = {"encoder": critic_params["encoder"], "policy": policy,
                      "q": critic_params["q"]}
        tracked, v_metrics = targets(state, params, critic_params, batch, c_metrics["z"],
                                     k_value)
        if "v" in tracked:
            new_params["v"] = tracked.pop("v")
        new = state._replace(params=new_params, log_alpha=log_alpha, opt_critic=opt_critic,
                             opt_policy=opt_policy, opt_alpha=opt_alpha,
                             grad_steps=state.grad_steps + 1, **tracked)
        metrics = {k: v for k, v in {**c_metrics, **a_metrics, **v_metrics}.items()
                   if k not in ("z", "log_prob")}
        metrics["alpha"] = jnp.exp(log_alpha)
        metrics["critic_grad_norm"] = optax.global_norm(c_grad)  # before any clipping
        return new, metrics

    return init_optimization, sgd_step


def make_trainer(env, config: PearlConfig, train_tasks, mesh=None) -> Trainer:
    """Build the pure functions of PEARL meta-training on ``train_tasks`` (tasks, 3).

    The composition of a collection (``make_collector``, ``make_collection``) and an update
    (``make_update``) over one TrainingState. With ``mesh`` (see ``task_mesh``), the envs of
    the tasks and the per-task buffers are sharded over its devices and the networks
    replicated; the same code runs on one device.
    """
    train_tasks = jnp.asarray(tasks_lib.check_batch(env.config, train_tasks), jnp.float32)
    num_tasks = train_tasks.shape[0]
    if num_tasks != config.num_train_tasks:
        raise ValueError(f"got {num_tasks} training tasks, config.num_train_tasks="
                         f"{config.num_train_tasks}")
    if mesh is not None and num_tasks % mesh.size:
        raise ValueError(f"num_train_tasks={num_tasks} must divide over {mesh.size} devices")
    shard = task_sharding(mesh)
    obs_size, action_size = env.observation_size, env.action_size
    scales = input_scales(env.obs_units, env.unit, config)
    networks = make_networks(config.latent_size, action_size, config.hidden)
    value_form = config.sac_form == "v_network"
    losses = make_losses(networks, config.gamma, config.kl_weight,
                         target_entropy=config.target_entropy_per_dim * action_size,
                         use_context=config.use_context, sac_form=config.sac_form)
    lay = layout(config, num_tasks, env.config.episode_length)
    context = context_sampler(config, lay.length)

    def features(t: Transition, variant) -> jax.Array:
        return context_features(variant, t, scales["obs"], scales["signal"])

    # The posterior episodes act on oyster's pooled context whatever the encoder trains on,
    # so context_sampling changes the encoder's input alone (docs/decisions.md, "Context mix").
    pooled = context_sampler(dataclasses.replace(config, context_sampling="pooled"),
                             lay.length)
    collector = make_collector(env, config, train_tasks, lay, networks, scales, losses[0],
                               pooled, features, shard)
    collection = make_collection(config, lay, collector, shard)
    init_optimization, sgd_step = make_update(config, lay, networks, scales, losses, context,
                                              features)

    def init(key: jax.Array) -> TrainingState:
        k_net, k_next = jax.random.split(key)
        params = networks.init(k_net, obs_size, action_size,
                               context_size(obs_size, action_size), value=value_form)
        example = Transition(jnp.zeros(obs_size), jnp.zeros(action_size), jnp.zeros(()),
                             jnp.zeros(()), jnp.zeros(obs_size), jnp.zeros(()))
        log_alpha = jnp.zeros(())
        return TrainingState(
            params=params, log_alpha=log_alpha, **init_optimization(params, log_alpha),
            rl_buffer=buffers.init(example, num_tasks, config.replay_capacity),
            encoder_buffer=buffers.init(example, num_tasks, lay.encoder_steps),
            key=k_next, env_steps=jnp.zeros((), jnp.int32), grad_steps=jnp.zeros((), jnp.int32))

    def update(state: TrainingState, key, variant=None, hyper=None):
        """The ``grad_steps`` gradient steps of one iteration (a ``lax.scan``), alone: the
        iteration's second half, and what ``benchmarks/update_latency.py`` times."""
        variant = config.variant if variant is None else variant
        hyper = hyper_of(config) if hyper is None else hyper
        state, sgd_metrics = jax.lax.scan(lambda s, k: sgd_step(s, k, variant, hyper), state,
                                          jax.random.split(key, config.grad_steps),
                                          unroll=config.update_unroll)
        return state, jax.tree.map(jnp.mean, sgd_metrics)

    def iteration(state: TrainingState, variant=None, hyper=None):
        """One collection + ``grad_steps`` updates. ``variant``: None for ``config.variant``,
        or a code (``context.variant_code``, may be traced) that picks what enters the
        context and the reward, so ``jax.vmap(iteration)(states, codes)`` trains OP, MP and
        MR in one compile. ``hyper``: None for the config's values, or a ``Hyper`` (may be
        traced), so ``jax.vmap(iteration)(states, codes, hypers)`` trains a grid."""
        variant = config.variant if variant is None else variant
        hyper = hyper_of(config) if hyper is None else hyper
        key, *collect_keys, k_sgd = jax.random.split(state.key, 7)
        state, metrics = collection(state._replace(key=key), collect_keys, variant, hyper)
        state, sgd_metrics = update(state, k_sgd, variant, hyper)
        metrics.update(sgd_metrics)
        return state, metrics

    return Trainer(init, iteration, update, networks, scales, config, env, losses[5])


def place(state: TrainingState, mesh) -> TrainingState:
    """Put a training state on ``mesh``: buffers sharded by task, everything else replicated."""
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    by_task = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("tasks"))
    state = jax.device_put(state, replicated)
    return state._replace(
        rl_buffer=state.rl_buffer._replace(data=jax.device_put(state.rl_buffer.data, by_task)),
        encoder_buffer=state.encoder_buffer._replace(
            data=jax.device_put(state.encoder_buffer.data, by_task)))
