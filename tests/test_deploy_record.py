"""mjx-pih-deploy's record when things go wrong or are not what they seem: a robot error
mid-run stops the robot and keeps the finished episodes, a safety stop records the steps
made, a simulated robot scores by its ground truth (depth alone passes a peg off the hole),
and what a robot cannot serve is refused before it moves."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
from _adversarial import RecordingRobot, make_export

from mjx_pih.deploy import cli
from mjx_pih.deploy.robot import SafeRobot
from mjx_pih.deploy.session import return_to_start


@pytest.fixture(scope="module")
def export_dir(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("deploy_record") / "export")
    make_export(out)
    return out


def _deploy(export_dir, robot_class, *args, episodes=3, steps=4):
    robots = []

    def make(env_config, seed):
        robots.append(robot_class(env_config, seed))
        return robots[-1]

    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = cli.main([export_dir, "--episodes", str(episodes), "--steps", str(steps),
                       "--quiet", *args], make_robot=make)
    return rc, err.getvalue(), robots


class DropsOut(RecordingRobot):
    """Its connection fails on the 6th move (in the second episode)."""

    def move(self, delta):
        if len(self.moves) == 5:
            raise ConnectionError("controller unreachable")
        super().move(delta)


def test_a_robot_error_stops_the_robot_and_keeps_the_finished_episodes(export_dir, tmp_path):
    out = tmp_path / "r.json"
    rc, err, robots = _deploy(export_dir, DropsOut, "--out", str(out))
    assert rc == 1 and "ConnectionError in episode 2" in err and "Traceback" not in err
    assert robots[0].stopped >= 1
    record = json.loads(out.read_text())
    assert record["complete"] is False and "controller unreachable" in record["aborted"]
    assert record["episodes"] == 1 and len(record["per_episode"]) == 1


class Pushes(RecordingRobot):
    """A wrench over any limit after the 3rd move of each episode."""

    def reset(self, task):
        super().reset(task)
        self.in_episode = 0

    def move(self, delta):
        super().move(delta)
        self.in_episode += 1

    def read_wrench(self):
        return np.array([0.0, 0.0, 1e3 if getattr(self, "in_episode", 0) >= 3 else 0.0,
                         0.0, 0.0, 0.0])


def test_a_safety_stop_records_the_steps_made(export_dir, tmp_path):
    out = tmp_path / "r.json"
    rc, _, _ = _deploy(export_dir, Pushes, "--out", str(out), steps=10)
    record = json.loads(out.read_text())
    assert rc == 0 and record["safety_stops"] == 3
    assert [e["steps"] for e in record["per_episode"]] == [2, 2, 2]  # the 3rd move stopped
    assert all(e["runner_s"] > 0 for e in record["per_episode"])


class OffTheHole(RecordingRobot):
    """Its tip goes below the success depth after any move (a peg lowered beside the GPCS
    shaft), and its own ground truth says the peg is not in the hole."""

    def move(self, delta):
        super().move(delta)
        self.pose[2] = -0.008  # below the 5 mm success depth

    def success(self):
        return False


def test_a_robot_with_ground_truth_scores_by_it_not_by_depth(export_dir, tmp_path):
    out = tmp_path / "r.json"
    rc, _, _ = _deploy(export_dir, OffTheHole, "--out", str(out))
    record = json.loads(out.read_text())
    assert rc == 0 and record["success_test"] == "simulation"
    assert record["success_rate"] == 0.0 and record["depth_only_successes"] == 3 * 4
    assert [e["depth_only_successes"] for e in record["per_episode"]] == [4, 4, 4]


def test_a_robot_without_ground_truth_scores_by_depth(export_dir, tmp_path):
    class Sinks(RecordingRobot):
        def move(self, delta):
            super().move(delta)
            self.pose[2] = -0.008

    out = tmp_path / "r.json"
    rc, _, _ = _deploy(export_dir, Sinks, "--out", str(out))
    record = json.loads(out.read_text())
    assert rc == 0 and record["success_test"] == "forward kinematics"
    assert record["success_rate"] == 1.0 and record["depth_only_successes"] is None
    assert [e["steps"] for e in record["per_episode"]] == [1, 1, 1]


def test_privileged_m_on_a_robot_without_it_is_refused_before_a_move(export_dir):
    robots = []

    def make(env_config, seed):
        robots.append(RecordingRobot(env_config, seed))
        return robots[-1]

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = cli.main([export_dir, "--episodes", "1", "--steps", "2", "--quiet",
                       "--privileged-m"], make_robot=make)
    assert rc == 2 and "needs a simulated robot" in err.getvalue()
    assert robots[0].moves == []


def test_a_geometry_that_is_not_data_is_refused_before_a_move(export_dir):
    class NoGeometry(RecordingRobot):
        def __init__(self, env_config, seed=0):
            super().__init__(env_config, seed)
            self.geometry = {"peg_mm": 10}

    rc, err, robots = _deploy(export_dir, NoGeometry)
    assert rc == 2 and "must be a RobotGeometry" in err and robots[0].moves == []


def test_the_ood_runner_counts_the_steps_the_jax_loop_counts(export_dir, tmp_path):
    """Exploration (one episode) and full rounds of N only: 50 + 2 × 100 of a 299 budget."""
    out = tmp_path / "r.json"
    robots = []

    def make(env_config, seed):
        robots.append(RecordingRobot(env_config, seed))
        return robots[-1]

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = cli.main([export_dir, "--ood", "--ood-radius-mm", "10", "--episodes", "1",
                       "--steps", "299", "--quiet", "--out", str(out)],
                      make_robot=make)
    record = json.loads(out.read_text())
    assert rc == 0 and record["steps"] == 250 and record["mode"] is None


def test_a_nan_ood_radius_is_refused():
    from mjx_pih import tasks
    from mjx_pih.env_config import EnvConfig

    with pytest.raises(ValueError, match="radii"):
        tasks.ood_adaptation_tasks(EnvConfig(), (float("nan"),))


def test_a_return_stops_within_the_robots_tolerance():
    """A robot that lands 50 µm off every target returns in a few moves with its own
    tolerance of 0.1 mm (at the default 10 µm it would be stopped after 200)."""
    from mjx_pih.env_config import EnvConfig

    class Sloppy(RecordingRobot):
        def move(self, delta):
            super().move(np.asarray(delta) + 5e-5)

    robot = Sloppy(EnvConfig())
    robot.pose = robot.start + np.array([0.0, 0.0, -0.004])
    safe = SafeRobot(robot, [2e-3] * 3, [-0.06, -0.06, -0.011], [0.06, 0.06, 0.03])
    return_to_start(safe, robot.start, tolerance=1e-4)
    assert len(robot.moves) < 10
    assert np.all(np.abs(robot.pose - robot.start) < 1e-4)
