"""A second square-peg scene of the simulated robot (``shapes.CPSH_L``: other peg, hole and
depth, another camera mount) as data: its config and geometry, the tip rule of its mount,
the detector on its rendered images, and ``mjx-pih-deploy --shape`` with camera m. Its
physics facts are ``tests/test_shapes.py``'s, parametrised over every shape."""

import dataclasses
import json
import math

import numpy as np
import pytest

from mjx_pih.deploy import cli, shapes, vision
from mjx_pih.deploy.camera_m import camera_motion_terms
from mjx_pih.deploy.robot import RobotGeometry, tip_rule
from mjx_pih.deploy.sim_robot import SimRobot
from mjx_pih.env_config import EnvConfig
from mjx_pih.scene import cpsh_xml

MM = 1e-3
ENV = EnvConfig()
LARGE = shapes.CPSH_L


def test_tip_rule_hand_computed():
    """From 45° behind, the tip centre lies cos(45°) / 2 edge lengths beyond the front edge
    at any distance and peg size; from high above, half an edge."""
    for size, distance in ((10.0, 100.0), (14.0, 60.0)):
        assert tip_rule(size, (0.0, -distance, distance)) == pytest.approx(
            math.sqrt(0.5) / 2, abs=1e-9)
    assert tip_rule(10.0, (0.0, -10.0, 1e5)) == pytest.approx(0.5, abs=1e-6)
    assert tip_rule(10.0, ENV.camera.mount_offset_mm) == pytest.approx(0.4985, abs=1e-4)
    with pytest.raises(ValueError, match="footprint"):
        tip_rule(14.0, (0.0, -6.0, 100.0))  # above the peg: no front edge in view


def test_second_scene_is_the_cpsh_scene_of_its_sizes():
    robot = SimRobot(ENV, seed=0, render=False, shape="CPSH-L")
    config = robot.config
    assert (config.peg_size_mm, config.clearance_mm, config.hole_depth_mm) == (14.0, 0.7, 14.0)
    assert config.camera.mount_offset_mm == LARGE.mount_offset_mm
    # everything else is the agent's config: servo, start pose, offsets, camera intrinsics
    assert dataclasses.replace(config, peg_size_mm=10.0, clearance_mm=0.5, hole_depth_mm=10.0,
                               camera=ENV.camera) == ENV
    assert shapes.scene_xml(ENV, LARGE) == cpsh_xml(config)
    assert robot.model.jnt_range[robot.model.joint("z").id][0] == pytest.approx(-14.0 * MM)
    assert robot.geometry == RobotGeometry(
        peg_size_mm=14.0, hole_size_mm=15.4, hole_depth_mm=14.0, success_depth_mm=5.0,
        tip_depth_mm=100.0, tip_beyond_edge=tip_rule(14.0, LARGE.mount_offset_mm))
    assert robot.geometry.hole_size_mm / robot.geometry.peg_size_mm == pytest.approx(
        (ENV.peg_size_mm + 2 * ENV.clearance_mm) / ENV.peg_size_mm)  # CPSH's ratio
    # the same robot on CPSH: the agent's config and the CPSH geometry
    cpsh = SimRobot(ENV, seed=0, render=False)
    assert cpsh.config == ENV and cpsh.geometry == RobotGeometry.from_env_config(ENV)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("shape, peg_px, hole_px, gap_px",
                         [("CPSH-L", 4.0, 4.0, 2.5), ("GPGH", 6.0, 9.0, 4.5)])
def test_detector_matches_projections_on_the_other_camera_scenes(shape, peg_px, hole_px,
                                                                 gap_px, seed):
    """As for CPSH (``tests/test_sim_robot.py``), with the robot's own geometry: peg tip and
    hole centre within ``peg_px`` / ``hole_px`` of their true projections, the hole − peg
    vector within ``gap_px`` on average, over a new camera (focal length, mount jitter) every
    frame. The square-edge rules place a gear less exactly: over 12 seeds the largest
    errors were 2.1–2.7 px (peg) and 1.3–2.6 px (hole) on CPSH-L, 2.2–4.4 and 2.1–6.8 px on
    GPGH."""
    robot = SimRobot(ENV, seed=10 + seed, shape=shape)
    detector = vision.detector_for(robot.geometry)
    rng = np.random.default_rng(seed)
    peg_err, hole_err, gap_err = [], [], []
    for _ in range(8):
        robot.reset(np.array([*rng.uniform(-7, 7, 2) * MM, 0.0]))
        tip = np.array([*rng.uniform(-3, 3, 2) * MM, rng.choice([1.0, 5.0, 10.0]) * MM])
        robot.place_tip(tip)
        det = vision.detect(robot.grab_image(), tip[2], detector)
        peg_true = robot.true_projection(robot.tip_world())
        peg_err.append(np.linalg.norm(det.peg - peg_true))
        if det.valid:
            hole_true = robot.true_projection(robot.hole_top_world())
            hole_err.append(np.linalg.norm(det.hole - hole_true))
            gap_err.append(np.linalg.norm(det.hole - det.peg - (hole_true - peg_true)))
    assert max(peg_err) < peg_px, peg_err
    assert len(hole_err) >= 3
    assert max(hole_err) < hole_px, hole_err
    assert np.mean(gap_err) < gap_px, gap_err


def test_bad_square_pegs_are_clear_errors():
    good = {"name": "SQ", "peg_size_mm": 14.0, "clearance": 0.7, "hole_depth_mm": 14.0,
            "mount_offset_mm": (0.0, -24.0, 100.0)}
    for fields, word in (({"peg_size_mm": -1.0}, "peg_size_mm"),
                         ({"clearance": float("nan")}, "clearance"), ({"name": ""}, "name"),
                         ({"mount_offset_mm": [0.0, -24.0, 100.0]}, "tuple of 3"),
                         ({"mount_offset_mm": (0.0, -24.0, -5.0)}, "above the tip"),
                         ({"mount_offset_mm": (0.0, 24.0, 100.0)}, "behind the peg")):
        with pytest.raises(ValueError, match=word):
            shapes.SquarePeg(**{**good, **fields})
    near = shapes.SquarePeg(**{**good, "mount_offset_mm": (0.0, -9.0, 100.0)})
    with pytest.raises(ValueError, match="jitter"):  # -9 mm ± 3 mm reaches the face at -7
        SimRobot(ENV, render=False, shape=near)
    shallow = shapes.SquarePeg(**{**good, "hole_depth_mm": 4.0})
    with pytest.raises(ValueError, match="SQ: success_depth_mm"):
        shapes.scene_model(ENV, shallow)


def test_deploy_cli_runs_the_second_scene_with_camera_m(camera_export, tmp_path):
    """``--shape CPSH-L`` is a square hole: camera m runs there, and the summary holds the
    scene's geometry."""
    out = tmp_path / "deploy.json"
    rc = cli.main([camera_export, "--shape", "CPSH-L", "--episodes", "1", "--steps", "4",
                   "--quiet", "--out", str(out)])
    assert rc == 0
    summary = json.loads(out.read_text())
    assert summary["shape"] == "CPSH-L" and summary["motion"] == "camera"
    assert summary["robot_geometry"] == dataclasses.asdict(
        SimRobot(ENV, render=False, shape="CPSH-L").geometry)


@pytest.mark.slow  # renders ~100 frames per scene
@pytest.mark.parametrize("shape, floor", [("CPSH", 0.95), ("CPSH-L", 0.95), ("GPGH", 0.85)])
def test_image_m_signs_agree_with_privileged_on_every_camera_scene(shape, floor):
    """Random moves from the start pose down to the plate: where a move > 0.5 mm along an
    axis had both features detected, camera m's sign on that axis is privileged m's in at
    least ``floor`` of cases, on each scene whose hole the detector finds (the gear hole's
    outline places its centre less exactly: 93 % against 98 % over 1,000 random moves,
    ``benchmarks.camera_agreement --shapes``)."""
    robot = SimRobot(ENV, seed=2, shape=shape)
    detector = vision.detector_for(robot.geometry)
    hole_height = -robot.geometry.hole_depth_mm * MM
    rng = np.random.default_rng(7)
    agree = covered = 0
    for _ in range(6):
        robot.reset(np.array([*rng.uniform(-4, 4, 2) * MM, 0.0]))
        pose = robot.read_pose()
        det = vision.detect(robot.grab_image(), pose[2], detector)
        for _ in range(20):
            delta = rng.uniform(-2, 2, 3) * MM
            delta[2] = -2 * MM if pose[2] > 0.5 * MM else rng.choice([-2, 2]) * MM
            robot.move(delta)
            nxt = robot.read_pose()
            det2 = vision.detect(robot.grab_image(), nxt[2], detector)
            cam = camera_motion_terms(det, det2, pose, nxt, hole_height)
            priv = robot.privileged_motion_terms(pose, nxt)
            for ax in range(2):
                if abs(nxt[ax] - pose[ax]) > 0.5 * MM and cam[ax] != 0:
                    covered += 1
                    agree += np.sign(cam[ax]) == np.sign(priv[ax])
            if robot.success():
                break
            pose, det = nxt, det2
    assert covered >= 30, covered
    assert agree / covered >= floor, (agree, covered)
