"""PEARL forward passes in NumPy: encoder → product-of-Gaussians posterior → policy action.

Matches ``mjx_pih.pearl`` (networks.py, posterior.py, context.py) to ~1e-6 on the same params.
"""

from __future__ import annotations

import itertools

import numpy as np

from mjx_pih.deploy import export_format

MIN_VARIANCE = 1e-7
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # as mjx_pih.pearl.networks
MODES = ("single", "trajectory")


def softplus(x):
    """log(1 + eˣ), stable for large x (the encoder's variance head)."""
    return np.logaddexp(0.0, x)


def _mlp(layers, x):
    for i, (kernel, bias) in enumerate(layers):
        x = x @ kernel + bias
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return x


def _layers(arrays, network):
    """[(kernel, bias), ...] of ``network``'s MLP, in order."""
    prefix = f"{network}/params/MLP_0/Dense_"
    count = len({k for k in arrays if k.startswith(prefix)}) // 2
    if count == 0:
        raise export_format.ExportError(f"export has no {network} network")
    layers = []
    for i in range(count):
        try:
            layers.append((arrays[f"{prefix}{i}/kernel"].astype(np.float64),
                           arrays[f"{prefix}{i}/bias"].astype(np.float64)))
        except KeyError as err:
            raise export_format.ExportError(f"{network} is missing layer {err}") from None
    expected = {f"{prefix}{i}/{part}" for i in range(count) for part in ("kernel", "bias")}
    unexpected = sorted(k for k in arrays if k.startswith(f"{network}/") and k not in expected)
    if unexpected:  # an array the forward pass would silently ignore: not this network
        raise export_format.ExportError(f"{network} has arrays outside its MLP layers "
                                        f"0..{count - 1}: {unexpected}")
    for i, (kernel, bias) in enumerate(layers):
        if kernel.ndim != 2 or bias.shape != kernel.shape[1:]:
            raise export_format.ExportError(f"{network} layer {i}: kernel {list(kernel.shape)} "
                                            f"and bias {list(bias.shape)} do not form a layer")
    for (k0, _), (k1, _) in itertools.pairwise(layers):
        if k0.shape[1] != k1.shape[0]:
            raise export_format.ExportError(f"{network} layer shapes do not chain: "
                                            f"{k0.shape} then {k1.shape}")
    return layers


class PearlPolicy:
    """The exported encoder and policy with the posterior maths, NumPy only."""

    def __init__(self, arrays: dict[str, np.ndarray], manifest: dict):
        export_format.validate(manifest)  # also for manifests that did not come from read
        self.manifest = manifest
        self.latent_size = int(manifest["latent_size"])
        self.obs_size = int(manifest["obs_size"])
        self.action_size = int(manifest["action_size"])
        self.obs_scale = np.asarray(manifest["obs_scale"], np.float64)  # per obs dimension
        if self.obs_scale.shape != (self.obs_size,):
            raise export_format.ExportError(
                f"obs_scale has shape {self.obs_scale.shape}, expected ({self.obs_size},)")
        self.signal_scale = float(manifest["signal_scale"])
        self.variant = manifest["variant"]
        self.sensor = manifest["sensor"]
        # A force export's signal is f (6,), scaled per component; else r or m (a scalar).
        self.force_scale = (np.asarray(manifest[export_format.FORCE_SCALE_FIELD], np.float64)
                            if self.sensor == "force" else None)
        self.encoder = _layers(arrays, "encoder")
        self.policy = _layers(arrays, "policy")
        context = export_format.context_size(manifest)
        if (self.encoder[0][0].shape[0] != context
                or self.encoder[-1][0].shape[1] != 2 * self.latent_size):
            raise export_format.ExportError("encoder shapes do not fit the manifest's sizes")
        if (self.policy[0][0].shape[0] != self.obs_size + self.latent_size
                or self.policy[-1][0].shape[1] != 2 * self.action_size):
            raise export_format.ExportError("policy shapes do not fit the manifest's sizes")

    @classmethod
    def load(cls, directory: str, allow_unsigned: bool = False) -> PearlPolicy:
        """The verified export in ``directory`` (``export_format.read``); ExportError if not."""
        return cls(*export_format.read(directory, allow_unsigned))

    def context_features(self, obs, action, next_obs, signal):
        """c = (o, a, o′, r|m) scaled as in training, or (o, a, o′, f) for a force export
        (``signal`` the 6-D F/T reading); leading dims broadcast."""
        if self.force_scale is not None:
            signal = np.asarray(signal, np.float64)
            if signal.shape[-1:] != (export_format.FT_SIZE,):
                raise ValueError(f"a force export's signal is the F/T reading (..., "
                                 f"{export_format.FT_SIZE}), got shape {signal.shape}")
            signal = signal * self.force_scale
        else:
            signal = np.asarray(signal, np.float64)
            if signal.shape != np.shape(obs)[:-1]:  # e.g. an F/T reading given to an m export
                raise ValueError(f"this export's signal is one number per transition (sensor "
                                 f"{self.sensor!r}: r or m), got shape {signal.shape} for "
                                 f"observations of shape {np.shape(obs)}; an F/T reading "
                                 "needs a force export")
            signal = signal[..., None] * self.signal_scale
        return np.concatenate([np.asarray(obs) * self.obs_scale, np.asarray(action),
                               np.asarray(next_obs) * self.obs_scale, signal], axis=-1)

    def encode(self, context):
        """Per-transition Gaussian factors (μ, σ²), σ² = softplus(·)."""
        out = _mlp(self.encoder, np.asarray(context, np.float64))
        mean, pre = np.split(out, 2, axis=-1)
        return mean, np.maximum(softplus(pre), MIN_VARIANCE)

    @staticmethod
    def posterior(mean, variance):
        """Product of Gaussians over the transitions axis (-2); no transitions → prior."""
        if mean.shape[-2] == 0:
            shape = mean.shape[:-2] + mean.shape[-1:]
            return np.zeros(shape), np.ones(shape)
        precision = 1.0 / np.maximum(variance, MIN_VARIANCE)
        var = 1.0 / precision.sum(-2)
        return var * (mean * precision).sum(-2), var

    def action(self, obs, z, rng: np.random.Generator | None = None):
        """Policy action in [-1, 1]: tanh(μ(o, z)), or tanh(μ + σ ε) when ``rng`` is given."""
        x = np.concatenate([np.asarray(obs) * self.obs_scale, np.asarray(z)], axis=-1)
        mean, log_std = np.split(_mlp(self.policy, x), 2, axis=-1)
        if rng is None:
            return np.tanh(mean)
        log_std = np.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)
        return np.tanh(mean + np.exp(log_std) * rng.standard_normal(mean.shape))


def check_prior_segment(prior_segment: int | None, mode: str) -> None:
    """``prior_segment`` is None or an int >= 1, and only for trajectory-based adaptation."""
    if prior_segment is None:
        return
    if isinstance(prior_segment, bool) or not isinstance(prior_segment, int) or prior_segment < 1:
        raise ValueError(f"prior_segment must be an int >= 1 or None, got {prior_segment!r}")
    if mode != "trajectory":
        raise ValueError(f"prior_segment splits the z ~ prior trajectory of trajectory-based "
                         f"adaptation; mode {mode!r} has none")


class Adapter:
    """Keeps the context of one robot episode sequence and the current z (host-side state).

    ``prior_segment=k`` (trajectory mode): a new z ~ prior every k moves of the first
    trajectory, as ``mjx_pih.pearl.adaptation.adapt``'s."""

    def __init__(self, policy: PearlPolicy, mode: str = "single", seed: int = 0,
                 sample_z: bool = True, sample_actions: bool = True,
                 prior_segment: int | None = None):
        if mode not in MODES:
            raise ValueError(f"unknown adaptation mode {mode!r}; expected one of {MODES}")
        check_prior_segment(prior_segment, mode)
        self.prior_segment, self.prior_moves = prior_segment, 0
        self.policy, self.mode, self.sample_z = policy, mode, sample_z
        self.sample_actions = sample_actions
        self.rng = np.random.default_rng(seed)
        # Each transition is encoded once; its Gaussian factor is kept for later products.
        self.factor_means: list[np.ndarray] = []
        self.factor_vars: list[np.ndarray] = []
        self.updates = 0
        self.mean, self.variance = np.zeros(policy.latent_size), np.ones(policy.latent_size)
        self.z = self._draw()

    def _draw(self):
        if not self.sample_z:
            return self.mean.copy()
        return self.mean + np.sqrt(self.variance) * self.rng.standard_normal(self.mean.shape)

    def act(self, obs):
        """The policy's action for ``obs`` under the current z (sampled unless told not to,
        as in ``mjx_pih.pearl.adaptation``'s default)."""
        return self.policy.action(obs, self.z, self.rng if self.sample_actions else None)

    def observe(self, obs, action, next_obs, signal, episode_ended: bool,
                informative: bool = True):
        """Add one transition; recompute the posterior when the mode says so.

        ``informative=False`` keeps the transition out of the context (its signal is not
        known, e.g. camera m with a feature missed); the posterior is still recomputed, and
        z redrawn, at the stated moments."""
        if informative:
            mean, var = self.policy.encode(
                self.policy.context_features(obs, action, next_obs, signal))
            self.factor_means.append(mean)
            self.factor_vars.append(var)
        if self.mode == "single" or episode_ended:
            latent = self.policy.latent_size
            self.mean, self.variance = self.policy.posterior(
                np.reshape(self.factor_means, (-1, latent)),
                np.reshape(self.factor_vars, (-1, latent)))
            self.z = self._draw()
            self.updates += 1
        elif self.prior_segment is not None and self.updates == 0:  # still the prior's
            self.prior_moves += 1
            if self.prior_moves % self.prior_segment == 0:
                self.z = self._draw()
