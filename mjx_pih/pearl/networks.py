"""Flax networks of PEARL: context encoder, tanh-Gaussian policy and twin Q (all 3 × 200).

As brax's ``networks.py``: modules plus ``make_networks`` returning init/apply bundles.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from mjx_pih.pearl.posterior import MIN_VARIANCE

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.out)(x)


class ContextEncoder(nn.Module):
    """One transition c → Gaussian factor (μ, σ²), σ² = softplus(·) (oyster)."""

    latent_size: int
    hidden: Sequence[int] = (200, 200, 200)

    @nn.compact
    def __call__(self, context):
        out = MLP(self.hidden, 2 * self.latent_size)(context)
        mean, pre = jnp.split(out, 2, axis=-1)
        return mean, jnp.maximum(nn.softplus(pre), MIN_VARIANCE)


class Policy(nn.Module):
    """π(a | o, z): mean and log-std of a Gaussian squashed by tanh."""

    action_size: int
    hidden: Sequence[int] = (200, 200, 200)

    @nn.compact
    def __call__(self, obs, z):
        out = MLP(self.hidden, 2 * self.action_size)(jnp.concatenate([obs, z], axis=-1))
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class TwinQ(nn.Module):
    """Q₁, Q₂(o, a, z)."""

    hidden: Sequence[int] = (200, 200, 200)

    @nn.compact
    def __call__(self, obs, action, z):
        x = jnp.concatenate([obs, action, z], axis=-1)
        return jnp.stack([MLP(self.hidden, 1)(x)[..., 0] for _ in range(2)], axis=-1)


class Value(nn.Module):
    """V(o, z) (oyster's SAC form)."""

    hidden: Sequence[int] = (200, 200, 200)

    @nn.compact
    def __call__(self, obs, z):
        return MLP(self.hidden, 1)(jnp.concatenate([obs, z], axis=-1))[..., 0]


def sample_action(key, mean, log_std):
    """Reparameterised tanh-Gaussian action and its log-probability."""
    std = jnp.exp(log_std)
    pre = mean + std * jax.random.normal(key, mean.shape)
    action = jnp.tanh(pre)
    log_prob = jnp.sum(
        -0.5 * ((pre - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi)
        - 2.0 * (jnp.log(2.0) - pre - nn.softplus(-2.0 * pre)), axis=-1)
    return action, log_prob


@dataclasses.dataclass(frozen=True)
class PearlNetworks:
    encoder: ContextEncoder
    policy: Policy
    q: TwinQ
    v: Value

    def init(self, key, obs_size: int, action_size: int, context_size: int,
             value: bool = False) -> dict[str, Any]:
        """Params of encoder, policy, twin Q (and V with ``value``)."""
        k_e, k_p, k_q, k_v = jax.random.split(key, 4)
        latent = self.encoder.latent_size
        obs, act = jnp.zeros((1, obs_size)), jnp.zeros((1, action_size))
        z = jnp.zeros((1, latent))
        params = {
            "encoder": self.encoder.init(k_e, jnp.zeros((1, context_size))),
            "policy": self.policy.init(k_p, obs, z),
            "q": self.q.init(k_q, obs, act, z),
        }
        if value:
            params["v"] = self.v.init(k_v, obs, z)
        return params


def make_networks(latent_size: int, action_size: int,
                  hidden: Sequence[int] = (200, 200, 200)) -> PearlNetworks:
    return PearlNetworks(ContextEncoder(latent_size, tuple(hidden)),
                         Policy(action_size, tuple(hidden)), TwinQ(tuple(hidden)),
                         Value(tuple(hidden)))
