"""The robot protocol the runner drives, and the always-on safety layer around it (numpy only)."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class SafetyStop(RuntimeError):
    """The robot was stopped: a bad command, a force over the limit, or leaving the workspace."""


class Robot(Protocol):
    """What the runner needs of a robot: forward kinematics, motion, wrist F/T, a camera."""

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


class SafeRobot:
    """Clamps every command to the action bound and the workspace box; stops on anything odd.

    Args:
      robot: the backend.
      step_bound: (d,) largest |Δ| per axis (metres, radians for yaw).
      workspace_low, workspace_high: (d,) box the pose must stay in.
      force_limit: largest allowed |F| in N.
    """

    def __init__(self, robot: Robot, step_bound, workspace_low, workspace_high,
                 force_limit: float = 30.0):
        self.robot = robot
        self.step_bound = np.asarray(step_bound, np.float64)
        self.low = np.asarray(workspace_low, np.float64)
        self.high = np.asarray(workspace_high, np.float64)
        if not (self.step_bound.shape == self.low.shape == self.high.shape):
            raise ValueError("step_bound and workspace bounds must have the same shape")
        if np.any(self.step_bound <= 0) or np.any(self.low >= self.high) or force_limit <= 0:
            raise ValueError("step bounds and force limit must be > 0, and low < high")
        self.force_limit = float(force_limit)
        # Commands aim a little inside the box, so a servo's µm overshoot at a face is not
        # mistaken for leaving it; the stop test uses the box itself.
        margin = 0.05 * self.step_bound
        self.aim_low, self.aim_high = self.low + margin, self.high - margin

    def _halt(self, message: str):
        self.robot.stop()
        raise SafetyStop(message)

    def pose(self) -> np.ndarray:
        pose = np.asarray(self.robot.read_pose(), np.float64)
        if not np.all(np.isfinite(pose)):
            self._halt(f"non-finite pose reading {pose}")
        if np.any(pose < self.low - 1e-9) or np.any(pose > self.high + 1e-9):
            self._halt(f"pose {pose} left the workspace [{self.low}, {self.high}]")
        return pose

    def command(self, action) -> np.ndarray:
        """Execute a policy action in [-1, 1]^d; returns the Δ actually commanded."""
        action = np.asarray(action, np.float64)
        if action.shape != self.step_bound.shape:
            self._halt(f"action of shape {action.shape}, expected {self.step_bound.shape}")
        if not np.all(np.isfinite(action)):
            self._halt(f"non-finite policy output {action}")
        if np.any(np.abs(action) > 1.0 + 1e-6):
            self._halt(f"policy output {action} outside [-1, 1]")
        pose = self.pose()
        delta = np.clip(action, -1.0, 1.0) * self.step_bound
        target = np.clip(pose + delta, np.minimum(self.aim_low, pose),
                         np.maximum(self.aim_high, pose))
        delta = target - pose  # stay in the box
        self.robot.move(delta)
        wrench = np.asarray(self.robot.read_wrench(), np.float64)
        if not np.all(np.isfinite(wrench)):
            self._halt(f"non-finite wrench reading {wrench}")
        force = float(np.linalg.norm(wrench[:3]))
        if force > self.force_limit:
            self._halt(f"force {force:.1f} N above the limit {self.force_limit:.1f} N")
        return delta
