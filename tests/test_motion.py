"""Motion towards the hole m (Eq. 3) against hand-computed values."""

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.motion import motion_to_hole_axes, wrap_square

MM = 1e-3
HOLE = jnp.array([3.0, -2.0, -10.0]) * MM


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_towards_and_away_each_axis(axis):
    start = jnp.array([0.0, 0.0, 10.0]) * MM
    towards = start.at[axis].add(float(jnp.sign(HOLE[axis] - start[axis])) * 1.5 * MM)
    away = start.at[axis].add(-float(jnp.sign(HOLE[axis] - start[axis])) * 1.5 * MM)
    expected = np.zeros(3)
    expected[axis] = 1.5 * MM
    np.testing.assert_allclose(motion_to_hole_axes(start, towards, HOLE), expected, atol=1e-9)
    np.testing.assert_allclose(motion_to_hole_axes(start, away, HOLE), -expected, atol=1e-9)


def test_mixed_move_sums_signed_distances():
    start = jnp.array([0.0, 0.0, 10.0]) * MM
    end = jnp.array([2.0, 1.0, 9.0]) * MM  # x towards (+2), y away (-1), z down (+1)
    axes = motion_to_hole_axes(start, end, HOLE)
    np.testing.assert_allclose(axes, np.array([2.0, -1.0, 1.0]) * MM, atol=1e-9)
    assert float(jnp.sum(axes)) == pytest.approx(2.0 * MM, abs=1e-9)


def test_overshoot_counts_full_distance_when_it_ends_closer():
    # 0 → 2 mm with the hole at 1.5 mm: |1.5| → |0.5|, closer, so +2 mm moved.
    axes = motion_to_hole_axes(jnp.zeros(3), jnp.array([2.0, 0, 0]) * MM,
                               jnp.array([1.5, 0, 0]) * MM)
    assert float(axes[0]) == pytest.approx(2.0 * MM)
    # 0 → 4 mm: |1.5| → |2.5| is farther: -4 mm.
    axes = motion_to_hole_axes(jnp.zeros(3), jnp.array([4.0, 0, 0]) * MM,
                               jnp.array([1.5, 0, 0]) * MM)
    assert float(axes[0]) == pytest.approx(-4.0 * MM)


def test_blocked_move_is_zero():
    start = jnp.array([2.0, 0.0, 0.0]) * MM
    np.testing.assert_allclose(motion_to_hole_axes(start, start, HOLE), np.zeros(3))


def test_yaw_term_sign_magnitude_and_symmetry():
    deg = np.pi / 180
    scale = 0.05
    p = jnp.zeros(3)
    towards = motion_to_hole_axes(p, p, HOLE, 0.0, 2 * deg, 10 * deg, scale)
    away = motion_to_hole_axes(p, p, HOLE, 0.0, -2 * deg, 10 * deg, scale)
    assert float(towards[3]) == pytest.approx(2 * deg * scale, rel=1e-5)
    assert float(away[3]) == pytest.approx(-2 * deg * scale, rel=1e-5)
    # A square hole at 80° is the same as one at -10°: turning to +2° moves away from it.
    sym = motion_to_hole_axes(p, p, HOLE, 0.0, 2 * deg, 80 * deg, scale)
    assert float(sym[3]) == pytest.approx(-2 * deg * scale, rel=1e-5)


def test_wrap_square():
    deg = np.pi / 180
    np.testing.assert_allclose(wrap_square(jnp.array([0, 44, 46, 90, -50]) * deg),
                               np.array([0, 44, -44, 0, 40]) * deg, atol=1e-6)
