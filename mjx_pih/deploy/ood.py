"""OOD latent ascent on the robot side (NumPy only): the twin of ``mjx_pih.pearl.ood``.

The encoder MLP's backward pass is written out by hand (ReLU hidden layers, a linear output
split into the factor means and softplus variances, the product of Gaussians, L_OOD), and
Adam is optax's (bias-corrected, ε outside the square root), so the same samples give the
same encoder copy and posterior path as the JAX loop. ``OODAdapter`` has the interface of
``runner.Adapter`` and so drops into ``session.run_trial``.
"""

from __future__ import annotations

import numpy as np

from mjx_pih.deploy.runner import MIN_VARIANCE, PearlPolicy, softplus
from mjx_pih.ood_config import OODConfig, check_next_mask, sample_mask_of

ADAM_B1, ADAM_B2, ADAM_EPS = 0.9, 0.999, 1e-8  # optax.adam's defaults


def _sigmoid(x):
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def posterior(mean, variance, mask=None):
    """Product of Gaussians over axis -2 (masked transitions dropped); no data → prior."""
    precision = 1.0 / np.maximum(variance, MIN_VARIANCE)
    if mask is not None:
        precision = precision * np.asarray(mask, np.float64)[..., None]
    total = precision.sum(-2)
    has_data = total > 0
    var = np.where(has_data, 1.0 / np.where(has_data, total, 1.0), 1.0)
    return np.where(has_data, var * (mean * precision).sum(-2), 0.0), var


def ood_loss_and_grad(layers, context, z, m, anchor_mean, config: OODConfig, mask=None,
                      sample_mask=None, alpha_2: float | None = None):
    """L_OOD of one round and its gradient with respect to every (kernel, bias).

    Args:
      layers: the encoder copy, [(kernel, bias), ...] (``runner._layers`` layout).
      context: (L, feat) context features the posterior is inferred from; z: (N, latent);
        m: (N,) on the context's scale.
      anchor_mean: (latent,) μᵢ, held fixed.
      mask: optional (L,) weights in {0, 1} of the context.
      sample_mask: optional (N,) weights of the samples; defaults to ``mask`` when the
        context is the round's (L = N; another length is refused).
      alpha_2: the width term's weight, instead of ``config.alpha_2`` (a round's
        ``OODConfig.alpha_2_at``).
    Returns:
      (loss, grads as [(d kernel, d bias), ...], (posterior mean, posterior variance)).
    """
    x = np.asarray(context, np.float64)
    z, m = np.asarray(z, np.float64), np.asarray(m, np.float64)
    w = np.ones(len(x)) if mask is None else np.asarray(mask, np.float64)
    sample_mask = sample_mask_of(mask, sample_mask, len(m))
    ws = np.ones(len(m)) if sample_mask is None else np.asarray(sample_mask, np.float64)
    if config.baseline:  # m is data: the baseline shifts it and changes no derivative
        m = m - np.sum(ws * m) / max(np.sum(ws), 1.0)
    inputs, pre_acts = [], []
    for i, (kernel, bias) in enumerate(layers):
        inputs.append(x)
        h = x @ kernel + bias
        if i < len(layers) - 1:
            pre_acts.append(h)
            x = np.maximum(h, 0.0)
        else:
            x = h
    latent = x.shape[-1] // 2
    mean_n, pre = x[:, :latent], x[:, latent:]
    soft = softplus(pre)
    var_n = np.maximum(soft, MIN_VARIANCE)
    precision = w[:, None] / var_n
    total = precision.sum(0)
    has_data = total > 0
    var = np.where(has_data, 1.0 / np.where(has_data, total, 1.0), 1.0)
    mu = np.where(has_data, var * (mean_n * precision).sum(0), 0.0)
    diff = z - mu
    log_p = -0.5 * np.sum(diff**2 / var + np.log(2 * np.pi * var), axis=-1)
    anchor = np.asarray(anchor_mean, np.float64)
    alpha_2 = config.alpha_2 if alpha_2 is None else float(alpha_2)
    # prob(zₙ) and d(first term) / d log pₙ, per OODConfig.prob_form
    if config.prob_form == "density":
        prob = np.exp(log_p)
        g_logp = -config.alpha_1 * ws * m * prob
    elif config.prob_form == "log":
        prob = log_p
        g_logp = -config.alpha_1 * ws * m
    else:  # "normalised": sₙ = pₙ / Σ p, so d Σ s·m / d log pₖ = sₖ (mₖ − Σ s·m)
        kept = ws > 0
        top = np.max(log_p[kept]) if kept.any() else 0.0
        shifted = ws * np.exp(log_p - top)
        prob = shifted / max(np.sum(shifted), 1e-30)
        g_logp = -config.alpha_1 * prob * (ws * m - np.sum(ws * prob * m))
    loss = (-config.alpha_1 * np.sum(ws * prob * m) + alpha_2 * np.sum(1.0 / var)
            + config.alpha_3 * np.sum((mu - anchor) ** 2))

    # Backward: loss → (μ, σ²) → (Σ precision, Σ mean·precision) → factors → MLP.
    g_mu = (g_logp[:, None] * diff / var).sum(0) + 2 * config.alpha_3 * (mu - anchor)
    g_var = ((g_logp[:, None] * 0.5 * (diff**2 / var**2 - 1.0 / var)).sum(0)
             - alpha_2 / var**2)
    g_total = np.where(has_data, -g_var * var**2 - g_mu * mu * var, 0.0)
    g_weighted = np.where(has_data, g_mu * var, 0.0)  # d loss / d Σ mean·precision
    g_mean_n = g_weighted * precision
    g_var_n = (g_weighted * mean_n + g_total) * (-w[:, None] / var_n**2)
    g_pre = g_var_n * _sigmoid(pre) * (soft > MIN_VARIANCE)
    g = np.concatenate([g_mean_n, g_pre], axis=-1)
    grads = [None] * len(layers)
    for i in range(len(layers) - 1, -1, -1):
        grads[i] = (inputs[i].T @ g, g.sum(0))
        if i > 0:
            g = (g @ layers[i][0].T) * (pre_acts[i - 1] > 0)
    return loss, grads, (mu, var)


class Adam:
    """optax.adam over a list of (kernel, bias): moments, step count, bias correction."""

    def __init__(self, layers, learning_rate: float):
        self.learning_rate = learning_rate
        self.mu = [np.zeros_like(a) for layer in layers for a in layer]
        self.nu = [np.zeros_like(a) for layer in layers for a in layer]
        self.count = 0

    def step(self, layers, grads):
        """The updated layers (new arrays; the inputs are left as they were)."""
        self.count += 1
        c1, c2 = 1 - ADAM_B1**self.count, 1 - ADAM_B2**self.count
        params = [a for layer in layers for a in layer]
        flat = [g for layer in grads for g in layer]
        new = []
        for i, (param, grad) in enumerate(zip(params, flat, strict=True)):
            self.mu[i] = ADAM_B1 * self.mu[i] + (1 - ADAM_B1) * grad
            self.nu[i] = ADAM_B2 * self.nu[i] + (1 - ADAM_B2) * grad**2
            new.append(param - self.learning_rate * (self.mu[i] / c1)
                       / (np.sqrt(self.nu[i] / c2) + ADAM_EPS))
        return [(new[2 * i], new[2 * i + 1]) for i in range(len(layers))]


def round_update(layers, adam: Adam, context, z, m, anchor_mean, config: OODConfig,
                 mask=None, sample_mask=None, next_context=None, next_mask=None,
                 round_index: int = 0):
    """``config.grad_steps`` Adam steps on L_OOD with round ``round_index``'s α₂; returns
    (layers, posterior over ``next_context`` (default: ``context``; a ``next_context`` needs
    its ``next_mask``), last loss)."""
    check_next_mask(mask, next_context, next_mask)
    loss = np.nan
    alpha_2 = config.alpha_2_at(round_index)
    for _ in range(config.grad_steps):
        loss, grads, _ = ood_loss_and_grad(layers, context, z, m, anchor_mean, config, mask,
                                           sample_mask, alpha_2)
        layers = adam.step(layers, grads)
    if next_context is None:
        next_context, next_mask = context, mask
    out = _encode(layers, next_context)
    return layers, posterior(*out, next_mask), loss


def _encode(layers, context):
    x = np.asarray(context, np.float64)
    for i, (kernel, bias) in enumerate(layers):
        x = x @ kernel + bias
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)
    latent = x.shape[-1] // 2
    return x[:, :latent], np.maximum(softplus(x[:, latent:]), MIN_VARIANCE)


class OODAdapter:
    """Latent ascent for one trial: ``act`` / ``observe`` as ``runner.Adapter``.

    The first ``explore_steps`` transitions act on one z ~ N(0, I); their posterior under the
    trained encoder starts the rounds. Each round acts on a fresh z ~ posterior per step and,
    after ``config.samples`` transitions, updates the trial's encoder copy (``round_update``)
    and takes its posterior over them. ``updates`` counts posterior updates (rounds, plus the
    first posterior); ``mean_path`` holds every posterior mean.
    """

    def __init__(self, policy: PearlPolicy, config: OODConfig, explore_steps: int,
                 seed: int = 0, sample_actions: bool = True):
        if explore_steps < 1:
            raise ValueError(f"explore_steps must be >= 1, got {explore_steps}")
        if policy.sensor == "force":  # L_OOD is built on m
            raise ValueError("the OOD latent ascent needs m in the context; a force export's "
                             "context is the F/T reading f")
        if policy.variant == "OP":  # its context signal is the sparse reward, not m
            raise ValueError("the OOD latent ascent needs m in the context (an MP or MR "
                             "export); an OP export's context holds the sparse reward")
        self.policy, self.config, self.explore_steps = policy, config, int(explore_steps)
        self.sample_actions = sample_actions
        self.rng = np.random.default_rng(seed)
        self.layers = [(k.copy(), b.copy()) for k, b in policy.encoder]
        self.adam = Adam(self.layers, config.learning_rate)
        latent = policy.latent_size
        self.mean, self.variance = np.zeros(latent), np.ones(latent)
        self.z = self.rng.standard_normal(latent)  # the exploration episode's z ~ prior
        self.seen = 0
        self.updates = 0
        self.mean_path: list[np.ndarray] = []
        self.losses: list[float] = []
        self._round: list[tuple] = []  # (context, z, m, informative) of the current round
        self._explored: list[tuple] = []
        self._sampled: tuple | None = None  # (context, mask) of the current posterior

    @property
    def exploring(self) -> bool:
        return self.seen < self.explore_steps

    def act(self, obs):
        """The policy's action for ``obs``; in a round on a fresh z ~ current posterior."""
        if not self.exploring:
            self.z = self.mean + np.sqrt(self.variance) * self.rng.standard_normal(
                self.mean.shape)
        return self.policy.action(obs, self.z, self.rng if self.sample_actions else None)

    def observe(self, obs, action, next_obs, signal, episode_ended: bool,
                informative: bool = True):
        """Add the transition just acted; update at the end of exploration and of each round.

        ``episode_ended`` is not used (rounds count transitions, not episodes); it is there
        for ``runner.Adapter``'s interface."""
        del episode_ended
        context = self.policy.context_features(obs, action, next_obs, signal)
        m = float(signal) * self.policy.signal_scale
        self.seen += 1
        if self.seen <= self.explore_steps:
            self._explored.append((context, float(informative)))
            if self.seen == self.explore_steps:
                ctx = np.stack([c for c, _ in self._explored])
                mask = np.array([w for _, w in self._explored])
                self._sampled = (ctx, mask)  # whose posterior the next zₙ come from
                self.mean, self.variance = posterior(*_encode(self.layers, ctx), mask)
                self.mean_path.append(self.mean.copy())
                self.updates += 1
            return
        self._round.append((context, self.z.copy(), m, float(informative)))
        if len(self._round) == self.config.samples:
            ctx, z, m_all, mask = (np.stack([r[i] for r in self._round]) for i in range(4))
            mode = self.config.posterior_context  # as the JAX loop's
            loss_ctx = (ctx, mask) if mode == "round" else self._sampled
            self._sampled = self._sampled if mode == "explored" else (ctx, mask)
            self.layers, (self.mean, self.variance), loss = round_update(
                self.layers, self.adam, loss_ctx[0], z, m_all, self.mean, self.config,
                loss_ctx[1], mask, *self._sampled, round_index=len(self.losses))
            self.mean_path.append(self.mean.copy())
            self.losses.append(float(loss))
            self.updates += 1
            self._round = []
