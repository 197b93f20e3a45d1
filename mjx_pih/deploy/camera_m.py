"""Camera m on a robot: motion towards the hole from two detections and forward kinematics.

The paper's real pipeline (§IV-B): each distance moved comes from forward kinematics; the sign
of each horizontal term is + when the hole–peg pixel distance along that image axis shrank;
the z sign comes from the known hole height. A term is 0 when a feature was missed in either
image (no information rather than a guess), as in the simulated camera (``mjx_pih.motion``).
NumPy only.
"""

from __future__ import annotations

import numpy as np

from mjx_pih.deploy.vision import Detection


def wrap_square(angle):
    """Yaw error of a square peg in a square hole, wrapped to [-45°, 45°)."""
    quarter = np.pi / 2
    return np.mod(angle + quarter / 2, quarter) - quarter / 2


def camera_motion_terms(before: Detection, after: Detection, pose_before, pose_after,
                        hole_height: float, yaw_scale: float | None = None) -> np.ndarray:
    """Per-axis terms (x, y, z[, yaw]) of camera m, metres (yaw scaled by ``yaw_scale``).

    Args:
      before, after: detections in the images before and after the move.
      pose_before, pose_after: peg tip (x, y, z[, yaw]) from forward kinematics.
      hole_height: z of the hole point (known, e.g. the hole floor) for the z sign.
      yaw_scale: metres per radian of yaw; needed when poses carry a yaw.
    """
    pose_before = np.asarray(pose_before, np.float64)
    pose_after = np.asarray(pose_after, np.float64)
    moved = np.abs(pose_after - pose_before)
    z_sign = np.sign(abs(pose_before[2] - hole_height) - abs(pose_after[2] - hole_height))
    both = before.valid and after.valid
    shrank = np.sign(np.abs(before.hole - before.peg) - np.abs(after.hole - after.peg))
    xy = shrank * moved[:2] if both else np.zeros(2)
    terms = [xy[0], xy[1], z_sign * moved[2]]
    if pose_before.shape[0] == 4:
        if yaw_scale is None:
            raise ValueError("poses with a yaw need yaw_scale")
        err_b = wrap_square(before.hole_angle - before.peg_angle)
        err_a = wrap_square(after.hole_angle - after.peg_angle)
        turned = abs(wrap_square(pose_after[3] - pose_before[3])) * yaw_scale
        terms.append(np.sign(abs(err_b) - abs(err_a)) * turned if both else 0.0)
    return np.asarray(terms)
