"""Hole and peg features in an eye-in-hand image, with OpenCV (numpy + cv2; no simulator state).

What is found, from colour and shape alone:

* **peg**: the orange silhouette. Its lowest edge is the tip's front edge (the camera sits
  behind the peg and looks at the tip); the tip centre lies ``tip_beyond_edge`` edge lengths
  beyond that edge's midpoint: half of one when the square tip is seen square-on, less when
  it is foreshortened (a camera close behind the peg). The peg is rigid with the camera, so this pixel
  barely moves; it is found in every frame all the same.
* **hole**: the dark opening in the bright plate. Its rim is the dark region's outline where
  it borders the plate (outline next to the peg is occlusion, not rim). Each rim pixel's
  normal says which of the square's four edges it lies on; an edge's pixels place the centre
  half a hole side beyond it. The side comes from two opposite edges when both are visible,
  else from the peg's edge length (hole side / peg side, scaled by the known tip height).
  The hole is detected while rim pixels of both edge directions are visible;
  ``Detection.hole_edges`` says which directions were (``benchmarks.camera_coverage``).
* **shaft** (GPCS, where the hollow peg goes over a shaft): the shaft's top, a disc brighter
  than the plate, seen beside the peg and through its bore. Its outline where it borders
  plate or floor (not the peg: occlusion) is the disc's edge; each edge pixel places the
  centre one radius along its inward normal, the radius in pixels from the peg silhouette's
  (shaft radius / peg outer radius, scaled from the peg's top face to the shaft top by the
  known tip height). ``DetectorConfig.shaft_over_peg`` > 0 selects this target.

The ratio hole side / peg side, the camera's height above the tip and the tip rule are the
robot's geometry (``detector_for(robot.geometry)``), not constants of one scene. Only the
*signs* of changes of |hole − peg| per image axis are used downstream, so none of this needs
a calibrated camera.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np


class Detection(NamedTuple):
    peg: np.ndarray  # (2,) pixel of the peg tip centre
    hole: np.ndarray  # (2,) pixel of the hole's top centre
    peg_angle: float  # image angle of the peg's front edge, rad
    hole_angle: float  # image angle of a hole edge, rad (mod 90°)
    valid: bool  # both found
    rim: np.ndarray  # (k, 2) rim pixels used (for drawing)
    # Which of the hole's two edge directions (normals along ±e1 ≈ image u, ±e2 ≈ v) had
    # enough rim pixels: they place the centre along that direction. ``valid`` needs both.
    hole_edges: tuple[bool, bool] = (False, False)


class DetectorConfig(NamedTuple):
    dark_value: int = 70  # V below this is the hole's inside
    peg_hue: tuple[int, int] = (5, 30)  # OpenCV hue range (0..180) of the orange peg
    peg_saturation: int = 90
    occlusion_margin_px: int = 3  # outline this close to the peg is occlusion, not rim
    min_rim_pixels: int = 6  # per edge direction
    hole_over_peg: float = 1.1  # hole side / peg side (11 mm / 10 mm for 0.5 mm clearance)
    nominal_tip_depth: float = 0.13  # camera height above the tip, m (scales the side guess)
    tip_beyond_edge: float = 0.5  # tip centre beyond the lowest edge's midpoint, edge lengths
    # The target: 0 a dark opening (square hole); > 0 a bright shaft of this radius over the
    # peg outline's outer radius (``RobotGeometry.shaft_radius_mm``).
    shaft_over_peg: float = 0.0
    bright_value: int = 235  # V at or above this is the shaft's top (the plate stays below)
    peg_length: float = 0.03  # peg length, m: its top face is this far above the tip
    min_shaft_pixels: int = 5  # shaft edge pixels (not next to the peg) for a detection


def _masks(image: np.ndarray, config: DetectorConfig):
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}")
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    peg = ((h >= config.peg_hue[0]) & (h <= config.peg_hue[1])
           & (s >= config.peg_saturation)).astype(np.uint8)
    peg = _largest_component(peg)
    dark = ((v < config.dark_value) & (peg == 0)).astype(np.uint8)
    return peg, dark


def _largest_component(mask: np.ndarray, off_border: bool = False) -> np.ndarray:
    """The mask's largest connected component; with ``off_border``, the largest one not
    touching the image border (what lies beyond the plate is not the hole)."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    h, w = mask.shape
    best, area = 0, 0
    for i in range(1, count):
        x, y, bw, bh, a = stats[i]
        inside = x > 0 and y > 0 and x + bw < w and y + bh < h
        if (inside or not off_border) and a > area:
            best, area = i, a
    return (labels == best).astype(np.uint8) if best else np.zeros_like(mask)


def _outline(mask: np.ndarray):
    """Outline pixels (k, 2) of a mask and their unit normals pointing into it."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2)), np.zeros((0, 2))
    points = np.concatenate([c[:, 0, :] for c in contours]).astype(np.float64)
    smooth = cv2.GaussianBlur(mask.astype(np.float32), (7, 7), 1.5)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)
    u, v = points[:, 0].astype(int), points[:, 1].astype(int)
    normals = np.stack([gx[v, u], gy[v, u]], axis=1).astype(np.float64)
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    keep = norm[:, 0] > 1e-6
    # Pixel (i, j) covers [i, i + 1) × [j, j + 1): its centre is at +0.5.
    return points[keep] + 0.5, normals[keep] / norm[keep]


def _peg_feature(peg: np.ndarray, config: DetectorConfig):
    """Tip-centre pixel, front-edge angle and edge length from the peg silhouette."""
    points, normals = _outline(peg)
    if len(points) < 8:
        return None
    bottom = normals[:, 1] < -np.cos(np.deg2rad(20))  # normal points up into the peg
    if bottom.sum() < 3:
        return None
    edge = points[bottom]
    du, dv = _principal_direction(edge)
    if du < 0:
        du, dv = -du, -dv
    along = edge @ np.array([du, dv])
    up = np.array([dv, -du])  # perpendicular, pointing up the image (into the peg)
    # Outline pixels lie half a pixel inside the silhouette's true edge, at both ends too.
    length = along.max() - along.min() + 1.0
    mid = ((along.max() + along.min()) / 2) * np.array([du, dv]) + (edge @ up).mean() * up
    mid = mid - 0.5 * up
    return mid + up * length * config.tip_beyond_edge, float(np.arctan2(dv, du)), float(length)


def _principal_direction(points):
    _, _, vt = np.linalg.svd(points - points.mean(axis=0), full_matrices=False)
    return vt[0]


DEFAULT_DETECTOR = DetectorConfig()
MM = 1e-3


def detector_for(geometry, base: DetectorConfig = DEFAULT_DETECTOR) -> DetectorConfig:
    """``base`` (colours, thresholds) with a robot's geometry (``robot.RobotGeometry``):
    its hole / peg side ratio, camera height above the tip and tip rule."""
    shaft = geometry.shaft_radius_mm
    return base._replace(hole_over_peg=geometry.hole_size_mm / geometry.peg_size_mm,
                         nominal_tip_depth=geometry.tip_depth_mm * MM,
                         tip_beyond_edge=geometry.tip_beyond_edge,
                         shaft_over_peg=0.0 if shaft is None
                         else shaft / geometry.peg_outer_radius_mm,
                         peg_length=geometry.peg_length_mm * MM)


def detect(image: np.ndarray, tip_height: float = 0.0,
           config: DetectorConfig = DEFAULT_DETECTOR) -> Detection:
    """Features in one RGB frame; ``tip_height`` (m, from FK) is the tip's height above the
    hole's top surface, used only to scale the hole-side guess when one edge is hidden."""
    peg, dark = _masks(image, config)
    empty = Detection(np.zeros(2), np.zeros(2), 0.0, 0.0, False, np.zeros((0, 2)))
    found = _peg_feature(peg, config)
    if found is None:
        return empty
    peg_px, peg_angle, peg_edge = found
    if config.shaft_over_peg > 0:
        return _shaft(image, peg, peg_px, peg_angle, tip_height, config)
    points, normals = _outline(_largest_component(dark, off_border=True))
    if len(points) == 0:
        return empty._replace(peg=peg_px, peg_angle=peg_angle)
    rim = ~_near_peg(peg, points, config)  # occlusion and image borders are not rim
    points, normals = points[rim], normals[rim]
    if len(points) < config.min_rim_pixels:  # (validity needs that many per direction)
        return empty._replace(peg=peg_px, peg_angle=peg_angle, rim=points)
    # Edge frame of the square: angle of the normals mod 90° (circular mean of 4θ).
    theta = np.arctan2(normals[:, 1], normals[:, 0])
    hole_angle = float(np.angle(np.mean(np.exp(4j * theta))) / 4)
    e1 = np.array([np.cos(hole_angle), np.sin(hole_angle)])
    e2 = np.array([-e1[1], e1[0]])
    n1, n2 = normals @ e1, normals @ e2
    on1 = np.abs(n1) > np.cos(np.deg2rad(30))  # edges whose normal is ±e1
    on2 = np.abs(n2) > np.cos(np.deg2rad(30))
    depth = config.nominal_tip_depth
    side_guess = config.hole_over_peg * peg_edge * depth / (depth + max(tip_height, 0.0))
    edges = []  # per direction: rim coordinates on the + and − sides of the hole
    for on, n, e in ((on1, n1, e1), (on2, n2, e2)):
        sides = np.sign(n[on])  # +1: the hole lies towards +e from this edge
        coords = points[on] @ e - 0.5 * sides  # the rim is half a pixel outside the dark
        edges.append((coords[sides > 0], coords[sides < 0]))
    found_edges = tuple(bool(len(p) + len(m) >= config.min_rim_pixels) for p, m in edges)
    if not all(found_edges):
        return empty._replace(peg=peg_px, peg_angle=peg_angle, rim=points,
                              hole_edges=found_edges)
    centre = []
    for plus, minus in edges:
        if len(plus) >= config.min_rim_pixels and len(minus) >= config.min_rim_pixels:
            centre.append((plus.mean() + minus.mean()) / 2)
        elif len(plus) >= len(minus):
            centre.append(plus.mean() + side_guess / 2)
        else:
            centre.append(minus.mean() - side_guess / 2)
    hole_px = centre[0] * e1 + centre[1] * e2
    return Detection(peg_px, hole_px, peg_angle, hole_angle, True, points, found_edges)


def _near_peg(peg: np.ndarray, points: np.ndarray, config: DetectorConfig) -> np.ndarray:
    """Which outline points lie within the occlusion margin of the peg or at the image border
    (neither is an edge of the target)."""
    near = cv2.dilate(peg, np.ones((2 * config.occlusion_margin_px + 1,) * 2, np.uint8))
    h, w = peg.shape
    u, v = points[:, 0], points[:, 1]
    border = (u <= 1) | (u >= w - 2) | (v <= 1) | (v >= h - 2)
    return (near[v.astype(int), u.astype(int)] > 0) | border


def _shaft(image, peg, peg_px, peg_angle, tip_height, config: DetectorConfig) -> Detection:
    """The shaft top's centre (module docstring): every bright region off the peg, its edge
    pixels away from the peg, each moved one expected radius along its inward normal."""
    empty = Detection(peg_px, np.zeros(2), peg_angle, 0.0, False, np.zeros((0, 2)))
    contours, _ = cv2.findContours(peg, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    _, peg_radius = cv2.minEnclosingCircle(max(contours, key=cv2.contourArea))
    # the silhouette's rim is the peg's top face; the shaft top lies the tip height below
    # the tip
    depth = config.nominal_tip_depth
    radius = (peg_radius * config.shaft_over_peg * (depth - config.peg_length)
              / (depth + max(tip_height, 0.0)))
    value = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)[..., 2]
    bright = ((value >= config.bright_value) & (peg == 0)).astype(np.uint8)
    points, normals = _outline(bright)
    if len(points) == 0:
        return empty
    edge = ~_near_peg(peg, points, config)
    points, normals = points[edge], normals[edge]
    if len(points) < config.min_shaft_pixels:
        return empty._replace(rim=points)
    # outline pixels lie half a pixel inside the disc's edge
    centre = (points + (radius - 0.5) * normals).mean(axis=0)
    return Detection(peg_px, centre, peg_angle, 0.0, True, points, (True, True))


def draw(image: np.ndarray, detection: Detection) -> np.ndarray:
    """A copy of ``image`` with the rim pixels and the two features drawn."""
    out = image.copy()
    for u, v in detection.rim.astype(int):
        out[v, u] = (0, 255, 0)
    colour = (255, 0, 255) if detection.valid else (128, 128, 128)
    cv2.drawMarker(out, tuple(int(x) for x in detection.peg), (0, 0, 255), cv2.MARKER_CROSS, 8)
    if detection.valid:
        cv2.drawMarker(out, tuple(int(x) for x in detection.hole), colour,
                       cv2.MARKER_TILTED_CROSS, 8)
    return out
