"""ood_distance: the rings beyond the training square, and its bad-input errors."""

import numpy as np
import pytest

from benchmarks.ood_distance import EDGE_MM, main, rings_mm
from mjx_pih import tasks as tasks_lib
from mjx_pih.env_config import EnvConfig


def test_rings_by_hand():
    assert rings_mm(4.0, 7.0, 1.0) == [(4.0 + EDGE_MM, 5.0), (5.0, 6.0), (6.0, 7.0)]
    # an outer edge off the grid closes the last ring there
    assert rings_mm(4.0, 6.5, 1.0) == [(4.0 + EDGE_MM, 5.0), (5.0, 6.0), (6.0, 6.5)]


def test_ring_holes_lie_in_their_ring():
    config = EnvConfig()
    for lo, hi in rings_mm(config.train_offset_mm, 10.0, 2.0):
        holes_mm = tasks_lib.ood_tasks(config, 32, 0, low_mm=lo, high_mm=hi)[:, :2] * 1e3
        radius = np.abs(holes_mm).max(axis=1)
        assert np.all((radius >= lo - 1e-3) & (radius <= hi + 1e-3))


def test_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="must exceed"):
        rings_mm(4.0, 4.0, 1.0)
    with pytest.raises(ValueError, match="positive"):
        rings_mm(4.0, 8.0, 0.0)
    with pytest.raises(SystemExit):  # not an export directory
        main([str(tmp_path), "--out", str(tmp_path / "x.json")])
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--trials", "0", "--out", str(tmp_path / "x.json")])
