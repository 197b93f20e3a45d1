"""Camera m: signs from uncalibrated 2-D features agree with privileged m."""

import dataclasses

import jax
import jax.numpy as jnp
import pytest

from benchmarks.camera_agreement import sign_agreement
from mjx_pih import camera as camera_lib
from mjx_pih.env_config import CameraConfig

MM = 1e-3
PEG_HALF, HOLE_HALF, PEG_LEN = 5 * MM, 5.5 * MM, 30 * MM


def _agreement(config, n=20000, seed=0):
    row = sign_agreement(config, n, seed)
    return row["agreement"], row["coverage"]


def test_camera_signs_agree_with_privileged_at_default_noise():
    agreement, coverage = _agreement(CameraConfig())
    assert agreement >= 0.95, agreement
    assert 0.35 <= coverage <= 0.7, coverage  # the peg hides the hole in the rest


def test_dropout_lowers_coverage_not_agreement():
    _base_agree, base_cov = _agreement(CameraConfig())
    agree, cov = _agreement(dataclasses.replace(CameraConfig(), dropout_prob=0.3))
    assert cov < 0.5 * base_cov  # fewer informative moves...
    assert agree >= 0.93  # ...but what is reported stays right (undetected terms are 0)


def test_pixel_noise_degrades_gracefully():
    noisy, _ = _agreement(dataclasses.replace(CameraConfig(), pixel_noise_px=2.0))
    clean, _ = _agreement(dataclasses.replace(CameraConfig(), pixel_noise_px=0.0))
    assert clean > noisy > 0.7


def test_occlusion_hides_the_hole_outline_behind_peg():
    # A hole right under the peg is hidden by the peg's body (rays camera → its outline pass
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


def test_visible_rim_is_measured_per_edge_direction():
    # Camera straight above the tip (no jitter, f = 300 px, 130 mm up), the hole 6 mm to +x
    # of a tip 5 mm up: the peg box (no margin) hides nothing of a hole that far,
    # so each edge direction shows its full outline, 2 edges · 11 mm · f / depth pixels.
    cam = camera_lib.CameraParams(jnp.array([300.0, 300.0]), jnp.array([160.0, 120.0]),
                                  jnp.diag(jnp.array([1.0, -1.0, -1.0])),
                                  jnp.array([0.0, 0.0, 130.0]) * MM)
    tip = jnp.array([0.0, 0.0, 5.0]) * MM
    hole = jnp.array([16.0, 0.0, 0.0]) * MM
    rim = camera_lib._visible_rim_px(cam, cam.rotation, tip + cam.offset, jnp.eye(3), tip,
                                     hole, 0.0, PEG_HALF, PEG_LEN, HOLE_HALF)
    full = 2 * 11.0 * 300.0 / 135.0
    assert jnp.allclose(rim, full, rtol=1e-4), (rim, full)
    # Right under the tip the peg covers it all.
    rim = camera_lib._visible_rim_px(cam, cam.rotation, tip + cam.offset, jnp.eye(3), tip,
                                     jnp.zeros(3), 0.0, PEG_HALF, PEG_LEN, HOLE_HALF)
    assert jnp.all(rim == 0.0), rim


@pytest.mark.parametrize("focal", [(250.0, 251.0), (449.0, 450.0)])
def test_camera_signs_do_not_need_calibration(focal):
    # The same rule works at both ends of the (unknown) focal-length range.
    agreement, _ = _agreement(dataclasses.replace(CameraConfig(), focal_px=focal), n=5000)
    assert agreement >= 0.94


def test_camera_agreement_refuses_shapes_of_other_sizes_and_repeats():
    """The image case's moves and camera model are CPSH-sized: CPSH-L is refused by name, and
    a shape named twice is a clear error, both before any frame is rendered."""
    from benchmarks import camera_agreement

    with pytest.raises(ValueError, match="CPSH's sizes"):
        camera_agreement.image_sign_agreement(1, shape="CPSH-L")
    for argv in (["--shapes", "CPSH-L"], ["--shapes", "GPGH", "GPGH"]):
        with pytest.raises(SystemExit):
            camera_agreement.main([*argv, "--draws", "1", "--out", "/dev/null"])
