"""OP on a robot: the sparse success reward, trajectory-based adaptation, mjx-pih-deploy."""

import json

import numpy as np
import pytest
from _adversarial import HIDDEN, assert_refused, deploy, small_params

from mjx_pih import provenance
from mjx_pih.deploy import cli
from mjx_pih.deploy.robot import RobotGeometry, SafeRobot
from mjx_pih.deploy.runner import Adapter, PearlPolicy
from mjx_pih.deploy.session import (
    check_deployable,
    check_sensors,
    run_trial,
    setup_from_manifest,
    sparse_reward,
    sparse_reward_levels,
    uses_sparse_reward,
)
from mjx_pih.env_config import EnvConfig
from mjx_pih.export import export_params
from mjx_pih.pearl.config import PearlConfig

MM = 1e-3
ENV = EnvConfig()


@pytest.fixture(scope="module")
def op_export(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("op") / "op")
    pearl = PearlConfig(variant="OP", latent_size=2, hidden=HIDDEN)
    params = small_params(ENV.obs_size, ENV.action_size, pearl.latent_size)
    export_params(params, pearl, ENV, out, train_tasks=pearl.training_tasks(ENV))
    return out


@pytest.fixture(scope="module")
def op_policy(op_export):
    return PearlPolicy.load(op_export)


def test_sparse_reward_values_by_hand(op_policy):
    # CPSH: hole floor 10 mm below the top, success at 5 mm, start 10 mm above the hole.
    levels = sparse_reward_levels(setup_from_manifest(op_policy.manifest))
    assert levels.inserted == pytest.approx(-5 * MM)  # −(10 − 5) mm
    assert levels.not_inserted == pytest.approx(-20 * MM)  # −(10 + 10) mm
    assert sparse_reward(True, levels) == levels.inserted
    assert sparse_reward(np.bool_(False), levels) == levels.not_inserted
    # Another robot's hole: 12 mm deep, success at 4 mm; the start is the export's.
    other = RobotGeometry(hole_depth_mm=12.0, success_depth_mm=4.0)
    levels = sparse_reward_levels(setup_from_manifest(op_policy.manifest, other))
    assert levels == pytest.approx((-8 * MM, -22 * MM))


@pytest.mark.parametrize("bad", [0.3, 1, None, np.array([True])])
def test_sparse_reward_needs_a_success_detection(op_policy, bad):
    levels = sparse_reward_levels(setup_from_manifest(op_policy.manifest))
    with pytest.raises(ValueError, match="inserted must be a bool"):
        sparse_reward(bad, levels)


class PlateRobot:
    """A peg over a plate at z = 0 with the hole at ``hole`` (x, y): it sinks only within
    0.5 mm of the hole's axis, down to the floor 10 mm below; no camera, no F/T."""

    sensors = frozenset()

    def __init__(self, hole=(1e9, 1e9)):
        self.geometry = RobotGeometry()
        self.hole = np.asarray(hole)
        self.p = np.array([0.0, 0.0, ENV.start_height_mm * MM])

    def reset(self, task):
        self.p = np.array([0.0, 0.0, ENV.start_height_mm * MM])

    def read_pose(self):
        return self.p.copy()

    def move(self, delta):
        p = self.p + delta
        over_hole = np.linalg.norm(p[:2] - self.hole) <= 0.5 * MM
        p[2] = max(p[2], -10 * MM if over_hole else 0.0)
        self.p = p

    def read_wrench(self):
        return np.zeros(6)

    def grab_image(self):
        raise RuntimeError("no camera")

    def stop(self):
        pass


class SpyAdapter(Adapter):
    """An Adapter that records the z of every action and every observed signal; with
    ``action`` it commands that action instead of the policy's."""

    def __init__(self, *args, action=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.action = action
        self.zs, self.signals, self.ended = [], [], []

    def act(self, obs):
        self.zs.append(self.z.copy())
        policy_action = super().act(obs)
        return policy_action if self.action is None else np.asarray(self.action)

    def observe(self, obs, action, next_obs, signal, episode_ended, informative=True):
        self.signals.append(signal)
        self.ended.append(episode_ended)
        super().observe(obs, action, next_obs, signal, episode_ended, informative)


def _trial(policy, robot, steps, seed=0, action=None):
    manifest = policy.manifest
    setup = setup_from_manifest(manifest, robot.geometry)
    safe = SafeRobot(robot, manifest["step_bound"], manifest["workspace_low"],
                     manifest["workspace_high"])
    adapter = SpyAdapter(policy, "trajectory", seed=seed, action=action)
    result = run_trial(policy, safe, setup, "trajectory", steps, adapter=adapter)
    return result, adapter, sparse_reward_levels(setup)


def test_posterior_is_updated_after_each_trajectory_only(op_policy):
    length = op_policy.manifest["episode_length"]  # 50 steps, as the paper's trajectories
    steps = 2 * length + 20
    result, spy, levels = _trial(op_policy, PlateRobot(), steps)
    assert not result.success and result.steps == steps
    assert result.posterior_updates == 2  # after steps 50 and 100, not after the last 20
    assert spy.ended == [(t + 1) % length == 0 for t in range(steps)]
    # z is drawn once per trajectory: constant within each, new after each update
    zs = np.asarray(spy.zs)
    for start in (0, length, 2 * length):
        block = zs[start:start + length]
        np.testing.assert_array_equal(block, np.broadcast_to(zs[start], block.shape))
    assert not np.allclose(zs[0], zs[length]) and not np.allclose(zs[length], zs[2 * length])
    assert set(spy.signals) == {levels.not_inserted}  # never inserted: one value throughout
    assert len(spy.factor_means) == steps  # every move enters the context


def test_an_inserted_move_gets_the_success_reward_and_ends_the_trial(op_policy):
    # The hole under the start pose, straight down at 2 mm a step from 10 mm: the tip is at
    # −4 mm after 7 moves (not yet 5 mm in) and at −6 mm after the 8th.
    result, spy, levels = _trial(op_policy, PlateRobot(hole=(0.0, 0.0)), 200,
                                 action=[0.0, 0.0, -1.0])
    assert result.success and result.steps == 8
    assert spy.signals == [levels.not_inserted] * 7 + [levels.inserted]
    assert spy.ended == [False] * 7 + [True]  # success ends the trajectory: one update
    assert result.posterior_updates == 1


def test_op_needs_the_trajectory_mode_and_no_sensor(op_policy):
    manifest = op_policy.manifest
    assert uses_sparse_reward(manifest)
    assert not uses_sparse_reward({**manifest, "sensor": "force"})  # its context is f
    with pytest.raises(ValueError, match="mode must be 'trajectory'"):
        check_deployable(manifest, "single")
    check_deployable(manifest, "trajectory")
    check_deployable({**manifest, "variant": "MP"}, "single")
    check_sensors(manifest, PlateRobot())  # forward kinematics only: no sensor needed
    robot = PlateRobot()
    setup = setup_from_manifest(manifest)
    safe = SafeRobot(robot, manifest["step_bound"], manifest["workspace_low"],
                     manifest["workspace_high"])
    with pytest.raises(ValueError, match="trajectory"):
        run_trial(op_policy, safe, setup, "single", 5)
    with pytest.raises(ValueError, match="sparse success reward"):
        run_trial(op_policy, safe, setup, "trajectory", 5, motion="privileged")
    with pytest.raises(ValueError, match="mode 'single'"):  # a per-step adapter passed in
        run_trial(op_policy, safe, setup, "trajectory", 5,
                  adapter=Adapter(op_policy, "single"))
    np.testing.assert_array_equal(robot.p, [0.0, 0.0, ENV.start_height_mm * MM])  # no move


def test_op_export_deploys_on_the_sim_robot(op_export, tmp_path):
    out = tmp_path / "op.json"
    length = ENV.episode_length
    rc = cli.main([op_export, "--episodes", "2", "--steps", str(length + 5), "--quiet",
                   "--out", str(out)])
    assert rc == 0
    summary = json.loads(out.read_text())
    assert summary["variant"] == "OP" and summary["mode"] == "trajectory"
    assert summary["commit"] == provenance.default_commit()  # what code made the result
    assert summary["motion"] == "sparse success r"
    assert summary["robot"].endswith("SimRobot") and summary["robot_sensors"] == ["force"]
    assert summary["sparse_reward"] == pytest.approx({"inserted": -5 * MM,
                                                      "not_inserted": -20 * MM})
    assert summary["detected_fraction"] is None and summary["safety_stops"] == 0
    for episode in summary["per_episode"]:
        # one update per finished trajectory: the first at step 50, then one on success
        full = episode["steps"] // length + int(bool(episode["success"]
                                                     and episode["steps"] % length))
        assert episode["posterior_updates"] == full, episode


@pytest.mark.parametrize("args, word", [
    (["--mode", "single"], "trajectory"),
    (["--privileged-m"], "sparse success"),
    (["--missed-m", "zero"], "sparse success"),
    (["--ood"], "--ood needs m"),
], ids=["single mode", "privileged m", "missed m", "ood"])
def test_bad_op_deploy_arguments_are_refused(op_export, args, word):
    assert_refused(*deploy(op_export, *args), word)


def test_op_deploy_refuses_frames(op_export, tmp_path):
    assert_refused(*deploy(op_export, "--frames", str(tmp_path / "frames")), "sparse success")


def test_op_runs_on_a_robot_of_any_sensors_through_the_cli(op_export):
    rc, err, robots = deploy(op_export, steps=3)
    assert rc == 0, err
    assert len(robots) == 1 and len(robots[0].moves) == 3


@pytest.mark.parametrize("failure", ["raises", "returns 1"])
def test_deploy_sim_keeps_the_training_run_beside_a_record_when_the_test_run_fails(
        op_export, tmp_path, monkeypatch, failure):
    """A failed test-hole run (an exception, or mjx-pih-deploy's exit status 1 after a
    fault mid-episode) keeps the training holes' run, marked partial, beside --out; the
    complete record already at --out is left as it was."""
    from benchmarks import deploy_sim

    real = deploy_sim.cli.main

    def fail_on_test(argv):
        if argv[argv.index("--tasks") + 1] == "test":
            if failure == "raises":
                raise RuntimeError("robot fault")
            return 1
        return real(argv)

    out = tmp_path / "op.json"
    out.write_text('{"complete": "record"}')
    monkeypatch.setattr(deploy_sim.cli, "main", fail_on_test)
    args = [op_export, "--episodes", "2", "--steps", "3", "--out", str(out)]
    if failure == "raises":
        with pytest.raises(RuntimeError, match="robot fault"):
            deploy_sim.main(args)
    else:
        assert deploy_sim.main(args) == 1
    assert json.loads(out.read_text()) == {"complete": "record"}
    record = json.loads((tmp_path / "op.partial.json").read_text())
    assert record["partial"] is True and list(record["summaries"]) == ["train"]
    assert len(record["summaries"]["train"]["per_episode"]) == 2
    monkeypatch.setattr(deploy_sim.cli, "main", real)  # a complete rerun supersedes it
    assert deploy_sim.main(args) == 0
    assert json.loads(out.read_text())["partial"] is False
    assert not (tmp_path / "op.partial.json").exists()


def test_deploy_sim_records_op_on_a_gear_shape_for_the_figure(op_export, tmp_path):
    from benchmarks import deploy_sim
    from benchmarks import shape_success_figure as ssf

    out = tmp_path / "op_gpgh.json"
    assert deploy_sim.main([op_export, "--episodes", "2", "--steps", "3", "--shape", "GPGH",
                            "--out", str(out)]) == 0
    record = json.loads(out.read_text())
    assert record["partial"] is False
    assert record["shape"] == "GPGH" and record["motion"] == "sparse success r"
    runs, skipped = ssf.runs_of(str(out), record)
    assert skipped == []
    assert sorted((r.agent, r.shape, r.tasks, r.budget, len(r.episodes)) for r in runs) == [
        ("OP", "GPGH", "test", 3, 2), ("OP", "GPGH", "train", 3, 2)]


def test_deploy_sim_passes_the_prior_segment_on(op_export, tmp_path, monkeypatch):
    """``--prior-segment`` reaches mjx-pih-deploy (its summaries record it); without it, no
    flag is passed."""
    from benchmarks import deploy_sim

    seen = []
    real = deploy_sim.cli.main
    monkeypatch.setattr(deploy_sim.cli, "main", lambda argv: seen.append(argv) or real(argv))
    out = tmp_path / "op.json"
    assert deploy_sim.main([op_export, "--episodes", "1", "--steps", "3", "--mode",
                            "trajectory", "--prior-segment", "2", "--out", str(out)]) == 0
    summaries = json.loads(out.read_text())["summaries"]
    assert [s["prior_segment"] for s in summaries.values()] == [2, 2]
    assert deploy_sim.main([op_export, "--episodes", "1", "--steps", "3", "--out",
                            str(out)]) == 0
    assert "--prior-segment" not in seen[-1]
