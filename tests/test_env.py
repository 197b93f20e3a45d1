"""Physics facts of the MJX CPSH env; compiled functions are shared per module."""

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih import tasks as tasks_lib
from mjx_pih.env import INFO_KEYS, PegInHoleEnv, warp_missing
from mjx_pih.env_config import EnvConfig

MM = 1e-3
DOWN = (0.0, 0.0, -1.0)
TRACES = collections.Counter()

# One batch of scenarios: hole offsets (mm) relative to the estimated hole, peg starts above
# the estimated hole. Within clearance (0.5 mm) the peg goes in; beyond it, it stays on top.
SCENARIOS = np.array([[0.0, 0.0], [0.3, -0.2], [1.0, 0.0], [2.0, 2.0],
                      [0.0, -3.0], [4.0, 4.0], [-1.5, 0.5], [10.0, 0.0]]) * MM
INSERTS = np.array([True, True, False, False, False, False, False, False])


def _tasks(xy):
    return jnp.asarray(np.column_stack([xy, np.zeros(len(xy))]), jnp.float32)


@pytest.fixture(scope="module")
def env():
    return PegInHoleEnv(EnvConfig())


@pytest.fixture(scope="module")
def fns(env):
    def counted_step(state, action):
        TRACES["step"] += 1
        return env.step(state, action)

    def counted_reset(key, task):
        TRACES["reset"] += 1
        return env.reset_task(key, task)

    return jax.jit(jax.vmap(counted_reset)), jax.jit(jax.vmap(counted_step))


def _run(fns, tasks, actions, key=0):
    reset, step = fns
    n = tasks.shape[0]
    state = reset(jax.random.split(jax.random.PRNGKey(key), n), tasks)
    for a in actions:
        state = step(state, jnp.broadcast_to(jnp.asarray(a, jnp.float32), (n, 3)))
    return state


# The scene's physics facts hold on each MJX implementation.
BACKENDS = [
    "jax",
    pytest.param("warp", marks=pytest.mark.skipif(
        warp_missing() is not None, reason=f"MJX warp implementation: {warp_missing()}")),
]


@pytest.fixture(scope="module", params=BACKENDS)
def physics(request, env, fns):
    """(env, (reset, step)) on one MJX implementation; JAX's shares the module's compiles."""
    if request.param == "jax":
        return env, fns
    # 32 contact slots per env (Warp's box-box returns up to 8 per wall) for up to 32 envs.
    warp_env = PegInHoleEnv(EnvConfig(mjx_impl="warp", warp_naconmax=32 * 32))
    return warp_env, (jax.jit(jax.vmap(warp_env.reset_task)), jax.jit(jax.vmap(warp_env.step)))


@pytest.fixture(scope="module")
def pressed(physics):
    """Every scenario after 8 full downward actions."""
    return _run(physics[1], _tasks(SCENARIOS), [DOWN] * 8)


def _wrench(state):
    return np.asarray(state.info["force_torque"] - state.info["ft_bias"])


def test_aligned_inserts_offset_stays_on_plate(pressed):
    z = np.asarray(pressed.obs[:, 2]) / MM
    success = np.asarray(pressed.info["success"]).astype(bool)
    np.testing.assert_array_equal(success, INSERTS)
    assert np.all(z[INSERTS] <= -5.0)
    # Blocked pegs stay on the plate surface (z = 0): settled within 0.01 mm, but a step can
    # end during a contact transient of up to ~0.2 mm (see EnvConfig's docstring).
    np.testing.assert_allclose(z[~INSERTS], 0.0, atol=0.2)
    np.testing.assert_array_equal(np.asarray(pressed.done).astype(bool), INSERTS)


def test_pressing_on_plate_reads_upward_force(pressed):
    wrench = _wrench(pressed)[~INSERTS]
    # Servo at 2000 N/m pushing 2 mm below the surface: ~4 N upward on the peg.
    assert np.all((wrench[:, 2] > 3.0) & (wrench[:, 2] < 5.0)), wrench[:, 2]
    assert np.all(np.abs(wrench[:, :2]) < 0.4)
    # Sign and axis: the plate pushes up under the side of the peg away from the hole, so the
    # torque about the wrist (30 mm above the tip) is r × F with r pointing to that side.
    torque = _wrench(pressed)[:, 3:]
    assert torque[2, 1] > 0.006  # hole at +x: contact under -x, τ_y = -r_x F_z > 0
    assert torque[6, 1] < -0.006  # hole at -x
    assert torque[4, 0] > 0.006  # hole at -y: contact under +y, τ_x = r_y F_z > 0


def test_wall_blocks_sideways_inside_hole(physics, pressed):
    _, step = physics[1]
    pushed = step(pressed, jnp.tile(jnp.array([[1.0, 0.0, 0.0]]), (len(SCENARIOS), 1)))
    x = np.asarray(pushed.obs[:, 0] - pressed.obs[:, 0]) / MM
    # In the hole: stopped by the wall at the 0.5 mm clearance (+ what the start offset allows).
    assert x[0] <= 0.55 and x[0] > 0.3
    # On the plate, the same action slides the peg the full 2 mm.
    np.testing.assert_allclose(x[~INSERTS], 2.0, atol=0.1)


def test_peg_in_hole_stays_between_the_walls_under_random_pushes(physics):
    """Inside the hole, random sideways pushes never throw the peg out of it.

    With 4 Newton iterations per physics step the solver did not converge on these
    wall contacts and ejected the peg (up to 133 mm in one step, in this very probe)."""
    env = physics[0]
    reset, step = jax.jit(jax.vmap(env.reset_task)), jax.jit(jax.vmap(env.step))
    rng = np.random.default_rng(0)
    n = 32
    tasks = _tasks(rng.uniform(-0.3, 0.3, (n, 2)) * MM)  # within clearance: the peg goes in
    state = reset(jax.random.split(jax.random.PRNGKey(0), n), tasks)
    for _ in range(6):  # 10 mm start height: 5 steps to the surface, 1 into the hole
        state = step(state, jnp.tile(jnp.asarray([DOWN]), (n, 1)))
    assert np.all(np.asarray(state.obs[:, 2]) < -1 * MM)
    for _ in range(15):
        action = np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(-0.2, 0.0, n)])
        nxt = step(state, jnp.asarray(action, jnp.float32))
        moved = np.abs(np.asarray(nxt.obs - state.obs)) / MM
        off_axis = np.abs(np.asarray(nxt.obs[:, :2] - tasks[:, :2])) / MM
        assert moved.max() <= env.config.max_step_mm + 0.05, moved.max()
        assert off_axis.max() <= env.config.clearance_mm + 0.05, off_axis.max()
        state = nxt


def test_free_space_settles_and_reads_no_force(physics):
    state = _run(physics[1], _tasks(SCENARIOS), [(1.0, -0.5, -0.25)])
    moved = np.asarray(state.obs) / MM - np.array([0.0, 0.0, 10.0])
    # The peg reaches its target to within 0.1 mm in free space.
    np.testing.assert_allclose(moved, np.tile([2.0, -1.0, -0.5], (len(SCENARIOS), 1)), atol=0.1)
    wrench = _wrench(state)
    assert np.all(np.abs(wrench[:, :3]) < 0.3) and np.all(np.abs(wrench[:, 3:]) < 0.015)


def test_obs_identical_across_tasks_reward_differs(fns):
    reset, step = fns
    tasks = _tasks(SCENARIOS)
    keys = jnp.tile(jax.random.PRNGKey(7)[None], (len(SCENARIOS), 1))
    state = reset(keys, tasks)
    state = step(state, jnp.tile(jnp.array([[0.4, 0.8, -1.0]]), (len(SCENARIOS), 1)))
    obs = np.asarray(state.obs)
    np.testing.assert_array_equal(obs, np.tile(obs[:1], (len(SCENARIOS), 1)))
    reward = np.asarray(state.reward)
    assert len(np.unique(reward)) == len(SCENARIOS)
    # r = -|p_peg - p_hole| with the hole point at the hole's bottom.
    hole = np.column_stack([SCENARIOS, np.full(len(SCENARIOS), -10 * MM)])
    np.testing.assert_allclose(reward, -np.linalg.norm(obs - hole, axis=1), rtol=1e-5)


def test_every_step_reports_all_signals(pressed):
    for key in INFO_KEYS:
        assert key in pressed.info
        assert np.all(np.isfinite(np.asarray(pressed.info[key])))
    assert pressed.info["force_torque"].shape == (len(SCENARIOS), 6)
    assert pressed.info["motion_to_hole_axes"].shape == (len(SCENARIOS), 3)


def test_step_motion_matches_kinematics(fns):
    reset, step = fns
    tasks = _tasks(SCENARIOS)
    state = reset(jax.random.split(jax.random.PRNGKey(1), len(SCENARIOS)), tasks)
    nxt = step(state, jnp.tile(jnp.array([[1.0, 1.0, -1.0]]), (len(SCENARIOS), 1)))
    moved = np.asarray(nxt.obs - state.obs)
    hole = np.column_stack([SCENARIOS, np.full(len(SCENARIOS), -10 * MM)])
    before, after = np.asarray(state.obs), np.asarray(nxt.obs)
    expected = np.sign(np.abs(before - hole) - np.abs(after - hole)) * np.abs(moved)
    np.testing.assert_allclose(nxt.info["motion_to_hole_axes"], expected, atol=1e-7)
    np.testing.assert_allclose(nxt.info["motion_to_hole"], expected.sum(1), atol=1e-7)


def test_nonfinite_env_is_reset_and_counted(physics):
    reset, step = physics[1]
    tasks = _tasks(SCENARIOS)
    state = reset(jax.random.split(jax.random.PRNGKey(2), len(SCENARIOS)), tasks)
    state = step(state, jnp.tile(jnp.array([[0.5, 0.5, -1.0]]), (len(SCENARIOS), 1)))
    action = jnp.tile(jnp.array([[0.3, -0.3, -1.0]]), (len(SCENARIOS), 1))
    clean = step(state, action)
    data = state.pipeline_state
    poisoned = state.replace(pipeline_state=data.replace(qvel=data.qvel.at[3].set(jnp.nan)))
    out = step(poisoned, action)
    np.testing.assert_array_equal(np.asarray(out.metrics["nonfinite_reset"]),
                                  np.eye(len(SCENARIOS))[3])
    np.testing.assert_allclose(np.asarray(out.obs[3]), [0.0, 0.0, 10 * MM], atol=1e-9)
    # the episode's clock runs on, so its time limit stays where every other env's is
    np.testing.assert_array_equal(np.asarray(out.info["step_count"]),
                                  np.asarray(clean.info["step_count"]))
    assert np.all(np.isfinite(np.asarray(out.pipeline_state.qvel)))
    keep = np.arange(len(SCENARIOS)) != 3
    np.testing.assert_array_equal(np.asarray(out.obs)[keep], np.asarray(clean.obs)[keep])
    np.testing.assert_array_equal(np.asarray(out.reward)[keep], np.asarray(clean.reward)[keep])
    # The restarted env steps on normally.
    again = step(out, action)
    assert np.all(np.isfinite(np.asarray(again.obs)))
    assert float(again.metrics["nonfinite_reset"].sum()) == 0


@pytest.mark.slow
def test_thousand_tasks_no_nan_and_no_retrace(env):
    counter = collections.Counter()

    def counted(state, action):
        counter["step"] += 1
        return env.step(state, action)

    reset = jax.jit(jax.vmap(env.reset_task))
    step = jax.jit(jax.vmap(counted))
    cfg = env.config
    n = 1024
    key = jax.random.PRNGKey(0)
    for i, tasks in enumerate([tasks_lib.training_tasks(cfg, n, seed=0),
                               tasks_lib.ood_tasks(cfg, n, seed=1, high_mm=40.0)]):
        state = reset(jax.random.split(jax.random.fold_in(key, i), n), jnp.asarray(tasks))
        for t in range(2):
            action = jax.random.uniform(jax.random.fold_in(key, 10 * i + t), (n, 3),
                                        minval=-1.0, maxval=1.0)
            state = step(state, action)
        for leaf in [state.obs, state.reward, state.info["motion_to_hole"],
                     state.info["camera_motion_to_hole"], state.info["force_torque"]]:
            assert np.all(np.isfinite(np.asarray(leaf)))
        assert float(state.metrics["nonfinite_reset"].sum()) == 0
    assert counter["step"] == 1  # a new task set reuses the compiled step


def test_task_change_does_not_retrace(fns):
    _run(fns, _tasks(SCENARIOS), [DOWN])
    before = dict(TRACES)
    _run(fns, _tasks(SCENARIOS[::-1] * 0.5), [DOWN, DOWN])
    assert dict(TRACES) == before and before["step"] == 1 and before["reset"] == 1


def test_brax_reset_samples_training_distribution(env):
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 256))
    task = np.asarray(state.info["task"])
    assert np.all(np.abs(task[:, :2]) <= 4 * MM) and task[:, :2].std() > 1.5 * MM
    assert np.all(task[:, 2] == 0)


@pytest.mark.slow
def test_brax_training_wrappers_drive_the_env(env):
    from brax.envs.wrappers.training import wrap

    wrapped = wrap(env, episode_length=3, action_repeat=1)
    reset = jax.jit(wrapped.reset)
    step = jax.jit(wrapped.step)
    state = reset(jax.random.split(jax.random.PRNGKey(0), 4))
    assert state.obs.shape == (4, env.observation_size)
    for _ in range(3):
        state = step(state, jnp.zeros((4, env.action_size)))
    # EpisodeWrapper truncates after 3 steps, AutoResetWrapper restarts: back at the start.
    assert np.all(np.asarray(state.info["truncation"]) == 1)
    np.testing.assert_allclose(np.asarray(state.obs)[:, 2], 10 * MM, atol=1e-6)


@pytest.mark.slow
def test_brax_wrap_restarts_the_whole_episode():
    """brax's AutoResetWrapper keeps the env's info (its step count) into the next episode,
    which the env's own time limit then ends at once; mjx_pih.brax_compat.wrap restarts
    all of it, so the second episode is as long as the first."""
    from brax.envs.wrappers.training import wrap as brax_wrap

    from mjx_pih.brax_compat import wrap

    env = PegInHoleEnv(EnvConfig(episode_length=3))
    zeros = jnp.zeros((2, env.action_size))
    dones = {}
    for name, wrapper in (("brax", brax_wrap), ("ours", wrap)):
        wrapped = wrapper(env, episode_length=10, action_repeat=1)
        step = jax.jit(wrapped.step)
        state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
        first_features = jax.tree.map(np.asarray, state.info["features"])
        dones[name] = []
        for _ in range(6):
            state = step(state, zeros)
            dones[name].append(float(state.done[0]))
        if name == "ours":  # restarted: the first state's step count and image features
            assert np.asarray(state.info["step_count"]).tolist() == [0, 0]
            for a, b in zip(jax.tree.leaves(state.info["features"]),
                            jax.tree.leaves(first_features), strict=True):
                np.testing.assert_array_equal(a, b)
    assert dones["ours"] == [0, 0, 1, 0, 0, 1]
    assert dones["brax"][3:] == [1, 1, 1]  # the defect the wrapper mends
