"""MP-Force on the robot: the NumPy runner on (o, a, o′, f) step for step against the JAX
force-context path, the simulated robot's F/T against the env's, refusals of a robot without
the export's sensor, and ``mjx-pih-deploy`` end to end on a distilled force export."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _square_robot import SquareRobot

from mjx_pih.deploy import cli
from mjx_pih.deploy.export_format import trained_step_bound
from mjx_pih.deploy.robot import SafeRobot
from mjx_pih.deploy.runner import Adapter, PearlPolicy
from mjx_pih.deploy.session import run_trial, setup_from_manifest
from mjx_pih.deploy.sim_robot import SimRobot
from mjx_pih.env import PegInHoleEnv
from mjx_pih.env_config import EnvConfig
from mjx_pih.export import export_params
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.context import context_size
from mjx_pih.pearl.distill import DistillConfig, distill, init_student, with_force_encoder
from mjx_pih.pearl.force_context import FORCE_ENCODER, force_context, force_features, force_scale
from mjx_pih.pearl.networks import make_networks
from mjx_pih.pearl.posterior import product_of_gaussians
from mjx_pih.pearl.train import input_scales, make_trainer

MM = 1e-3
ENV = EnvConfig()
QUIET = EnvConfig(ft_noise_std=(0.0, 0.0), ft_bias_std=(0.0, 0.0))  # f without noise, bias
PEARL = PearlConfig(hidden=(32, 32))
TASK = np.array([3 * MM, -2 * MM, 0.0])
# Down through free air, a press onto the plate 1.8 mm off the hole, slides on the plate and
# the rim (the rim pushes sideways), on into the hole, and out again.
SCRIPT = ([[0.3, -0.2, -0.5]] * 2 + [[0.0, 0.0, -1.0]] * 6
          + [[0.25, 0, 0], [0, 0.25, 0], [0, 0, -1], [0.5, 0, -1], [0, 0, -0.5],
             [0.6, -0.5, -1.0], [0, 0, -1], [0, 0, -1], [0, 0, 1]])
FREE_STEPS = 6  # steps before the first contact
# Measured (MuJoCo vs MJX, noise and bias off): free moves agree to 0.005 N, contacts to
# 0.23 N and 0.016 N·m (a slide over the rim); the bounds are about twice that.
FREE_FORCE_TOL, FORCE_TOL, TORQUE_TOL = 0.01, 0.5, 0.03


@pytest.fixture(scope="module")
def agent():
    nets = make_networks(PEARL.latent_size, ENV.action_size, PEARL.hidden)
    params = nets.init(jax.random.PRNGKey(0), ENV.obs_size, ENV.action_size,
                       context_size(ENV.obs_size, ENV.action_size))
    student = init_student(jax.random.PRNGKey(1), nets.encoder, ENV.obs_size, ENV.action_size)
    # Random-init last layers are tiny; scale them so the parity test sees real outputs.
    params = jax.tree.map(lambda x: x * 3.0, with_force_encoder(params, student))
    return nets, params


@pytest.fixture(scope="module")
def exports(agent, tmp_path_factory):
    _, params = agent
    root = tmp_path_factory.mktemp("exports")
    tasks = np.array([[1e-3, 1e-3, 0.0], [-2e-3, 1e-3, 0.0]])
    export_params(params, PEARL, ENV, str(root / "force"), sensor="force", train_tasks=tasks)
    export_params(params, PEARL, ENV, str(root / "camera"), train_tasks=tasks)
    return str(root / "force"), str(root / "camera")


@pytest.fixture(scope="module")
def quiet_env():
    env = PegInHoleEnv(QUIET)
    return env, jax.jit(env.step)


@pytest.mark.slow
def test_numpy_runner_follows_the_jax_force_path_step_for_step(agent, exports, quiet_env):
    """Fed the env's own (o, a, o′, f), the runner's action and posterior after every step
    are the JAX force-context path's (``adaptation.adapt``'s lines) to 1e-5."""
    nets, params = agent
    env, step = quiet_env
    policy = PearlPolicy.load(exports[0])
    adapter = Adapter(policy, "single", sample_z=False, sample_actions=False)
    obs_scale = input_scales(ENV.obs_units, ENV.max_step_mm * MM, PEARL)["obs"]
    ft_scale = force_scale(env.config)
    state = env.reset_task(jax.random.PRNGKey(0), jnp.asarray(TASK, jnp.float32))
    z = jnp.zeros(PEARL.latent_size)
    means, variances, pushes = [], [], []
    for scripted in SCRIPT:
        mean, _ = nets.policy.apply(params["policy"], state.obs * obs_scale, z)
        np.testing.assert_allclose(adapter.act(np.asarray(state.obs, np.float64)),
                                   np.tanh(np.asarray(mean)), atol=1e-5)
        action = jnp.asarray(scripted, jnp.float32)
        nxt = step(state, action)
        features = force_features(force_context(state, action, nxt), obs_scale, ft_scale)
        factor = nets.encoder.apply(params[FORCE_ENCODER], features)
        means.append(factor[0])
        variances.append(factor[1])
        post = product_of_gaussians(jnp.stack(means), jnp.stack(variances))
        z = post.mean
        f = np.asarray(nxt.info["force_torque"], np.float64)
        adapter.observe(np.asarray(state.obs, np.float64), np.asarray(action, np.float64),
                        np.asarray(nxt.obs, np.float64), f, episode_ended=False)
        np.testing.assert_allclose(adapter.mean, post.mean, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(adapter.variance, post.variance, rtol=1e-5, atol=1e-7)
        pushes.append(f[2])
        state = nxt
    assert max(pushes) > 3.0  # the script pressed on the plate: f carried contact
    assert np.ptp(np.asarray(means), axis=0).max() > 1e-2  # f moved the factors


@pytest.mark.slow
def test_sim_robot_reads_the_envs_ft(quiet_env):
    """The same script on SimRobot (classic MuJoCo) and the MJX env gives the same f: to
    0.01 N in free moves, within the contact bounds above in contact."""
    env, step = quiet_env
    robot = SimRobot(QUIET, seed=0, render=False)
    robot.reset(TASK)
    state = env.reset_task(jax.random.PRNGKey(0), jnp.asarray(TASK, jnp.float32))
    bound = trained_step_bound(QUIET)
    env_f, robot_f = [], []
    for scripted in SCRIPT:
        action = np.asarray(scripted, np.float32)
        state = step(state, jnp.asarray(action))
        robot.move(action.astype(np.float64) * bound)
        env_f.append(np.asarray(state.info["force_torque"]))
        robot_f.append(robot.read_wrench())
    env_f, robot_f = np.array(env_f), np.array(robot_f)
    gap = np.abs(env_f - robot_f)
    assert gap[:FREE_STEPS, :3].max() <= FREE_FORCE_TOL, gap[:FREE_STEPS]
    assert gap[:, :3].max() <= FORCE_TOL, gap
    assert gap[:, 3:].max() <= TORQUE_TOL, gap
    assert min(env_f[:, 2].max(), robot_f[:, 2].max()) > 3.0  # both pressed on the plate


def test_sim_robot_ft_noise_and_bias_are_the_envs():
    """At rest f = b + σ ε: across episodes b has the config's bias std, within an episode the
    readings scatter by its noise std (force, then torque)."""
    robot = SimRobot(ENV, seed=3, render=False)
    readings = []
    for _ in range(300):
        robot.reset(np.zeros(3))
        readings.append([robot.read_wrench() for _ in range(10)])
    readings = np.array(readings)  # (episodes, reads, 6)
    noise = readings.std(axis=1, ddof=1).mean(axis=0)
    bias = readings.mean(axis=1).std(axis=0)
    for axes, (noise_std, bias_std) in ((slice(0, 3), (0, 0)), (slice(3, 6), (1, 1))):
        want_noise = ENV.ft_noise_std[noise_std]
        want_bias = np.hypot(ENV.ft_bias_std[bias_std], want_noise / np.sqrt(10))
        np.testing.assert_allclose(noise[axes], want_noise, rtol=0.1)
        np.testing.assert_allclose(bias[axes], want_bias, rtol=0.15)


class SpyRobot(SimRobot):
    """F/T-only SimRobot that counts what a trial asks of it."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls = {"grab_image": 0, "privileged_motion_terms": 0, "read_wrench": 0,
                      "move": 0}
        self.wrenches = []

    def grab_image(self):
        self.calls["grab_image"] += 1
        return super().grab_image()

    def privileged_motion_terms(self, *args):
        self.calls["privileged_motion_terms"] += 1
        return super().privileged_motion_terms(*args)

    def read_wrench(self):
        self.calls["read_wrench"] += 1
        self.wrenches.append(super().read_wrench())
        return self.wrenches[-1]

    def move(self, delta):
        self.calls["move"] += 1
        super().move(delta)


class RecordingAdapter(Adapter):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.signals = []

    def observe(self, obs, action, next_obs, signal, episode_ended, informative=True):
        self.signals.append(np.array(signal))
        super().observe(obs, action, next_obs, signal, episode_ended, informative)


def test_force_trial_runs_on_ft_alone(exports):
    """No image, no privileged m: each move's one F/T reading (the one the safety layer
    checked) is the context's f."""
    policy = PearlPolicy.load(exports[0])
    manifest = policy.manifest
    robot = SpyRobot(ENV, seed=0, render=False)
    robot.reset(TASK)
    safe = SafeRobot(robot, manifest["step_bound"], manifest["workspace_low"],
                     manifest["workspace_high"])
    setup = setup_from_manifest(manifest, robot.geometry)._replace(episode_length=6)
    adapter = RecordingAdapter(policy, "single", seed=1)
    result = run_trial(policy, safe, setup, "single", 14, adapter=adapter)
    assert robot.calls["grab_image"] == robot.calls["privileged_motion_terms"] == 0
    assert result.detected is None and result.m_agreement is None
    assert len(adapter.signals) == result.steps == adapter.updates
    # Return-to-start moves read F/T too, but stay out of the context: match by content.
    recorded = [w.tolist() for w in robot.wrenches]
    assert all(s.shape == (6,) and s.tolist() in recorded for s in adapter.signals)
    assert robot.calls["read_wrench"] == robot.calls["move"]  # one reading per move
    with pytest.raises(ValueError, match="privileged m"):
        run_trial(policy, safe, setup, "single", 3, motion="privileged")


def test_robot_without_the_exports_sensor_is_refused_before_any_move(exports, capsys):
    force, camera = exports
    policy = PearlPolicy.load(force)
    manifest = policy.manifest
    no_ft = SquareRobot()
    no_ft.sensors = frozenset({"camera"})
    safe = SafeRobot(no_ft, manifest["step_bound"], manifest["workspace_low"],
                     manifest["workspace_high"])
    with pytest.raises(ValueError, match="wrist F/T sensor"):
        run_trial(policy, safe, setup_from_manifest(manifest), "single", 5)
    assert no_ft.moves == 0
    made = []

    def make(robot):
        def factory(env_config, seed):
            made.append(robot)
            return robot
        return factory

    rc = cli.main([force, "--episodes", "1", "--steps", "3", "--quiet"], make_robot=make(no_ft))
    assert rc == 2 and "wrist F/T sensor" in capsys.readouterr().err and no_ft.moves == 0
    # An m export given only F/T: no camera, no camera m.
    ft_only = SpyRobot(ENV, seed=0, render=False)
    rc = cli.main([camera, "--episodes", "1", "--steps", "3", "--quiet"],
                  make_robot=make(ft_only))
    assert rc == 2 and "eye-in-hand camera" in capsys.readouterr().err
    assert ft_only.calls["move"] == 0
    with pytest.raises(ValueError, match="needs a force export"):
        PearlPolicy.load(camera).context_features(np.zeros(3), np.zeros(3), np.zeros(3),
                                                  np.ones(6))
    for flag, word in (("--privileged-m", "F/T alone"), ("--ood", "sensor camera")):
        rc = cli.main([force, "--episodes", "1", "--quiet", flag], make_robot=make(ft_only))
        assert rc == 2 and word in capsys.readouterr().err, flag
    assert ft_only.calls["move"] == 0


@pytest.fixture(scope="module")
def distilled_export(tmp_path_factory):
    """A tiny force export distilled for a few steps from a random 'trained' agent."""
    env_config = EnvConfig(episode_length=8)
    pearl = PearlConfig(num_train_tasks=2, meta_batch=2, hidden=(16, 16), envs_per_task=1)
    tasks = np.array([[2e-3, -1e-3, 0.0], [-3e-3, 2e-3, 0.0]], np.float32)
    trainer = make_trainer(PegInHoleEnv(env_config), pearl, tasks)
    params = trainer.init(jax.random.PRNGKey(0)).params
    config = DistillConfig(samples=2 * 8, num_tasks=2, meta_batch=2, context_batch=4,
                           posterior_episodes=0, steps=5)
    agent, _, _ = distill(trainer, params, tasks, jax.random.PRNGKey(1), config)
    out = str(tmp_path_factory.mktemp("distilled") / "mp_force")
    export_params(agent, pearl, env_config, out, sensor="force", train_tasks=tasks)
    return out


@pytest.mark.slow
def test_deploy_cli_runs_a_distilled_force_export(distilled_export, tmp_path):
    """mjx-pih-deploy on a force export: the simulated robot without a camera, F/T only,
    every move through SafeRobot, no jax imported, the JSON written."""
    out = tmp_path / "deploy.json"
    code = ("import sys; from mjx_pih.deploy.cli import main\n"
            f"rc = main([{distilled_export!r}, '--tasks', 'train', '--episodes', '2', "
            f"'--steps', '12', '--quiet', '--out', {str(out)!r}])\n"
            "print('JAXFREE', not any(m == 'jax' or m.startswith(('jax.', 'flax', 'optax')) "
            "for m in sys.modules), rc)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, check=False, env={**os.environ, "MUJOCO_GL": "egl"})
    assert "JAXFREE True 0" in proc.stdout, proc.stdout + proc.stderr
    summary = json.loads(out.read_text())
    assert summary["sensor"] == "force" and summary["motion"] == "F/T"
    assert summary["robot_sensors"] == ["force"]  # made without a camera
    assert summary["detected_fraction"] is None and summary["m_agreement"] is None
    assert len(summary["per_episode"]) == 2 and summary["safety_stops"] == 0
    assert all(1 <= e["steps"] <= 12 for e in summary["per_episode"])


def test_cli_runs_a_force_export_on_another_robot(exports, tmp_path):
    """--robot: the independently written robot's own F/T drives the force export."""
    out = tmp_path / "deploy.json"
    robot = ["--robot", "_square_robot:SquareRobot", "--robot-option", "peg_mm=8",
             "--robot-option", "hole_mm=9", "--episodes", "2", "--steps", "5", "--quiet"]
    # distilled in MJX (no standing F/T offset there), it names no tare: a real sensor's
    # offset would go into f untared, so the robot's run must say how to tare
    assert cli.main([exports[0], *robot, "--out", str(out)]) == 2 and not out.exists()
    rc = cli.main([exports[0], *robot, "--ft-tare", "0", "--out", str(out)])
    assert rc == 0
    summary = json.loads(out.read_text())
    assert summary["sensor"] == "force" and summary["robot"] == "_square_robot:SquareRobot"
    assert summary["robot_geometry"]["peg_size_mm"] == 8
    assert len(summary["per_episode"]) == 2 and summary["safety_stops"] == 0
    assert all(1 <= e["steps"] <= 5 for e in summary["per_episode"])


def test_tare_removes_the_episodes_f_t_bias():
    """``SafeRobot.tare`` at the start pose: the offset is the episode's bias up to the noise
    of its readings' mean, later readings in free air are ~0, the force limit still sees the
    raw reading; bad counts are clear errors."""
    config = EnvConfig()
    robot = SimRobot(config, seed=3, render=False)
    robot.reset(np.zeros(3))
    robot.ft_bias = np.array([0.3, -0.2, 0.25, 0.01, -0.012, 0.008])  # well above the noise
    safe = SafeRobot(robot, np.full(3, 2 * MM), np.full(3, -0.05), np.full(3, 0.05))
    noise = np.repeat(np.asarray(config.ft_noise_std), 3)
    offset = safe.tare(25)
    assert np.all(np.abs(offset - robot.ft_bias) < 4 * noise / 5)
    safe.command(np.zeros(3))  # at rest in free air
    assert np.all(np.abs(safe.wrench) < 4 * noise)
    untared = SafeRobot(robot, np.full(3, 2 * MM), np.full(3, -0.05), np.full(3, 0.05))
    untared.command(np.zeros(3))
    assert np.all(np.abs(untared.wrench[3:] - robot.ft_bias[3:]) < 4 * noise[3:])
    with pytest.raises(ValueError, match="readings must be an integer >= 1"):
        safe.tare(0)


def test_cli_tares_as_the_export_says(agent, tmp_path, monkeypatch):
    """mjx-pih-deploy tares before every episode with the export's ``ft_tare`` (the setting
    its data was collected with), unless ``--ft-tare`` says otherwise; a bad value is a
    clear error, exit 2."""
    _, params = agent
    tasks = np.array([[1e-3, 1e-3, 0.0]])
    tared = str(tmp_path / "tared")
    export_params(params, PEARL, ENV, tared, sensor="force", train_tasks=tasks,
                  extra={"ft_tare": 4})
    calls = []
    original = SafeRobot.tare
    monkeypatch.setattr(SafeRobot, "tare", lambda self, n=10: calls.append(n) or original(self, n))
    for flags, expected in (([], 4), (["--ft-tare", "0"], 0)):
        out = tmp_path / f"deploy{len(flags)}.json"
        calls.clear()
        rc = cli.main([tared, "--episodes", "2", "--steps", "3", "--quiet", "--out", str(out)]
                      + flags)
        assert rc == 0
        assert json.loads(out.read_text())["ft_tare"] == expected
        assert calls == ([expected] * 2 if expected else [])  # one tare per episode start
    bad = str(tmp_path / "bad")
    export_params(params, PEARL, ENV, bad, sensor="force", train_tasks=tasks,
                  extra={"ft_tare": "ten"})
    assert cli.main([bad, "--episodes", "1", "--steps", "2", "--quiet"]) == 2
