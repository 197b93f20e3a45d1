"""The wrist force/torque sensor model, jax-free: one definition for the MJX env and the
simulated robot (``mjx_pih.deploy.sim_robot``), so both report f by the same lines.

f = −(MuJoCo's force and torque sensors) + b + σ · ε: the sensors read what the end-effector
exerts on the peg, f is the environment's wrench on the peg (pressing down reads +z), tared;
b is a bias drawn at each ``reset_task`` (std ``EnvConfig.ft_bias_std``; the episodes an env
restarts from its first state keep it, as a sensor's offset stays over a trial) and ε fresh
unit noise per reading (std ``EnvConfig.ft_noise_std``), each a (force N, torque N·m) pair.
"""

from __future__ import annotations

import numpy as np

FT_SIZE = 6  # force (3) then torque (3)


def ft_std(std_pair, dtype=np.float32) -> np.ndarray:
    """The (6,) per-component std of a (force N, torque N·m) pair."""
    return np.repeat(np.asarray(std_pair, dtype), 3)


def ft_reading(sensordata, bias, unit_noise, noise_std):
    """f of one reading from the model's sensordata (force, torque first; numpy or jax).

    Args:
      sensordata: the model's sensor values; its first 6 are the force and torque sensors.
      bias: (6,) this episode's bias b.
      unit_noise: (6,) standard-normal draw ε of this reading.
      noise_std: (6,) σ (``ft_std`` of ``EnvConfig.ft_noise_std``).
    Returns:
      (6,) f, N and N·m."""
    return -sensordata[:FT_SIZE] + bias + noise_std * unit_noise
