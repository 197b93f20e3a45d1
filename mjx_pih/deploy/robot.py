"""The robot protocol the runner drives, the geometry a robot supplies, and the always-on
safety layer around it (numpy only)."""

from __future__ import annotations

import dataclasses
import math
from typing import Protocol

import numpy as np

from mjx_pih.geometry import look_at_tip

SENSORS = ("camera", "force")  # what a robot can provide for the context: images, wrist F/T
# What ``mjx-pih-deploy`` uses of a robot (``--robot module:Class`` is checked for these).
PROTOCOL_MEMBERS = ("geometry", "sensors", "reset", "read_pose", "move", "read_wrench",
                    "grab_image", "stop")


class SafetyStop(RuntimeError):
    """The robot was stopped: a bad command, a force over the limit, or leaving the workspace."""


@dataclasses.dataclass(frozen=True)
class RobotGeometry:
    """The peg, hole and camera a session must know of a robot (mm), as data: the defaults
    are this project's CPSH scene (``from_env_config(EnvConfig())``, but for its tip rule of
    0.499, here the square-on 0.5).

    A square peg tip and a square hole, or a hollow peg over a shaft (``shaft_radius_mm``;
    the square's sizes then serve only the opening's detector). The camera values are what the image detector
    (``vision.detector_for``) needs; none of them calibrates the camera."""

    peg_size_mm: float = 10.0
    """Side of the peg's square tip."""
    hole_size_mm: float = 11.0
    """Side of the hole's square opening (> peg_size_mm)."""
    hole_depth_mm: float = 10.0
    """Hole floor below its top surface: the hole point the z sign of m refers to."""
    success_depth_mm: float = 5.0
    """Tip this far below the hole's top surface counts as inserted (< hole_depth_mm)."""
    tip_depth_mm: float = 130.0
    """Height of the camera above the peg tip (scales the hole-side guess with tip height)."""
    tip_beyond_edge: float = 0.5
    """The tip centre's pixel lies this many edge lengths beyond the midpoint of the peg
    outline's lowest edge, towards the peg: 0.5 when the tip is seen square-on (camera high
    above it), less when the camera sits close behind the peg and sees the tip foreshortened."""
    peg_length_mm: float = 30.0
    """Length of the peg: its top face, the silhouette's rim seen from above, is this far
    above the tip (scales the shaft's expected radius)."""
    shaft_radius_mm: float | None = None
    """None: the hole is an opening in the plate. A radius: a hollow peg goes over a shaft of
    this radius (GPCS), and the detector finds the shaft's top (``vision``)."""
    peg_outer_radius_mm: float | None = None
    """With a shaft: the peg outline's largest distance from its axis (the silhouette's
    radius), against which the shaft's radius is measured in the image."""

    def __post_init__(self):
        if (self.shaft_radius_mm is None) != (self.peg_outer_radius_mm is None):
            raise ValueError("RobotGeometry: shaft_radius_mm and peg_outer_radius_mm go "
                             "together (a shaft target needs both), got "
                             f"{self.shaft_radius_mm!r} and {self.peg_outer_radius_mm!r}")
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if value is None and field.name in ("shaft_radius_mm", "peg_outer_radius_mm"):
                continue
            if (isinstance(value, bool) or not isinstance(value, (int, float))
                    or not math.isfinite(value) or value <= 0):
                raise ValueError(f"RobotGeometry.{field.name} must be a finite number > 0, "
                                 f"got {value!r}")
        if not self.hole_size_mm > self.peg_size_mm:
            raise ValueError(f"RobotGeometry.hole_size_mm={self.hole_size_mm} must exceed "
                             f"peg_size_mm={self.peg_size_mm} (the peg must fit the hole)")
        if not self.success_depth_mm < self.hole_depth_mm:
            raise ValueError(f"RobotGeometry.success_depth_mm={self.success_depth_mm} must be "
                             f"below hole_depth_mm={self.hole_depth_mm}")
        if self.shaft_radius_mm is not None and not self.peg_length_mm < self.tip_depth_mm:
            raise ValueError(f"RobotGeometry.peg_length_mm={self.peg_length_mm} must be below "
                             f"tip_depth_mm={self.tip_depth_mm} for a shaft target (its scale "
                             "is taken at the peg's top face, below the camera)")
        if self.shaft_radius_mm is not None and not (
                self.shaft_radius_mm < self.peg_outer_radius_mm):
            raise ValueError(f"RobotGeometry.shaft_radius_mm={self.shaft_radius_mm} must be "
                             f"below peg_outer_radius_mm={self.peg_outer_radius_mm} (the "
                             "hollow peg goes over the shaft)")
        if not self.tip_beyond_edge <= 1.0:
            raise ValueError(f"RobotGeometry.tip_beyond_edge must be in (0, 1] edge lengths, "
                             f"got {self.tip_beyond_edge}")

    @classmethod
    def from_env_config(cls, env) -> RobotGeometry:
        """The geometry of the simulated scene of an ``EnvConfig``: its sizes, and the tip
        rule of its nominal camera mount (``tip_rule``)."""
        return cls(peg_size_mm=env.peg_size_mm,
                   hole_size_mm=env.peg_size_mm + 2 * env.clearance_mm,
                   hole_depth_mm=env.hole_depth_mm, success_depth_mm=env.success_depth_mm,
                   tip_depth_mm=env.camera.mount_offset_mm[2],
                   tip_beyond_edge=tip_rule(env.peg_size_mm, env.camera.mount_offset_mm),
                   peg_length_mm=env.peg_length_mm)


def tip_rule(peg_size_mm: float, mount_offset_mm) -> float:
    """``RobotGeometry.tip_beyond_edge`` of a pinhole camera at ``mount_offset_mm`` (mm, in
    the peg-tip frame) that looks at the tip (``mjx_pih.geometry.look_at_tip``, the simulated
    robot's camera).

    The tip's square outline is projected; its lowest image edge is the front edge the
    detector finds (for a camera behind the peg, −y: the edge nearest it), and the rule is
    the image distance from that edge's line to the tip centre in lengths of the edge: 0.5
    seen from high above, cos(45°) / 2 from 45° behind (CPSH's mount, 10 mm behind and
    130 mm up: 0.499). Occlusion by the peg is not modelled: a camera on another side sees
    its own near edge, not this one.

    Args:
      peg_size_mm: side of the square tip.
      mount_offset_mm: (3,) camera position; it must lie beyond one face of the peg.

    Returns:
      The rule, in edge lengths.

    Raises:
      ValueError: a camera above the peg's footprint (it sees no front edge).
    """
    offset = np.asarray(mount_offset_mm, np.float64)
    half = peg_size_mm / 2
    if offset.shape != (3,) or not (np.all(np.isfinite(offset)) and offset[2] > 0
                                    and np.max(np.abs(offset[:2])) > half):
        raise ValueError(f"mount_offset_mm {mount_offset_mm} must be a camera above the tip "
                         f"and outside the peg's {peg_size_mm} mm footprint")
    rot = look_at_tip(offset)
    corners = np.array([[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0],
                        [-half, half, 0.0]])
    cam = (corners - offset) @ rot  # rows: camera-frame coordinates (x right, y down, z ahead)
    pixels = cam[:, :2] / cam[:, 2:]  # the tip centre is the optical axis: (0, 0)
    lowest = max(range(4), key=lambda i: pixels[i, 1] + pixels[(i + 1) % 4, 1])
    a, b = pixels[lowest], pixels[(lowest + 1) % 4]
    edge = b - a
    length = float(np.linalg.norm(edge))
    return abs(float(edge[0] * -a[1] - edge[1] * -a[0])) / length**2


def sensors_of(robot) -> frozenset[str]:
    """The robot's ``sensors``, checked to be a set of known names (``SENSORS``)."""
    sensors = getattr(robot, "sensors", None)
    if isinstance(sensors, str) or not isinstance(sensors, (set, frozenset, tuple, list)):
        raise ValueError(f"robot {type(robot).__name__} must declare its sensors as a set of "  # noqa: TRY004
                         f"{SENSORS}, got {sensors!r}")
    unknown = sorted(set(sensors) - set(SENSORS))
    if unknown:
        raise ValueError(f"robot {type(robot).__name__} declares unknown sensors {unknown}; "
                         f"known: {SENSORS}")
    return frozenset(sensors)


def missing_members(robot) -> list[str]:
    """The ``Robot`` protocol members ``robot`` lacks (empty: it can be driven)."""
    return [name for name in PROTOCOL_MEMBERS if not hasattr(robot, name)]


class Robot(Protocol):
    """What the runner needs of a robot: its geometry and sensors, forward kinematics,
    motion, wrist F/T, a camera (``grab_image`` may raise where ``sensors`` lacks it)."""

    geometry: RobotGeometry
    sensors: frozenset[str]  # of SENSORS: what this robot provides for the context

    def reset(self, task: np.ndarray) -> None:
        """Ready the next trial with the peg at its start pose above the estimated hole. A
        simulated robot puts its (unknown) hole at ``task`` = (dx, dy, dθ), metres and
        radians; a real one gets the hole the operator is asked to set and may ignore it."""

    def read_pose(self) -> np.ndarray:
        """Peg tip (x, y, z[, yaw]) relative to the estimated hole, metres / radians."""

    def move(self, delta: np.ndarray) -> None:
        """Move by Δ: horizontal (and yaw) first, then vertical."""

    def read_wrench(self) -> np.ndarray:
        """Wrist force/torque (6,), N and N·m."""

    def grab_image(self) -> np.ndarray:
        """Eye-in-hand camera image (H, W, 3) uint8."""

    def stop(self) -> None:
        """Halt all motion now."""


def _limits(name: str, value, dims: int | None = None) -> np.ndarray:
    """A 1-D float vector of finite limits, or ValueError naming it."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError, OverflowError):  # ragged nesting
        array = np.asarray(None)
    if array.dtype.kind not in "iuf":  # text, flags, objects: not limits, even if they convert
        raise ValueError(f"{name} must be a vector of numbers, got {value!r}")
    array = array.astype(np.float64)
    if array.ndim != 1 or array.size == 0 or (dims is not None and array.shape != (dims,)):
        raise ValueError(f"{name} must be a vector of {dims or 'one or more'} numbers, got "
                         f"shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array}")
    return array


class SafeRobot:
    """Clamps every command to the action bound and the workspace box; stops on anything odd.

    Fails closed: every test is written as "not inside the allowed set", so a NaN anywhere
    (limit, reading, command) stops the robot instead of slipping past a comparison.

    Args:
      robot: the backend.
      step_bound: (d,) largest |Δ| per axis (metres, radians for yaw), finite and > 0.
      workspace_low, workspace_high: (d,) finite box the pose must stay in, low < high.
      force_limit: largest allowed |F| in N, finite and > 0.
    """

    def __init__(self, robot: Robot, step_bound, workspace_low, workspace_high,
                 force_limit: float = 30.0):
        self.robot = robot
        self.step_bound = _limits("step_bound", step_bound)
        dims = self.step_bound.shape[0]
        self.low = _limits("workspace_low", workspace_low, dims)
        self.high = _limits("workspace_high", workspace_high, dims)
        if not np.all(self.step_bound > 0):
            raise ValueError(f"step_bound must be > 0 on every axis, got {self.step_bound}")
        # Commands aim a little inside the box, so a servo's µm overshoot at a face is not
        # mistaken for leaving it; the stop test uses the box itself.
        margin = 0.05 * self.step_bound
        if not np.all(self.high - self.low > 2 * margin):
            raise ValueError(f"workspace_low {self.low} must lie below workspace_high "
                             f"{self.high} on every axis, by more than a tenth of a step")
        try:  # a number, not text or a flag that happens to convert
            limit = (math.nan if isinstance(force_limit, (str, bytes, bool))
                     else float(force_limit))
        except (TypeError, ValueError, OverflowError):
            limit = math.nan
        if not (math.isfinite(limit) and limit > 0):
            raise ValueError(f"force_limit must be finite and > 0 N, got {force_limit!r}")
        self.force_limit = limit
        self.aim_low, self.aim_high = self.low + margin, self.high - margin
        self.wrench: np.ndarray | None = None  # the reading after the last move (checked)
        self.ft_offset = np.zeros(6)  # the last tare, subtracted from every later reading

    def tare(self, readings: int = 10) -> np.ndarray:
        """Zero the F/T as a robot does before a task: the mean of ``readings`` wrenches, the
        peg at rest in free air (the start pose), is subtracted from every later reading
        (``wrench``); the force limit still sees the raw reading. Returns the offset.

        Raises:
          ValueError for ``readings`` < 1; ``SafetyStop`` for a bad reading or one above the
          force limit (the peg is not in free air)."""
        if isinstance(readings, bool) or not isinstance(readings, int) or readings < 1:
            raise ValueError(f"readings must be an integer >= 1, got {readings!r}")
        values = np.asarray([self.robot.read_wrench() for _ in range(readings)], np.float64)
        if values.shape != (readings, 6) or not np.all(np.isfinite(values)):
            self._halt(f"bad wrench reading while taring: {values}")
        offset = values.mean(axis=0)
        force = float(np.linalg.norm(offset[:3]))
        if not force <= self.force_limit:
            self._halt(f"force {force:.1f} N while taring, above the limit "
                       f"{self.force_limit:.1f} N")
        self.ft_offset = offset
        return offset

    def _halt(self, message: str):
        self.robot.stop()
        raise SafetyStop(message)

    def pose(self) -> np.ndarray:
        """The robot's pose, checked finite, of the right size and inside the workspace."""
        pose = np.asarray(self.robot.read_pose(), np.float64)
        if pose.shape != self.low.shape:
            self._halt(f"pose reading of shape {pose.shape}, expected {self.low.shape}")
        if not np.all(np.isfinite(pose)):
            self._halt(f"non-finite pose reading {pose}")
        if not np.all((pose >= self.low - 1e-9) & (pose <= self.high + 1e-9)):
            self._halt(f"pose {pose} left the workspace [{self.low}, {self.high}]")
        return pose

    def command(self, action) -> np.ndarray:
        """Execute a policy action in [-1, 1]^d; returns the Δ actually commanded."""
        try:
            action = np.asarray(action, np.float64)
        except (TypeError, ValueError):
            self._halt(f"policy output {action!r} is not numeric")
        if action.shape != self.step_bound.shape:
            self._halt(f"action of shape {action.shape}, expected {self.step_bound.shape}")
        if not np.all(np.isfinite(action)):
            self._halt(f"non-finite policy output {action}")
        if not np.all(np.abs(action) <= 1.0 + 1e-6):
            self._halt(f"policy output {action} outside [-1, 1]")
        pose = self.pose()
        delta = np.clip(action, -1.0, 1.0) * self.step_bound
        target = np.clip(pose + delta, np.minimum(self.aim_low, pose),
                         np.maximum(self.aim_high, pose))
        delta = target - pose  # stay in the box
        # The last gate before the robot: whatever happened above, nothing else is sent.
        if not (np.all(np.isfinite(delta))
                and np.all(np.abs(delta) <= self.step_bound * (1 + 1e-9))
                and np.all((target >= self.low - 1e-9) & (target <= self.high + 1e-9))):
            self._halt(f"move {delta} from {pose} would leave the step bound or the workspace")
        self.robot.move(delta)
        wrench = np.asarray(self.robot.read_wrench(), np.float64)
        if wrench.shape != (6,) or not np.all(np.isfinite(wrench)):
            self._halt(f"bad wrench reading {wrench}")
        force = float(np.linalg.norm(wrench[:3]))
        if not force <= self.force_limit:
            self._halt(f"force {force:.1f} N above the limit {self.force_limit:.1f} N")
        # one reading per move: the F/T context uses the checked one, less the last tare
        self.wrench = wrench - self.ft_offset
        return delta
