"""Deployment not tied to the CPSH scene: the geometry a robot supplies reaches the detector
and the trial, and ``mjx-pih-deploy --robot module:Class`` drives an independently written
robot (``_square_robot``: other peg and hole sizes, its own servo, camera and F/T)."""

import dataclasses
import json
import sys

import numpy as np
import pytest
from _square_robot import SquareRobot

from mjx_pih.deploy import cli, vision
from mjx_pih.deploy.robot import RobotGeometry, SafeRobot
from mjx_pih.deploy.runner import PearlPolicy
from mjx_pih.deploy.session import run_trial, setup_from_manifest
from mjx_pih.env_config import EnvConfig

MM = 1e-3
ENV = EnvConfig()
# Two robots of other dimensions: a small peg in a loose hole seen foreshortened, and a large
# peg in a tight hole seen more steeply foreshortened, from another height and focal length.
ROBOTS = {
    "small loose": {"peg_mm": 6.0, "hole_mm": 9.0, "depth_mm": 12.0,
                    "camera_height_mm": 80.0, "focal_px": 300.0, "tip_beyond_edge": 0.3},
    "large tight": {"peg_mm": 12.0, "hole_mm": 13.0, "depth_mm": 8.0,
                    "camera_height_mm": 100.0, "focal_px": 220.0, "tip_beyond_edge": 0.2},
}


def test_default_geometry_is_the_scene_and_the_old_detector():
    geometry = RobotGeometry()
    # the scene's own tip rule is its mount's (``robot.tip_rule``): 0.499, not quite 0.5
    scene = RobotGeometry.from_env_config(ENV)
    assert scene == dataclasses.replace(geometry, tip_beyond_edge=scene.tip_beyond_edge)
    assert scene.tip_beyond_edge == pytest.approx(geometry.tip_beyond_edge, abs=0.002)
    detector = vision.detector_for(geometry)
    assert detector.hole_over_peg == pytest.approx(vision.DEFAULT_DETECTOR.hole_over_peg)
    assert detector.nominal_tip_depth == pytest.approx(vision.DEFAULT_DETECTOR.nominal_tip_depth)
    assert detector.tip_beyond_edge == vision.DEFAULT_DETECTOR.tip_beyond_edge
    other = RobotGeometry(peg_size_mm=6.0, hole_size_mm=9.0, tip_depth_mm=80.0)
    assert vision.detector_for(other).hole_over_peg == pytest.approx(1.5)
    assert vision.detector_for(other).nominal_tip_depth == pytest.approx(0.08)
    assert vision.detector_for(geometry).shaft_over_peg == 0.0  # an opening
    shaft = RobotGeometry(shaft_radius_mm=4.0, peg_outer_radius_mm=8.0, peg_length_mm=20.0)
    assert vision.detector_for(shaft).shaft_over_peg == pytest.approx(0.5)
    assert vision.detector_for(shaft).peg_length == pytest.approx(0.02)


@pytest.mark.parametrize("fields, word", [
    ({"peg_size_mm": -1.0}, "peg_size_mm"), ({"hole_size_mm": float("nan")}, "hole_size_mm"),
    ({"hole_size_mm": 9.0}, "exceed"), ({"success_depth_mm": 12.0}, "success_depth_mm"),
    ({"tip_beyond_edge": 1.5}, "tip_beyond_edge"), ({"tip_depth_mm": "130"}, "tip_depth_mm"),
    ({"peg_length_mm": 130.0, "shaft_radius_mm": 4.0, "peg_outer_radius_mm": 7.5},
     "peg_length_mm"), ({"shaft_radius_mm": 4.0}, "go together"),
    ({"shaft_radius_mm": 8.0, "peg_outer_radius_mm": 7.5}, "shaft_radius_mm=8.0"),
    ({"shaft_radius_mm": -4.0, "peg_outer_radius_mm": 7.5}, "shaft_radius_mm")])
def test_bad_geometry_is_refused_by_name(fields, word):
    with pytest.raises(ValueError, match=word):
        RobotGeometry(**fields)


def test_a_camera_below_the_peg_top_is_refused_only_for_a_shaft():
    """The peg length scales only the shaft's radius: an opening's robot may mount its camera
    lower than the peg is long."""
    assert RobotGeometry(tip_depth_mm=25.0).peg_length_mm == 30.0
    with pytest.raises(ValueError, match="for a shaft target"):
        RobotGeometry(tip_depth_mm=25.0, shaft_radius_mm=4.0, peg_outer_radius_mm=7.5)


def _errors(robot, config, frames=30, seed=0):
    """Mean pixel error of the detected hole − peg vector (what camera m's signs come from)
    and the largest peg-tip error, over frames where the hole is detected."""
    rng = np.random.default_rng(seed)
    gap, peg = [], []
    for _ in range(frames):
        robot.reset(np.array([*rng.uniform(-9, 9, 2) * MM, 0.0]))
        robot.pose[2] = rng.choice([0.0, 2.0, 5.0, 10.0]) * MM
        det = vision.detect(robot.grab_image(), robot.pose[2], config)
        if det.valid:
            truth = robot.hole_pixel() - robot.tip_pixel()
            gap.append(np.linalg.norm(det.hole - det.peg - truth))
            peg.append(np.linalg.norm(det.peg - robot.tip_pixel()))
    assert len(gap) >= frames // 2
    return float(np.mean(gap)), float(np.max(peg))


@pytest.mark.parametrize("name", ROBOTS)
def test_detector_uses_the_robot_geometry(name):
    """With the robot's own ratio, camera height and tip rule the detections are closer than
    with the CPSH constants (11/10, 130 mm, half an edge)."""
    robot = SquareRobot(**ROBOTS[name])
    own_gap, own_peg = _errors(robot, vision.detector_for(robot.geometry))
    old_gap, old_peg = _errors(robot, vision.DEFAULT_DETECTOR)
    assert own_gap <= 2.5, own_gap
    assert own_gap <= 0.7 * old_gap, (own_gap, old_gap)
    assert own_peg < old_peg, (own_peg, old_peg)


@pytest.mark.parametrize("name", ROBOTS)
def test_trial_detects_with_the_robot_geometry(camera_export, name):
    """run_trial hands the robot's geometry to the detector (every step's peg tip within
    1.8 px of the truth; the CPSH tip rule is 2 px off on one robot, 6 px on the other) and
    takes the hole depth and success depth from it."""
    robot = SquareRobot(**ROBOTS[name])
    policy = PearlPolicy.load(camera_export)
    manifest = policy.manifest
    setup = setup_from_manifest(manifest, robot.geometry)
    assert setup.hole_height == pytest.approx(-ROBOTS[name]["depth_mm"] * MM)
    assert setup.success_depth == pytest.approx(robot.geometry.success_depth_mm * MM)
    safe = SafeRobot(robot, manifest["step_bound"], manifest["workspace_low"],
                     manifest["workspace_high"])
    robot.reset(np.array([2 * MM, -1 * MM, 0.0]))
    errors = []
    result = run_trial(policy, safe, setup, "single", 12, on_step=lambda t, info: errors.append(
        np.linalg.norm(info["detection"].peg - robot.tip_pixel())))
    assert len(errors) == result.steps and robot.moves >= result.steps
    assert max(errors) <= 1.8, errors


def test_cli_drives_a_robot_given_as_module_class(camera_export, tmp_path):
    out = tmp_path / "deploy.json"
    rc = cli.main([camera_export, "--robot", "_square_robot:SquareRobot",
                   "--robot-option", "peg_mm=12", "--robot-option", "hole_mm=13.0",
                   "--robot-option", "tip_beyond_edge=0.2", "--episodes", "2", "--steps", "4",
                   "--quiet", "--out", str(out)])
    assert rc == 0
    summary = json.loads(out.read_text())
    assert summary["robot"] == "_square_robot:SquareRobot"
    assert summary["robot_geometry"]["peg_size_mm"] == 12
    assert summary["robot_geometry"]["hole_size_mm"] == 13.0
    assert summary["sensor"] == "camera" and len(summary["per_episode"]) == 2


@pytest.mark.parametrize("args, word", [
    (["--robot", "no_such_module_here:Robot"], "cannot import"),
    (["--robot", "_square_robot:NoSuchRobot"], "has no NoSuchRobot"),
    (["--robot", "_square_robot:PLATE"], "not a class"),
    (["--robot", "collections:OrderedDict"], "lacks the Robot protocol"),
    (["--robot", "_square_robot:SquareRobot", "--robot-option", "peg_mm=-1"], "peg_size_mm"),
    (["--robot", "_square_robot:SquareRobot", "--robot-option", "wheels=4"], "wheels"),
])
def test_cli_refuses_a_bad_robot_before_any_move(camera_export, capsys, args, word):
    rc = cli.main([camera_export, "--episodes", "1", "--steps", "2", "--quiet", *args])
    err = capsys.readouterr().err
    assert rc == 2 and word in err and "Traceback" not in err, err


@pytest.mark.parametrize("args, word", [
    (["--robot", "no colon"], "MODULE:CLASS"), (["--robot-option", "a=1"], "needs --robot"),
    (["--robot", "m:C", "--robot-option", "1a=2"], "KEY=VALUE"),
    (["--robot", "m:C", "--robot-option", "a=1", "--robot-option", "a=2"], "twice")])
def test_cli_refuses_bad_robot_arguments(camera_export, capsys, args, word):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([camera_export, *args])
    assert exit_info.value.code == 2
    assert word in capsys.readouterr().err


def test_robot_module_is_found_in_the_working_directory(tmp_path, monkeypatch):
    """As a console script the working directory is not on the path; --robot looks there."""
    (tmp_path / "lab_robot_here.py").write_text(
        "from _square_robot import SquareRobot\n\n\n"
        "class LabRobot(SquareRobot):\n    pass\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    robot = cli.load_robot("lab_robot_here:LabRobot", {"peg_mm": 7.0})
    assert robot.geometry.peg_size_mm == 7.0
