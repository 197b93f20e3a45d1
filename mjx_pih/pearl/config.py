"""Configuration of PEARL meta-training, with presets for the named runs.

Choices the paper does not fix take oyster's default where it has one; each measured choice
has its section in docs/decisions.md. Every iteration each training task collects
``prior_episodes`` episodes per env with z ~ prior (into the RL and the encoder buffer) and
``posterior_episodes`` with z ~ posterior (RL buffer only, unless ``encoder_posterior``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_pih import tasks as tasks_lib
from mjx_pih.pearl.context import VARIANTS

MOTION_SOURCES = ("privileged", "camera")
SAC_FORMS = ("target_q", "v_network")
OBS_SCALINGS = ("per_dim", "uniform")
CONTEXT_SAMPLINGS = ("pooled", "window", "mixed")
CONTEXT_KINDS = ("window", "prefix", "pooled")
"""The kinds of context ``context_sampling="mixed"`` draws, in ``context_mix``'s order."""
# Seeds key numpy generators (non-negative) and jax PRNG keys, with offsets added for the
# evaluation streams (e.g. seed + 10 000): 2**31 - 1 leaves room below 64 bits and 2**32.
MAX_SEED = 2**31 - 1


@dataclasses.dataclass(frozen=True)
class PearlConfig:
    """Meta-training hyperparameters."""

    variant: str = "MP"
    """Context variant: OP (o,a,o',r; reward r), MP (o,a,o',m; reward r), MR (o,a,o',m; reward m)."""
    motion_source: str = "privileged"
    """Which m enters the context in training: 'privileged' (sim) or 'camera'."""
    use_context: bool = True
    """False: z is fixed at 0 and the encoder is not trained — SAC from scratch (one task) or
    a no-context baseline (many tasks). See ``sac_from_scratch``."""
    sac_form: str = "target_q"
    """'target_q' (twin Q + target Q) or 'v_network' (twin Q + V + target V, oyster's).
    docs/decisions.md, "SAC form"."""
    obs_scaling: str = "per_dim"
    """'per_dim': each input by its own action step, so a full step moves it by 1; 'uniform':
    all by the position step (yaw ×500; configs saved before the field). docs/decisions.md,
    "Observation scaling"."""
    latent_size: int = 2
    """Size of z: 2 for position uncertainty, 5 with orientation uncertainty."""
    hidden: tuple[int, ...] = (200, 200, 200)
    """Hidden layers of encoder, policy and Q networks."""
    num_train_tasks: int = 16
    """Training tasks (hole offsets) meta-trained on."""
    task_layout: str = "stratified"
    """How the training offsets are drawn (``tasks.training_tasks``): 'stratified' (one per
    cell of a grid over the square) or 'uniform' (i.i.d.; runs before this field existed)."""
    envs_per_task: int = 4
    """Parallel envs per training task during collection."""
    prior_episodes: int = 1
    """Episodes per env per iteration collected with z ~ prior."""
    posterior_episodes: int = 1
    """Episodes per env per iteration collected with z ~ posterior."""
    encoder_posterior: bool = False
    """True: posterior episodes enter the encoder buffer too (oyster's
    ``num_steps_posterior``). docs/decisions.md, "Encoder buffer: prior episodes only"."""
    context_sampling: str = "pooled"
    """The context a task's posterior is inferred from in the encoder's training (the
    posterior episodes always act on a pooled one, as oyster's): 'pooled' (oyster's:
    ``context_batch`` transitions from all the task's prior episodes), 'window' (one env's
    ``episode_length`` consecutive transitions, as trajectory-based adaptation sees) or
    'mixed' (per task and step one of ``CONTEXT_KINDS`` with probabilities ``context_mix``;
    a 'prefix' is the first k ∈ 1 … context_batch transitions of a run from an episode's
    start, as single-transition adaptation sees after k steps). docs/decisions.md,
    "Context mix for the encoder"."""
    context_mix: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    """With 'mixed': weights of window, prefix, pooled (or 'w:p:o'), normalised to sum 1; a
    batch axis like seeds (``train.Hyper``). docs/decisions.md, "Context mix"."""
    concurrent_collection: bool = False
    """True: prior and posterior episodes in one scan over twice the envs, the posterior's z
    from the previous iteration's encoder buffer; needs equal episode counts.
    docs/decisions.md, "Concurrent collection in the paper preset"."""
    grad_steps: int = 100
    """Gradient steps per iteration."""
    meta_batch: int = 16
    """Tasks per gradient step."""
    batch_size: int = 256
    """RL transitions per task per gradient step."""
    context_batch: int = 100
    """Context transitions per task per gradient step (oyster: embedding_batch_size)."""
    replay_capacity: int = 20_000
    """RL replay capacity per task."""
    learning_rate: float = 3e-4
    """Adam learning rate of all networks (oyster: 3e-4)."""
    max_grad_norm: float = 0.0
    """Clip each optimizer's gradient to this global norm before Adam; 0: off (oyster's,
    and configs saved before the field). docs/decisions.md, "Gradient clipping"."""
    flat_optimizer: bool = False
    """True: each Adam runs over its parameters flattened into one vector (resume needs the
    same setting). docs/decisions.md, "Update kernels"."""
    update_unroll: int = 1
    """Gradient steps per trip of the update scan (``lax.scan(unroll=...)``).
    docs/decisions.md, "Update kernels"."""
    gamma: float = 0.99
    """Discount."""
    tau: float = 0.005
    """Polyak rate of the target Q networks."""
    target_entropy_per_dim: float = -0.5
    """SAC's entropy target per action dimension (−1: the usual −dim A). docs/decisions.md,
    "Entropy target"."""
    kl_weight: float = 0.001
    """Weight of KL(q(z|c) ‖ N(0, I)) in the encoder loss (oyster: 0.1); a batch axis like
    seeds (``train.Hyper``). docs/decisions.md, "KL weight"."""
    reward_scale: float = 100.0
    """SAC reward = signal [m] · reward_scale."""
    iterations: int = 50
    """Training iterations (each: collection + grad_steps updates)."""
    seed: int = 0
    """Base seed (task sets and training)."""

    def __post_init__(self):
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or \
                not 0 <= self.seed <= MAX_SEED:
            raise ValueError(f"seed must be an integer in [0, {MAX_SEED}], got {self.seed!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; expected one of {VARIANTS}")
        if self.motion_source not in MOTION_SOURCES:
            raise ValueError(f"motion_source must be one of {MOTION_SOURCES}, got "
                             f"{self.motion_source!r}")
        if self.task_layout not in tasks_lib.TASK_LAYOUTS:
            raise ValueError(f"task_layout must be one of {tasks_lib.TASK_LAYOUTS}, got "
                             f"{self.task_layout!r}")
        if self.obs_scaling not in OBS_SCALINGS:
            raise ValueError(f"obs_scaling must be one of {OBS_SCALINGS}, got "
                             f"{self.obs_scaling!r}")
        if self.sac_form not in SAC_FORMS:
            raise ValueError(f"sac_form must be one of {SAC_FORMS}, got {self.sac_form!r}")
        for name in ("latent_size", "num_train_tasks", "envs_per_task", "grad_steps",
                     "meta_batch", "batch_size", "context_batch", "replay_capacity",
                     "iterations", "update_unroll", "prior_episodes", "posterior_episodes"):
            value, least = getattr(self, name), 0 if name == "posterior_episodes" else 1
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or \
                    value < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
        for name in ("learning_rate", "max_grad_norm", "kl_weight", "reward_scale", "gamma",
                     "tau", "target_entropy_per_dim"):
            if not np.isfinite(getattr(self, name)):  # NaN slips through every comparison
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")
        if not self.hidden or any(isinstance(h, bool) or not isinstance(h, (int, np.integer))
                                  or h < 1 for h in self.hidden):
            raise ValueError(f"hidden must be a non-empty tuple of sizes >= 1, got "
                             f"{self.hidden!r}")
        if self.prior_episodes < 1 or self.posterior_episodes < 0:
            raise ValueError("prior_episodes must be >= 1 and posterior_episodes >= 0")
        if self.context_sampling not in CONTEXT_SAMPLINGS:
            raise ValueError(f"context_sampling must be one of {CONTEXT_SAMPLINGS}, got "
                             f"{self.context_sampling!r}")
        # weights, normalised: "w:p:o" (as --set passes them) or a sequence
        mix = self.context_mix
        try:
            mix = np.asarray([float(x) for x in (mix.split(":") if isinstance(mix, str)
                                                 else np.ravel(np.asarray(mix, float)))])
        except (TypeError, ValueError):
            mix = np.asarray([np.nan])
        if (mix.shape != (len(CONTEXT_KINDS),) or not np.all(mix >= 0)
                or not mix.sum() > 0 or not np.all(np.isfinite(mix))):
            raise ValueError(f"context_mix must be {len(CONTEXT_KINDS)} non-negative weights "
                             f"of {CONTEXT_KINDS} with a positive sum ('w:p:o'), got "
                             f"{self.context_mix!r}")
        # a tuple (hashable, as JSON gives a list back) of plain floats summing to 1; a mix
        # that sums to 1 already is kept as given, so loading a stored config gives it back
        if abs(mix.sum() - 1.0) > 1e-9:
            mix = mix / mix.sum()
        object.__setattr__(self, "context_mix", tuple(float(x) for x in mix))
        if self.concurrent_collection and self.posterior_episodes != self.prior_episodes:
            raise ValueError("concurrent_collection needs posterior_episodes == "
                             f"prior_episodes, got {self.posterior_episodes} and "
                             f"{self.prior_episodes}")
        if self.meta_batch > self.num_train_tasks:
            raise ValueError(f"meta_batch={self.meta_batch} exceeds num_train_tasks="
                             f"{self.num_train_tasks}")
        if not 0.0 < self.gamma < 1.0 or not 0.0 < self.tau <= 1.0:
            raise ValueError("gamma must be in (0, 1) and tau in (0, 1]")
        if self.max_grad_norm < 0:
            raise ValueError(f"max_grad_norm must be >= 0 (0: no clipping), got "
                             f"{self.max_grad_norm}")
        if self.learning_rate <= 0 or self.kl_weight < 0 or self.reward_scale <= 0:
            raise ValueError("learning_rate and reward_scale must be > 0, kl_weight >= 0")

    def training_tasks(self, env_config) -> np.ndarray:
        """This run's training task set (``tasks.training_tasks``) for ``env_config``."""
        return tasks_lib.training_tasks(env_config, self.num_train_tasks, self.seed,
                                        self.task_layout)


PRESETS = {
    # A CPU-sized run: minutes on 2 cores (docs/decisions.md, "KL weight", ran these sizes).
    "smoke": PearlConfig(num_train_tasks=8, envs_per_task=2, grad_steps=200, meta_batch=8,
                         batch_size=128, context_batch=64, replay_capacity=5_000,
                         iterations=24, max_grad_norm=10.0),
    # The GPU run of record: docs/decisions.md, "The paper preset".
    "paper": PearlConfig(num_train_tasks=64, envs_per_task=16, grad_steps=1000,
                         meta_batch=16, batch_size=256, context_batch=100,
                         replay_capacity=50_000, iterations=60, max_grad_norm=10.0,
                         concurrent_collection=True),
}


def sac_from_scratch(reward: str = "m", **overrides) -> PearlConfig:
    """The paper's baseline: the same SAC, no encoder, one task, reward m (or r)."""
    if reward not in ("m", "r"):
        raise ValueError(f"reward must be 'm' or 'r', got {reward!r}")
    fields = {"use_context": False, "variant": "MR" if reward == "m" else "MP",
              "num_train_tasks": 1, "meta_batch": 1, **overrides}
    return PearlConfig(**fields)


def preset(name: str, **overrides) -> PearlConfig:
    """A named preset with field overrides; unknown names and fields raise ValueError."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(PearlConfig)}
    unknown = set(overrides) - fields
    if unknown:
        raise ValueError(f"unknown PearlConfig fields: {sorted(unknown)}")
    return dataclasses.replace(PRESETS[name], **overrides)
