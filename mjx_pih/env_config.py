"""Configuration of the peg-in-hole environment.

Configs are in millimetres and degrees (what people type and read); the env converts them to
metres and radians once, at construction.

Choices the paper does not fix, and why:

* The robot is a position-controlled Cartesian servo (three slide joints, plus a yaw hinge in
  the orientation variant) with gravity compensated by its controller, so gravity is off and a
  tared wrist F/T sensor reads ~0 in free space.
* Each phase of an action (horizontal, then vertical, paper §IV-A1) servoes to
  *measured pose + Δ*: a blocked peg therefore presses with at most kp · 2 mm, and the z target
  is released to the measured height during the horizontal phase, so the peg does not drag
  across the plate.
* Contacts are stiffened for millimetre work (MuJoCo's default solimp width is 1 mm and its
  solref 20 ms, which let a 10 mm peg sink 0.25 mm into the plate and 0.6 mm into a wall).
  With ``solref=(4 ms, 1)`` and ``solimp=(0.99, 0.999, 0.05 mm)`` the peg rests within 0.01 mm
  of the plate surface and a sideways push inside the hole stops at the 0.5 mm clearance.
  A pressing peg chatters: when it rests at distance >= 0 the contact drops out for a 2 ms
  step and the servo pushes it up to ~0.3 mm in before the contact pushes back (classic
  MuJoCo shows the same; a contact margin would shift the surface instead). So a step can end
  up to ~0.2 mm below the surface; settled, it rests within 0.01 mm. Measured capture range: a peg up to 0.6 mm off the hole axis (0.1 mm over the clearance)
  slides in by compliance; 0.7 mm off it stays on the plate.
* The reward's hole point is the hole's *bottom* centre (r is maximal when fully inserted).
* Motion towards the hole (Eq. 3) adds a yaw term in metres: ``yaw_motion_scale`` metres per
  radian, chosen so a full yaw step counts like a full translation step.
* In the orientation variant the reward counts the yaw error too, on the same scale
  (``yaw_reward``): the paper "modified the reward function ... to account for this
  orientation uncertainty" (§V-A) without giving the form. Without it r is flat in yaw until
  the peg drops in, and the critic sees no progress towards the hole's yaw.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

VARIANTS = ("position", "orientation")
MJX_IMPLS = ("jax", "warp")
PEG_COLLISIONS = ("box", "corners")
INTEGRATORS = ("implicitfast", "euler", "rk4")
SOLVERS = ("newton", "cg")
CONES = ("pyramidal", "elliptic")


def _check_finite(config) -> None:
    """Every number of a config (tuples included) must be finite: NaN passes comparisons."""
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isfinite(v):
                raise ValueError(f"{field.name} must be finite, got {value}")


def tuples(fields: dict) -> dict:
    """A config dict read from JSON, its lists turned back into the dataclasses' tuples."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}


def _check_lengths(config, lengths: dict) -> None:
    """Tuple fields of a fixed length (a config built in code, not only from overrides)."""
    for name, n in lengths.items():
        value = getattr(config, name)
        if not isinstance(value, (tuple, list)) or len(value) != n:
            raise ValueError(f"{name} must be {n} numbers, got {value!r}")


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Eye-in-hand pinhole camera whose intrinsics and mounting are unknown to the agent.

    Every ``reset_task`` draws a new camera from these ranges; the episodes an env restarts
    from its first state (``pearl.rollout.auto_reset``) keep it, as a robot keeps its mount
    over a trial. Nothing of it is observed.
    """

    image_width: int = 320
    """Image width in pixels (features outside the image are not detected)."""
    image_height: int = 240
    """Image height in pixels."""
    focal_px: tuple[float, float] = (250.0, 450.0)
    """Range of the focal length in pixels (fx; fy = fx · aspect)."""
    aspect_jitter: float = 0.05
    """fy / fx is drawn from 1 ± this."""
    principal_jitter_px: float = 20.0
    """Principal point is the image centre ± this (uniform, per axis)."""
    mount_offset_mm: tuple[float, float, float] = (0.0, -10.0, 130.0)
    """Nominal camera position in the end-effector (peg-tip) frame; it looks at the peg tip."""
    mount_offset_jitter_mm: float = 3.0
    """Each mount-offset coordinate is nominal ± this (uniform)."""
    mount_rotation_jitter_deg: float = 3.0
    """Small random mounting rotation (roll, pitch, yaw each ± this)."""
    pixel_noise_px: float = 0.5
    """Standard deviation of the Gaussian noise on each detected feature coordinate."""
    dropout_prob: float = 0.02
    """Probability that a feature is not detected in a frame (besides true occlusion)."""
    occlusion: bool = True
    """Whether the peg can hide the hole from the camera."""
    min_rim_px: float = 10.0
    """The hole is detected while, for each of its two edge directions, at least this many
    pixels of its top outline are visible. With ``occlusion_margin_mm`` calibrated against the
    OpenCV detector on rendered frames: at 10 px and 1 mm the model calls 56.4 % of 2000
    rendered frames detected, the detector 56.2 %, and they agree on 94 % of frames
    (``benchmarks.camera_agreement``, case "images", ``validity_match``)."""
    occlusion_margin_mm: float = 1.0
    """Outline within this distance of the peg's silhouette counts as hidden (the detector
    drops rim pixels next to the peg, which may be occlusion edges)."""

    def __post_init__(self):
        _check_finite(self)
        _check_lengths(self, {"focal_px": 2, "mount_offset_mm": 3})
        lo, hi = self.focal_px
        if not 0 < lo <= hi:
            raise ValueError(f"focal_px must be a range 0 < lo <= hi, got {self.focal_px}")
        if not 0.0 <= self.dropout_prob < 1.0:
            raise ValueError(f"dropout_prob must be in [0, 1), got {self.dropout_prob}")
        if self.pixel_noise_px < 0:
            raise ValueError(f"pixel_noise_px must be >= 0, got {self.pixel_noise_px}")
        if self.image_width <= 0 or self.image_height <= 0:
            raise ValueError("image size must be positive")
        if self.min_rim_px < 0 or self.occlusion_margin_mm < 0:
            raise ValueError("min_rim_px and occlusion_margin_mm must be >= 0, got "
                             f"{self.min_rim_px} and {self.occlusion_margin_mm}")
        if self.mount_offset_mm[2] <= 0:
            raise ValueError("the camera must be mounted above the peg tip (mount z > 0)")
        if not 0 <= self.aspect_jitter < 1:
            raise ValueError(f"aspect_jitter must be in [0, 1) (fy = fx · (1 ± it) > 0), got "
                             f"{self.aspect_jitter}")
        if not 0 <= self.mount_offset_jitter_mm < self.mount_offset_mm[2]:
            raise ValueError(f"mount_offset_jitter_mm must be in [0, mount z = "
                             f"{self.mount_offset_mm[2]}) so the camera stays above the peg "
                             f"tip, got {self.mount_offset_jitter_mm}")
        for name in ("principal_jitter_px", "mount_rotation_jitter_deg"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Cuboid-peg / square-hole (CPSH) peg-in-hole task with an unknown hole position."""

    variant: str = "position"
    """'position' (task = hole offset dx, dy) or 'orientation' (also a hole yaw error dθ)."""
    peg_size_mm: float = 10.0
    """Side of the square peg cross-section."""
    peg_length_mm: float = 30.0
    """Length of the peg below the wrist F/T sensor."""
    clearance_mm: float = 0.5
    """Gap between peg and hole wall on each side (hole side = peg side + 2 · clearance)."""
    hole_depth_mm: float = 10.0
    """Depth of the (blind) hole = plate thickness above the hole floor."""
    max_offset_mm: float = 50.0
    """Largest hole offset (per axis) any task may have; the plate is sized from it."""
    plate_margin_mm: float = 10.0
    """Solid plate beyond the peg's footprint at the largest offset."""
    start_height_mm: float = 10.0
    """Peg tip height above the estimated hole at the start of an episode."""
    max_step_mm: float = 2.0
    """Action bound: |Δx|, |Δy|, |Δz| <= this (policy outputs in [-1, 1] are scaled by it)."""
    max_yaw_step_deg: float = 2.0
    """Action bound on Δθz in the orientation variant."""
    episode_length: int = 50
    """Steps per episode (trajectory); an episode also ends on success."""
    success_depth_mm: float = 5.0
    """Success when the peg tip is at least this far below the hole's top surface, its
    centre over the hole's opening (``env.inserted``)."""
    train_offset_mm: float = 4.0
    """±δ: training and in-distribution test offsets lie in [-δ, δ]² (paper: 4 mm)."""
    yaw_range_deg: float = 15.0
    """Hole yaw error range ±, orientation variant."""
    timestep: float = 0.002
    """Physics timestep in seconds."""
    substeps_per_phase: int = 12
    """Physics steps in each of the two phases (horizontal, vertical) of one action.

    12 × 2 ms: a 2 mm step in free space has settled to 0.03 mm (< 0.1 mm needs 11; see
    benchmarks/env_throughput.py, which records the settle curve)."""
    servo_kp: float = 2000.0
    """Stiffness of the translational position servos in N/m."""
    yaw_kp: float = 4.0
    """Stiffness of the yaw servo in N·m/rad (ω = √(kp/I) ≈ 200 rad/s, as the slides)."""
    yaw_armature: float = 1e-4
    """Rotor inertia of the yaw joint, kg·m² (keeps the yaw servo as fast as the slides)."""
    moving_mass_kg: float = 0.05
    """Mass of end-effector + peg; servo damping is set for critical damping with it."""
    friction: float = 0.5
    """Sliding friction coefficient between peg and plate."""
    contact_solref: tuple[float, float] = (0.004, 1.0)
    """MuJoCo contact solref (time constant s, damping ratio)."""
    contact_solimp: tuple[float, float, float] = (0.99, 0.999, 0.00005)
    """MuJoCo contact solimp (dmin, dmax, width m)."""
    solver_iterations: int = 8
    """Newton solver iterations per physics step.

    4 did not converge on wall contacts inside the hole: pushed sideways there, the peg was
    ejected (in a probe of 256 envs × 40 steps of noisy insertions, 0.9 % of steps moved the
    peg more than 3 mm, up to 77 mm, and 15 % of insertions were lost). 6 and 10 showed none
    (tests/test_env.py holds the probe's in-hole part); 8 leaves margin."""
    ls_iterations: int = 6
    """Line-search iterations per solver iteration."""
    solver: str = "newton"
    """MuJoCo constraint solver: 'newton' or 'cg'."""
    integrator: str = "implicitfast"
    """MuJoCo integrator: 'implicitfast' (servo damping implicit), 'euler' or 'rk4'."""
    cone: str = "pyramidal"
    """Friction cone: 'pyramidal' (4 constraint rows per contact) or 'elliptic' (3)."""
    peg_collision: str = "box"
    """The peg's contact geometry. 'box': the peg box itself (box-box against the four
    walls, up to 4 contacts each). 'corners': four spheres inscribed in the peg's bottom
    corners (one contact each per wall, the box stays visual). The peg only translates and
    yaws and the walls are vertical, so its bottom corners are the first to touch: the
    hole is convex, so a peg whose four corners are over it fits; the spheres round the
    corners by ``corner_radius_mm``."""
    corner_radius_mm: float = 0.1
    """Radius of the corner spheres of ``peg_collision='corners'``. A rounded corner on the
    hole's edge is a chamfer: at 0.5 mm a peg 0.9 mm off the axis slid in (the box: 0.6)
    and one on a hole turned 10° sank 2.1 mm; at 0.1 mm both are as the box's
    (benchmarks/contact_options.py, ``classic_facts``)."""
    max_contact_points: int = 0
    """0: every contact the collision functions return; n > 0: MJX's JAX implementation
    keeps the n deepest per step, so the solver sees fewer constraint rows (MuJoCo Warp
    ignores it: it keeps only contacts that touch)."""
    mjx_impl: str = "jax"
    """MJX implementation: 'jax' (MJX's own) or 'warp' (MuJoCo Warp; needs the warp-lang
    package, and runs on a CUDA GPU or, slowly, the CPU)."""
    warp_naconmax: int = 32 * 16384
    """MuJoCo Warp: contact slots for all envs of a batch together (one buffer for every
    world). Size it as envs × 32 (4 walls × the 8 contacts Warp's box-box can return): a
    full buffer drops contacts (flagged in ``data._impl.overflow``). The default fits
    16 384 envs; the benchmarks size it per batch."""
    ft_noise_std: tuple[float, float] = (0.05, 0.002)
    """Per-reading Gaussian noise std of the F/T sensor: (force N, torque N·m)."""
    ft_bias_std: tuple[float, float] = (0.1, 0.004)
    """Std of the F/T sensor's bias, drawn at each reset_task: (force N, torque N·m)."""
    yaw_motion_scale: float = 2.0 / 2.0 * 180.0 / math.pi * 1e-3
    """Metres of motion-towards-the-hole per radian of yaw (default: 2° counts as 2 mm)."""
    yaw_reward: bool = True
    """Orientation variant: r = −‖(p_peg − p_hole, yaw_motion_scale · (θ_peg − θ_hole))‖₂, the
    yaw error wrapped to the square's 90° symmetry. False: r = −‖p_peg − p_hole‖₂ as in the
    position variant (the yaw then shows in r only once the peg drops in)."""
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    """The eye-in-hand camera used for camera m."""

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; expected one of {VARIANTS}")
        for name, allowed in (("mjx_impl", MJX_IMPLS), ("peg_collision", PEG_COLLISIONS),
                              ("integrator", INTEGRATORS), ("solver", SOLVERS),
                              ("cone", CONES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"unknown {name} {getattr(self, name)!r}; expected one of "
                                 f"{allowed}")
        _check_finite(self)
        for name in ("episode_length", "substeps_per_phase", "solver_iterations",
                     "ls_iterations", "warp_naconmax"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if (isinstance(self.max_contact_points, bool)
                or not isinstance(self.max_contact_points, int) or self.max_contact_points < 0):
            raise ValueError("max_contact_points must be an integer >= 0 (0: no cap), got "
                             f"{self.max_contact_points!r}")
        if not 0 < self.corner_radius_mm < self.peg_size_mm / 2:
            raise ValueError(f"corner_radius_mm must be in (0, peg_size_mm / 2 = "
                             f"{self.peg_size_mm / 2}), got {self.corner_radius_mm}")
        _check_lengths(self, {"contact_solref": 2, "contact_solimp": 3, "ft_noise_std": 2,
                              "ft_bias_std": 2})
        positive = ("peg_size_mm", "peg_length_mm", "hole_depth_mm", "max_step_mm",
                    "timestep", "servo_kp", "moving_mass_kg", "start_height_mm",
                    "max_yaw_step_deg", "yaw_motion_scale", "yaw_kp", "yaw_armature")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.clearance_mm > 0:
            raise ValueError(
                f"clearance_mm must be > 0 (the peg must fit the hole), got {self.clearance_mm}")
        if self.episode_length < 1 or self.substeps_per_phase < 1:
            raise ValueError("episode_length and substeps_per_phase must be >= 1")
        if not 0 < self.success_depth_mm < self.hole_depth_mm:
            raise ValueError(
                f"success_depth_mm must be in (0, hole_depth_mm={self.hole_depth_mm}), "
                f"got {self.success_depth_mm}")
        if not 0 < self.train_offset_mm <= self.max_offset_mm:
            raise ValueError(
                f"train_offset_mm must be in (0, max_offset_mm={self.max_offset_mm}], "
                f"got {self.train_offset_mm}")
        if self.plate_margin_mm < self.peg_size_mm / 2:
            raise ValueError(
                f"plate_margin_mm={self.plate_margin_mm} leaves the peg partly off the plate "
                f"at the largest offset; use >= peg_size_mm / 2 = {self.peg_size_mm / 2}")
        if self.variant == "orientation" and not 0 < self.yaw_range_deg < 45:
            raise ValueError(f"yaw_range_deg must be in (0, 45), got {self.yaw_range_deg}")
        if min(*self.ft_noise_std, *self.ft_bias_std) < 0:
            raise ValueError(f"ft_noise_std and ft_bias_std must be >= 0, got "
                             f"{self.ft_noise_std} and {self.ft_bias_std}")
        d0, d1, width = self.contact_solimp
        if not (0 < d0 < 1 and 0 < d1 < 1 and width > 0):
            raise ValueError(f"contact_solimp (d0, d_width, width) needs d0, d_width in (0, 1) "
                             f"and width > 0, got {self.contact_solimp}")
        if self.contact_solref[0] < 2 * self.timestep:
            raise ValueError(
                f"contact_solref time constant {self.contact_solref[0]} s must be >= 2 · "
                f"timestep ({2 * self.timestep} s) or contacts are unstable")

    @classmethod
    def from_dict(cls, fields: dict) -> EnvConfig:
        """The config ``dataclasses.asdict`` wrote (JSON lists back to tuples)."""
        fields = tuples(fields)
        camera = fields.pop("camera", None)
        if isinstance(camera, dict):
            camera = CameraConfig(**tuples(camera))
        return cls(**fields, **({"camera": camera} if camera is not None else {}))

    # Derived sizes (metres), computed once, never traced.
    @property
    def orientation(self) -> bool:
        return self.variant == "orientation"

    @property
    def obs_units(self) -> np.ndarray:
        """Each observation dimension's full action step (metres; radians for yaw): the
        scale that makes a full step move every input by 1."""
        units = [self.max_step_mm * 1e-3] * 3
        if self.orientation:
            units.append(math.radians(self.max_yaw_step_deg))
        return np.asarray(units, np.float32)

    @property
    def obs_size(self) -> int:
        return 4 if self.orientation else 3

    @property
    def action_size(self) -> int:
        return 4 if self.orientation else 3

    @property
    def plate_half_extent_mm(self) -> float:
        """Half side of the plate: the peg is over solid plate for every offset <= max, and
        in the orientation variant for every yaw <= ``yaw_range_deg`` too (the plate turns
        with the hole: in its frame offset and peg reach ×(cos θ + sin θ))."""
        return (self.max_offset_mm + self.peg_size_mm / 2) * self.plate_turn + self.plate_margin_mm

    @property
    def plate_turn(self) -> float:
        """How much the plate's turn with the hole (up to ``yaw_range_deg``) stretches an
        offset along the plate's own axes: cos θ + sin θ, 1 in the position variant."""
        if not self.orientation:
            return 1.0
        yaw = math.radians(self.yaw_range_deg)
        return math.cos(yaw) + math.sin(yaw)
