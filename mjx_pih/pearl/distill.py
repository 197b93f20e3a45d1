"""Distillation of an alternative force/torque context encoder (paper §IV-C, "MP-Force").

A meta-trained agent (the teacher: its context encoder q(z | c) over the actual context
c = (o, a, o′, m), and its policy) acts on a set of tasks; every step is stored twice, as
actual context (o, a, o′, m) and as alternative context (o, a, o′, f), f the wrist F/T
reading, in separate per-task buffers. A new encoder of the same architecture (the student,
input ``force_context.force_features``) is trained so that its per-task posterior from
alternative context matches the teacher's from actual context; the policy and the critics
are frozen (only the student's parameters receive gradients).

Collection (z from the training tasks' latent space): each env first acts on z ~ prior for
``prior_episodes`` episodes, then on z sampled from the teacher's posterior of its task, inferred
from ``context_batch`` actual-context transitions drawn from the task's prior phase, for
``posterior_episodes`` episodes. Why both: meta-training regularised every training task's
posterior towards the prior N(0, I), so prior samples are the latent space the training
tasks' z lie in and give the diverse, safe exploration the teacher's encoder was trained on
(oyster's encoder buffer holds prior episodes); the posterior phase gives what adaptation
produces once z has been inferred — the peg on the rim and in the hole, where f is informative.
It mirrors the meta-training collection (prior, then posterior episodes, ``context_sampling``
'pooled').

Loss: Σ_tasks KL(q_teacher ‖ q_student), each posterior the product of Gaussians over
``context_batch`` transitions drawn independently from that task's actual and alternative
buffers, the teacher's side under stop_gradient. Why this direction: KL(p ‖ q) weighs the
student's mean error by the student's own precision and grows without bound as the student's
variance shrinks below the teacher's, so where f cannot tell what m tells (the peg in free air,
where f is bias and noise) the student is pushed to stay broad, and adaptation keeps exploring
rather than acting on a confident wrong z; the reverse KL(q ‖ p) penalises that narrowing
far more weakly (as −log σ_q², not 1/σ_q²). Both vanish only at q = p.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_pih.pearl import buffers
from mjx_pih.pearl.context import Transition, context_features
from mjx_pih.pearl.force_context import (
    FORCE_ENCODER,
    ForceContext,
    force_context,
    force_context_size,
    force_features,
    force_scale,
)
from mjx_pih.pearl.networks import ContextEncoder, sample_action
from mjx_pih.pearl.posterior import Gaussian, prior, product_of_gaussians, sample
from mjx_pih.pearl.rollout import (
    MOTION_KEYS,
    auto_reset,
    nonfinite_reset,
    reset_batch,
    transition,
)

PAPER_SAMPLES = 16_000  # real-robot samples per configuration in the paper (§V-C)


LR_SCHEDULES = ("constant", "cosine")
TEACHER_DRAWS = ("any", "known")  # DistillConfig.teacher_draws


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    """Collection and training of the F/T encoder."""

    samples: int = PAPER_SAMPLES
    """Env steps collected per configuration, over all tasks (the sample budget)."""
    num_tasks: int = 10
    """Tasks (hole positions) the data is collected on."""
    prior_episodes: int = 1
    """Episodes per env acting on z ~ prior."""
    posterior_episodes: int = 1
    """Episodes per env acting on z ~ the teacher's posterior of its task."""
    context_batch: int = 100
    """Transitions per posterior (each side, drawn independently; as meta-training's)."""
    meta_batch: int = 10
    """Tasks per gradient step (the loss sums over them)."""
    steps: int = 2000
    """Gradient steps."""
    learning_rate: float = 3e-4
    """Adam learning rate."""
    lr_schedule: str = "constant"
    """'constant' or 'cosine' (from ``learning_rate`` to 0 over ``steps``: the encoder kept is
    the end of a settled descent, not a draw from Adam's jitter at full rate)."""
    max_grad_norm: float = 10.0
    """Clip the gradient to this global norm before Adam; 0: no clipping."""
    motion_source: str = "privileged"
    """Which m is the actual context: 'privileged' (sim) or 'camera' (as on the robot)."""
    teacher_draws: str = "any"
    """Where m can be unknown (camera m, a feature missed): 'any' draws ``context_batch`` from
    all the task's moves and leaves the unknown out (fewer remain, a broader teacher); 'known'
    draws up to ``context_batch`` distinct moves among those of known m (sharper, but one
    seed in three collapsed: docs/decisions.md, "F/T distillation's teacher draws")."""

    def __post_init__(self):
        for name in ("samples", "num_tasks", "prior_episodes", "context_batch", "meta_batch",
                     "steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"DistillConfig.{name} must be an integer >= 1, got {value!r}")
        if (isinstance(self.posterior_episodes, bool) or not isinstance(self.posterior_episodes, int)
                or self.posterior_episodes < 0):
            raise ValueError("DistillConfig.posterior_episodes must be an integer >= 0, got "
                             f"{self.posterior_episodes!r}")
        if self.meta_batch > self.num_tasks:
            raise ValueError(f"DistillConfig.meta_batch={self.meta_batch} exceeds "
                             f"num_tasks={self.num_tasks}")
        if not self.learning_rate > 0:
            raise ValueError(f"DistillConfig.learning_rate must be > 0, got {self.learning_rate!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"DistillConfig.lr_schedule must be one of {LR_SCHEDULES}, got "
                             f"{self.lr_schedule!r}")
        if not self.max_grad_norm >= 0:
            raise ValueError("DistillConfig.max_grad_norm must be >= 0 (0: no clipping), got "
                             f"{self.max_grad_norm!r}")
        if self.teacher_draws not in TEACHER_DRAWS:
            raise ValueError(f"DistillConfig.teacher_draws must be one of {TEACHER_DRAWS}, got "
                             f"{self.teacher_draws!r}")
        if self.motion_source not in MOTION_KEYS:
            raise ValueError(f"DistillConfig.motion_source must be one of {tuple(MOTION_KEYS)}, "
                             f"got {self.motion_source!r}")

    def envs_per_task(self, episode_length: int) -> int:
        """Parallel envs per task that spend exactly ``samples`` env steps.

        Raises:
          ValueError when ``samples`` is not a whole number of envs' episodes."""
        per_env = (self.prior_episodes + self.posterior_episodes) * episode_length
        per_set = self.num_tasks * per_env
        if self.samples % per_set:
            raise ValueError(f"DistillConfig.samples={self.samples} must be a multiple of "
                             f"num_tasks · (prior_episodes + posterior_episodes) · "
                             f"episode_length = {per_set}")
        return self.samples // per_set


class Collected(NamedTuple):
    actual: buffers.TaskBuffers  # Transition leaves (tasks, n, ...): the actual context
    alternative: buffers.TaskBuffers  # ForceContext leaves (tasks, n, ...)
    prior_success: jax.Array  # () fraction of envs that succeeded in the prior phase
    posterior_success: jax.Array  # () the same in the posterior phase (0 without one)
    known: jax.Array  # (tasks, n) bool: the step's m is known (camera m: both detections)
    nonfinite_resets: jax.Array  # () physics blow-ups restarted (their steps are stored)


def gaussian_kl(p: Gaussian, q: Gaussian) -> jax.Array:
    """KL(p ‖ q) of diagonal Gaussians, summed over latent dims; shape (...)."""
    (mp, vp), (mq, vq) = p, q
    return 0.5 * jnp.sum(jnp.log(vq / vp) + (vp + (mp - mq) ** 2) / vq - 1.0, axis=-1)


def distillation_loss(student_params, teacher_params, encoder: ContextEncoder,
                      actual: jax.Array, alternative: jax.Array,
                      actual_known: jax.Array | None = None):
    """Σ_tasks KL(q_teacher ‖ q_student) and metrics.

    Args:
      student_params, teacher_params: encoder params (the teacher's are held fixed).
      encoder: the module both apply (their input sizes may differ).
      actual: (tasks, n, feat) teacher features; alternative: (tasks, n', feat') student
        features, drawn independently.
      actual_known: optional (tasks, n) flags: the teacher's posterior leaves out the
        transitions whose m is unknown (camera m with a feature missed), as deployment does.
    Returns:
      (loss, metrics)."""
    teacher = jax.lax.stop_gradient(
        product_of_gaussians(*encoder.apply(teacher_params, actual), actual_known))
    student = product_of_gaussians(*encoder.apply(student_params, alternative))
    kl = gaussian_kl(teacher, student)
    return jnp.sum(kl), {"kl_mean": jnp.mean(kl),
                         "mean_error": jnp.mean(jnp.abs(teacher.mean - student.mean)),
                         "teacher_std": jnp.mean(jnp.sqrt(teacher.variance)),
                         "student_std": jnp.mean(jnp.sqrt(student.variance))}


def init_student(key: jax.Array, encoder: ContextEncoder, obs_size: int, action_size: int):
    """Fresh params of the F/T encoder: the teacher's architecture, f (6) in place of m (1)."""
    return encoder.init(key, jnp.zeros((1, force_context_size(obs_size, action_size))))


def make_train_student(encoder: ContextEncoder, config: DistillConfig, teacher_features,
                       student_features):
    """Jitted ``train(key, teacher_params, student_params, actual, alternative)`` → (student
    params, per-step metrics) over ``config.steps`` Adam steps (one ``lax.scan``).

    ``teacher_features`` / ``student_features`` map a batch of stored actual / alternative
    transitions to the encoders' inputs."""
    rate = (optax.cosine_decay_schedule(config.learning_rate, config.steps)
            if config.lr_schedule == "cosine" else config.learning_rate)
    optimizer = optax.adam(rate)
    if config.max_grad_norm > 0:
        optimizer = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optimizer)
    loss_and_grad = jax.value_and_grad(distillation_loss, has_aux=True)

    @jax.jit
    def train(key, teacher_params, student_params, actual: buffers.TaskBuffers,
              alternative: buffers.TaskBuffers, actual_known: buffers.TaskBuffers | None = None):
        num_tasks = jax.tree.leaves(actual.data)[0].shape[0]
        if config.meta_batch > num_tasks:
            raise ValueError(f"DistillConfig.meta_batch={config.meta_batch} exceeds the "
                             f"{num_tasks} tasks in the buffers")
        if (actual_known is not None
                and actual_known.data.shape != jax.tree.leaves(actual.data)[0].shape[:2]):
            raise ValueError(f"actual_known flags {actual_known.data.shape} do not match the "
                             "actual context's (tasks, n)")

        def step(carry, k):
            params, opt = carry
            k_tasks, k_actual, k_alt = jax.random.split(k, 3)
            ids = jax.random.permutation(k_tasks, num_tasks)[: config.meta_batch]
            # Independent draws: the two posteriors see different transitions of the task.
            by_flags = actual_known is not None and config.teacher_draws == "known"
            if by_flags:
                t, known = buffers.sample_flagged(actual, actual_known.data, k_actual, ids,
                                                  config.context_batch)
            else:
                t = buffers.sample(actual, k_actual, ids, config.context_batch)
            c = buffers.sample(alternative, k_alt, ids, config.context_batch)
            if not by_flags:  # the same key and size: the flags of the very draws in t
                known = (None if actual_known is None else
                         buffers.sample(actual_known, k_actual, ids, config.context_batch))
            (loss, metrics), grads = loss_and_grad(params, teacher_params, encoder,
                                                   teacher_features(t), student_features(c),
                                                   known)
            updates, opt = optimizer.update(grads, opt, params)
            return (optax.apply_updates(params, updates), opt), {"loss": loss, **metrics}

        (params, _), metrics = jax.lax.scan(
            step, (student_params, optimizer.init(student_params)),
            jax.random.split(key, config.steps))
        return params, metrics

    return train


def trainer_features(trainer):
    """(teacher_features, student_features) of a PEARL trainer's agent: its own context
    variant and scales for the actual context, ``force_scale`` for f."""
    scales = trainer.scales
    ft_scale = force_scale(trainer.env.config)

    def teacher(t):
        return context_features(trainer.config.variant, t, scales["obs"], scales["signal"])

    def student(c):
        return force_features(c, scales["obs"], ft_scale)

    return teacher, student


def collect(trainer, params, tasks: jax.Array, key: jax.Array,
            config: DistillConfig) -> Collected:
    """The actual and the alternative context of ``config.samples`` env steps on ``tasks``.

    Args:
      trainer: a PEARL trainer (``train.make_trainer``) of the teacher's configs.
      params: the teacher's params (``encoder``, ``policy``).
      tasks: (config.num_tasks, 3) hole offsets.
    Returns:
      ``Collected``; buffers hold each task's envs one after another, each env's steps in
      order (prior phase of every env, then the posterior phase)."""
    env = trainer.env
    tasks = jnp.asarray(tasks, jnp.float32)
    if tasks.shape[0] != config.num_tasks:
        raise ValueError(f"got {tasks.shape[0]} tasks, DistillConfig.num_tasks="
                         f"{config.num_tasks}")
    length = env.config.episode_length
    per_task = config.envs_per_task(length)
    motion_key = MOTION_KEYS[config.motion_source]
    obs_scale = trainer.scales["obs"]
    teacher_features, _ = trainer_features(trainer)
    env_tasks = jnp.repeat(tasks, per_task, axis=0)  # task-major
    n = env_tasks.shape[0]

    def rollout(k, z, steps):
        """``steps`` steps of every env on its own z: (actual, alternative) per task
        (tasks, per_task · steps, ...), the fraction of envs that succeeded and the
        physics blow-ups restarted."""
        k_reset, k_scan = jax.random.split(k)
        first = reset_batch(env, k_reset, env_tasks)

        def body(state, k_a):
            mean, log_std = trainer.networks.policy.apply(params["policy"],
                                                          state.obs * obs_scale, z)
            action, _ = sample_action(k_a, mean, log_std)
            nxt = jax.vmap(env.step)(state, action)
            known = (state.info["features"].valid & nxt.info["features"].valid
                     if config.motion_source == "camera" else jnp.ones(n, bool))
            out = (transition(state, action, nxt, motion_key), force_context(state, action, nxt),
                   known)
            return auto_reset(first, nxt), (out, nxt.info["success"], nonfinite_reset(nxt))

        _, (out, success, blowups) = jax.lax.scan(body, first, jax.random.split(k_scan, steps))

        def per_task_major(x):  # (steps, n, ...) → (tasks, per_task · steps, ...)
            x = jnp.swapaxes(x, 0, 1)
            return x.reshape(config.num_tasks, per_task * steps, *x.shape[2:])

        return (jax.tree.map(per_task_major, out), jnp.mean(jnp.any(success > 0, axis=0)),
                jnp.sum(blowups))

    k_z, k_prior, k_ctx, k_post_z, k_post = jax.random.split(key, 5)
    z = sample(k_z, prior(trainer.config.latent_size, (n,)))
    (actual, alternative, known), prior_success, blowups = rollout(
        k_prior, z, config.prior_episodes * length)
    posterior_success = jnp.zeros(())
    if config.posterior_episodes:
        # Each env's z: the teacher's posterior from its own draw of the task's prior phase
        # (a teacher that never saw camera m's missed moves leaves them out, as deployment).
        ids = jnp.repeat(jnp.arange(config.num_tasks), per_task)
        context = buffers.sample(buffers.filled(actual), k_ctx, ids, config.context_batch)
        mask = (buffers.sample(buffers.filled(known), k_ctx, ids, config.context_batch)
                if skips_missed_m(trainer, config) else None)
        post = product_of_gaussians(*trainer.networks.encoder.apply(
            params["encoder"], teacher_features(context)), mask)
        (post_actual, post_alt, post_known), posterior_success, post_blowups = rollout(
            k_post, sample(k_post_z, post), config.posterior_episodes * length)
        blowups = blowups + post_blowups
        actual, alternative, known = (
            jax.tree.map(lambda a, b: jnp.concatenate([a, b], axis=1), x, y)
            for x, y in ((actual, post_actual), (alternative, post_alt), (known, post_known)))
    return Collected(buffers.filled(actual), buffers.filled(alternative), prior_success,
                     posterior_success, known, blowups)


def skips_missed_m(trainer, config: DistillConfig) -> bool:
    """Whether the teacher's posteriors leave camera m's missed moves out: camera m for the
    actual context, and a teacher trained on privileged m, which never saw their zeros
    (``deploy.session.missed_m_for``); a camera-m teacher takes them as it was trained."""
    return config.motion_source == "camera" and trainer.config.motion_source != "camera"


def teacher_known(trainer, config: DistillConfig, data: Collected):
    """The ``known_buffer`` of ``data`` where the teacher's posteriors leave camera m's
    missed moves out (``skips_missed_m``), else None (every transition counts)."""
    return known_buffer(data.known, data.actual) if skips_missed_m(trainer, config) else None


def with_force_encoder(params: dict[str, Any], student_params) -> dict[str, Any]:
    """The teacher's params (policy, m encoder, critics: untouched) plus the F/T encoder."""
    return {**params, FORCE_ENCODER: student_params}


def robot_buffers(actual: dict, alternative: dict) -> tuple[buffers.TaskBuffers,
                                                            buffers.TaskBuffers]:
    """Filled (actual, alternative) buffers of arrays collected on a robot
    (``mjx_pih.deploy.collect.RobotCollection``: leaves (tasks, n, ...), env units); its
    ``known`` flags go to ``known_buffer``.

    Raises:
      ValueError when a field is missing or the two sides hold different task counts."""
    fields = ((Transition, actual, "actual"), (ForceContext, alternative, "alternative"))
    out = []
    for kind, arrays, name in fields:
        missing = [f for f in kind._fields if f not in arrays]
        if missing:
            raise ValueError(f"{name} context lacks {missing} (expected {kind._fields})")
        out.append(buffers.filled(kind(**{f: jnp.asarray(arrays[f], jnp.float32)
                                          for f in kind._fields})))
    tasks = {jax.tree.leaves(b.data)[0].shape[0] for b in out}
    if len(tasks) != 1:
        raise ValueError(f"actual and alternative context hold different task counts {tasks}")
    return out[0], out[1]


def known_buffer(known, actual: buffers.TaskBuffers) -> buffers.TaskBuffers:
    """The (tasks, n) flags of which actual transitions have a known m, as a buffer aligned
    with ``actual`` (its size and write position: draws under one key pick the same
    entries). A drawn context with no known transition gives the prior, as in deployment.

    Raises:
      ValueError when the shape is not the actual buffer's (tasks, n), or a task has no
      transition with a known m (its teacher posterior would always be the prior)."""
    known = np.asarray(known, bool)
    shape = jax.tree.leaves(actual.data)[0].shape[:2]
    if known.shape != shape:
        raise ValueError(f"known flags of shape {known.shape}, the actual context holds {shape}")
    filled = known[:, : int(actual.size)]
    empty = np.flatnonzero(~filled.any(axis=1))
    if empty.size:
        raise ValueError(f"tasks {empty.tolist()} have no transition with a known m (every "
                         "camera m missed a feature): collect more moves or use privileged m")
    return buffers.TaskBuffers(jnp.asarray(known), actual.insert, actual.size)


def train_from_buffers(trainer, params, actual: buffers.TaskBuffers,
                       alternative: buffers.TaskBuffers, key: jax.Array,
                       config: DistillConfig, known: buffers.TaskBuffers | None = None):
    """Train a fresh F/T encoder on collected buffers (the MJX env's or a robot's).

    Args:
      trainer: a PEARL trainer of the teacher's configs (its encoder, scales, variant).
      params: the teacher's params (``encoder``: the teacher; policy, critics untouched).
      actual, alternative: per-task buffers of ``Transition`` / ``ForceContext``.
      known: optional ``known_buffer``: the teacher's posteriors leave out the transitions
        of unknown m.
    Returns:
      (params with ``force_encoder`` added, per-step training metrics)."""
    k_init, k_train = jax.random.split(key)
    encoder = trainer.networks.encoder
    student = init_student(k_init, encoder, trainer.env.observation_size,
                           trainer.env.action_size)
    train = make_train_student(encoder, config, *trainer_features(trainer))
    student, metrics = train(k_train, params["encoder"], student, actual, alternative, known)
    return with_force_encoder(params, student), metrics


def distill(trainer, params, tasks: jax.Array, key: jax.Array, config: DistillConfig):
    """Collect on ``tasks`` in the MJX env and train the F/T encoder from scratch.

    Returns:
      (params with ``force_encoder`` added, the collection's ``Collected``, per-step
      training metrics)."""
    k_collect, k_train = jax.random.split(key)
    data = jax.jit(lambda p, t, k: collect(trainer, p, t, k, config))(params, tasks, k_collect)
    agent, metrics = train_from_buffers(trainer, params, data.actual, data.alternative, k_train,
                                        config, teacher_known(trainer, config, data))
    return agent, data, metrics
