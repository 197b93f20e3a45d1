"""A simulated robot for the deployment runner: classic CPU MuJoCo, the training CPSH scene
or another of the paper's peg / hole shapes (``mjx_pih.deploy.shapes``).

It implements ``robot.Robot``: forward kinematics (joint positions), a move by Δ (horizontal
then vertical phase, each servoing to measured pose + Δ for the env's substeps, as
``PegInHoleEnv.step``), the wrist F/T (noisy, biased per episode) and a rendered eye-in-hand
image (``mujoco.Renderer``; offscreen by EGL without a display, as ``mjx_pih`` sets). Each
``reset`` draws a new camera (focal length, mounting offset and rotation jitter from
``CameraConfig``), never told to the runner. The hole's true offset is used only by
``success`` and ``true_projection`` (scoring and tests), never by the camera-m path.

Needs mujoco (and the runner needs numpy); not jax.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from mjx_pih import geometry
from mjx_pih.deploy import shapes
from mjx_pih.deploy.robot import SENSORS
from mjx_pih.env_config import EnvConfig
from mjx_pih.force_torque import ft_reading, ft_std

MM = 1e-3


class SimRobot:
    """A peg / hole shape (CPSH by default) on classic MuJoCo with a rendered wrist camera.

    Args:
      config: the env config the agent was trained with (scene, servo, camera ranges).
      seed: randomness of cameras and F/T noise.
      render: False skips the renderer (F/T-only use and fast tests).
      shape: the peg and hole, a ``mjx_pih.deploy.shapes`` shape or its name (CPSH, CPSH-L,
        GPGH, GPCS). A ``shapes.SquarePeg`` brings its own peg, hole and camera mount:
        ``config`` is then the robot's with those replaced (``shapes.scene_config``), and
        so is its ``geometry``.
    """

    def __init__(self, config: EnvConfig | None = None, seed: int = 0, render: bool = True,
                 shape: str | shapes.Shape = "CPSH"):
        self.shape = shapes.shape_named(shape)
        self.config = shapes.scene_config(config or EnvConfig(), self.shape)
        self.model = shapes.scene_model(self.config, self.shape)
        self.data = mujoco.MjData(self.model)
        # physics steps per move phase: the config's substeps at its timestep, so a phase
        # lasts as long on a scene with a finer step (``shapes.TIMESTEP_DIVISOR``)
        self.phase_steps = max(1, round(self.config.substeps_per_phase * self.config.timestep
                                        / self.model.opt.timestep))
        self.rng = np.random.default_rng(seed)
        self.camera_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "wrist")
        cam = self.config.camera
        self.renderer = (mujoco.Renderer(self.model, cam.image_height, cam.image_width)
                         if render else None)
        self.dims = self.config.action_size
        # Without a renderer there is no camera: F/T only (``robot.Robot.sensors``).
        self.sensors = frozenset(SENSORS if render else ("force",))
        self.geometry = shapes.robot_geometry(self.config, self.shape)
        self.task = np.zeros(3)
        self.focal = 0.0
        self.reset(np.zeros(3))

    # --- episode ------------------------------------------------------------------------
    def reset(self, task) -> None:
        """Peg back to the start pose above the estimated hole; the hole at ``task``.

        A new camera and F/T bias are drawn each call.
        """
        task = np.asarray(task, np.float64).reshape(-1)
        if task.shape != (3,) or not np.all(np.isfinite(task)):
            raise ValueError(f"task must be finite (dx, dy, dθ), got {task}")
        limit = self.config.max_offset_mm * MM
        if np.any(np.abs(task[:2]) > limit):
            raise ValueError(f"hole offset {task[:2]} m beyond max_offset_mm")
        self.task = task
        mujoco.mj_resetData(self.model, self.data)
        self.data.mocap_pos[0] = [task[0], task[1], 0.0]
        self.data.mocap_quat[0] = [math.cos(task[2] / 2), 0.0, 0.0, math.sin(task[2] / 2)]
        start = np.zeros(self.model.nq)
        start[2] = self.config.start_height_mm * MM
        self.data.qpos[:] = start
        self.data.ctrl[:] = start
        mujoco.mj_forward(self.model, self.data)
        self._draw_camera()
        self.ft_bias = ft_std(self.config.ft_bias_std, np.float64) * self.rng.normal(0.0, 1.0, 6)

    def _draw_camera(self) -> None:
        cam = self.config.camera
        lo, hi = cam.focal_px
        self.focal = float(self.rng.uniform(lo, hi))
        offset = (np.asarray(cam.mount_offset_mm)
                  + cam.mount_offset_jitter_mm * self.rng.uniform(-1, 1, 3)) * MM
        jitter = np.deg2rad(cam.mount_rotation_jitter_deg) * self.rng.uniform(-1, 1, 3)
        rot_cv = geometry.look_at_tip(offset) @ geometry.euler_xyz(jitter)
        self.camera_rotation, self.camera_offset = rot_cv, offset  # tests and benchmarks only
        rot_mj = rot_cv * np.array([1.0, -1.0, -1.0])  # MuJoCo cameras look along -z, y up
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot_mj.reshape(-1))
        self.model.cam_pos[self.camera_id] = offset
        self.model.cam_quat[self.camera_id] = quat
        self.model.cam_fovy[self.camera_id] = math.degrees(
            2 * math.atan(cam.image_height / 2 / self.focal))
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    # --- Robot protocol -----------------------------------------------------------------
    def read_pose(self) -> np.ndarray:
        return self.data.qpos[: self.dims].copy()

    def move(self, delta) -> None:
        delta = np.asarray(delta, np.float64)
        if delta.shape != (self.dims,) or not np.all(np.isfinite(delta)):
            raise ValueError(f"move takes a finite ({self.dims},) Δ, got {delta}")
        target = self.data.qpos.copy()
        target[:2] += delta[:2]
        if self.dims == 4:
            target[3] += delta[3]
        self._servo(target)
        target = self.data.qpos.copy()
        target[2] += delta[2]
        self._servo(target)

    def _servo(self, target) -> None:
        self.data.ctrl[:] = target
        for _ in range(self.phase_steps):
            mujoco.mj_step(self.model, self.data)

    def read_wrench(self) -> np.ndarray:
        """f with the env's sensor model (``mjx_pih.force_torque``): bias per episode, noise
        per reading."""
        return ft_reading(self.data.sensordata.copy(), self.ft_bias, self.rng.normal(0.0, 1.0, 6),
                          ft_std(self.config.ft_noise_std, np.float64))

    def grab_image(self) -> np.ndarray:
        if self.renderer is None:
            raise RuntimeError("this SimRobot was made with render=False")
        self.renderer.update_scene(self.data, camera=self.camera_id)
        return self.renderer.render().copy()

    def stop(self) -> None:
        self.data.ctrl[:] = self.data.qpos
        self.data.qvel[:] = 0.0

    # --- scoring and tests only (ground truth) --------------------------------------------
    def success(self) -> bool:
        """The peg inserted in the actual hole (``mjx_pih.insertion``, as the MJX env, with
        the shape's clearance: ``shapes.inserted``)."""
        return shapes.inserted(self.shape, self.data.qpos, self.task, self.config)

    def place_tip(self, tip) -> None:
        """Put the peg tip at ``tip`` (x, y, z) at rest, without physics (frames, tests)."""
        self.data.qpos[:3] = tip
        self.data.ctrl[:3] = tip
        mujoco.mj_forward(self.model, self.data)

    def true_projection(self, point_world) -> np.ndarray:
        """Pixel of a world point in the current camera (pinhole of the rendered frame)."""
        pos = self.data.cam_xpos[self.camera_id]
        rot_mj = self.data.cam_xmat[self.camera_id].reshape(3, 3)
        rot_cv = rot_mj * np.array([1.0, -1.0, -1.0])
        p = rot_cv.T @ (np.asarray(point_world) - pos)
        cam = self.config.camera
        centre = np.array([cam.image_width, cam.image_height]) / 2
        return self.focal * p[:2] / p[2] + centre

    def tip_world(self) -> np.ndarray:
        return self.data.qpos[:3].copy()

    def hole_top_world(self) -> np.ndarray:
        return np.array([self.task[0], self.task[1], 0.0])

    def privileged_motion_terms(self, pose_before, pose_after) -> np.ndarray:
        """Per-axis privileged m of one move, from the true hole (diagnosis only).

        ``mjx_pih.geometry.motion_to_hole_axes`` (the env's own) with its hole point (the
        hole floor below the true offset): what a privileged-m agent saw in training. Used
        by ``mjx-pih-deploy --privileged-m`` to tell agent failures from camera-m failures."""
        before = np.asarray(pose_before, np.float64)
        after = np.asarray(pose_after, np.float64)
        hole = np.array([self.task[0], self.task[1], -self.config.hole_depth_mm * MM])
        if before.shape[0] == 4:
            return geometry.motion_to_hole_axes(before[:3], after[:3], hole, before[3],
                                                after[3], self.task[2],
                                                self.config.yaw_motion_scale)
        return geometry.motion_to_hole_axes(before, after, hole)
