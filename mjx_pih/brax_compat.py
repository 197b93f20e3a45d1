"""brax's training wrappers for the peg-in-hole env, with an auto-reset that restarts all of it.

brax's ``AutoResetWrapper`` restores only ``pipeline_state`` and ``obs`` of a finished episode.
``PegInHoleEnv`` keeps its episode in ``state.info`` too (the step count its time limit reads,
the camera, the image features, the F/T bias), so under brax's wrapper every episode after
the first would end after one step. ``wrap`` is brax's ``envs.training.wrap`` with
``EpisodeAutoReset`` in its place; pass it as ``wrap_env_fn`` to brax's trainers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Wrapper
from brax.envs.wrappers.training import (
    DomainRandomizationVmapWrapper,
    EpisodeWrapper,
    VmapWrapper,
)

from mjx_pih.pearl.rollout import select

FIRST = "first_episode_state"
"""The info key holding each env's first (pipeline_state, obs, info)."""

KEPT = ("rng", "steps", "truncation", "episode_metrics", "episode_done", FIRST)
"""Info keys that run on across episodes (the env's key, EpisodeWrapper's bookkeeping)."""


class EpisodeAutoReset(Wrapper):
    """Envs whose episode ended restart from their whole first state, info included."""

    def reset(self, rng: jax.Array):
        state = self.env.reset(rng)
        own = {k: v for k, v in state.info.items() if k not in KEPT}
        state.info[FIRST] = (state.pipeline_state, state.obs, own)
        return state

    def step(self, state, action: jax.Array):
        if "steps" in state.info:  # as brax's AutoResetWrapper: EpisodeWrapper's count
            state.info["steps"] = jnp.where(state.done, 0, state.info["steps"])
        state = self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)
        pipeline, obs, own = state.info[FIRST]
        ended = state.done > 0
        info = dict(state.info)
        info.update(select(ended, own, {k: info[k] for k in own}))
        return state.replace(pipeline_state=select(ended, pipeline, state.pipeline_state),
                             obs=select(ended, obs, state.obs), info=info)


def wrap(env, episode_length: int = 1000, action_repeat: int = 1, randomization_fn=None):
    """brax's training wrap (vmap, episode limit, auto-reset) with ``EpisodeAutoReset``."""
    env = (VmapWrapper(env) if randomization_fn is None
           else DomainRandomizationVmapWrapper(env, randomization_fn))
    return EpisodeAutoReset(EpisodeWrapper(env, episode_length, action_repeat))
