"""task_success_map: success by ∞-norm ring and the weak holes, on a hand-made result."""

import dataclasses

import numpy as np
import pytest

from benchmarks.task_success_map import analyse, main, rings
from mjx_pih.env_config import EnvConfig
from mjx_pih.pearl.config import PearlConfig


def test_rings_by_hand():
    holes = np.array([[0.5, -0.2], [-1.5, 0.9], [0.1, 1.2], [3.9, -3.0]])
    success = np.array([1.0, 0.5, 0.0, 0.25])
    out = rings(holes, success)
    assert [r["tasks"] for r in out] == [1, 2, 0, 1]
    assert [r["success_rate"] for r in out] == [1.0, 0.25, None, 0.25]


def test_analyse_rebuilds_the_training_holes_and_lists_the_weak_ones():
    config = PearlConfig(num_train_tasks=8, meta_batch=8)
    holes = np.asarray(config.training_tasks(EnvConfig()))[:, :2] * 1e3
    success = np.ones((2, 8))
    success[1, 3] = 0.6
    result = {"benchmark": "mjx-pih-train", "pearl_config": dataclasses.asdict(config),
              "env_config": dataclasses.asdict(EnvConfig()),
              "train_success_per_task": success.tolist()}
    row = analyse(result, below=0.9)
    older = {k: v for k, v in result.items() if k != "env_config"}  # train_pearl's
    assert analyse({**older, "benchmark": "train_pearl"}, below=0.9) == row
    assert row["seeds"][0]["below"] == []
    weak = row["seeds"][1]["below"]
    assert len(weak) == 1 and weak[0]["success_rate"] == 0.6
    assert weak[0]["hole_mm"] == pytest.approx(holes[3], abs=0.01)
    assert row["seeds"][1]["success_rate"] == pytest.approx(7.6 / 8)


def test_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="not a learner result"):
        analyse({"benchmark": "deploy_sim"}, 0.9)
    config = PearlConfig(num_train_tasks=8, meta_batch=8)
    with pytest.raises(ValueError, match="7 per-task rates for 8"):
        analyse({"benchmark": "train_pearl", "pearl_config": dataclasses.asdict(config),
                 "train_success_per_task": [[1.0] * 7]}, 0.9)
    with pytest.raises(SystemExit):
        main([str(tmp_path / "x.json"), "--below", "0"])
