"""The paper's three peg / hole shapes as scenes of the simulated robot (classic MuJoCo).

* ``CPSH``: cuboid peg in a square hole, the training scene (``mjx_pih.scene``), its sizes
  those of the ``EnvConfig``.
* ``SquarePeg``: a cuboid peg in a square hole of its own sizes, seen from its own wrist
  camera mount: the CPSH scene of the config with these in place of the config's
  (``scene_config``). ``CPSH-L`` is one: a 14 mm peg in a 15.4 mm hole (CPSH's hole / peg
  ratio of 1.1), 14 mm deep, its camera 24 mm behind the tip and 100 mm above it (CPSH:
  10 and 130 mm).
* ``GPGH``: gear peg in a gear hole. The peg is a cylinder core with ``teeth`` tooth boxes;
  the hole is the peg grown by the clearance: a ring of convex pieces whose faces end the
  tooth slots, lands between the slots reaching in to the core, and the plate around them.
  A peg yawed off the slots rests on the lands.
* ``GPCS``: hollow gear peg over a circular shaft. The peg is a ring of boxes around a bore
  (a ``bore_sides``-gon whose faces lie the clearance off the shaft) with gear teeth outside;
  the shaft is a cylinder standing on the plate.

A shape is data. A square one's scene is the CPSH scene of its sizes; a gear one's is the
CPSH scene (joints, servos, F/T site, camera, option) with the plate's colliding geoms and
the peg's geom replaced by the shape's pieces. So every shape moves, senses and is
commanded as CPSH; the gear scenes step physics finer
(``TIMESTEP_DIVISOR``, ``SOLVER_ITERATIONS``), a move lasting as long. Frames are the CPSH
scene's: z = 0 is the top of the mating feature (the plate's top for a hole, the shaft's top
for GPCS), so a blocked peg rests at z ≈ 0 and an inserted one has its tip
``success_depth_mm`` below it, for every shape; the z joint limit at −``hole_depth_mm`` is
the hole floor (the plate's surface under the shaft for GPCS, which is also its height).

Contacts are the CPSH scene's (solref, solimp, friction), and so is their softness: a peg
landing on the top sinks into it for a step (~0.2 mm at CPSH's 2 ms, less at the gear
scenes' 0.5 ms). A many-piece peg over a hole then has pieces overlapping the hole's edge by
less than that, which the contact resolves sideways, towards the hole: the capture range is
a little wider than CPSH's. ``benchmarks.peg_shapes`` measures it (0.5 mm clearance, nine
directions): every press went in up to 0.6 mm off for CPSH and 0.7 mm for GPGH and GPCS,
and stayed on top from 1.0 mm for all three.

Needs mujoco and numpy; not jax.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import mujoco
import numpy as np

from mjx_pih.deploy.robot import RobotGeometry, tip_rule
from mjx_pih.env_config import EnvConfig
from mjx_pih.insertion import CONTACT_GIVE_MM
from mjx_pih.insertion import inserted as cpsh_inserted
from mjx_pih.scene import cpsh_model, cpsh_xml

MM = 1e-3
GEAR_RING_MM = 3.0
"""Width of the gear hole's ring of pieces between the slot ends and the plate's box walls."""
SOLVER_ITERATIONS = 30
"""Newton iterations per physics step of the GPGH and GPCS scenes (at least the config's).

Their pegs and holes are many pieces, so a pressing peg has tens of contacts (CPSH: a few):
at the config's 8 iterations (6 line-search) the solver did not converge on some, and a peg
pressed onto the plate was thrown off it (GPGH 6, GPCS 3 of 70 presses at offsets 0.6 to
3 mm in ten directions); at 30 (15) none was (the cost of a move: ``benchmarks.peg_shapes``)."""
LS_ITERATIONS = 15
"""Line-search iterations per solver iteration of the GPGH and GPCS scenes."""
TIMESTEP_DIVISOR = 4
"""The GPGH and GPCS scenes step physics at the config's timestep over this (the robot takes
as many more steps per move phase, ``SimRobot``), so a move lasts as long as on CPSH.

Why: a peg landing on the plate falls through it for a step before its contact forms (the
chatter of ``mjx_pih.env_config``), ~0.2 mm at 2 ms. A gear peg resting off its hole has
teeth and core over the hole's edges: where a geom overlaps a piece by a sliver narrower
than that sink, the piece pushes it out sideways, and edges on opposite sides of the peg
push the rigid peg (no tilt or yaw joint) in opposite directions, a couple its joints hold.
At 2 ms, pressing the GPGH peg 2 mm down from 0.3 mm above 841 points of a 14 mm square
read |τ| above 0.5 N·m at 40 of them, up to 14 N·m (kN contact forces; the contacts' real
torque is below 0.1 N·m); at 0.5 ms at none, at most 0.15 N·m (GPCS: 0.09 and 0.03 N·m).
The collection's F/T percentiles: ``benchmarks.distill_shapes`` (README)."""
_PLATE_GEOMS = ("wall_xp", "wall_xn", "wall_yp", "wall_yn")
_PEG_RGBA = (0.8, 0.5, 0.2, 1.0)


def _check_positive(shape, names) -> None:
    for name in names:
        value = getattr(shape, name)
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not (number and math.isfinite(value) and value > 0):
            raise ValueError(f"{shape.name}: {name} must be finite and > 0, got {value!r}")


def _check_count(shape, name, low) -> None:
    value = getattr(shape, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{shape.name}: {name} must be an integer >= {low}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class CPSH:
    """Cuboid peg / square hole: the training scene; its sizes are the ``EnvConfig``'s."""

    name: ClassVar[str] = "CPSH"

    def clearance_mm(self, config: EnvConfig) -> float:
        """Gap between peg and hole wall, mm."""
        return config.clearance_mm

    def outer_radius_mm(self, config: EnvConfig) -> float:
        """Largest distance of the peg's outline from its axis, mm."""
        return config.peg_size_mm / math.sqrt(2)


@dataclasses.dataclass(frozen=True)
class SquarePeg:
    """Cuboid peg / square hole of its own sizes and wrist-camera mount, on the CPSH scene
    of the config otherwise (servos, F/T, plate, camera intrinsics and jitter)."""

    name: str
    """What ``SHAPES`` and ``--shape`` call it."""
    peg_size_mm: float
    """Side of the square peg."""
    clearance: float
    """Gap between peg and hole wall on each side, mm (hole side = peg + 2 · clearance)."""
    hole_depth_mm: float
    """Depth of the hole (the z joint limit at its floor)."""
    mount_offset_mm: tuple[float, float, float]
    """Nominal camera position in the peg-tip frame (mm); it looks at the tip. It must lie
    behind the peg (−y, beyond its face, whatever the config's mount jitter) so that the
    camera sees the tip's front edge, as the detector expects."""

    def __post_init__(self):
        if not (isinstance(self.name, str) and self.name):
            raise ValueError(f"SquarePeg: name must be a non-empty string, got {self.name!r}")
        _check_positive(self, ("peg_size_mm", "clearance", "hole_depth_mm"))
        mount = self.mount_offset_mm
        if not (isinstance(mount, tuple) and len(mount) == 3
                and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                        and math.isfinite(v) for v in mount)):
            raise ValueError(f"{self.name}: mount_offset_mm must be a tuple of 3 finite mm, "
                             f"got {mount!r}")
        if not (mount[2] > 0 and mount[1] < -self.peg_size_mm / 2):
            raise ValueError(f"{self.name}: mount_offset_mm {mount} must be above the tip "
                             f"(z > 0) and behind the peg (y < -{self.peg_size_mm / 2})")

    def clearance_mm(self, config: EnvConfig) -> float:
        """Gap between peg and hole wall, mm."""
        return self.clearance

    def outer_radius_mm(self, config: EnvConfig) -> float:
        """Largest distance of the peg's outline from its axis, mm."""
        return self.peg_size_mm / math.sqrt(2)

    def scene_config(self, config: EnvConfig) -> EnvConfig:
        """``config`` with this peg, hole and camera mount in place of its own.

        Raises:
          ValueError: the config's mount jitter can put the camera over the peg, or the
            sizes break the config's own checks (success depth, plate margin)."""
        camera = config.camera
        if self.mount_offset_mm[1] + camera.mount_offset_jitter_mm >= -self.peg_size_mm / 2:
            raise ValueError(f"{self.name}: mount_offset_mm y {self.mount_offset_mm[1]} ± the "
                             f"config's {camera.mount_offset_jitter_mm} mm jitter reaches the "
                             f"peg's face at y = -{self.peg_size_mm / 2} mm")
        tip_rule(self.peg_size_mm, self.mount_offset_mm)  # refuses a mount without a front edge
        try:
            return dataclasses.replace(
                config, peg_size_mm=float(self.peg_size_mm), clearance_mm=float(self.clearance),
                hole_depth_mm=float(self.hole_depth_mm),
                camera=dataclasses.replace(camera, mount_offset_mm=tuple(
                    float(v) for v in self.mount_offset_mm)))
        except ValueError as err:
            raise ValueError(f"{self.name}: {err}") from None


@dataclasses.dataclass(frozen=True)
class GPGH:
    """Gear peg / gear hole: a cylinder core with box teeth, the hole its outline plus the
    clearance on every face."""

    name: ClassVar[str] = "GPGH"
    teeth: int = 8
    """Number of teeth (the hole's slots)."""
    root_radius_mm: float = 4.0
    """Radius of the peg's cylindrical core."""
    tip_radius_mm: float = 6.0
    """Distance of a tooth's outer face from the axis."""
    tooth_width_mm: float = 2.0
    """Width of a tooth (its two flanks are parallel)."""
    clearance: float = 0.5
    """Gap between peg and hole on every face (core, tooth tips, flanks), mm."""

    def __post_init__(self):
        _check_count(self, "teeth", 3)
        _check_positive(self, ("root_radius_mm", "tip_radius_mm", "tooth_width_mm",
                               "clearance"))
        if not self.tip_radius_mm > self.root_radius_mm > self.tooth_width_mm / 2:
            raise ValueError(f"{self.name}: need tip_radius_mm > root_radius_mm > "
                             f"tooth_width_mm / 2, got {self.tip_radius_mm}, "
                             f"{self.root_radius_mm}, {self.tooth_width_mm}")
        # A land between two slots must be wider than nothing where it meets the core.
        land = ((self.root_radius_mm + self.clearance) * math.sin(math.pi / self.teeth)
                - (self.tooth_width_mm / 2 + self.clearance))
        if land <= 0:
            raise ValueError(f"{self.name}: {self.teeth} teeth of width {self.tooth_width_mm} "
                             f"mm leave no hole material between the slots at the core; use "
                             "fewer or narrower teeth or a larger root_radius_mm")

    def clearance_mm(self, config: EnvConfig) -> float:
        """Gap between peg and hole on every face, mm."""
        return self.clearance

    def outer_radius_mm(self, config: EnvConfig) -> float:
        """Largest distance of the peg's outline from its axis (a tooth's corner), mm."""
        return math.hypot(self.tip_radius_mm, self.tooth_width_mm / 2)


@dataclasses.dataclass(frozen=True)
class GPCS:
    """Hollow gear peg / circular shaft: a ring of boxes around a polygonal bore, gear teeth
    outside it, over a cylinder standing on the plate."""

    name: ClassVar[str] = "GPCS"
    shaft_radius_mm: float = 4.0
    """Radius of the shaft (its height is the config's ``hole_depth_mm``)."""
    clearance: float = 0.5
    """Gap between the bore's faces and the shaft, mm."""
    bore_sides: int = 16
    """The bore is a regular polygon of this many faces (one box each)."""
    wall_mm: float = 1.5
    """Radial thickness of the peg's ring around the bore."""
    teeth: int = 8
    """Number of gear teeth outside the ring."""
    tip_radius_mm: float = 7.5
    """Distance of a tooth's outer face from the axis."""
    tooth_width_mm: float = 2.0
    """Width of a tooth."""

    def __post_init__(self):
        _check_count(self, "bore_sides", 6)
        _check_count(self, "teeth", 3)
        _check_positive(self, ("shaft_radius_mm", "clearance", "wall_mm", "tip_radius_mm",
                               "tooth_width_mm"))
        if not self.tip_radius_mm > self.ring_outer_mm:
            raise ValueError(f"{self.name}: tip_radius_mm must exceed the ring's outside "
                             f"({self.ring_outer_mm} mm), got {self.tip_radius_mm}")

    @property
    def bore_mm(self) -> float:
        """Apothem of the bore polygon (its faces' distance from the axis), mm."""
        return self.shaft_radius_mm + self.clearance

    @property
    def ring_outer_mm(self) -> float:
        """Apothem of the ring's outside, mm."""
        return self.bore_mm + self.wall_mm

    def clearance_mm(self, config: EnvConfig) -> float:
        """Gap between the bore's faces and the shaft, mm."""
        return self.clearance

    def outer_radius_mm(self, config: EnvConfig) -> float:
        """Largest distance of the peg's outline from its axis (a tooth's corner), mm."""
        return math.hypot(self.tip_radius_mm, self.tooth_width_mm / 2)


Shape = CPSH | SquarePeg | GPGH | GPCS
SQUARE = (CPSH, SquarePeg)
"""The square-peg shapes: their scene is the CPSH scene of their sizes."""
CPSH_L = SquarePeg("CPSH-L", peg_size_mm=14.0, clearance=0.7, hole_depth_mm=14.0,
                   mount_offset_mm=(0.0, -24.0, 100.0))
"""A second square scene: a larger peg and hole (CPSH's hole / peg ratio 1.1), a deeper
hole, and a camera further behind and lower (13.5° off the vertical; CPSH: 4.4°)."""
SHAPES: dict[str, Shape] = {"CPSH": CPSH(), CPSH_L.name: CPSH_L, "GPGH": GPGH(),
                            "GPCS": GPCS()}
"""The paper's three shapes (§V-C) at their default sizes and ``CPSH-L``, by name."""


def scene_config(config: EnvConfig, shape: str | Shape = "CPSH") -> EnvConfig:
    """The config of the shape's scene: ``config`` itself, or for a ``SquarePeg`` the config
    with its peg, hole and camera mount (``SquarePeg.scene_config``)."""
    shape = shape_named(shape)
    return shape.scene_config(config) if isinstance(shape, SquarePeg) else config


def robot_geometry(config: EnvConfig, shape: str | Shape = "CPSH") -> RobotGeometry:
    """What the session and the detector must know of the shape's scene (``config``: the
    scene's, ``scene_config``): its sizes and tip rule, and for GPCS the shaft the detector
    finds instead of an opening."""
    shape = shape_named(shape)
    geometry = RobotGeometry.from_env_config(config)
    if isinstance(shape, GPCS):
        geometry = dataclasses.replace(geometry, shaft_radius_mm=shape.shaft_radius_mm,
                                       peg_outer_radius_mm=shape.outer_radius_mm(config))
    return geometry


def shape_named(shape: str | Shape) -> Shape:
    """The shape called ``shape`` (a shape passes through).

    Raises:
      ValueError: an unknown name.
    """
    if isinstance(shape, Shape):  # the union of every shape class
        return shape
    if shape not in SHAPES:
        raise ValueError(f"unknown shape {shape!r}; expected one of {sorted(SHAPES)}")
    return SHAPES[shape]


# --- geometry -----------------------------------------------------------------------------
def _unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


def convex_polygon(halfplanes) -> np.ndarray:
    """Vertices (k, 2), counter-clockwise, of the bounded region ``n · p <= d`` of all
    ``(nx, ny, d)`` rows.

    Raises:
      ValueError: the region is empty or has no area.
    """
    rows = np.asarray(halfplanes, np.float64)
    normals, offsets = rows[:, :2], rows[:, 2]
    points = []
    for i in range(len(rows)):
        for j in range(i + 1, len(rows)):
            a = normals[[i, j]]
            if abs(np.linalg.det(a)) < 1e-12:
                continue
            p = np.linalg.solve(a, offsets[[i, j]])
            if np.all(normals @ p <= offsets + 1e-12):
                points.append(p)
    if len(points) < 3:
        raise ValueError("the half-planes bound no area")
    points = np.unique(np.round(np.asarray(points), 12), axis=0)
    centre = points.mean(axis=0)
    order = np.argsort(np.arctan2(points[:, 1] - centre[1], points[:, 0] - centre[0]))
    return points[order]


def gear_hole_pieces(shape: GPGH) -> list[np.ndarray]:
    """Convex outlines (metres) of the gear hole's material inside the square of half side
    ``tip + clearance + GEAR_RING_MM`` (the plate's box walls lie outside it).

    One land between each two slots (from the one's flank to the other's, in to the core's
    clearance, out to the planes of the two slots' ends) and one ring piece beyond each
    slot's end (the cone of ±π/teeth about its tooth). They tile the material without
    overlapping (overlapping coplanar tops flicker in the renderer), and each land is whole:
    a peg pressed into a land cannot be pushed out through a seam inside it."""
    n, c = shape.teeth, shape.clearance
    flank = shape.tooth_width_mm / 2 + c  # slot half width
    slot_end = shape.tip_radius_mm + c
    core = shape.root_radius_mm + c
    square = slot_end + GEAR_RING_MM
    box = [(1, 0, square), (-1, 0, square), (0, 1, square), (0, -1, square)]
    pieces = []
    for k in range(n):
        tooth, half = 2 * math.pi * k / n, math.pi / n
        radial, following = _unit(tooth), _unit(tooth + 2 * half)
        # the cone about tooth k: left of its lower edge, right of its upper one
        cone = [(*-_unit(tooth - half + math.pi / 2), 0.0),
                (*_unit(tooth + half + math.pi / 2), 0.0)]
        pieces.append(convex_polygon(cone + box + [(*-radial, -slot_end)]))
        land = [(*-_unit(tooth + math.pi / 2), -flank),  # beside slot k's flank
                (*_unit(tooth + 2 * half + math.pi / 2), -flank),  # and slot k+1's
                (*-_unit(tooth + half), -core), (*radial, slot_end), (*following, slot_end)]
        pieces.append(convex_polygon(land))
    return [p * MM for p in pieces]


# --- scene --------------------------------------------------------------------------------
def _add_mesh_geom(spec, body, name, outline, z_low, z_high):
    """A convex prism of the (k, 2) ``outline`` between heights z_low and z_high (metres)."""
    mesh = spec.add_mesh()
    mesh.name = name
    k = len(outline)
    verts = [[x, y, z] for z in (z_low, z_high) for x, y in outline]
    # Faces wound outwards (the outline is counter-clockwise), each with its own normal:
    # vertex normals alone light a prism's top as one of its sides.
    faces = [[k, k + i, k + i + 1] for i in range(1, k - 1)]
    faces += [[0, i + 1, i] for i in range(1, k - 1)]
    normals = [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]
    face_normals = [[0, 0, 0]] * (k - 2) + [[1, 1, 1]] * (k - 2)
    for i in range(k):
        j = (i + 1) % k
        edge = np.asarray(outline[j]) - np.asarray(outline[i])
        normals.append([edge[1], -edge[0], 0.0] / np.linalg.norm(edge))
        faces += [[i, j, k + j], [i, k + j, k + i]]
        face_normals += [[i + 2] * 3] * 2
    mesh.uservert = np.asarray(verts, np.float64).ravel()
    mesh.userface = np.asarray(faces, np.int32).ravel()
    mesh.usernormal = np.asarray(normals, np.float64).ravel()
    mesh.userfacenormal = np.asarray(face_normals, np.int32).ravel()
    geom = body.add_geom()
    geom.name, geom.type, geom.meshname = name, mujoco.mjtGeom.mjGEOM_MESH, name
    return geom


def _add_geom(body, name, kind, size, pos, yaw=0.0, **attrs):
    geom = body.add_geom()
    geom.name, geom.type = name, kind
    geom.size[: len(size)] = size
    geom.pos = pos
    geom.quat = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    for key, value in attrs.items():
        setattr(geom, key, value)
    return geom


def _teeth(body, count, inner, tip, width, length, mass):
    """Box teeth from radius ``inner`` to ``tip`` (metres), peg frame, one per 2π/count."""
    half_radial = (tip - inner) / 2
    for k in range(count):
        yaw = 2 * math.pi * k / count
        centre = (inner + half_radial) * _unit(yaw)
        _add_geom(body, f"peg_tooth{k}", mujoco.mjtGeom.mjGEOM_BOX,
                  [half_radial, width / 2, length / 2], [*centre, length / 2], yaw,
                  mass=mass, rgba=_PEG_RGBA)


def _plate_walls(spec, config, opening, depth):
    """The CPSH plate's four box walls around a square opening of half side ``opening``."""
    plate = spec.body("plate")
    half = config.plate_half_extent_mm * MM
    wall = half - opening
    centre = opening + wall / 2
    for name, size, pos in (
            ("wall_xp", [wall / 2, half, depth / 2], [centre, 0, -depth / 2]),
            ("wall_xn", [wall / 2, half, depth / 2], [-centre, 0, -depth / 2]),
            ("wall_yp", [opening, wall / 2, depth / 2], [0, centre, -depth / 2]),
            ("wall_yn", [opening, wall / 2, depth / 2], [0, -centre, -depth / 2])):
        _add_geom(plate, name, mujoco.mjtGeom.mjGEOM_BOX, size, pos)


def _gpgh(spec, config: EnvConfig, shape: GPGH, peg_mass: float) -> None:
    depth, length = config.hole_depth_mm * MM, config.peg_length_mm * MM
    plate, peg = spec.body("plate"), spec.body("peg")
    _plate_walls(spec, config, (shape.tip_radius_mm + shape.clearance + GEAR_RING_MM) * MM,
                 depth)
    for i, outline in enumerate(gear_hole_pieces(shape)):
        _add_mesh_geom(spec, plate, f"hole_piece{i}", outline, -depth, 0.0)
    mass = peg_mass / (shape.teeth + 1)  # the CPSH peg's mass in all
    root, half_w = shape.root_radius_mm * MM, shape.tooth_width_mm / 2 * MM
    _add_geom(peg, "peg_core", mujoco.mjtGeom.mjGEOM_CYLINDER, [root, length / 2],
              [0, 0, length / 2], mass=mass, rgba=_PEG_RGBA)
    # a tooth starts where its inner corners meet the core's surface: nothing sticks out
    _teeth(peg, shape.teeth, math.sqrt(root**2 - half_w**2), shape.tip_radius_mm * MM,
           2 * half_w, length, mass)


def _gpcs(spec, config: EnvConfig, shape: GPCS, peg_mass: float) -> None:
    depth, length = config.hole_depth_mm * MM, config.peg_length_mm * MM
    plate, peg = spec.body("plate"), spec.body("peg")
    # the shaft's plate is the floor (the z joint limit): visual only, as CPSH's hole floor
    spec.geom("hole_floor").rgba = [0.6, 0.6, 0.65, 1.0]
    _add_geom(plate, "shaft", mujoco.mjtGeom.mjGEOM_CYLINDER,
              [shape.shaft_radius_mm * MM, depth / 2], [0, 0, -depth / 2],
              rgba=[0.7, 0.7, 0.75, 1.0])
    sides, bore, outer = shape.bore_sides, shape.bore_mm * MM, shape.ring_outer_mm * MM
    count = sides + shape.teeth
    mass = peg_mass / count
    # each face box as long as the polygon's outer side: neighbours overlap outside, and no
    # box reaches into the bore (each lies beyond its own face's plane)
    half_t = outer * math.tan(math.pi / sides)
    for k in range(sides):
        yaw = 2 * math.pi * (k + 0.5) / sides
        centre = (bore + outer) / 2 * _unit(yaw)
        _add_geom(peg, f"peg_ring{k}", mujoco.mjtGeom.mjGEOM_BOX,
                  [(outer - bore) / 2, half_t, length / 2], [*centre, length / 2], yaw,
                  mass=mass, rgba=_PEG_RGBA)
    _teeth(peg, shape.teeth, outer - 0.5 * shape.wall_mm * MM, shape.tip_radius_mm * MM,
           shape.tooth_width_mm * MM, length, mass)


def check_fits(config: EnvConfig, shape: Shape) -> None:
    """The peg stays over solid plate at every offset the config allows (and the gear hole's
    pieces lie inside the plate).

    Raises:
      ValueError: the plate is too small for the shape.
    """
    config = scene_config(config, shape)
    # a round peg: its offset, not its footprint, stretches in the turned plate's frame
    reach = config.max_offset_mm * config.plate_turn + shape.outer_radius_mm(config)
    if isinstance(shape, GPGH):  # the hole's pieces fill a square the walls must surround
        reach = max(reach, shape.tip_radius_mm + shape.clearance + GEAR_RING_MM)
    if reach > config.plate_half_extent_mm:
        raise ValueError(f"{shape.name} needs {reach:.1f} mm of plate about the hole (its peg "
                         "at max_offset_mm, or its hole's pieces), more than "
                         f"plate_half_extent_mm = {config.plate_half_extent_mm:.1f}; raise "
                         "plate_margin_mm")


def scene_spec(config: EnvConfig, shape: str | Shape = "CPSH") -> mujoco.MjSpec:
    """The shape's scene as an editable ``MjSpec``: CPSH's, its plate walls and peg replaced."""
    shape = shape_named(shape)
    spec = mujoco.MjSpec.from_string(cpsh_xml(scene_config(config, shape)))
    if isinstance(shape, SQUARE):
        return spec
    check_fits(config, shape)
    spec.modelname = shape.name.lower()
    spec.option.iterations = max(config.solver_iterations, SOLVER_ITERATIONS)
    spec.option.ls_iterations = max(config.ls_iterations, LS_ITERATIONS)
    spec.option.timestep = config.timestep / TIMESTEP_DIVISOR
    peg_mass = spec.geom("peg").mass
    for name in (*_PLATE_GEOMS, "peg"):
        spec.delete(spec.geom(name))
    (_gpgh if isinstance(shape, GPGH) else _gpcs)(spec, config, shape, peg_mass)
    return spec


def scene_xml(config: EnvConfig, shape: str | Shape = "CPSH") -> str:
    """MJCF string of the shape's scene."""
    shape = shape_named(shape)
    if isinstance(shape, SQUARE):
        return cpsh_xml(scene_config(config, shape))
    return scene_spec(config, shape).to_xml()


def scene_model(config: EnvConfig, shape: str | Shape = "CPSH") -> mujoco.MjModel:
    """Compiled classic-MuJoCo model of the shape's scene."""
    shape = shape_named(shape)
    if isinstance(shape, SQUARE):
        return cpsh_model(scene_config(config, shape))
    return scene_spec(config, shape).compile()


def inserted(shape: str | Shape, qpos, task, config: EnvConfig) -> bool:
    """Success on ``shape`` (``mjx_pih.insertion`` semantics): the peg's centre within the
    shape's clearance (plus the contacts' give) of the hole's axis, its tip
    ``success_depth_mm`` below the top of the mating feature.

    The square shapes are ``mjx_pih.insertion.inserted`` itself (a square around the axis, in
    the hole's yawed frame, with the shape's clearance). The gear hole and the shaft hold the centre in a near-round region (at most
    the clearance over ``cos(π / bore_sides)`` towards a bore corner), so the test is a disc.

    Args:
      shape: a shape or its name.
      qpos: the peg pose (x, y, z[, θ]) in the estimated-hole frame, metres.
      task: (dx, dy, dθ), the actual hole relative to the estimated one.
      config: the env's ``EnvConfig``.

    Returns:
      Whether the peg is inserted.
    """
    shape = shape_named(shape)
    qpos, task = np.asarray(qpos, np.float64), np.asarray(task, np.float64)
    if isinstance(shape, SQUARE):
        return bool(cpsh_inserted(qpos, task, scene_config(config, shape)))
    reach = shape.clearance_mm(config) + CONTACT_GIVE_MM
    if isinstance(shape, GPCS):
        reach = shape.clearance / math.cos(math.pi / shape.bore_sides) + CONTACT_GIVE_MM
    near_axis = np.linalg.norm(qpos[:2] - task[:2]) <= reach * MM
    return bool(near_axis and qpos[2] <= -config.success_depth_mm * MM)
