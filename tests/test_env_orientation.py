"""Orientation variant: yaw in o, 4-D action, θ term in m, yaw-misaligned pegs are blocked."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.env import PegInHoleEnv
from mjx_pih.env_config import EnvConfig

DEG = np.pi / 180
MM = 1e-3
# Hole yaw error per env; the peg starts at the estimated yaw (0).
HOLE_YAW = np.array([0.0, 10.0, 10.0, -10.0]) * DEG
TURN = np.array([0.0, 0.0, 1.0, 1.0])  # yaw action for the first 5 steps (2° each)


@pytest.fixture(scope="module")
def fns():
    env = PegInHoleEnv(EnvConfig(variant="orientation"))
    return env, jax.jit(jax.vmap(env.reset_task)), jax.jit(jax.vmap(env.step))


@pytest.fixture(scope="module")
def rollout(fns):
    env, reset, step = fns
    assert env.observation_size == 4 and env.action_size == 4
    tasks = jnp.asarray(np.column_stack([np.zeros((4, 2)), HOLE_YAW]), jnp.float32)
    state = reset(jax.random.split(jax.random.PRNGKey(0), 4), tasks)
    turn = jnp.asarray(np.column_stack([np.zeros((4, 3)), TURN]), jnp.float32)
    first = step(state, turn)
    state = first
    for _ in range(4):
        state = step(state, turn)
    turned = state
    down = jnp.tile(jnp.array([[0.0, 0.0, -1.0, 0.0]]), (4, 1))
    for _ in range(8):
        state = step(state, down)
    return first, turned, state


def test_yaw_is_observed_and_servoed(rollout):
    _, turned, _ = rollout
    # Each 2° step settles within ~0.07° (like the slides within 0.1 mm): 5 steps ≈ 9.7°.
    np.testing.assert_allclose(np.asarray(turned.obs[:, 3]) / DEG, [0, 0, 10, 10], atol=0.5)


def test_yaw_term_of_m(rollout):
    first, _, _ = rollout
    yaw_term = np.asarray(first.info["motion_to_hole_axes"][:, 3])
    scale = EnvConfig().yaw_motion_scale
    assert yaw_term[2] == pytest.approx(2 * DEG * scale, rel=0.1)  # turned towards the hole
    assert yaw_term[3] == pytest.approx(-2 * DEG * scale, rel=0.1)  # turned away
    np.testing.assert_allclose(yaw_term[:2], 0.0, atol=1e-6)
    cam = np.asarray(first.info["camera_motion_to_hole_axes"])
    assert cam.shape == (4, 4)


def test_only_yaw_aligned_pegs_insert(rollout):
    _, _, final = rollout
    np.testing.assert_array_equal(np.asarray(final.info["success"]), [1, 0, 1, 0])
    z = np.asarray(final.obs[:, 2]) / MM
    np.testing.assert_allclose(z[[1, 3]], 0.0, atol=0.1)  # 10° / 20° off: on the plate


def _hole_error(obs, hole_yaw, cfg):
    """(x, y, z) to the hole's bottom centre (task xy = 0 here), as in r = −‖·‖."""
    hole = np.array([0.0, 0.0, -cfg.hole_depth_mm * MM])
    return np.asarray(obs[:, :3]) - hole, (np.asarray(obs[:, 3]) - hole_yaw) * cfg.yaw_motion_scale


def test_reward_counts_the_yaw_error(rollout):
    _, turned, _ = rollout
    cfg = EnvConfig(variant="orientation")
    xyz, yaw = _hole_error(turned.obs, HOLE_YAW, cfg)
    expected = -np.sqrt(np.sum(xyz**2, axis=1) + yaw**2)
    np.testing.assert_allclose(np.asarray(turned.reward), expected, rtol=1e-5)
    # Same height above the hole: the aligned peg (env 2) scores above the turned-away one (3)
    # by the yaw alone; 20° off at 1 mm per degree is 20 mm of error.
    assert turned.reward[2] > turned.reward[3]
    assert abs(yaw[3]) == pytest.approx(20 * DEG * cfg.yaw_motion_scale, rel=0.05)


@pytest.mark.slow
def test_position_only_reward_when_yaw_reward_is_off():
    cfg = EnvConfig(variant="orientation", yaw_reward=False)
    env = PegInHoleEnv(cfg)
    tasks = jnp.asarray(np.column_stack([np.zeros((4, 2)), HOLE_YAW]), jnp.float32)
    state = jax.vmap(env.reset_task)(jax.random.split(jax.random.PRNGKey(0), 4), tasks)
    xyz, _ = _hole_error(state.obs, HOLE_YAW, cfg)
    np.testing.assert_allclose(np.asarray(state.reward), -np.linalg.norm(xyz, axis=1), rtol=1e-5)
    # Every env starts at the same pose: without the yaw term the hole's yaw does not show.
    np.testing.assert_allclose(np.asarray(state.reward), np.asarray(state.reward)[0], rtol=1e-6)


def test_yaw_tolerance_lets_a_peg_5_degrees_off_drop_in(fns):
    """The hole takes a peg within ~5° of its yaw (10° off stays on the plate, above)."""
    _, reset, step = fns
    yaw = np.array([5.0, -5.0, 3.0, -3.0]) * DEG
    tasks = jnp.asarray(np.column_stack([np.zeros((4, 2)), yaw]), jnp.float32)
    state = reset(jax.random.split(jax.random.PRNGKey(2), 4), tasks)
    down = jnp.tile(jnp.array([[0.0, 0.0, -1.0, 0.0]]), (4, 1))
    for _ in range(8):
        state = step(state, down)
    np.testing.assert_array_equal(np.asarray(state.info["success"]), [1, 1, 1, 1])


def test_a_policy_that_knows_the_task_inserts_the_extreme_tasks(fns):
    """Holes at the corners of the training square, ±15° off: moving straight to the hole's
    xy and yaw while pressing down inserts each within 8 steps: the 15 mm descent to the
    success depth at 2 mm per step, with the 4 mm and 15° (2° per step) covered on the way.
    The yaw setting is hard to learn, not to do."""
    env, reset, step = fns
    cfg = env.config
    corner = cfg.train_offset_mm * MM
    tasks = jnp.asarray([[corner, corner, 15 * DEG], [-corner, corner, -15 * DEG],
                         [corner, -corner, -15 * DEG], [-corner, -corner, 15 * DEG]],
                        jnp.float32)
    state = reset(jax.random.split(jax.random.PRNGKey(3), 4), tasks)
    success_at = np.zeros(4, int)
    for t in range(1, 13):
        xy = (tasks[:, :2] - state.obs[:, :2]) / (cfg.max_step_mm * MM)
        turn = (tasks[:, 2] - state.obs[:, 3]) / np.deg2rad(cfg.max_yaw_step_deg)
        action = jnp.column_stack([xy, -jnp.ones(4), turn])  # the env clips to [-1, 1]
        state = step(state, action)
        success = np.asarray(state.info["success"]) > 0
        success_at[(success_at == 0) & success] = t
    assert np.all(success_at > 0) and success_at.max() <= 8, success_at


def test_a_full_step_moves_every_scaled_input_by_one(fns):
    """The networks' inputs: o per dimension by its own step, m by the position step."""
    from mjx_pih.pearl.config import PearlConfig
    from mjx_pih.pearl.train import input_scales

    env, reset, step = fns
    scales = input_scales(env.obs_units, env.unit, PearlConfig(latent_size=5))
    # env i takes one full step along axis i (x, y, up, yaw) from the start, in free air
    tasks = jnp.asarray([[0.0, 0.0, 30 * DEG]] * 4, jnp.float32)  # hole far in yaw: no catch
    state = reset(jax.random.split(jax.random.PRNGKey(1), 4), tasks)
    nxt = step(state, jnp.asarray(np.diag([1.0, 1.0, 1.0, 1.0]), jnp.float32))
    moved = np.abs(np.asarray(nxt.obs - state.obs)) * scales["obs"]
    # the servo settles a 2 mm / 2° step within a few per cent
    np.testing.assert_allclose(np.diag(moved), 1.0, atol=0.05)
    m_terms = np.abs(np.asarray(nxt.info["motion_to_hole_axes"])) * scales["signal"]
    np.testing.assert_allclose(np.diag(m_terms), 1.0, atol=0.05)
    assert scales["obs"][3] == pytest.approx(1 / (2 * DEG))  # not the ×500 of metres


def test_uniform_scaling_of_older_runs_is_kept():
    """Runs saved before per-dimension scaling restore with the scale they trained with."""
    from mjx_pih.export import pearl_config_from_dict
    from mjx_pih.pearl.config import PearlConfig
    from mjx_pih.pearl.train import input_scales

    fields = {k: v for k, v in PearlConfig().__dict__.items() if k != "obs_scaling"}
    old = pearl_config_from_dict(fields)
    assert old.obs_scaling == "uniform"
    config = EnvConfig(variant="orientation")
    np.testing.assert_allclose(input_scales(config.obs_units, 2 * MM, old)["obs"], 500.0)
