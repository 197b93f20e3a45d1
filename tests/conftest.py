"""Test-wide settings, set before any test module imports mujoco or compiles with jax."""

import os

# The simulated robot renders offscreen; mujoco picks its GL backend when first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # after the GL choice

from mjx_pih import compile_cache

# A persistent compilation cache: modules that trace the same env step or trainer compile it
# once per machine, and a second run of the suite reuses every compile.
compile_cache.enable()


import pytest


@pytest.fixture(scope="session")
def camera_export(tmp_path_factory):
    """An untrained MP export (camera m, small networks): for deploy paths, not for success."""
    import numpy as np

    from mjx_pih.env_config import EnvConfig
    from mjx_pih.export import export_params
    from mjx_pih.pearl.config import PearlConfig
    from mjx_pih.pearl.context import context_size
    from mjx_pih.pearl.networks import make_networks

    env, pearl = EnvConfig(), PearlConfig(hidden=(16, 16))
    nets = make_networks(pearl.latent_size, env.action_size, pearl.hidden)
    params = nets.init(jax.random.PRNGKey(0), env.obs_size, env.action_size,
                       context_size(env.obs_size, env.action_size))
    out = str(tmp_path_factory.mktemp("export") / "mp")
    export_params(params, pearl, env, out, train_tasks=np.zeros((2, 3)))
    return out
