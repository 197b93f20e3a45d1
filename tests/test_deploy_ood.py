"""OOD latent ascent on the robot side: the NumPy adapter against the JAX rounds, the
``mjx-pih-deploy --ood`` settings checks, and a trial on the simulated robot within bounds."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.deploy import cli
from mjx_pih.deploy.ood import OODAdapter
from mjx_pih.deploy.robot import SafeRobot
from mjx_pih.deploy.runner import PearlPolicy
from mjx_pih.deploy.session import run_trial, setup_from_manifest
from mjx_pih.env_config import EnvConfig
from mjx_pih.export import export_params, load_export
from mjx_pih.ood_config import OODConfig
from mjx_pih.pearl import ood
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.context import context_size
from mjx_pih.pearl.networks import make_networks
from mjx_pih.pearl.posterior import product_of_gaussians

MM = 1e-3
ENV = EnvConfig()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    pearl = PearlConfig(hidden=(32, 32))
    nets = make_networks(pearl.latent_size, ENV.action_size, pearl.hidden)
    params = nets.init(jax.random.PRNGKey(0), ENV.obs_size, ENV.action_size,
                       context_size(ENV.obs_size, ENV.action_size))
    out = str(tmp_path_factory.mktemp("export") / "mp")
    export_params(params, pearl, ENV, out)
    return out, nets


@pytest.mark.parametrize("context, form, decay", [
    ("round", "density", 1.0), ("sampled", "normalised", 1.0), ("explored", "log", 1.0),
    ("round", "normalised", 0.1)])
def test_adapter_follows_the_jax_rounds_on_its_own_samples(exported, context, form, decay):
    out, nets = exported
    policy = PearlPolicy.load(out)
    config = OODConfig(samples=4, grad_steps=3, learning_rate=1e-2, step_budget=3 + 2 * 4,
                       posterior_context=context, prob_form=form, alpha_2=0.5,
                       alpha_2_decay=decay)
    adapter = OODAdapter(policy, config, explore_steps=3, seed=0)
    rng = np.random.default_rng(0)
    contexts, zs, ms = [], [], []
    for _ in range(3 + 2 * 4):
        obs, nxt = rng.normal(size=3) * 2 * MM, rng.normal(size=3) * 2 * MM
        action = adapter.act(obs)
        m = float(rng.uniform(-3, 3)) * MM
        contexts.append(policy.context_features(obs, action, nxt, m))
        zs.append(adapter.z.copy())
        ms.append(m * policy.signal_scale)
        adapter.observe(obs, action, nxt, m, episode_ended=False)
    assert adapter.updates == 3 and len(adapter.mean_path) == 3
    np.testing.assert_array_equal(zs[0], zs[2])  # exploration acts on one z ~ prior
    assert not np.allclose(zs[3], zs[4])  # rounds draw a fresh z every step
    contexts, zs, ms = map(np.asarray, (contexts, zs, ms))
    with jax.enable_x64(True):
        params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), load_export(out)[0])
        encoder = params["encoder"]
        post = product_of_gaussians(*nets.encoder.apply(encoder, contexts[:3]))
        path = [np.asarray(post.mean)]
        opt = ood.optimizer(config).init(encoder)
        sampled = contexts[:3]  # the context of the posterior the round's zₙ came from
        for r in range(2):
            rows = slice(3 + 4 * r, 3 + 4 * (r + 1))
            loss_ctx = contexts[rows] if context == "round" else sampled
            sampled = sampled if context == "explored" else contexts[rows]
            weights = ood.round_weights(ood.weights_of(config), r)  # as the jitted loop's
            encoder, opt, post, _ = ood.round_update(
                nets.encoder.apply, config, encoder, opt, loss_ctx, zs[rows], ms[rows],
                jnp.asarray(path[-1]), next_context=sampled, weights=weights)
            path.append(np.asarray(post.mean))
    np.testing.assert_allclose(np.asarray(adapter.mean_path), np.asarray(path), rtol=1e-6,
                               atol=1e-9)
    assert not np.allclose(path[1], path[2])


class NoRobot:
    """Stands in for SimRobot: a bad setting must be refused before one is made."""

    made = 0

    def __init__(self, *args, **kwargs):
        NoRobot.made += 1
        raise AssertionError("a robot was made despite a bad OOD setting")


@pytest.mark.parametrize("flags, message", [
    (["--ood-samples", "0"], "OODConfig.samples"),
    (["--ood-alphas", "1", "0", "1"], "OODConfig.alpha_2"),
    (["--ood-lr", "-1"], "OODConfig.learning_rate"),
    (["--ood-alpha-2-decay", "0"], "OODConfig.alpha_2_decay"),
    (["--ood-grad-steps", "0"], "OODConfig.grad_steps"),
    (["--steps", "60"], "step_budget"),
    (["--ood-radius-mm", "80"], "radii"),
])
def test_bad_ood_settings_refused_before_any_move(exported, monkeypatch, capsys, flags,
                                                  message):
    out, _ = exported
    from mjx_pih.deploy import sim_robot

    monkeypatch.setattr(sim_robot, "SimRobot", NoRobot)
    assert cli.main([out, "--ood", "--quiet", *flags]) == 2
    assert message in capsys.readouterr().err
    assert NoRobot.made == 0


def test_an_op_export_is_refused_by_the_adapter_and_before_any_move(tmp_path, monkeypatch,
                                                                    capsys):
    variant = "OP"  # its context holds the sparse reward; MP's and MR's hold m
    pearl = PearlConfig(hidden=(8,), variant=variant)
    nets = make_networks(pearl.latent_size, ENV.action_size, pearl.hidden)
    params = nets.init(jax.random.PRNGKey(0), ENV.obs_size, ENV.action_size,
                       context_size(ENV.obs_size, ENV.action_size))
    out = str(tmp_path / variant)
    export_params(params, pearl, ENV, out)
    with pytest.raises(ValueError, match="OP export"):
        OODAdapter(PearlPolicy.load(out), OODConfig(), explore_steps=3)
    from mjx_pih.deploy import sim_robot

    monkeypatch.setattr(sim_robot, "SimRobot", NoRobot)
    assert cli.main([out, "--ood", "--quiet"]) == 2
    assert f"got variant {variant}" in capsys.readouterr().err
    assert NoRobot.made == 0


class RecordingRobot:
    """Passes through to a robot and records every pose it reaches."""

    def __init__(self, robot):
        self.robot, self.poses = robot, []

    def move(self, delta):
        self.robot.move(delta)
        self.poses.append(self.robot.read_pose())

    def __getattr__(self, name):
        return getattr(self.robot, name)


@pytest.mark.slow
def test_ood_trial_on_the_simulated_robot_stays_in_bounds(exported):
    out, _ = exported
    from mjx_pih.deploy.sim_robot import SimRobot

    policy = PearlPolicy.load(out)
    manifest = policy.manifest
    sim = SimRobot(ENV, seed=0)
    sim.reset(np.array([20 * MM, -10 * MM, 0.0]))
    robot = RecordingRobot(sim)
    safe = SafeRobot(robot, manifest["step_bound"], manifest["workspace_low"],
                     manifest["workspace_high"])
    setup = setup_from_manifest(manifest)
    config = OODConfig(samples=20, grad_steps=2, step_budget=setup.episode_length + 40)
    adapter = OODAdapter(policy, config, setup.episode_length, seed=0)
    result = run_trial(policy, safe, setup, "single", config.step_budget, adapter=adapter)
    assert result.steps == config.step_budget or result.success
    poses = np.asarray(robot.poses)
    assert len(poses) >= result.steps
    assert np.all(poses >= np.asarray(manifest["workspace_low"]) - 1e-9)
    assert np.all(poses <= np.asarray(manifest["workspace_high"]) + 1e-9)
    assert adapter.updates == 1 + min(2, (result.steps - setup.episode_length) // 20)


@pytest.mark.slow
def test_deploy_cli_ood_runs_without_jax(exported, tmp_path):
    out, _ = exported
    summary_path = tmp_path / "ood.json"
    code = ("import sys; from mjx_pih.deploy.cli import main\n"
            f"rc = main([{out!r}, '--ood', '--ood-radius-mm', '20', '--episodes', '1', "
            f"'--steps', '90', '--ood-samples', '20', '--ood-grad-steps', '2', '--quiet', "
            f"'--ood-prob-form', 'normalised', '--ood-posterior-context', 'explored', "
            f"'--out', {str(summary_path)!r}])\n"
            "print('JAXFREE', not any(m == 'jax' or m.startswith(('jax.', 'flax', 'optax')) "
            "for m in sys.modules), rc)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, check=False, env={**os.environ, "MUJOCO_GL": "egl"})
    assert "JAXFREE True 0" in proc.stdout, proc.stdout + proc.stderr
    summary = json.loads(summary_path.read_text())
    assert summary["ood"]["radius_mm"] == 20.0 and summary["ood"]["samples"] == 20
    assert (summary["ood"]["prob_form"], summary["ood"]["posterior_context"]) == (
        "normalised", "explored")
    assert summary["safety_stops"] == 0
    episode = summary["per_episode"][0]
    np.testing.assert_allclose(np.linalg.norm(episode["task_mm"]), 20.0, rtol=1e-5)
    assert len(episode["posterior_mean_path"]) == episode["posterior_updates"] >= 1
