"""The MJX peg-in-hole environment (CPSH scene) with an unknown hole position.

A brax-compatible ``Env``: ``reset(rng)`` draws a task from the training distribution, and
``reset_task(rng, task)`` starts an episode on a given task; ``step(state, action)`` is pure and
jittable. Tasks are arrays (see ``mjx_pih.tasks``), so ``jax.vmap`` over (tasks × envs) gives
one compiled step for any task set. Every step reports, besides o and r, the privileged and the
camera motion towards the hole m, the wrist force/torque and success (``state.info``). The
episode lives in ``state.info`` too: train it with brax through ``mjx_pih.brax_compat.wrap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from mjx_pih import camera as camera_lib
from mjx_pih import insertion
from mjx_pih import tasks as tasks_lib
from mjx_pih.env_config import EnvConfig
from mjx_pih.force_torque import ft_reading, ft_std
from mjx_pih.motion import camera_motion_to_hole_axes, motion_to_hole_axes, wrap_square
from mjx_pih.scene import cpsh_model

MM = 1e-3

# Keys of ``State.info`` every step fills (besides the env's own bookkeeping).
INFO_KEYS = ("motion_to_hole", "motion_to_hole_axes", "camera_motion_to_hole",
             "camera_motion_to_hole_axes", "force_torque", "success")


class PegInHoleEnv(Env):
    """Cuboid peg into a square hole whose actual position (and yaw) is unknown."""

    def __init__(self, config: EnvConfig | None = None):
        self.config = config = config or EnvConfig()
        self.mj_model = cpsh_model(config)
        self._warp = config.mjx_impl == "warp"
        if self._warp:
            check_warp()
            try:
                model = mjx.put_model(self.mj_model, impl="warp")
            except (AssertionError, RuntimeError) as err:  # MJX's word for a device it refuses
                raise BackendUnavailable(f"EnvConfig.mjx_impl='warp' cannot run on "
                                         f"{jax.devices()[0]}: {err}") from None
            self.mjx_model = quiet_solver_limits(model)
            # MuJoCo Warp allocates its data from the host model, with one contact buffer
            # for every world of a batch and constraint rows per world: built once here.
            # Twice MJX-JAX's rows: Warp's box-box returns up to 8 contacts, JAX's 4.
            self._data0 = mjx.make_data(self.mj_model, impl="warp",
                                        naconmax=config.warp_naconmax,
                                        njmax=2 * constraint_rows(self.mj_model))
        else:
            self.mjx_model = mjx.put_model(self.mj_model)
        self._orientation = config.orientation
        self._max_step = config.max_step_mm * MM
        self._max_yaw_step = float(np.deg2rad(config.max_yaw_step_deg))
        self._start = np.zeros(self.mj_model.nq, np.float32)
        self._start[2] = config.start_height_mm * MM
        self._peg_half = config.peg_size_mm * MM / 2
        self._hole_half = self._peg_half + config.clearance_mm * MM
        self._depth = config.hole_depth_mm * MM
        self._ft_noise = ft_std(config.ft_noise_std)
        self._ft_bias = ft_std(config.ft_bias_std)

    # --- brax Env API -------------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return self.config.obs_size

    @property
    def action_size(self) -> int:
        return self.config.action_size

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def unit(self) -> float:
        """Metres of one full position step: the natural scale of m (and r) for learners."""
        return self._max_step

    @property
    def obs_units(self) -> np.ndarray:
        """Each observation dimension's full action step (``EnvConfig.obs_units``)."""
        return self.config.obs_units

    def reset(self, rng: jax.Array) -> State:
        """Start an episode on a task drawn from the training distribution (uniform ±δ)."""
        key_task, key_reset = jax.random.split(rng)
        return self.reset_task(key_reset, self.sample_task(key_task))

    def sample_task(self, rng: jax.Array) -> jax.Array:
        """One task (dx, dy, dθ) from the training distribution."""
        key_xy, key_yaw = jax.random.split(rng)
        delta = self.config.train_offset_mm * MM
        xy = jax.random.uniform(key_xy, (2,), minval=-delta, maxval=delta)
        yaw_range = np.deg2rad(self.config.yaw_range_deg) if self._orientation else 0.0
        yaw = jax.random.uniform(key_yaw, (1,), minval=-yaw_range, maxval=yaw_range)
        return jnp.concatenate([xy, yaw])

    def reset_task(self, rng: jax.Array, task: jax.Array) -> State:
        """Start an episode on ``task`` = (dx, dy, dθ): peg 10 mm above the estimated hole.

        Needs no physics call: every output derives from ``qpos``, and the first
        ``mjx.step`` computes the rest of the data. A concrete task is checked on the host
        (``tasks.check_tasks``); a traced one only for its shape.

        Raises:
          ValueError: ``task`` is not of shape (3,), or (concrete) non-finite or off the plate.
        """
        if jnp.shape(task) != (tasks_lib.TASK_DIM,):
            raise ValueError(f"task must have shape ({tasks_lib.TASK_DIM},) (dx, dy, dθ), got "
                             f"{jnp.shape(task)}; vmap reset_task over a task set")
        tasks_lib.check_batch(self.config, task if isinstance(task, jax.core.Tracer)
                              else np.asarray(task)[None])
        task = jnp.asarray(task, jnp.float32)
        key_cam, key_feat, key_bias, key_next = jax.random.split(rng, 4)
        qpos = jnp.asarray(self._start)
        half_yaw = task[2] / 2
        data = (self._data0 if self._warp else mjx.make_data(self.mjx_model)).replace(
            qpos=qpos,
            ctrl=qpos,
            mocap_pos=jnp.array([[task[0], task[1], 0.0]]),
            mocap_quat=jnp.array([[jnp.cos(half_yaw), 0.0, 0.0, jnp.sin(half_yaw)]]),
        )
        cam = camera_lib.sample_camera(key_cam, self.config.camera)
        features = self._detect(key_feat, cam, qpos, task)
        ft_bias = self._ft_bias * jax.random.normal(key_bias, (6,))
        zero = jnp.zeros((), jnp.float32)
        n_axes = self.action_size
        info = {
            "task": task,
            "rng": key_next,
            "camera": cam,
            "features": features,
            "ft_bias": ft_bias,
            "step_count": jnp.zeros((), jnp.int32),
            "motion_to_hole": zero,
            "motion_to_hole_axes": jnp.zeros((n_axes,), jnp.float32),
            "camera_motion_to_hole": zero,
            "camera_motion_to_hole_axes": jnp.zeros((n_axes,), jnp.float32),
            # no contact yet: the reading is the bias and the noise of every reading
            "force_torque": ft_bias + self._ft_noise * jax.random.normal(
                jax.random.fold_in(key_bias, 1), (6,)),
            "success": zero,
        }
        metrics = {"success": zero, "nonfinite_reset": zero}
        return State(data, self._obs(qpos), self._reward(qpos, task), zero, metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        """One action: servo horizontally by (Δx, Δy[, Δθ]), then vertically by Δz.

        Raises:
          ValueError: ``action`` is not of shape (action_size,) (checked when traced).
        """
        if jnp.shape(action) != (self.action_size,):
            raise ValueError(f"action must have shape ({self.action_size},) for the "
                             f"{self.config.variant} variant, got {jnp.shape(action)}")
        info = state.info
        task = info["task"]
        key_feat, key_ft, key_reset, key_next = jax.random.split(info["rng"], 4)
        action = jnp.clip(action, -1.0, 1.0)
        data = state.pipeline_state
        q_before = data.qpos

        horizontal = q_before.at[:2].add(action[:2] * self._max_step)
        if self._orientation:
            horizontal = horizontal.at[3].add(action[3] * self._max_yaw_step)
        data = self._servo(data, horizontal)
        vertical = data.qpos.at[2].add(action[2] * self._max_step)
        data = self._servo(data, vertical)
        qpos = data.qpos

        features = self._detect(key_feat, info["camera"], qpos, task)
        hole_point = jnp.array([task[0], task[1], -self._depth])
        if self._orientation:
            axes = motion_to_hole_axes(q_before[:3], qpos[:3], hole_point, q_before[3], qpos[3],
                                       task[2], self.config.yaw_motion_scale)
            moved = jnp.abs(jnp.stack([
                qpos[0] - q_before[0], qpos[1] - q_before[1],
                wrap_square(qpos[3] - q_before[3]) * self.config.yaw_motion_scale]))
        else:
            axes = motion_to_hole_axes(q_before[:3], qpos[:3], hole_point)
            moved = jnp.abs(qpos[:2] - q_before[:2])
        # The z sign needs only the known hole height, so the camera path reuses it.
        camera_axes = camera_motion_to_hole_axes(info["features"], features, moved, axes[2])
        # The environment's wrench on the peg, tared, biased, noisy (mjx_pih.force_torque).
        ft = ft_reading(data.sensordata, info["ft_bias"], jax.random.normal(key_ft, (6,)),
                        self._ft_noise)
        success = inserted(qpos, task, self.config).astype(jnp.float32)
        step_count = info["step_count"] + 1
        done = jnp.maximum(success, (step_count >= self.config.episode_length).astype(jnp.float32))

        new_info = dict(
            info, rng=key_next, features=features, step_count=step_count,
            motion_to_hole=jnp.sum(axes), motion_to_hole_axes=axes,
            camera_motion_to_hole=jnp.sum(camera_axes), camera_motion_to_hole_axes=camera_axes,
            force_torque=ft, success=success)
        stepped = state.replace(
            pipeline_state=data, obs=self._obs(qpos), reward=self._reward(qpos, task),
            done=done, info=new_info, metrics=dict(state.metrics, success=success))

        # A physics blow-up restarts this env's episode on its task; neighbours are untouched.
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        fresh = self.reset_task(key_reset, task)
        # Keys that wrappers (brax's EpisodeWrapper, AutoResetWrapper) keep in info/metrics
        # carry over; the fresh episode's own entries replace the rest.
        # It keeps the episode's step count and time limit, so its episodes stay aligned
        # with every other env's (collection and adaptation count fixed-length episodes);
        # the restart draws a new camera and F/T bias (a new start, on the old clock).
        fresh = fresh.replace(
            done=(step_count >= self.config.episode_length).astype(jnp.float32),
            info={**stepped.info, **fresh.info, "step_count": step_count},
            metrics={**stepped.metrics, **fresh.metrics, "nonfinite_reset": jnp.float32(1.0)})
        stepped = stepped.replace(
            metrics={**stepped.metrics, "nonfinite_reset": jnp.float32(0.0)})
        if self._warp:
            # Warp's contact buffer is shared by all envs: Data.where keeps it whole.
            data = stepped.pipeline_state.where(~finite, fresh.pipeline_state)
            rest = jax.tree.map(lambda new, ok: jnp.where(finite, ok, new),
                                fresh.replace(pipeline_state=None),
                                stepped.replace(pipeline_state=None))
            return rest.replace(pipeline_state=data)
        return jax.tree.map(lambda new, ok: jnp.where(finite, ok, new), fresh, stepped)

    # --- internals --------------------------------------------------------------------
    def _servo(self, data: mjx.Data, target: jax.Array) -> mjx.Data:
        data = data.replace(ctrl=target)
        return jax.lax.fori_loop(
            0, self.config.substeps_per_phase, lambda _, d: mjx.step(self.mjx_model, d), data)

    def _obs(self, qpos: jax.Array) -> jax.Array:
        # Estimated hole = world origin: the peg pose *is* the pose relative to it.
        return qpos[: self.observation_size]

    def _reward(self, qpos: jax.Array, task: jax.Array) -> jax.Array:
        """r = −‖p_peg − p_actual_hole‖ (paper Eq. 1), hole point at the hole's bottom; with
        ``yaw_reward`` in the orientation variant the yaw error joins the norm, in metres."""
        hole_point = jnp.array([task[0], task[1], -self._depth])
        error = qpos[:3] - hole_point
        if self._orientation and self.config.yaw_reward:
            yaw_error = wrap_square(qpos[3] - task[2]) * self.config.yaw_motion_scale
            error = jnp.append(error, yaw_error)
        return -jnp.linalg.norm(error)

    def _detect(self, key, cam, qpos, task) -> camera_lib.Features:
        peg_yaw = qpos[3] if self._orientation else jnp.zeros(())
        hole_top = jnp.array([task[0], task[1], 0.0])
        return camera_lib.detect_features(
            key, cam, self.config.camera, qpos[:3], peg_yaw, hole_top, task[2],
            self._peg_half, self.config.peg_length_mm * MM, self._hole_half)


class BackendUnavailable(RuntimeError):
    """The MJX implementation an EnvConfig asks for cannot run here."""


def warp_missing() -> str | None:
    """Why ``mjx_impl='warp'`` cannot run here (a missing package), or None when it can.

    MJX 4.1 carries MuJoCo Warp itself (``mujoco.mjx.third_party.mujoco_warp``); what it
    needs besides is NVIDIA's ``warp-lang`` (``pip install 'mujoco-mjx[warp]'``), which runs
    kernels on a CUDA GPU or, compiled for it on first use, the CPU.
    """
    try:
        import mujoco.mjx.warp as mjx_warp
    except ImportError as err:  # an MJX without Warp support
        return f"mujoco.mjx.warp is not importable ({err}); MJX 4.1 has it"
    if not mjx_warp.WARP_INSTALLED:
        return "the warp-lang package is not installed (pip install 'mujoco-mjx[warp]')"
    if mjx_warp.mujoco_warp is None:
        return "MuJoCo Warp (mujoco.mjx.third_party.mujoco_warp) failed to import"
    return None


def check_warp() -> None:
    """Raise ``BackendUnavailable`` naming what is missing for ``mjx_impl='warp'``."""
    missing = warp_missing()
    if missing:
        raise BackendUnavailable(f"EnvConfig.mjx_impl='warp' cannot run: {missing}")


def quiet_solver_limits(model):
    """A Warp model that prints no warning when a solve stops at its iteration limits.

    MuJoCo Warp prints a line for every world and physics step whose solve stops at
    ``iterations`` or ``ls_iterations`` (with the default 8 / 6, some 1 100 lines for the
    25 envs × 504 physics steps of benchmarks/contact_options.py's facts script and its
    timing); it still flags them in ``data._impl.overflow``. Buffer overflows (contacts,
    constraint rows) still print.
    """
    from mujoco.mjx.third_party.mujoco_warp import OverflowType

    limits = OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS
    opt = model.opt._impl
    return model.replace(opt=model.opt.replace(
        _impl=opt.replace(warn_overflow=int(opt.warn_overflow) & ~int(limits))))


def warp_overflow(data: mjx.Data) -> int:
    """MuJoCo Warp's overflow flags of a batch's data, OR-ed over its envs (0 on MJX's JAX)."""
    flags = getattr(data._impl, "overflow", None)
    return int(np.bitwise_or.reduce(np.asarray(flags).reshape(-1))) if flags is not None else 0


def overflow_names(flags: int) -> list[str]:
    """The names of the flags set in ``flags`` (MuJoCo Warp's ``OverflowType`` bits)."""
    if not flags:
        return []
    from mujoco.mjx.third_party.mujoco_warp import OverflowType

    return [f.name for f in OverflowType if f.value and f.value & flags
            and f.value & (f.value - 1) == 0]


def constraint_rows(model) -> int:
    """Constraint rows one env can need at most: what MJX's JAX implementation allocates
    (every contact its collision functions can return, plus joint limits)."""
    data = mjx.make_data(mjx.put_model(model, impl="jax"))
    return int(data._impl.efc_J.shape[0])


def inserted(qpos: jax.Array, task: jax.Array, config: EnvConfig) -> jax.Array:
    """Success means inserted (``mjx_pih.insertion.inserted``, here on jax arrays)."""
    return insertion.inserted(qpos, task, config, xp=jnp)


def tile_tasks(tasks, envs_per_task: int) -> jax.Array:
    """(tasks, 3) → (tasks · envs_per_task, 3): the flat batch layout of tasks × envs."""
    return jnp.repeat(jnp.asarray(tasks, jnp.float32), envs_per_task, axis=0)
