"""The paper's peg / hole shapes on the simulated robot: scenes built from data, and physics
facts per shape as for CPSH (aligned goes in, off by more than the clearance rests on top,
walls or the shaft block sideways, a gear yawed off its slots does not enter)."""

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from mjx_pih.deploy import shapes
from mjx_pih.deploy.sim_robot import SimRobot
from mjx_pih.env_config import EnvConfig
from mjx_pih.scene import cpsh_xml

MM = 1e-3
ENV = EnvConfig()
NAMES = tuple(shapes.SHAPES)
DOWN = np.array([0.0, 0.0, -2 * MM])


@pytest.fixture(scope="module")
def robots():
    return {name: SimRobot(ENV, seed=0, render=False, shape=name) for name in NAMES}


def _press(robot, task, moves=8):
    robot.reset(np.asarray(task, np.float64))
    for _ in range(moves):
        robot.move(DOWN)
    return robot.read_pose()


def _clearance(name):
    return shapes.SHAPES[name].clearance_mm(ENV) * MM


@pytest.mark.parametrize("name", NAMES)
def test_aligned_peg_goes_in(robots, name):
    robot = robots[name]
    for task in ([0.0, 0.0, 0.0], [0.3 * MM, -0.2 * MM, 0.0], [-2 * MM, 3 * MM, 0.0]):
        robot.reset(np.asarray(task))
        robot.place_tip([task[0], task[1], ENV.start_height_mm * MM])  # over the actual hole
        for _ in range(8):
            robot.move(DOWN)
        assert robot.success(), (name, task, robot.read_pose() / MM)
        assert robot.read_pose()[2] <= -ENV.success_depth_mm * MM


@pytest.mark.parametrize("name", NAMES)
def test_offset_peg_rests_on_top_and_reads_the_push(robots, name):
    """Off by three clearances in six directions (a sixth of the gear's symmetry and more):
    the peg stays on the top surface, pressing with the servo's ~4 N (kp · 2 mm)."""
    robot, off = robots[name], 3 * _clearance(name)
    for angle in np.radians([0, 9, 18, 27, 36, 45]):
        pose = _press(robot, [off * math.cos(angle), off * math.sin(angle), 0.0])
        assert abs(pose[2]) < 0.2 * MM, (name, math.degrees(angle), pose / MM)
        assert not robot.success()
        assert np.linalg.norm(pose[:2]) < 0.5 * MM  # pressed down, not thrown off
        wrench = robot.read_wrench()
        assert 3.0 < wrench[2] < 5.0, (name, wrench)


@pytest.mark.parametrize("name", NAMES)
def test_walls_block_sideways_at_the_clearance(robots, name):
    robot, clearance = robots[name], _clearance(name)
    for push in ([2 * MM, 0.0, 0.0], [0.0, -2 * MM, 0.0]):
        start = _press(robot, [0.0, 0.0, 0.0])
        assert robot.success()
        robot.move(np.asarray(push))
        moved = np.linalg.norm(robot.read_pose()[:2] - start[:2])
        assert 0.6 * clearance < moved <= clearance + 0.05 * MM, (name, push, moved / MM)
        assert robot.success()
    # the same push on the plate (3 clearances off the hole) slides the full step
    start = _press(robot, [0.0, 3 * clearance, 0.0])
    robot.move(np.array([2 * MM, 0.0, 0.0]))
    assert abs(robot.read_pose()[0] - start[0] - 2 * MM) < 0.1 * MM


def test_gear_yawed_by_half_a_tooth_pitch_does_not_enter(robots):
    robot, gear = robots["GPGH"], shapes.SHAPES["GPGH"]
    pitch = 2 * math.pi / gear.teeth
    pose = _press(robot, [0.0, 0.0, pitch / 2])  # the hole yawed: teeth over the lands
    assert abs(pose[2]) < 0.2 * MM and not robot.success(), pose / MM
    pose = _press(robot, [0.0, 0.0, pitch / 4])  # a quarter pitch: still the lands
    assert abs(pose[2]) < 0.2 * MM and not robot.success(), pose / MM
    _press(robot, [0.0, 0.0, pitch])  # a whole pitch: every tooth in the next slot
    assert robot.success()


def test_shaft_takes_the_hollow_peg_at_any_yaw(robots):
    robot = robots["GPCS"]
    for yaw in (math.pi / 16, math.pi / 8, 0.3):
        _press(robot, [0.0, 0.0, yaw])
        assert robot.success(), yaw


@pytest.mark.parametrize("name", NAMES)
def test_success_means_centred_and_deep(robots, name):
    """Scoring without physics (``shapes.inserted``): within the clearance of the axis and
    at depth; the square hole by axis, the round ones by distance."""
    robot, clearance = robots[name], _clearance(name)
    task = np.array([2 * MM, -1 * MM, 0.0])
    robot.reset(task)
    deep = -(ENV.success_depth_mm + 1) * MM
    within = clearance * np.array([math.cos(0.6), math.sin(0.6)])
    robot.place_tip([*(task[:2] + within), deep])
    assert robot.success()
    robot.place_tip([*(task[:2] + 3 * within), deep])  # in the plate (or around the shaft)
    assert not robot.success()
    robot.place_tip([task[0], task[1], -1 * MM])  # centred, not deep enough
    assert not robot.success()


def test_scenes_are_built_from_the_shape_data():
    gear = shapes.GPGH(teeth=6, root_radius_mm=4.5, tip_radius_mm=7.0, tooth_width_mm=2.5)
    model = mujoco.MjModel.from_xml_string(shapes.scene_xml(ENV, gear))
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) for i in range(model.ngeom)]
    assert sum(n.startswith("peg_tooth") for n in names) == 6
    assert sum(n.startswith("hole_piece") for n in names) == 2 * 6  # a land and a ring piece
    # every shape moves as the CPSH scene: the same joints, servos, F/T sensors, camera
    cpsh = mujoco.MjModel.from_xml_string(cpsh_xml(ENV))
    assert (model.nq, model.nu, model.nsensordata, model.ncam) == (
        cpsh.nq, cpsh.nu, cpsh.nsensordata, cpsh.ncam)
    np.testing.assert_allclose(model.body("end_effector").subtreemass,
                               cpsh.body("end_effector").subtreemass, rtol=1e-6)
    assert shapes.scene_xml(ENV, "CPSH") == cpsh_xml(ENV)
    hollow = shapes.scene_model(ENV, shapes.GPCS(bore_sides=8, teeth=5))
    names = [mujoco.mj_id2name(hollow, mujoco.mjtObj.mjOBJ_GEOM, i) for i in range(hollow.ngeom)]
    assert sorted(n.rstrip("0123456789") for n in names) == sorted(
        ["hole_floor", "shaft"] + ["peg_ring"] * 8 + ["peg_tooth"] * 5)


def test_gear_hole_pieces_tile_the_material():
    """Sampled points of the square around the gear hole: in exactly one piece, unless in
    the peg grown by the clearance (the slots and the core's gap), which no piece touches."""
    gear = shapes.SHAPES["GPGH"]
    pieces = shapes.gear_hole_pieces(gear)
    half = (gear.tip_radius_mm + gear.clearance + shapes.GEAR_RING_MM) * MM
    points = np.random.default_rng(0).uniform(-half, half, (4000, 2))

    def inside(poly, p):  # counter-clockwise convex outline
        edges = np.roll(poly, -1, axis=0) - poly
        rel = p[:, None, :] - poly[None]
        return np.all(edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0] >= 0,
                      axis=1)

    count = sum(inside(poly, points).astype(int) for poly in pieces)
    radius = np.linalg.norm(points, axis=1) / MM
    angle = np.arctan2(points[:, 1], points[:, 0])
    pitch = 2 * math.pi / gear.teeth
    rel = (angle + pitch / 2) % pitch - pitch / 2  # angle from the nearest tooth
    across = np.abs(radius * np.sin(rel))
    along = radius * np.cos(rel)
    in_slot = (across <= gear.tooth_width_mm / 2 + gear.clearance) & (
        along <= gear.tip_radius_mm + gear.clearance)
    assert np.all(count <= 1)
    assert np.all(count[in_slot | (radius <= gear.root_radius_mm + gear.clearance)] == 0)
    # outside the peg's outline grown by the core's gap's corners, everything is material
    clear = ~in_slot & (radius > (gear.root_radius_mm + gear.clearance)
                        / math.cos(math.pi / gear.teeth))
    assert np.all(count[clear] == 1)


def test_bad_shapes_are_clear_errors():
    with pytest.raises(ValueError, match="unknown shape 'hex'"):
        shapes.shape_named("hex")
    with pytest.raises(ValueError, match="unknown shape"):
        SimRobot(ENV, render=False, shape="square")
    with pytest.raises(ValueError, match="teeth"):
        shapes.GPGH(teeth=2)
    with pytest.raises(ValueError, match="no hole material"):
        shapes.GPGH(teeth=16)
    with pytest.raises(ValueError, match="clearance must be finite and > 0"):
        shapes.GPCS(clearance=0.0)
    with pytest.raises(ValueError, match="tip_radius_mm"):
        shapes.GPCS(tip_radius_mm=5.0)
    small = dataclasses.replace(ENV, peg_size_mm=4.0, plate_margin_mm=2.0)  # CPSH's, not a gear's
    shapes.scene_model(small, "CPSH")
    with pytest.raises(ValueError, match="plate_margin_mm"):
        shapes.scene_model(small, "GPGH")


def test_deploy_cli_runs_the_shaft_with_camera_m_and_privileged_m(tmp_path):
    import json

    import jax

    from mjx_pih.deploy.cli import main, parse_args
    from mjx_pih.export import export_params
    from mjx_pih.pearl.config import PearlConfig
    from mjx_pih.pearl.context import context_size
    from mjx_pih.pearl.networks import make_networks

    with pytest.raises(SystemExit):  # a robot of one's own brings its own peg and hole
        parse_args(["export", "--shape", "GPGH", "--robot", "lab.robot:Arm"])
    pearl = PearlConfig()
    nets = make_networks(pearl.latent_size, ENV.action_size)
    params = nets.init(jax.random.PRNGKey(0), ENV.obs_size, ENV.action_size,
                       context_size(ENV.obs_size, ENV.action_size))
    export_params(params, pearl, ENV, str(tmp_path / "mp"))
    made = []

    def make_robot(env_config, seed, shape="CPSH"):
        made.append(shape)
        return SimRobot(env_config, seed=seed, render=True, shape=shape)

    out = tmp_path / "deploy.json"
    code = main([str(tmp_path / "mp"), "--shape", "GPCS", "--privileged-m", "--episodes", "1",
                 "--steps", "3", "--quiet", "--out", str(out)], make_robot=make_robot)
    assert code == 0 and made == ["GPCS"]
    summary = json.loads(out.read_text())
    assert summary["shape"] == "GPCS" and len(summary["per_episode"]) == 1
    assert summary["device"] == "cpu" and summary["command"].startswith("mjx-pih-deploy ")
    # camera m from the shaft's detector
    code = main([str(tmp_path / "mp"), "--shape", "GPCS", "--episodes", "1", "--steps", "10",
                 "--quiet", "--out", str(tmp_path / "camera.json")], make_robot=make_robot)
    summary = json.loads((tmp_path / "camera.json").read_text())
    assert code == 0 and summary["motion"] == "camera" and summary["detected_fraction"] > 0
    assert summary["robot_geometry"]["shaft_radius_mm"] == shapes.GPCS().shaft_radius_mm


def test_camera_m_of_a_yaw_export_is_refused_on_the_shaft():
    """A round shaft has no edge to measure yaw by: camera m of a yaw export is refused there,
    and a position export's is not."""
    from mjx_pih.deploy.session import CameraSense, TrialSetup

    robot = SimRobot(ENV, render=False, shape="GPCS")
    yaw = TrialSetup(50, 5 * MM, -10 * MM, np.zeros(4), 0.01)
    with pytest.raises(ValueError, match="round shaft"):
        CameraSense(robot, yaw, "camera", "skip")
    CameraSense(robot, yaw._replace(start=np.zeros(3), yaw_scale=None), "camera", "skip")
    CameraSense(robot, yaw, "privileged", "skip")  # the true hole's m needs no edge


def test_capture_benchmark_counts_outcomes():
    from benchmarks.peg_shapes import capture

    row = capture("GPGH", [0.0, 3.0], directions=2, moves=8)
    assert [(r["inserted"], r["on_top"], r["neither"]) for r in row["rows"]] == [(2, 0, 0),
                                                                                 (0, 2, 0)]
    assert row["all_inserted_up_to_mm"] == 0.0 and row["all_on_top_from_mm"] == 3.0
    assert row["solver_iterations"] == shapes.SOLVER_ITERATIONS


@pytest.mark.parametrize("name", ("GPGH", "GPCS"))
def test_inserted_peg_stays_in_under_random_pushes(robots, name):
    """Inside the hole (or over the shaft), random sideways pushes never throw the peg out:
    with the config's 8 solver iterations these many-piece contacts did not converge."""
    robot, rng = robots[name], np.random.default_rng(3)
    reach = shapes.SHAPES[name].clearance_mm(ENV) / math.cos(math.pi / 16) + 0.05
    _press(robot, [0.0, 0.0, 0.0])
    for _ in range(25):
        before = robot.read_pose()
        robot.move(np.array([*rng.uniform(-2, 2, 2), rng.uniform(-0.4, 0.0)]) * MM)
        after = robot.read_pose()
        assert np.all(np.abs(after - before) <= 2.05 * MM), (after - before) / MM
        assert np.linalg.norm(after[:2]) <= reach * MM, after / MM
        assert robot.success()


def test_gear_yaw_servo_aligns_the_teeth():
    """Orientation variant: a gear hole yawed 10° turns the peg away (the slots allow 4.7°,
    where a tooth's outer corner meets the slot's flank); yawing the peg by the same angle,
    in steps of the action bound, lets it in."""
    config = EnvConfig(variant="orientation")
    robot = SimRobot(config, seed=0, render=False, shape="GPGH")
    hole_yaw = math.radians(10.0)
    robot.reset(np.array([0.0, 0.0, hole_yaw]))
    for _ in range(8):
        robot.move(np.array([0.0, 0.0, -2 * MM, 0.0]))
    assert abs(robot.read_pose()[2]) < 0.2 * MM and not robot.success()
    step = math.radians(config.max_yaw_step_deg)
    for _ in range(round(hole_yaw / step)):
        robot.move(np.array([0.0, 0.0, 0.0, step]))
    assert abs(robot.read_pose()[3] - hole_yaw) < math.radians(0.5)
    for _ in range(4):
        robot.move(np.array([0.0, 0.0, -2 * MM, 0.0]))
    assert robot.success(), robot.read_pose()


@pytest.mark.parametrize("name", NAMES)
def test_torque_points_to_where_the_peg_rests(robots, name):
    """Resting three clearances off: a hole's plate carries the peg's side away from the
    hole (hole at +x: contact under −x, τ_y = −r_x F_z > 0), the shaft its side towards it
    (τ_y < 0). An F/T encoder learnt on one shape reads the other's torque with its sign
    flipped."""
    robot, off = robots[name], 3 * _clearance(name)
    towards = -1.0 if name == "GPCS" else 1.0
    for task, axis, sign in (([off, 0.0, 0.0], 4, 1.0), ([-off, 0.0, 0.0], 4, -1.0),
                             ([0.0, -off, 0.0], 3, 1.0)):
        _press(robot, task)
        torque = -robot.data.sensordata[axis]  # noise-free: the sign, not the sensor model
        assert towards * sign * torque > 0.005, (name, task, torque)


def _rest_torques(robot, points_mm):
    """|τ| (largest component, N·m, noise-free) after pressing 2 mm down from 0.3 mm above
    each (x, y) point over a centred hole."""
    torques = []
    for x, y in points_mm:
        robot.reset(np.zeros(3))
        robot.place_tip([x * MM, y * MM, 0.3 * MM])
        robot.move(DOWN)
        torques.append(np.abs(robot.data.sensordata[3:6]).max())
    return np.asarray(torques)


def test_gear_peg_resting_on_the_hole_edges_reads_a_quiet_torque(robots, monkeypatch):
    """A gear peg pressed onto the plate over the gear hole's edges (one quadrant, 0.5 mm
    grid) reads the torque of its resting contacts, below 0.5 N·m; at the config's 2 ms step
    (no ``TIMESTEP_DIVISOR``) it fell ~0.2 mm into the plate before its contacts formed, and
    slivers at opposite edges locked the peg in a couple of several N·m."""
    grid = np.linspace(0.0, 7.0, 15)
    points = [(x, y) for x in grid for y in grid]
    robot = robots["GPGH"]
    assert robot.phase_steps * robot.model.opt.timestep == pytest.approx(
        ENV.substeps_per_phase * ENV.timestep)  # a move lasts as long as on CPSH
    quiet = _rest_torques(robot, points)
    assert quiet.max() < 0.5, quiet.max()
    monkeypatch.setattr(shapes, "TIMESTEP_DIVISOR", 1)
    coarse = _rest_torques(SimRobot(ENV, seed=0, render=False, shape="GPGH"), points)
    assert coarse.max() > 5.0, coarse.max()


def test_robot_geometry_names_the_shaft_only_on_gpcs():
    """Each scene's geometry is its sizes; GPCS adds the shaft the detector looks for, and the
    simulated robot carries exactly that geometry."""
    for name in NAMES:
        geometry = shapes.robot_geometry(shapes.scene_config(ENV, name), name)
        assert geometry == SimRobot(ENV, render=False, shape=name).geometry
        assert (geometry.shaft_radius_mm is not None) == (name == "GPCS")
    gpcs = shapes.robot_geometry(ENV, "GPCS")
    assert gpcs.shaft_radius_mm == shapes.GPCS().shaft_radius_mm
    assert gpcs.peg_outer_radius_mm == pytest.approx(shapes.GPCS().outer_radius_mm(ENV))
