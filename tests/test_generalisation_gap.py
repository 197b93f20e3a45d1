"""The test-gap analysis of deploy_sim results: bins, rebuilt training holes, bad input."""

import dataclasses
import json

import numpy as np
import pytest

from benchmarks import generalisation_gap as gap
from mjx_pih.pearl.config import preset


def test_bins_by_distance():
    distance = np.array([0.2, 0.9, 1.2, 2.5, 2.6, 4.0])
    success = np.array([True, False, True, True, False, False])
    bins = gap.by_distance(distance, success)
    assert [b["episodes"] for b in bins] == [2, 1, 0, 2, 1]
    assert [b["success_rate"] for b in bins] == [0.5, 1.0, None, 0.5, 0.0]


def _result(tmp_path, train_offset_mm=0.0):
    manifest = {"pearl_config": dataclasses.asdict(preset("smoke"))}
    train = gap.training_holes_mm(manifest)
    episode = lambda hole, ok: {"task_mm": [*map(float, hole), 0.0], "success": ok}
    result = {
        "benchmark": "deploy_sim", "device": "cpu", "commit": "abc", "motion": "camera",
        "export_manifest": manifest,
        "success_rate": {"train": 1.0, "test": 0.5},
        "summaries": {
            "train": {"per_episode": [episode(h + train_offset_mm, True) for h in train]},
            # on a training hole; and (4.0, -0.5) mm, nearest (2.8, 1.2): √(1.2² + 1.7²) mm
            "test": {"per_episode": [episode(train[0], True), episode((4.0, -0.5), False)]}},
    }
    path = tmp_path / "deploy_sim_x.json"
    path.write_text(json.dumps(result))
    return str(path), train


def test_analyse_measures_nearest_training_hole(tmp_path):
    path, train = _result(tmp_path)
    np.testing.assert_allclose(train[1], [2.8, 1.2], atol=0.05)  # the smoke set's second hole
    row = gap.analyse(path)
    np.testing.assert_allclose(row["test_nearest_train_mm"], [0.0, np.hypot(1.2, 1.7)],
                               atol=0.05)
    assert row["max_success_distance_mm"] == pytest.approx(0.0, abs=1e-6)
    assert row["success_by_distance"][0]["success_rate"] == 1.0
    assert row["success_by_distance"][3]["success_rate"] == 0.0


def test_training_episodes_off_the_rebuilt_holes_are_refused(tmp_path):
    path, _ = _result(tmp_path, train_offset_mm=1.0)
    with pytest.raises(ValueError, match="not the default"):
        gap.analyse(path)
    with pytest.raises(SystemExit):
        gap.main([str(tmp_path / "missing.json")])


def test_more_training_holes_cover_more_test_holes():
    few, many = gap.coverage([8, 64], holes=500)
    assert many["within_1_mm"] > few["within_1_mm"]
    assert many["max_mm"] < few["max_mm"]


def test_a_partial_result_is_refused(tmp_path):
    path, _ = _result(tmp_path)
    with open(path) as f:
        result = json.load(f)
    del result["summaries"]["test"]
    with open(path, "w") as f:
        json.dump(result, f)
    with pytest.raises(ValueError, match="partial"):
        gap.analyse(path)
