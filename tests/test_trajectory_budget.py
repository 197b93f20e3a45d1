"""trajectory_budget: success within k trajectories, its bad-input errors and one small run."""

import json

import numpy as np
import pytest

from benchmarks.trajectory_budget import main, within_trajectories
from mjx_pih.pearl.adaptation import NEVER


def test_within_trajectories_by_hand():
    # 50-step episodes; NEVER: no success
    first = np.array([1, 50, 51, 100, 101, NEVER])
    assert within_trajectories(first, 50, 3) == [2 / 6, 4 / 6, 5 / 6]


def test_bad_inputs(tmp_path, capsys):
    with pytest.raises(SystemExit):  # not an export directory
        main([str(tmp_path), "--out", str(tmp_path / "x.json")])
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--trajectories", "0", "--out", str(tmp_path / "x.json")])
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--train-tasks", "0", "--out", str(tmp_path / "x.json")])
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--modes", "both", "--out", str(tmp_path / "x.json")])
    capsys.readouterr()
    for segments in (["-1"], ["10", "10"]):
        with pytest.raises(SystemExit):
            main([str(tmp_path), "--prior-segments", *segments, "--out", str(tmp_path / "x.json")])
        assert "--prior-segments must be distinct values >= 0" in capsys.readouterr().err


@pytest.mark.slow
def test_small_run(camera_export, tmp_path):
    out = tmp_path / "budget.json"
    main([camera_export, "--trajectories", "2", "--trials", "2", "--test-tasks", "1",
          "--train-tasks", "1", "--prior-segments", "0", "5", "--out", str(out),
          "--plot", str(tmp_path / "budget.png")])
    agent = json.loads(out.read_text())["agents"][0]
    assert agent["steps"] == 2 * agent["episode_length"]
    assert agent["modes"]["trajectory"]["prior_segment"] is None
    assert agent["modes"]["trajectory_seg5"]["prior_segment"] == 5
    for mode in ("single", "trajectory", "trajectory_seg5"):
        curve = agent["modes"][mode]["test"]["within_trajectories"]
        assert len(curve) == 2 and curve[0] <= curve[1]  # a success stays one
        assert agent["modes"][mode]["test"]["trials"] == 2
        assert agent["modes"][mode]["train"] == {**agent["modes"][mode]["train"],
                                                 "tasks": 1, "trials": 2}
    assert (tmp_path / "budget.png").is_file()
