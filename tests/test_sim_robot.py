"""Simulated robot: physics of the classic-MuJoCo backend, OpenCV detection against the true
projections, image-based m signs against privileged m, and the deploy trial loop / CLI."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from mjx_pih.deploy import vision
from mjx_pih.deploy.camera_m import camera_motion_terms
from mjx_pih.deploy.m_agreement import MotionAgreement
from mjx_pih.deploy.robot import SafeRobot
from mjx_pih.deploy.runner import PearlPolicy
from mjx_pih.deploy.session import (
    check_deployable,
    check_sensors,
    missed_m_for,
    return_to_start,
    run_trial,
    setup_from_manifest,
)
from mjx_pih.deploy.sim_robot import SimRobot
from mjx_pih.env_config import EnvConfig
from mjx_pih.export import export_params, workspace
from mjx_pih.motion import motion_to_hole_axes
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.context import context_size
from mjx_pih.pearl.networks import make_networks

MM = 1e-3
ENV = EnvConfig()


@pytest.fixture(scope="module")
def robot():
    return SimRobot(ENV, seed=1)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    pearl = PearlConfig()
    nets = make_networks(pearl.latent_size, ENV.action_size)
    params = nets.init(jax.random.PRNGKey(0), ENV.obs_size, ENV.action_size,
                       context_size(ENV.obs_size, ENV.action_size))
    out = str(tmp_path_factory.mktemp("export") / "mp")
    export_params(params, pearl, ENV, out)
    return out


def test_free_move_and_plate_stop(robot):
    robot.reset(np.array([3 * MM, 0.0, 0.0]))
    start = robot.read_pose()
    np.testing.assert_allclose(start, [0, 0, ENV.start_height_mm * MM], atol=1e-9)
    robot.move(np.array([1e-3, -1e-3, -2e-3]))
    np.testing.assert_allclose(robot.read_pose(), start + [1e-3, -1e-3, -2e-3], atol=1e-4)
    for _ in range(8):  # press down, 3 mm off the hole: the plate stops the peg
        robot.move(np.array([0.0, 0.0, -2e-3]))
    assert abs(robot.read_pose()[2]) < 0.3 * MM
    assert robot.read_wrench()[2] > 2.0  # the plate pushes back (kp · 2 mm = 4 N)
    robot.move(np.array([2e-3, 1e-3, 0.0]))  # over the hole now: it drops in
    for _ in range(4):
        robot.move(np.array([0.0, 0.0, -2e-3]))
    assert robot.success()


def test_success_means_inserted_not_only_deep(robot):
    """Scoring: a tip below the success depth counts only over the actual hole's opening."""
    robot.reset(np.array([3e-3, -2e-3, 0.0]))
    depth = -(ENV.success_depth_mm + 1.0) * MM
    robot.place_tip([3e-3, -2e-3, depth])
    assert robot.success()
    robot.place_tip([3e-3 + 2e-3, -2e-3, depth])  # 2 mm off the axis: in the plate, not a hole
    assert not robot.success()
    robot.place_tip([3e-3, -2e-3, -1e-3])  # over the hole, not deep enough
    assert not robot.success()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_detector_matches_projections(seed):
    robot = SimRobot(ENV, seed=10 + seed)
    rng = np.random.default_rng(seed)
    peg_err, hole_err, valid = [], [], 0
    for _ in range(8):
        task = np.array([*rng.uniform(-7, 7, 2) * MM, 0.0])
        robot.reset(task)  # a new focal length and mounting every time
        tip = np.array([*rng.uniform(-3, 3, 2) * MM, rng.choice([1.0, 5.0, 10.0]) * MM])
        robot.place_tip(tip)
        det = vision.detect(robot.grab_image(), tip[2])
        peg_err.append(np.linalg.norm(det.peg - robot.true_projection(robot.tip_world())))
        if det.valid:
            valid += 1
            hole_err.append(np.linalg.norm(
                det.hole - robot.true_projection(robot.hole_top_world())))
    assert max(peg_err) < 4.0, peg_err
    assert valid >= 3
    assert max(hole_err) < 4.0, hole_err


def test_hidden_hole_is_not_detected(robot):
    robot.reset(np.array([0.5 * MM, 0.3 * MM, 0.0]))
    robot.place_tip(np.array([0.0, 0.0, 1 * MM]))  # right above it: the peg hides the hole
    det = vision.detect(robot.grab_image(), 1 * MM)
    assert not det.valid


@pytest.mark.parametrize("seed", [1, 3])
def test_detector_reports_which_hole_edges_it_found(seed):
    """Tip resting on the plate, default mount (10 mm behind the peg): a hole 1.5 mm in front
    shows only its y edges, one 3.5 mm aside and behind only its x edges, one 1 mm behind
    nothing, one 5 mm in front everything (``benchmarks.camera_coverage`` maps this)."""
    robot = SimRobot(ENV, seed=seed)
    expected = {(0.0, -1.5): (False, True), (0.0, 1.0): (False, False),
                (-3.5, 1.5): (True, False), (0.0, -5.0): (True, True)}
    for (dx, dy), edges in expected.items():  # hole centre − tip, mm
        robot.reset(np.zeros(3))
        robot.place_tip(np.array([-dx * MM, -dy * MM, 0.0]))
        det = vision.detect(robot.grab_image(), 0.0)
        assert det.hole_edges == edges, (dx, dy, det.hole_edges)
        assert det.valid == all(edges)


def test_bad_image_is_an_error():
    with pytest.raises(ValueError, match="uint8"):
        vision.detect(np.zeros((10, 10, 3), np.float32))


@pytest.mark.slow  # renders ~100 frames
def test_image_m_signs_agree_with_privileged(robot):
    rng = np.random.default_rng(5)
    agree = covered = 0
    for _ in range(6):
        robot.reset(np.array([*rng.uniform(-4, 4, 2) * MM, 0.0]))
        pose = robot.read_pose()
        det = vision.detect(robot.grab_image(), pose[2])
        for _ in range(20):
            delta = rng.uniform(-2, 2, 3) * MM
            delta[2] = -2 * MM if pose[2] > 0.5 * MM else rng.choice([-2, 2]) * MM
            robot.move(delta)
            nxt = robot.read_pose()
            det2 = vision.detect(robot.grab_image(), nxt[2])
            cam = camera_motion_terms(det, det2, pose, nxt, -ENV.hole_depth_mm * MM)
            priv = np.asarray(motion_to_hole_axes(pose, nxt, robot.hole_top_world()))
            for ax in range(2):
                if abs(nxt[ax] - pose[ax]) > 0.5 * MM and cam[ax] != 0:
                    covered += 1
                    agree += np.sign(cam[ax]) == np.sign(priv[ax])
            if robot.success():
                break
            pose, det = nxt, det2
    assert covered >= 40
    assert agree / covered >= 0.95, (agree, covered)


def test_privileged_m_matches_the_training_env(robot):
    """``--privileged-m`` feeds what a privileged-m agent saw in training: the JAX terms with
    the env's hole point (the floor below the true offset)."""
    rng = np.random.default_rng(9)
    task = np.array([1.5 * MM, -2.5 * MM, 0.0])
    robot.reset(task)
    hole = np.array([task[0], task[1], -ENV.hole_depth_mm * MM])
    for _ in range(20):
        before = rng.uniform(-6, 6, 3) * MM
        after = before + rng.uniform(-2, 2, 3) * MM
        np.testing.assert_allclose(robot.privileged_motion_terms(before, after),
                                   np.asarray(motion_to_hole_axes(before, after, hole)),
                                   atol=1e-7)
    # hand-computed: x towards the hole (+1 mm), y away (−1 mm), z down towards the floor
    terms = robot.privileged_motion_terms([0.0, 0.0, 5 * MM], [1 * MM, 1 * MM, 3 * MM])
    np.testing.assert_allclose(terms, [1 * MM, -1 * MM, 2 * MM], atol=1e-12)


def test_privileged_m_needs_a_simulated_robot(exported, robot):
    policy = PearlPolicy.load(exported)
    manifest = policy.manifest
    setup = setup_from_manifest(manifest)

    class NoTruth:  # a robot without ground truth, as a real one
        def __getattr__(self, name):
            if name == "privileged_motion_terms":
                raise AttributeError(name)
            return getattr(robot, name)

    safe = SafeRobot(NoTruth(), manifest["step_bound"], manifest["workspace_low"],
                     manifest["workspace_high"])
    with pytest.raises(ValueError, match="simulated robot"):
        run_trial(policy, safe, setup, "single", 3, motion="privileged")
    assert run_trial(policy, safe, setup, "single", 2).m_agreement is None
    with pytest.raises(ValueError, match="motion must be"):
        run_trial(policy, safe, setup, "single", 3, motion="oracle")
    with pytest.raises(ValueError, match="missed must be"):
        run_trial(policy, safe, setup, "single", 3, missed="guess")


def test_missed_m_follows_the_agents_training():
    assert missed_m_for({"pearl_config": {"motion_source": "camera"}}) == "zero"
    assert missed_m_for({"pearl_config": {"motion_source": "privileged"}}) == "skip"
    assert missed_m_for({}) == "skip"  # exports from before the field: privileged m


def test_camera_m_hand_computed():
    d = vision.Detection
    before = d(np.array([100.0, 100.0]), np.array([130.0, 80.0]), 0.0, 0.0, True, np.zeros((0, 2)))
    after = d(np.array([100.0, 100.0]), np.array([120.0, 90.0]), 0.0, 0.0, True, np.zeros((0, 2)))
    terms = camera_motion_terms(before, after, [0, 0, 5e-3], [1e-3, -2e-3, 3e-3], -10e-3)
    np.testing.assert_allclose(terms, [1e-3, 2e-3, 2e-3])  # both pixel gaps shrank; z down
    hidden = after._replace(valid=False)
    terms = camera_motion_terms(before, hidden, [0, 0, 5e-3], [1e-3, -2e-3, 7e-3], -10e-3)
    np.testing.assert_allclose(terms, [0.0, 0.0, -2e-3])


def test_m_agreement_hand_computed():
    agreement = MotionAgreement(threshold=0.5 * MM)
    # detected: x a large move, signs agree; y a small move, signs disagree
    agreement.add([1 * MM, -0.2 * MM, 1 * MM], [1 * MM, 0.2 * MM, 1 * MM], True)
    # missed: camera writes 0 horizontally; privileged x was -1 mm, y +0.3 mm
    agreement.add([0.0, 0.0, -1 * MM], [-1 * MM, 0.3 * MM, -1 * MM], False)
    first = agreement.summary()
    x, y = first["axes"]["x"], first["axes"]["y"]
    assert x["large"] == {"steps": 1, "sign_agreement": 1.0, "mean_abs_error_mm": 0.0}
    assert y["small"]["steps"] == 1 and y["small"]["sign_agreement"] == 0.0
    assert y["small"]["mean_abs_error_mm"] == pytest.approx(0.4)
    assert x["missed"]["sign_agreement"] == 0.0 and x["small"]["steps"] == 0
    assert x["small"]["sign_agreement"] is None
    # summed m: 1.8 vs 2.2 mm (signs agree); -1 vs -1.7 mm (agree, off by 0.7)
    assert first["summed_m"]["detected"]["mean_abs_error_mm"] == pytest.approx(0.4)
    assert first["summed_m"]["missed"]["mean_abs_error_mm"] == pytest.approx(0.7)
    assert first["summed_m"]["missed"]["sign_agreement"] == 1.0
    both = agreement.merge(agreement).merge(MotionAgreement()).summary()
    assert both["axes"]["x"]["large"]["steps"] == 2
    assert both["summed_m"]["missed"]["mean_abs_error_mm"] == pytest.approx(0.7)
    with pytest.raises(ValueError, match="axes"):
        agreement.add([0.0] * 4, [0.0] * 4, True)
    with pytest.raises(ValueError, match="must both be"):
        agreement.add([0.0] * 3, [0.0] * 4, True)


def test_return_to_start_lifts_before_moving_across(robot):
    low, high = workspace(ENV)
    safe = SafeRobot(robot, [2 * MM] * 3, low, high)
    robot.reset(np.array([0.0, 0.0, 0.0]))
    for _ in range(8):
        robot.move(np.array([0.0, 0.0, -2e-3]))
    assert robot.success()
    start = np.array([0.0, 0.0, ENV.start_height_mm * MM])
    return_to_start(safe, start)
    np.testing.assert_allclose(robot.read_pose(), start, atol=2e-5)


def test_deploy_refuses_unmeasurable_context(exported):
    manifest = PearlPolicy.load(exported).manifest
    with pytest.raises(ValueError, match="trajectory"):  # OP's sparse r: per trajectory
        check_deployable({**manifest, "variant": "OP"}, "single")
    check_deployable({**manifest, "variant": "OP"}, "trajectory")
    check_deployable({**manifest, "variant": "OP", "sensor": "force"}, "single")  # context f
    ft_only = SimRobot(ENV, seed=0, render=False)  # no camera: camera m cannot be made
    assert ft_only.sensors == {"force"}
    with pytest.raises(ValueError, match="eye-in-hand camera"):
        check_sensors(manifest, ft_only)


def test_trial_counts_steps_and_updates(exported, robot):
    policy = PearlPolicy.load(exported)
    manifest = policy.manifest
    safe = SafeRobot(robot, manifest["step_bound"], manifest["workspace_low"],
                     manifest["workspace_high"])
    setup = setup_from_manifest(manifest)._replace(episode_length=5)
    robot.reset(np.array([3 * MM, -2 * MM, 0.0]))
    seen = []
    result = run_trial(policy, safe, setup, "trajectory", 12,
                       on_step=lambda t, info: seen.append(t))
    assert seen == list(range(result.steps))
    if not result.success:  # trajectories end at steps 5 and 10: two posterior updates
        assert result.steps == 12 and result.posterior_updates == 2
    # every step's camera m was compared with privileged m, each axis in exactly one bin
    agreement = result.m_agreement.summary()
    for axis in ("x", "y"):
        assert sum(c["steps"] for c in agreement["axes"][axis].values()) == result.steps
    summed = agreement["summed_m"]
    assert summed["detected"]["steps"] == round(result.detected * result.steps)
    assert summed["detected"]["steps"] + summed["missed"]["steps"] == result.steps


def test_deploy_cli_runs_without_jax(exported, tmp_path):
    # also headless with no MUJOCO_GL: the deploy package picks offscreen EGL itself
    out = tmp_path / "deploy.json"
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    code = ("import sys; from mjx_pih.deploy.cli import main\n"
            f"rc = main([{exported!r}, '--episodes', '2', '--steps', '6', '--quiet', "
            f"'--out', {str(out)!r}])\n"
            "print('JAXFREE', not any(m == 'jax' or m.startswith(('jax.', 'flax', 'optax')) "
            "for m in sys.modules), rc)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, check=False, env=env)
    assert "JAXFREE True 0" in proc.stdout, proc.stdout + proc.stderr
    summary = json.loads(out.read_text())
    assert summary["episodes"] == 2 and len(summary["per_episode"]) == 2
    assert 0.0 <= summary["success_rate"] <= 1.0
    summed = summary["m_agreement"]["all"]["summed_m"]
    steps = sum(e["steps"] for e in summary["per_episode"])
    assert summed["detected"]["steps"] + summed["missed"]["steps"] == steps


def test_deploy_cli_prior_segment(exported, tmp_path, capsys):
    """``--prior-segment`` runs with ``--mode trajectory`` and is recorded; elsewhere it is
    refused before any robot is made."""
    from mjx_pih.deploy import cli

    out = tmp_path / "deploy.json"
    assert cli.main([exported, "--mode", "trajectory", "--prior-segment", "3", "--episodes",
                     "1", "--steps", "8", "--quiet", "--out", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["prior_segment"] == 3 and summary["mode"] == "trajectory"
    made = []
    robot = lambda *a, **k: made.append(a)
    assert cli.main([exported, "--prior-segment", "3", "--quiet"], make_robot=robot) == 2
    assert "mode 'single' has none" in capsys.readouterr().err
    assert cli.main([exported, "--mode", "trajectory", "--prior-segment", "0", "--quiet"],
                    make_robot=robot) == 2
    assert "prior_segment must be an int >= 1" in capsys.readouterr().err
    assert cli.main([exported, "--ood", "--prior-segment", "3", "--quiet"],
                    make_robot=robot) == 2
    assert "--ood explores with its own procedure" in capsys.readouterr().err
    assert made == []  # every refusal came before a robot


def test_training_camera_model_sees_what_the_detector_sees():
    # The camera m the agent trains with (mjx_pih.camera) must miss the hole in the frames
    # where the OpenCV detector misses it, or deployment meets gaps it never trained on.
    from benchmarks.camera_agreement import image_sign_agreement

    row = image_sign_agreement(n=30, seed=5)
    assert row["validity_match"] >= 0.8, row
    assert abs(row["model_valid"] - row["image_valid"]) <= 0.15, row


@pytest.mark.parametrize("seed", [0, 1])
def test_shaft_detector_matches_projections(seed):
    """GPCS: the shaft's top (seen beside the hollow peg and through its bore) is found at its
    true projection, from a radius scaled off the peg silhouette; off the peg nothing but the
    shaft's top is as bright as the detector's threshold."""
    robot = SimRobot(ENV, seed=20 + seed, shape="GPCS")
    detector = vision.detector_for(robot.geometry)
    assert detector.shaft_over_peg > 0
    rng = np.random.default_rng(seed)
    errors = []
    for _ in range(10):
        task = np.array([*rng.uniform(-4, 4, 2) * MM, 0.0])
        robot.reset(task)
        tip = np.array([*(task[:2] + rng.uniform(-6, 6, 2) * MM), rng.uniform(1, 10) * MM])
        robot.place_tip(tip)
        det = vision.detect(robot.grab_image(), tip[2], detector)
        if det.valid:
            errors.append(np.linalg.norm(det.hole - robot.true_projection(robot.hole_top_world())))
    assert len(errors) >= 6, errors
    assert np.median(errors) < 1.5 and max(errors) < 4.0, errors
    for tip in ([9 * MM, 9 * MM, 40 * MM], [-12 * MM, 6 * MM, 20 * MM], [0.0, 12 * MM, 30 * MM]):
        robot.reset(np.zeros(3))
        robot.place_tip(np.array(tip))  # the shaft beside the peg, on the plate
        image = robot.grab_image()
        far = vision.detect(image, tip[2], detector)
        centre = robot.true_projection(robot.hole_top_world())
        assert far.valid and np.linalg.norm(far.hole - centre) < 2.0, (tip, far.hole, centre)
        _assert_only_the_shaft_is_bright(robot, image, detector, centre, tip[2])
    assert not vision.detect(image, tip[2]).valid  # the opening detector finds no hole there
    # a shaft 12 mm ahead of a peg 30 mm up lies behind the peg's silhouette: not found
    robot.reset(np.zeros(3))
    robot.place_tip(np.array([5 * MM, -12 * MM, 30 * MM]))
    image = robot.grab_image()
    peg, _ = vision._masks(image, detector)
    u, v = robot.true_projection(robot.hole_top_world()).astype(int)
    assert peg[v, u] and not vision.detect(image, 30 * MM, detector).valid


def _assert_only_the_shaft_is_bright(robot, image, detector, centre, height):
    """Off the peg (and its occlusion margin) only the shaft's top reaches the detector's
    threshold: no plate pixel does."""
    import cv2

    peg, _ = vision._masks(image, detector)
    margin = 2 * detector.occlusion_margin_px + 1
    off_peg = cv2.dilate(peg, np.ones((margin, margin), np.uint8)) == 0
    value = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)[..., 2]
    bright = np.argwhere((value >= detector.bright_value) & off_peg)
    radius_px = robot.focal * robot.shape.shaft_radius_mm * MM / (
        robot.camera_offset[2] + height)
    assert len(bright) > 10
    assert np.linalg.norm(bright[:, ::-1] + 0.5 - centre, axis=1).max() < radius_px + 3


@pytest.mark.slow  # renders ~120 frames
def test_shaft_m_signs_agree_with_privileged():
    """Camera m on GPCS: the signs of its x / y terms agree with privileged m on random moves
    (``benchmarks.camera_agreement --shapes GPCS`` at scale)."""
    robot = SimRobot(ENV, seed=3, shape="GPCS")
    detector = vision.detector_for(robot.geometry)
    rng = np.random.default_rng(3)
    agree = covered = 0
    for _ in range(60):
        hole = np.array([*rng.uniform(-4, 4, 2) * MM, 0.0])
        robot.reset(hole)
        tip = hole + np.array([*rng.uniform(-6, 6, 2) * MM, rng.uniform(0.1, 10) * MM])
        move = np.array([*rng.uniform(-2, 2, 2) * MM, 0.0])
        dets = []
        for pose in (tip, tip + move):
            robot.place_tip(pose)
            dets.append(vision.detect(robot.grab_image(), pose[2], detector))
        cam = camera_motion_terms(*dets, tip, tip + move, -ENV.hole_depth_mm * MM)
        priv = np.asarray(motion_to_hole_axes(tip, tip + move, hole))
        for ax in range(2):
            if abs(move[ax]) > 0.5 * MM and cam[ax] != 0:
                covered += 1
                agree += np.sign(cam[ax]) == np.sign(priv[ax])
    assert covered >= 50
    assert agree / covered >= 0.9, (agree, covered)
