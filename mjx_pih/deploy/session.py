"""One adaptation trial on a robot: act, move, sense, build the context, adapt (NumPy only).

A trial runs up to ``max_steps`` cumulative steps on one (unknown) hole, in trajectories of
``episode_length`` steps; between trajectories the peg goes back to the start pose (straight
up, then across, in safe steps that do not enter the context). The posterior is recomputed
after every step (single-transition) or after every trajectory (trajectory-based) by
``runner.Adapter``. Success is measured, as on a real robot, from forward kinematics: the peg
tip at least ``success_depth`` below the hole's top surface.

The export's sensor says what the context holds: camera m (each step's image features and
forward kinematics) or, for a force export, the wrist F/T reading f after each move — then
no image is taken and nothing but f, the pose and the action enters the context. A robot that
does not provide the sensor is refused before any move (``check_sensors``). The hole depth,
success depth and the detector's geometry come from the robot (``robot.geometry``).

An OP export's context reward r = −‖p − p_hole‖ needs the true hole, which a robot does not
have. It runs with the sparse-success procedure of Schoettler et al. (2020) the paper tests OP
with on the robot: r is replaced by ``sparse_reward`` (inserted or not, from forward kinematics
alone: no image, no F/T), and the posterior is updated after each trajectory only.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from mjx_pih.deploy import export_format, vision
from mjx_pih.deploy.camera_m import camera_motion_terms
from mjx_pih.deploy.m_agreement import MotionAgreement
from mjx_pih.deploy.robot import RobotGeometry, SafeRobot, SafetyStop, sensors_of
from mjx_pih.deploy.runner import Adapter, PearlPolicy

MM = 1e-3


class TrialResult(NamedTuple):
    success: bool
    steps: int  # cumulative adaptation steps until success (or max_steps)
    posterior_updates: int
    detected: float | None  # fraction of steps whose camera m had both detections (None: F/T,
    # or no move made)
    runner_s: float  # time in encoder + posterior + policy, summed
    vision_s: float  # time in image detection, summed
    # camera m against privileged m, every step (simulated robots only; else None)
    m_agreement: MotionAgreement | None = None
    # moves whose tip passed the success depth off the hole: forward kinematics alone would
    # have ended the trial there as a success (None: a robot without ground truth, whose
    # success is that depth test)
    depth_only_successes: int | None = None


class TrialSetup(NamedTuple):
    episode_length: int
    success_depth: float  # m below the hole top
    hole_height: float  # z of the hole point for the z sign of m (the hole floor)
    start: np.ndarray  # start pose (x, y, z[, yaw])
    yaw_scale: float | None


def setup_from_manifest(manifest: dict, geometry: RobotGeometry | None = None) -> TrialSetup:
    """The trial of a (validated) manifest on a robot of ``geometry`` (None: the scene the
    agent was trained in): episode length and start pose from the manifest, the hole depth
    (the z sign of m) and the success depth from the robot."""
    env = export_format.env_config_from(manifest["env_config"])
    geometry = geometry or RobotGeometry.from_env_config(env)
    dims = int(manifest["action_size"])
    start = np.zeros(dims)
    start[2] = env.start_height_mm * MM
    return TrialSetup(int(manifest["episode_length"]), geometry.success_depth_mm * MM,
                      -geometry.hole_depth_mm * MM, start,
                      env.yaw_motion_scale if dims == 4 else None)


def uses_sparse_reward(manifest: dict) -> bool:
    """Whether the export's context reward is replaced by ``sparse_reward`` on a robot: OP's
    r needs the true hole (an OP force export's context is f, which a robot measures)."""
    return manifest["variant"] == "OP" and manifest["sensor"] != "force"


class SparseReward(NamedTuple):
    """The two values of the sparse context reward, in the trained r's metres."""

    inserted: float  # r of a move that ends with the peg inserted
    not_inserted: float  # r of every other move


def sparse_reward_levels(setup: TrialSetup) -> SparseReward:
    """Schoettler et al.'s success indicator mapped onto the dense r = −‖p − p_hole‖ the OP
    agent was trained with (hole point: the hole floor's centre, ``setup.hole_height``).

    Inserted → r of a peg on the hole axis with its tip at the success depth,
    −(hole depth − success depth); not inserted → r at the start pose over a hole where it
    was estimated, −(start height + hole depth). In the orientation variant the yaw term is
    taken as 0 (the hole's yaw is as unknown as its position). Why these two: they are the
    dense r where every trial starts and where a success is detected, so the encoder sees
    values from its training range and a success stands out by the margin it did there.

    Args:
      setup: the trial's setup (``setup_from_manifest``): hole height, success depth, start.
    Returns:
      ``SparseReward`` (metres, both < 0, inserted > not inserted)."""
    return SparseReward(inserted=float(setup.hole_height + setup.success_depth),
                        not_inserted=float(setup.hole_height - setup.start[2]))


def sparse_reward(inserted: bool, levels: SparseReward) -> float:
    """The context reward r of one move on a robot: ``levels.inserted`` if the move ended
    with the peg inserted (``is_inserted``), else ``levels.not_inserted``.

    Raises:
      ValueError unless ``inserted`` is a bool (a distance or a NumPy array is not a
      success detection)."""
    if not isinstance(inserted, (bool, np.bool_)):
        raise ValueError(f"inserted must be a bool (the robot's success detection), got "  # noqa: TRY004
                         f"{inserted!r}")
    return levels.inserted if inserted else levels.not_inserted


def is_inserted(pose: np.ndarray, setup: TrialSetup) -> bool:
    """Success as a robot measures it: the tip at least the success depth below the hole's
    top surface (forward kinematics only)."""
    return bool(pose[2] <= -setup.success_depth)


def ground_truth(robot) -> Callable[[], bool] | None:
    """The robot's own success test (a simulated robot's ``success()``: the peg in the
    actual hole), or None: a real robot has only forward kinematics."""
    check = getattr(robot, "success", None)
    return check if callable(check) else None


def detect_success(robot, pose: np.ndarray, setup: TrialSetup) -> bool:
    """A trial's success test: the robot's ``ground_truth`` where it has one, else
    ``is_inserted``. Depth alone passes a hollow peg lowered beside the GPCS shaft
    (docs/deployment.md)."""
    check = ground_truth(robot)
    return bool(check()) if check is not None else is_inserted(pose, setup)


def check_privileged(robot, motion: str) -> None:
    """Refuse privileged m (fed to a camera-m agent) on a robot without the true hole."""
    if motion == "privileged" and not hasattr(robot, "privileged_motion_terms"):
        raise ValueError(f"privileged m needs a simulated robot (privileged_motion_terms); "
                         f"{type(robot).__name__} has none")


def check_deployable(manifest: dict, mode: str) -> None:
    """Refuse an export and adaptation ``mode`` a robot cannot run: an OP export (sparse
    reward) adapts after each trajectory only, as in the procedure its r stands in for.

    Raises:
      ValueError naming the mode."""
    if uses_sparse_reward(manifest) and mode != "trajectory":
        raise ValueError(f"variant OP on a robot runs the sparse-success procedure, which "
                         f"updates the posterior after each trajectory: mode must be "
                         f"'trajectory', got {mode!r} (its dense r needs the true hole)")


SENSOR_NEEDS = {"camera": "the eye-in-hand camera (camera m)", "force": "the wrist F/T sensor"}


def check_sensors(manifest: dict, robot) -> None:
    """Refuse a robot that does not provide what the export's context is built from.

    Raises:
      ValueError naming the export's sensor and the robot's ``sensors``."""
    sensor = manifest["sensor"]
    provided = sensors_of(robot)
    if uses_sparse_reward(manifest):  # success from forward kinematics: no sensor needed
        return
    if sensor not in provided:
        raise ValueError(f"this export's context needs {SENSOR_NEEDS[sensor]} (manifest "
                         f"sensor {sensor!r}), but robot {type(robot).__name__} provides only "
                         f"{sorted(provided) or 'nothing'}")


def missed_m_for(manifest: dict) -> str:
    """What camera m does with a move whose features were missed, for this export's agent.

    An agent trained with camera m saw 0 horizontal terms for such moves (``"zero"``). One
    trained with privileged m never did; for it the move stays out of the context (``"skip"``):
    the lr-1e-4 privileged CPU agent reached 70 % / 65 % (train / test holes) with zeros and
    95 % / 65 % with skipping (``benchmarks/results/archive/deploy_sim_cpu_priv_agent_*``)."""
    source = manifest.get("pearl_config", {}).get("motion_source", "privileged")
    return "zero" if source == "camera" else "skip"


RETURN_TOLERANCE = 1e-5
"""How close (m, rad, per axis) a return to the start pose must come, unless the robot says
otherwise (``return_tolerance``: a real arm's repeatability may be 30-100 µm)."""


def return_to_start(safe: SafeRobot, start: np.ndarray, max_moves: int = 200,
                    tolerance: float | None = None) -> None:
    """Straight up to the start height, then across to the start pose, in bounded steps,
    until every axis is within ``tolerance`` (None: the robot's ``return_tolerance``, else
    ``RETURN_TOLERANCE``)."""
    if tolerance is None:
        tolerance = getattr(safe.robot, "return_tolerance", RETURN_TOLERANCE)
    bound = safe.step_bound
    for _ in range(max_moves):
        pose = safe.pose()
        error = start - pose
        if np.all(np.abs(error) < tolerance):
            return
        if pose[2] < start[2] - tolerance:  # lift first: never drag the peg sideways in the hole
            error[:2] = 0.0
            if error.shape[0] == 4:
                error[3] = 0.0
        safe.command(np.clip(error / bound, -1.0, 1.0))
    safe.robot.stop()  # blocked on the way back: stop there rather than keep pushing
    raise SafetyStop(f"could not return to the start pose in {max_moves} moves")


def run_trial(policy: PearlPolicy, safe: SafeRobot, setup: TrialSetup, mode: str,
              max_steps: int, seed: int = 0,
              on_step: Callable[[int, dict], None] | None = None,
              motion: str = "camera", missed: str = "auto", adapter=None,
              ft_tare: int = 0) -> TrialResult:
    """One trial from the start pose; ``on_step(t, info)`` sees every step (progress, frames).

    ``adapter``: what picks z and learns from the transitions — None for a
    ``runner.Adapter`` in ``mode``, or another object with its ``act`` / ``observe`` /
    ``updates`` (the OOD latent ascent, ``deploy.ood.OODAdapter``).

    A force export (``policy.sensor == "force"``) runs on F/T alone: each move's checked
    wrench (``SafeRobot.wrench``) is f; no image is grabbed, no m computed, and ``motion``
    and ``missed`` do not apply. ``ft_tare > 0`` tares the F/T on that many readings at the
    start pose before each episode (``SafeRobot.tare``), as the collection does with the
    same setting.

    ``motion="privileged"`` (simulated robots only, for diagnosis) feeds the agent m from the
    robot's true hole instead of camera m; detections are still made and counted. On a robot
    with ``privileged_motion_terms`` both m are computed every step and compared
    (``TrialResult.m_agreement``), whichever one the agent is fed.

    ``missed`` says what camera m does when a feature was missed in either image: ``"zero"``
    writes 0 for its horizontal terms (as the training camera model does), ``"skip"`` keeps
    the transition out of the context (a privileged-m agent never saw such zeros); ``"auto"``
    picks by the export (``missed_m_for``).

    An OP export (``uses_sparse_reward``) runs on forward kinematics alone: each move's r is
    ``sparse_reward`` of whether it ended inserted; ``mode`` must be ``"trajectory"``, and
    ``motion`` / ``missed`` (camera m) do not apply.

    Raises:
      ValueError for a bad ``motion`` or ``missed``, an OP export in another mode than
      trajectory, or a robot without the export's sensor (before any move)."""
    robot = safe.robot
    check_deployable(policy.manifest, mode)
    check_sensors(policy.manifest, robot)
    if motion not in ("camera", "privileged"):
        raise ValueError(f"motion must be 'camera' or 'privileged', got {motion!r}")
    if missed not in ("auto", "zero", "skip"):
        raise ValueError(f"missed must be 'auto', 'zero' or 'skip', got {missed!r}")
    if adapter is None:
        adapter = Adapter(policy, mode, seed=seed)
    if uses_sparse_reward(policy.manifest):
        if motion == "privileged":
            raise ValueError("privileged m is for m exports; an OP export's context is the "
                             "sparse success reward")
        if getattr(adapter, "mode", "trajectory") != "trajectory":  # a caller's own Adapter
            raise ValueError(f"an OP export's adapter must update after each trajectory, got "
                             f"an adapter in mode {adapter.mode!r}")
        sense = _SparseRewardSense(setup)
    elif policy.sensor == "force":
        if motion == "privileged":
            raise ValueError("privileged m is for m exports; a force export's context is the "
                             "F/T reading f")
        sense = _ForceSense(safe, ft_tare)
    else:
        if missed == "auto":
            missed = missed_m_for(policy.manifest)
        check_privileged(robot, motion)
        sense = CameraSense(robot, setup, motion, missed)
    truth = ground_truth(robot) is not None
    done = {"steps": 0, "runner_s": 0.0, "depth_only": 0}
    try:
        result = _trial_loop(adapter, safe, setup, sense, max_steps, on_step, done)
    except SafetyStop as err:  # the record keeps what the trial did before the stop
        err.partial = sense.result(False, done["steps"], adapter.updates,
                                   done["runner_s"])._replace(
            depth_only_successes=done["depth_only"] if truth else None)
        raise
    return result._replace(depth_only_successes=done["depth_only"] if truth else None)


def _trial_loop(adapter, safe, setup, sense, max_steps, on_step, done) -> TrialResult:
    """``run_trial``'s moves; ``done`` counts the steps made and the runner's seconds as
    they happen (what a safety stop leaves)."""
    runner_s = 0.0
    pose = safe.pose()
    sense.start(pose)
    in_episode = 0
    for t in range(max_steps):
        t0 = time.perf_counter()
        action = adapter.act(pose)
        runner_s += time.perf_counter() - t0
        done["runner_s"] = runner_s
        safe.command(action)
        done["steps"] = t + 1
        nxt = safe.pose()
        signal, informative, info = sense.after_move(pose, nxt, safe)
        in_episode += 1
        success = detect_success(safe.robot, nxt, setup)
        done["depth_only"] += int(is_inserted(nxt, setup) and not success)
        ended = success or in_episode >= setup.episode_length
        t0 = time.perf_counter()
        adapter.observe(pose, action, nxt, signal, ended, informative=informative)
        runner_s += time.perf_counter() - t0
        done["runner_s"] = runner_s
        if on_step is not None:
            on_step(t, {"pose": nxt, "action": action, **info, "success": success})
        if success:
            return sense.result(True, t + 1, adapter.updates, runner_s)
        pose = nxt
        if in_episode >= setup.episode_length and t + 1 < max_steps:
            return_to_start(safe, setup.start)
            in_episode = 0
            pose = safe.pose()
            sense.start(pose)
    return sense.result(False, max_steps, adapter.updates, runner_s)


class _SparseRewardSense:
    """The context's signal of an OP export on a robot: the sparse success reward of each
    move (``sparse_reward``); no image, no F/T."""

    def __init__(self, setup: TrialSetup):
        self.setup, self.levels = setup, sparse_reward_levels(setup)

    def start(self, pose) -> None:
        """Nothing to sense at the start pose."""

    def after_move(self, pose, nxt, safe):
        """(r, informative, on_step fields) of the move pose → nxt."""
        r = sparse_reward(detect_success(safe.robot, nxt, self.setup), self.levels)
        return r, True, {"r": r}

    def result(self, success, steps, updates, runner_s) -> TrialResult:
        return TrialResult(success, steps, updates, None, runner_s, 0.0)


class _ForceSense:
    """The context's signal of a force export: the wrench read after each move (the one the
    safety layer checked), as the env's ``force_torque``; no image, no m."""

    def __init__(self, safe: SafeRobot, tare: int):
        self.safe, self.tare = safe, tare

    def start(self, pose) -> None:
        """Tare the F/T at the start pose (free air), if asked."""
        if self.tare:
            self.safe.tare(self.tare)

    def after_move(self, pose, nxt, safe):
        """(f, informative, on_step fields) of the move pose → nxt."""
        wrench = safe.wrench
        return wrench, True, {"wrench": wrench}

    def result(self, success, steps, updates, runner_s) -> TrialResult:
        return TrialResult(success, steps, updates, None, runner_s, 0.0)


class CameraSense:
    """The context's signal of an m export: camera m from the images before and after each
    move (or the privileged m, diagnosis only), compared with privileged m on a simulated
    robot."""

    def __init__(self, robot, setup: TrialSetup, motion: str, missed: str):
        if (motion == "camera" and setup.yaw_scale is not None
                and robot.geometry.shaft_radius_mm is not None):
            raise ValueError("camera m of a yaw export needs a hole edge to measure yaw by; "
                             "a round shaft has none (deploy a position export, or F/T)")
        self.robot, self.setup, self.motion, self.missed = robot, setup, motion, missed
        self.detector = vision.detector_for(robot.geometry)
        simulated = hasattr(robot, "privileged_motion_terms")  # ground truth, for diagnosis
        self.agreement = MotionAgreement() if simulated else None
        self.vision_s, self.detected, self.det = 0.0, 0, None

    def _detect(self, pose):
        image = self.robot.grab_image()
        t0 = time.perf_counter()
        det = vision.detect(image, pose[2], self.detector)
        self.vision_s += time.perf_counter() - t0
        return image, det

    def start(self, pose) -> None:
        """Detect the features at the (start) pose a move will leave from."""
        _, self.det = self._detect(pose)

    def after_move(self, pose, nxt, safe):
        """(m, informative, on_step fields) of the move pose → nxt."""
        image, det_next = self._detect(nxt)
        both = self.det.valid and det_next.valid
        terms = camera_motion_terms(self.det, det_next, pose, nxt, self.setup.hole_height,
                                    self.setup.yaw_scale)
        if self.agreement is not None:
            privileged = self.robot.privileged_motion_terms(pose, nxt)
            self.agreement.add(terms, privileged, both)
            if self.motion == "privileged":
                terms = privileged
        m = float(terms.sum())
        self.detected += int(both)
        self.det = det_next
        informative = both or self.motion == "privileged" or self.missed == "zero"
        return m, informative, {"m": m, "detection": det_next, "image": image}

    def result(self, success, steps, updates, runner_s) -> TrialResult:
        return TrialResult(success, steps, updates, self.detected / steps if steps else None,
                           runner_s, self.vision_s, self.agreement)
