"""benchmarks/scale_curve.py: bad input answers before any compile; a missing backend is a row."""

import json

import pytest

from benchmarks import scale_curve
from mjx_pih.env import warp_missing


@pytest.mark.parametrize("argv, message", [
    (["--envs", "1000"], "multiple of the paper preset's num_train_tasks=64"),
    (["--envs", "0"], "positive multiple"),
    (["--impl", "cuda"], "--impl 'cuda'"),
    (["--preset", "nope"], "unknown preset"),
    (["--iterations", "0"], "--iterations must be >= 1"),
    (["--grad-steps", "0"], "--grad-steps must be >= 1"),
])
def test_bad_arguments_exit_2_naming_the_argument(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        scale_curve.parse_args(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.skipif(warp_missing() is None, reason="warp-lang is installed here")
def test_missing_backend_is_an_error_row_not_a_crash(tmp_path):
    out = tmp_path / "scale.json"
    assert scale_curve.main(["--impl", "warp", "--envs", "64", "128", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["partial"] is False and result["device"]
    assert [r["envs"] for r in result["points"]] == [64, 128]
    assert all(r["error"].startswith("BackendUnavailable") for r in result["points"])


@pytest.mark.slow
def test_one_point_measures_env_and_learner():
    row = scale_curve.measure_point("jax", 16, "smoke", env_steps=2, iterations=1,
                                    grad_steps=2, learner=True)
    assert row["envs_per_task"] == 2 and row["env"]["env_agent_steps_per_s"] > 0
    learner = row["learner"]
    assert learner["iteration_s"] > 0 and learner["compile_s"] > 0
    # 8 tasks × 2 envs per task, every episode of the iteration's collection counted
    assert learner["env_steps_per_iteration"] % 16 == 0 and learner["env_steps_per_iteration"] > 0
