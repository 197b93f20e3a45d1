"""Camera m: signs from uncalibrated 2-D features agree with privileged m."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih import camera as camera_lib
from mjx_pih.env_config import CameraConfig
from mjx_pih.motion import camera_motion_to_hole_axes, motion_to_hole_axes

MM = 1e-3
PEG_HALF, HOLE_HALF, PEG_LEN = 5 * MM, 5.5 * MM, 30 * MM


@functools.partial(jax.jit, static_argnums=(0, 1))
def _signs(config: CameraConfig, n: int, key):
    """Privileged and camera x/y terms for n random (camera, hole, peg pose, move) draws."""

    def one(key):
        k = jax.random.split(key, 7)
        cam = camera_lib.sample_camera(k[0], config)
        hole = jnp.concatenate([jax.random.uniform(k[1], (2,), minval=-4 * MM, maxval=4 * MM),
                                jnp.zeros(1)])
        tip = hole + jnp.concatenate([
            jax.random.uniform(k[2], (2,), minval=-6 * MM, maxval=6 * MM),
            jax.random.uniform(k[3], (1,), minval=0.0, maxval=10 * MM)])
        move = jax.random.uniform(k[4], (3,), minval=-2 * MM, maxval=2 * MM).at[2].set(0.0)
        detect = functools.partial(camera_lib.detect_features, cam=cam, config=config,
                                   peg_yaw=0.0, hole_top=hole, hole_yaw=0.0, peg_half=PEG_HALF,
                                   peg_length=PEG_LEN, hole_half=HOLE_HALF)
        before = detect(k[5], tip=tip)
        after = detect(k[6], tip=tip + move)
        priv = motion_to_hole_axes(tip, tip + move, hole.at[2].set(-10 * MM))
        cam_m = camera_motion_to_hole_axes(before, after, jnp.abs(move[:2]), priv[2])
        return priv[:2], cam_m[:2], jnp.abs(move[:2])

    return jax.vmap(one)(jax.random.split(key, n))


def _agreement(config, n=20000, seed=0):
    priv, cam, moved = map(np.asarray, _signs(config, n, jax.random.PRNGKey(seed)))
    big = moved > 0.5 * MM
    detected = big & (cam != 0)
    agree = detected & (np.sign(priv) == np.sign(cam))
    return agree.sum() / detected.sum(), detected.sum() / big.sum()


def test_camera_signs_agree_with_privileged_at_default_noise():
    agreement, coverage = _agreement(CameraConfig())
    assert agreement >= 0.95, agreement
    assert coverage >= 0.7, coverage  # the peg hides the hole in the rest


def test_dropout_lowers_coverage_not_agreement():
    _base_agree, base_cov = _agreement(CameraConfig())
    agree, cov = _agreement(dataclasses.replace(CameraConfig(), dropout_prob=0.3))
    assert cov < 0.5 * base_cov  # fewer informative moves...
    assert agree >= 0.93  # ...but what is reported stays right (undetected terms are 0)


def test_pixel_noise_degrades_gracefully():
    noisy, _ = _agreement(dataclasses.replace(CameraConfig(), pixel_noise_px=2.0))
    clean, _ = _agreement(dataclasses.replace(CameraConfig(), pixel_noise_px=0.0))
    assert clean > noisy > 0.7


def test_occlusion_hides_corners_behind_peg():
    # A hole right under the peg is hidden by the peg's body (rays camera → corners pass
    # through it); a hole well on the camera's side (-y) is seen.
    strict = CameraConfig(dropout_prob=0.0)
    cam = camera_lib.sample_camera(jax.random.PRNGKey(0), strict)
    tip = jnp.array([0.0, 0.0, 5.0]) * MM

    def valid(config, hole_xy):
        hole = jnp.array([hole_xy[0], hole_xy[1], 0.0])
        return bool(camera_lib.detect_features(jax.random.PRNGKey(1), cam, config, tip, 0.0,
                                               hole, 0.0, PEG_HALF, PEG_LEN, HOLE_HALF).valid)

    assert not valid(strict, (0.0, 1 * MM))
    assert valid(strict, (0.0, -20 * MM))
    assert valid(dataclasses.replace(strict, occlusion=False), (0.0, 1 * MM))


@pytest.mark.parametrize("focal", [(250.0, 251.0), (449.0, 450.0)])
def test_camera_signs_do_not_need_calibration(focal):
    # The same rule works at both ends of the (unknown) focal-length range.
    agreement, _ = _agreement(dataclasses.replace(CameraConfig(), focal_px=focal), n=5000)
    assert agreement >= 0.94
