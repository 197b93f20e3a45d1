"""MJCF of the cuboid-peg / square-hole (CPSH) scene, built from an EnvConfig.

Colours are for the rendered eye-in-hand camera: a grey plate lit from above, a dark hole
(black floor, unlit inner walls), an orange peg.

The hole's floor is a joint limit on z at -depth rather than a colliding box: the same stop
for the peg (the plate top is above it everywhere) at one constraint row instead of a
box-box pair (its geom stays, visual only, for rendering).

Frames: the world frame is the robot frame, with its origin at the *estimated* hole (top
surface centre). The plate is a mocap body placed at the *actual* hole per env, so tasks are
data (``mocap_pos``/``mocap_quat``), not model copies. The end-effector body sits at the world
origin, so its slide-joint ``qpos`` is directly the peg tip position in world coordinates.
"""

from __future__ import annotations

import math

import mujoco

from mjx_pih.env_config import EnvConfig

MM = 1e-3
PLATE_BASE_MM = 5.0  # thickness of the hole floor / plate base below the hole
# EnvConfig's names → MJCF's spelling.
SOLVER_NAMES = {"newton": "Newton", "cg": "CG"}
INTEGRATOR_NAMES = {"implicitfast": "implicitfast", "euler": "Euler", "rk4": "RK4"}


def cpsh_xml(config: EnvConfig) -> str:
    """MJCF string of the CPSH scene for ``config``."""
    peg = config.peg_size_mm * MM / 2  # peg half side
    hole = peg + config.clearance_mm * MM  # hole half side
    half = config.plate_half_extent_mm * MM
    depth = config.hole_depth_mm * MM
    base = PLATE_BASE_MM * MM
    wall = half - hole  # width of the x walls (full plate length in y)
    wall_c = hole + wall / 2
    peg_len = config.peg_length_mm * MM
    # Eye-in-hand camera (rendered only by the deployment sim; posed per episode there).
    cam = [v * MM for v in config.camera.mount_offset_mm]
    kv = 2.0 * math.sqrt(config.servo_kp * config.moving_mass_kg)
    yaw_inertia = config.yaw_armature
    yaw_kv = 2.0 * math.sqrt(config.yaw_kp * yaw_inertia)
    ee_mass = 0.1 * config.moving_mass_kg
    peg_mass = config.moving_mass_kg - ee_mass
    solref = " ".join(f"{v:g}" for v in config.contact_solref)
    solimp = " ".join(f"{v:g}" for v in config.contact_solimp)
    yaw_joint = (
        f'<joint name="yaw" type="hinge" axis="0 0 1" armature="{yaw_inertia:g}"/>'
        if config.orientation else "")
    yaw_actuator = (
        f'<position name="servo_yaw" joint="yaw" kp="{config.yaw_kp:g}" kv="{yaw_kv:g}"/>'
        if config.orientation else "")
    peg_contact, corners = "", ""
    if config.peg_collision == "corners":
        # The box stays for mass, inertia and rendering; the spheres (group 3: not rendered)
        # touch for it. Each sits in a bottom corner, tangent to the box's three faces there.
        r = config.corner_radius_mm * MM
        c = peg - r
        peg_contact = ' contype="0" conaffinity="0"'
        corners = "\n".join(
            f'        <geom name="peg_corner_{i}" type="sphere" size="{r:g}" '
            f'pos="{sx * c:g} {sy * c:g} {r:g}" mass="0" group="3" rgba="0.8 0.5 0.2 1"/>'
            for i, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))))
    # MJX reads this cap from the model's custom numerics (the deepest contacts are kept).
    custom = (f'<custom><numeric name="max_contact_points" data="{config.max_contact_points}"/>'
              '</custom>' if config.max_contact_points else "")
    return f"""
<mujoco model="cpsh">
  <option timestep="{config.timestep:g}" gravity="0 0 0" integrator="{INTEGRATOR_NAMES[config.integrator]}"
          solver="{SOLVER_NAMES[config.solver]}" cone="{config.cone}"
          iterations="{config.solver_iterations}" ls_iterations="{config.ls_iterations}"/>
  {custom}
  <visual>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.2 0.2 0.2" specular="0 0 0"/>
    <global offwidth="640" offheight="480"/>
  </visual>
  <default>
    <geom type="box" solref="{solref}" solimp="{solimp}" friction="{config.friction:g} 0.005 0.0001"
          rgba="0.6 0.6 0.65 1"/>
  </default>
  <worldbody>
    <light pos="0 0 0.5" dir="0 0 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <body name="plate" mocap="true">
      <geom name="hole_floor" size="{half:g} {half:g} {base / 2:g}" pos="0 0 {-depth - base / 2:g}"
            contype="0" conaffinity="0" rgba="0.05 0.05 0.05 1"/>
      <geom name="wall_xp" size="{wall / 2:g} {half:g} {depth / 2:g}" pos="{wall_c:g} 0 {-depth / 2:g}"/>
      <geom name="wall_xn" size="{wall / 2:g} {half:g} {depth / 2:g}" pos="{-wall_c:g} 0 {-depth / 2:g}"/>
      <geom name="wall_yp" size="{hole:g} {wall / 2:g} {depth / 2:g}" pos="0 {wall_c:g} {-depth / 2:g}"/>
      <geom name="wall_yn" size="{hole:g} {wall / 2:g} {depth / 2:g}" pos="0 {-wall_c:g} {-depth / 2:g}"/>
    </body>
    <body name="end_effector">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1" limited="true" range="{-depth:g} 1"
             solreflimit="{solref}" solimplimit="{solimp}"/>
      {yaw_joint}
      <inertial pos="0 0 {peg_len + 0.01:g}" mass="{ee_mass:g}" diaginertia="1e-6 1e-6 1e-6"/>
      <body name="peg">
        <geom name="peg" size="{peg:g} {peg:g} {peg_len / 2:g}" pos="0 0 {peg_len / 2:g}"
              mass="{peg_mass:g}" rgba="0.8 0.5 0.2 1"{peg_contact}/>
{corners}
        <site name="wrist_ft" pos="0 0 {peg_len:g}" group="5"/>
      </body>
      <camera name="wrist" mode="fixed" pos="{cam[0]:g} {cam[1]:g} {cam[2]:g}" fovy="40"/>
    </body>
  </worldbody>
  <actuator>
    <position name="servo_x" joint="x" kp="{config.servo_kp:g}" kv="{kv:g}"/>
    <position name="servo_y" joint="y" kp="{config.servo_kp:g}" kv="{kv:g}"/>
    <position name="servo_z" joint="z" kp="{config.servo_kp:g}" kv="{kv:g}"/>
    {yaw_actuator}
  </actuator>
  <sensor>
    <force name="wrist_force" site="wrist_ft"/>
    <torque name="wrist_torque" site="wrist_ft"/>
  </sensor>
</mujoco>
"""


def cpsh_model(config: EnvConfig) -> mujoco.MjModel:
    """Compiled classic-MuJoCo model of the CPSH scene."""
    return mujoco.MjModel.from_xml_string(cpsh_xml(config))
