"""A robot written apart from the project's scene, through the ``Robot`` protocol only: its
own peg and hole sizes, a kinematic servo, a pinhole camera painted pixel by pixel and a
spring F/T.

The camera looks straight down from ``camera_height_mm`` above the tip, so the tip sits at the
image centre; the peg's silhouette is the tip face foreshortened to ``tip_beyond_edge`` · 2 of
its width (as from a camera close behind the peg) with the peg's body above it. Nothing here
comes from ``mjx_pih.scene`` or ``SimRobot``.
"""

from __future__ import annotations

import numpy as np

from mjx_pih.deploy.robot import SENSORS, RobotGeometry

MM = 1e-3
PLATE, HOLE, PEG = (200, 200, 200), (25, 25, 25), (230, 120, 30)  # RGB


class SquareRobot:
    """Square peg, square hole, a camera straight above the tip.

    Args:
      peg_mm, hole_mm, depth_mm: peg side, hole side, hole depth.
      camera_height_mm, focal_px: the camera above the tip and its focal length.
      tip_beyond_edge: half the tip face's height in the image, in peg widths.
      stiffness: N/m of the plate and hole floor (the F/T's spring).
      start_height_mm: the start pose's tip height above the plate.
    """

    sensors = frozenset(SENSORS)

    def __init__(self, peg_mm: float = 6.0, hole_mm: float = 9.0, depth_mm: float = 12.0,
                 camera_height_mm: float = 80.0, focal_px: float = 300.0,
                 tip_beyond_edge: float = 0.3, stiffness: float = 2000.0,
                 start_height_mm: float = 10.0, width: int = 320, height: int = 240,
                 seed: int = 0):
        self.geometry = RobotGeometry(peg_size_mm=peg_mm, hole_size_mm=hole_mm,
                                      hole_depth_mm=depth_mm, success_depth_mm=5.0,
                                      tip_depth_mm=camera_height_mm,
                                      tip_beyond_edge=tip_beyond_edge)
        self.peg, self.hole, self.depth = peg_mm * MM, hole_mm * MM, depth_mm * MM
        self.camera_height, self.focal = camera_height_mm * MM, focal_px
        self.stiffness, self.size = stiffness, (width, height)
        self.start = np.array([0.0, 0.0, start_height_mm * MM])
        self.rng = np.random.default_rng(seed)
        self.task = np.zeros(3)
        self.pose = self.start.copy()
        self.pressed = 0.0  # how far the last vertical move was blocked (m)
        self.moves = 0

    # --- Robot protocol -------------------------------------------------------------------
    def reset(self, task) -> None:
        self.task = np.asarray(task, np.float64)
        self.pose = self.start.copy()
        self.pressed = 0.0

    def read_pose(self) -> np.ndarray:
        return self.pose.copy()

    def _floor(self, xy) -> float:
        """The lowest z the tip can reach at ``xy``: the hole floor over the opening."""
        gap = (self.hole - self.peg) / 2
        inside = np.all(np.abs(xy - self.task[:2]) <= gap)
        return -self.depth if inside else 0.0

    def move(self, delta) -> None:
        self.moves += 1
        delta = np.asarray(delta, np.float64)
        xy = self.pose[:2] + delta[:2]
        if self.pose[2] < 0:  # in the hole: its walls hold the peg
            gap = (self.hole - self.peg) / 2
            xy = np.clip(xy, self.task[:2] - gap, self.task[:2] + gap)
        z = self.pose[2] + delta[2]
        floor = self._floor(xy)
        self.pressed = max(floor - z, 0.0)
        self.pose = np.array([xy[0], xy[1], max(z, floor)])

    def read_wrench(self) -> np.ndarray:
        force = np.zeros(6)
        force[2] = self.stiffness * self.pressed
        return force + self.rng.normal(0.0, 0.02, 6)

    def stop(self) -> None:
        self.pressed = 0.0

    # --- camera -------------------------------------------------------------------------
    def project(self, point) -> np.ndarray:
        """Pixel of a world point: image u along +x, v along −y."""
        centre = np.array(self.size) / 2
        depth = self.camera_height + self.pose[2] - point[2]
        rel = (np.asarray(point[:2]) - self.pose[:2]) * self.focal / depth
        return centre + np.array([rel[0], -rel[1]])

    def tip_pixel(self) -> np.ndarray:
        return self.project(self.pose)

    def hole_pixel(self) -> np.ndarray:
        return self.project(np.array([self.task[0], self.task[1], 0.0]))

    def grab_image(self) -> np.ndarray:
        width, height = self.size
        image = np.empty((height, width, 3), np.uint8)
        image[:] = PLATE
        half = self.hole / 2
        low_corner = self.project(np.array([self.task[0] - half, self.task[1] - half, 0.0]))
        high_corner = self.project(np.array([self.task[0] + half, self.task[1] + half, 0.0]))
        _fill(image, low_corner[0], high_corner[0], high_corner[1], low_corner[1], HOLE)
        tip = self.tip_pixel()
        width_px = self.focal * self.peg / self.camera_height
        low = tip[1] + self.geometry.tip_beyond_edge * width_px  # the tip face's front edge
        top = tip[1] - 1.5 * width_px  # the peg's body rises towards the image top
        _fill(image, tip[0] - width_px / 2, tip[0] + width_px / 2, top, low, PEG)
        return image


def _fill(image, u0, u1, v0, v1, colour) -> None:
    """Paint the pixels whose centres lie in [u0, u1) × [v0, v1) (pixel i covers [i, i + 1))."""
    height, width = image.shape[:2]
    cols = (np.arange(width) + 0.5 >= u0) & (np.arange(width) + 0.5 < u1)
    rows = (np.arange(height) + 0.5 >= v0) & (np.arange(height) + 0.5 < v1)
    image[np.ix_(rows, cols)] = colour
