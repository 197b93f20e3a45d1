"""Sharded training over 2 (forced host) devices gives the 1-device result."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest


@pytest.mark.slow
def test_two_devices_match_one():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    helper = os.path.join(os.path.dirname(__file__), "_sharded_run.py")
    proc = subprocess.run([sys.executable, helper], env=env, capture_output=True, text=True,
                          timeout=600, check=True)
    out = json.loads(proc.stdout.strip().splitlines()[-1])  # mujoco may print notices first
    assert out["devices"] == 2
    assert out["sharded"]["buffer_devices"] == 2  # the task buffers live on both devices
    for a, b in zip(out["single"]["params"], out["sharded"]["params"]):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    assert abs(out["single"]["critic_loss"] - out["sharded"]["critic_loss"]) < 1e-3
