"""z_placement: the quadratic z → hole fit and the closest z pairs, on hand-made posteriors."""

import numpy as np
import pytest

from benchmarks.z_placement import z_placement


def _tasks(z, hole):
    return [{"z_mean": list(zi), "z_var": [0.04, 0.01], "hole_mm": list(hi)}
            for zi, hi in zip(z, hole)]


def test_a_quadratic_map_leaves_no_residual_and_pairs_are_ranked():
    z = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [2, 0], [0, 2], [2, 1], [0.05, 0]])
    hole = np.column_stack([1 + 2 * z[:, 0] - z[:, 1] ** 2, 0.5 * z[:, 0] * z[:, 1]])
    row = z_placement(_tasks(z, hole))
    assert row["rms_residual_mm"] < 1e-9
    assert row["posterior_std_range"] == pytest.approx([0.1, 0.2])
    first = row["closest_z_pairs"][0]
    assert first["tasks"] == [0, 7] and first["z_distance"] == pytest.approx(0.05)
    assert first["hole_distance_mm"] == pytest.approx(0.1)  # 2 · 0.05 in x


def test_bad_inputs():
    with pytest.raises(ValueError, match="2-D latent"):
        z_placement([{"z_mean": [0, 0, 0], "z_var": [1, 1, 1], "hole_mm": [0, 0]}] * 8)
    with pytest.raises(ValueError, match="cannot test"):
        z_placement(_tasks(np.zeros((6, 2)), np.zeros((6, 2))))
