"""Export + NumPy runner: parity with JAX, no jax at run time, bad exports, safety fuzz."""

import itertools
import json
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.deploy import export_format
from mjx_pih.deploy.robot import SafeRobot, SafetyStop
from mjx_pih.deploy.runner import Adapter, PearlPolicy
from mjx_pih.env_config import EnvConfig
from mjx_pih.export import export_params, load_export
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.context import context_size
from mjx_pih.pearl.networks import make_networks
from mjx_pih.pearl.posterior import product_of_gaussians

ENV = EnvConfig()
PEARL = PearlConfig()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    nets = make_networks(PEARL.latent_size, ENV.action_size)
    params = nets.init(jax.random.PRNGKey(0), ENV.obs_size, ENV.action_size,
                       context_size(ENV.obs_size, ENV.action_size))
    # Random-init last layers are tiny; scale them so the parity test sees real outputs.
    params = jax.tree.map(lambda x: x * 3.0, params)
    out = str(tmp_path_factory.mktemp("export") / "mp")
    manifest = export_params(params, PEARL, ENV, out)
    assert {layer["name"] for layer in manifest["layers"]} == set(np.load(
        os.path.join(out, export_format.PARAMS_FILE)).files)
    return nets, params, out, manifest


def test_parity_with_jax(exported):
    nets, params, out, _ = exported
    policy = PearlPolicy.load(out)
    rng = np.random.default_rng(0)
    n, obs, act = 30, ENV.obs_size, ENV.action_size
    o = rng.uniform(-5e-3, 5e-3, (n, obs))
    a = rng.uniform(-1, 1, (n, act))
    o2 = o + a * 2e-3
    m = rng.uniform(-4e-3, 4e-3, n)
    ctx = policy.context_features(o, a, o2, m)
    mean, var = policy.encode(ctx)
    j_mean, j_var = nets.encoder.apply(params["encoder"], jnp.asarray(ctx, jnp.float32))
    np.testing.assert_allclose(mean, j_mean, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(var, j_var, atol=1e-5, rtol=1e-5)
    post = policy.posterior(mean, var)
    j_post = product_of_gaussians(j_mean, j_var)
    np.testing.assert_allclose(post[0], j_post.mean, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(post[1], j_post.variance, atol=1e-5, rtol=1e-5)
    z = rng.normal(size=(n, PEARL.latent_size))
    j_act_mean, _ = nets.policy.apply(params["policy"], jnp.asarray(o * policy.obs_scale,
                                                                   jnp.float32),
                                      jnp.asarray(z, jnp.float32))
    np.testing.assert_allclose(policy.action(o, z), np.tanh(j_act_mean), atol=1e-5)
    assert np.std(policy.action(o, z)) > 1e-3  # not a trivially constant output


def test_load_export_gives_back_the_params_and_configs(exported):
    """load_export returns the trainer's params layout, leaf for leaf, and the configs."""
    _, params, out, _ = exported
    loaded, pearl, env_config = load_export(out)
    want = {"encoder": params["encoder"], "policy": params["policy"]}
    assert jax.tree.structure(loaded) == jax.tree.structure(want)
    for a, b in zip(jax.tree.leaves(loaded), jax.tree.leaves(want)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert pearl == PEARL and env_config == ENV


def test_sampled_action_parity(exported, tmp_path):
    """With the same noise ε, the runner's sampled action is tanh(μ + σ ε) of the JAX policy."""
    nets = exported[0]
    # Plain initial params: σ is of order 1 there (the fixture's scaled ones saturate tanh).
    params = nets.init(jax.random.PRNGKey(5), ENV.obs_size, ENV.action_size,
                       context_size(ENV.obs_size, ENV.action_size))
    export_params(params, PEARL, ENV, str(tmp_path / "plain"))
    policy = PearlPolicy.load(str(tmp_path / "plain"))
    rng = np.random.default_rng(4)
    o = rng.uniform(-5e-3, 5e-3, (20, ENV.obs_size))
    z = rng.normal(size=(20, PEARL.latent_size))
    got = policy.action(o, z, np.random.default_rng(9))
    eps = np.random.default_rng(9).standard_normal((20, ENV.action_size))
    mean, log_std = nets.policy.apply(params["policy"],
                                      jnp.asarray(o * policy.obs_scale, jnp.float32),
                                      jnp.asarray(z, jnp.float32))
    np.testing.assert_allclose(got, np.tanh(mean + np.exp(log_std) * eps), atol=1e-5)
    assert np.all(np.abs(got) <= 1.0)
    assert not np.allclose(got, policy.action(o, z), atol=1e-3)  # it is not the mean


def test_runner_imports_no_jax(exported):
    _, _, out, _ = exported
    code = ("import sys, numpy as np\n"
            "from mjx_pih.deploy.runner import PearlPolicy, Adapter\n"
            "from mjx_pih.deploy.robot import SafeRobot\n"
            f"p = PearlPolicy.load({out!r})\n"
            "ad = Adapter(p, 'single')\n"
            "a = ad.act(np.zeros(p.obs_size)); ad.observe(np.zeros(3), a, np.zeros(3), 0.0, False)\n"
            "print('JAXFREE', not any(m == 'jax' or m.startswith(('jax.', 'flax', 'optax', "
            "'mujoco.mjx')) for m in sys.modules))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=True)
    assert "JAXFREE True" in proc.stdout, proc.stdout + proc.stderr


def test_adapter_modes_update_at_stated_moments(exported):
    _, _, out, _ = exported
    policy = PearlPolicy.load(out)
    for mode, expected in (("single", 5), ("trajectory", 2)):
        ad = Adapter(policy, mode)
        for t in range(5):
            o = np.full(3, 1e-3 * t)
            ad.observe(o, ad.act(o), o, 1e-3, episode_ended=t in (1, 4))
        assert ad.updates == expected


def test_prior_segments_redraw_z_in_the_first_trajectory_only(exported):
    """``prior_segment=2``: the z ~ prior of the first trajectory is redrawn after moves 2 and
    4 (still from the prior: no posterior update), and never after that trajectory ended."""
    _, _, out, _ = exported
    policy = PearlPolicy.load(out)
    ad = Adapter(policy, "trajectory", seed=3, prior_segment=2)
    o = np.full(3, 1e-3)
    zs = [ad.z.copy()]
    for t in range(8):
        ad.observe(o, ad.act(o), o, 1e-3, episode_ended=t == 4)
        zs.append(ad.z.copy())
    changed = [not np.array_equal(a, b) for a, b in itertools.pairwise(zs)]
    # after moves 1..8: redraws after 2 and 4, the posterior's z after 5 (the end), then none
    assert changed == [False, True, False, True, True, False, False, False]
    assert ad.updates == 1 and ad.prior_moves == 4
    for bad, mode in ((0, "trajectory"), (True, "trajectory"), (2, "single")):
        with pytest.raises(ValueError, match="prior_segment"):
            Adapter(policy, mode, prior_segment=bad)


def test_uninformative_transitions_stay_out_of_the_context(exported):
    _, _, out, _ = exported
    policy = PearlPolicy.load(out)
    o = np.full(3, 1e-3)
    a = np.array([0.5, -0.5, 0.1])
    full, skipping = Adapter(policy, "single"), Adapter(policy, "single")
    full.observe(o, a, o, 2e-3, False)
    for ad in (full, skipping):  # skipping sees the same informative one, after a skipped one
        ad.observe(o, -a, o, 0.0, False, informative=ad is full)
    skipping.observe(o, a, o, 2e-3, False)
    assert len(full.factor_means) == 2 and len(skipping.factor_means) == 1
    assert skipping.updates == 2  # the posterior is recomputed after the skipped step too
    alone = Adapter(policy, "single")
    alone.observe(o, a, o, 2e-3, False)
    np.testing.assert_allclose(skipping.mean, alone.mean)
    assert not np.allclose(full.mean, alone.mean)
    nothing = Adapter(policy, "single")
    nothing.observe(o, a, o, 2e-3, True, informative=False)
    np.testing.assert_array_equal(nothing.mean, np.zeros(policy.latent_size))  # the prior
    np.testing.assert_array_equal(nothing.variance, np.ones(policy.latent_size))


class CountingRobot:
    def __init__(self, pose=(0.0, 0.0, 0.01)):
        self.p = np.asarray(pose, float)
        self.moves = []
        self.stopped = False
        self.force = np.zeros(6)

    def read_pose(self):
        return self.p.copy()

    def move(self, delta):
        self.moves.append(np.asarray(delta))
        self.p = self.p + delta

    def read_wrench(self):
        return self.force

    def grab_image(self):
        return np.zeros((4, 4, 3), np.uint8)

    def stop(self):
        self.stopped = True


def _corrupt(src, dst, how):
    shutil.copytree(src, dst)
    params = os.path.join(dst, export_format.PARAMS_FILE)
    manifest_path = os.path.join(dst, export_format.MANIFEST_FILE)
    with open(manifest_path) as f:
        manifest = json.load(f)
    arrays = dict(np.load(params))
    name = min(arrays)
    if how == "missing":
        os.remove(params)
    elif how == "shape":
        manifest["layers"][0]["shape"] = [1, 2, 3]
    elif how == "tampered":
        arrays[name] = arrays[name] + 1e-3
        np.savez(params, **arrays)
    elif how == "version":
        manifest["format_version"] = 99
    elif how == "pickle":
        with open(params, "wb") as f:
            np.save(f, np.array([{"evil": 1}], dtype=object), allow_pickle=True)
    elif how == "nan":
        arrays[name] = arrays[name] * np.nan
        np.savez(params, **arrays)
        manifest["layers"][0]["sha256"] = export_format.sha256(arrays[name].astype(np.float32))
        # re-signed, as a careless tool would: the weights themselves are then refused
        manifest["manifest_sha256"] = export_format.manifest_digest(manifest)
    with open(manifest_path, "w") as f:
        json.dump(manifest, f)


@pytest.mark.parametrize("how, message", [
    ("missing", "missing"), ("shape", "shape"), ("tampered", "checksum"),
    ("version", "format version"), ("pickle", "pickle|plain"), ("nan", "NaN"),
])
def test_bad_exports_refused_before_any_move(exported, tmp_path, how, message):
    _, _, out, _ = exported
    bad = str(tmp_path / how)
    _corrupt(out, bad, how)
    robot = CountingRobot()
    with pytest.raises(export_format.ExportError, match=message):
        PearlPolicy.load(bad)  # the runner loads before it ever commands the robot
    assert robot.moves == []


def _safe(robot):
    low, high = [-0.06, -0.06, -0.01], [0.06, 0.06, 0.03]
    return SafeRobot(robot, [2e-3] * 3, low, high, force_limit=20.0), np.array(low), np.array(high)


def test_fuzz_commands_stay_in_bounds():
    rng = np.random.default_rng(0)
    robot = CountingRobot()
    safe, low, high = _safe(robot)
    for _ in range(2000):
        kind = rng.integers(0, 3)
        action = (rng.uniform(-1, 1, 3) if kind == 0 else
                  np.sign(rng.normal(size=3)) * (1.0 if kind == 1 else 1.0 - 1e-9))
        delta = safe.command(action)
        assert np.all(np.abs(delta) <= 2e-3 + 1e-12)
        assert np.all(robot.p >= low - 1e-12) and np.all(robot.p <= high + 1e-12)
    for bad in ([np.nan, 0, 0], [np.inf, 0, 0], [1e9, 0, 0], [-1.5, 0, 0]):
        before = len(robot.moves)
        with pytest.raises(SafetyStop):
            safe.command(np.array(bad, float))
        assert len(robot.moves) == before and robot.stopped


def test_force_limit_and_workspace_stop():
    robot = CountingRobot()
    safe, _, _ = _safe(robot)
    robot.force = np.array([0.0, 0.0, 25.0, 0, 0, 0])
    with pytest.raises(SafetyStop, match="force"):
        safe.command(np.zeros(3))
    robot = CountingRobot(pose=(0.5, 0.0, 0.0))
    safe, _, _ = _safe(robot)
    with pytest.raises(SafetyStop, match="workspace"):
        safe.command(np.zeros(3))
    assert robot.moves == []


def test_orientation_export_scales_each_input_by_its_step(tmp_path):
    """Format 2: one obs scale per dimension, the trainer's; the runner uses them."""
    from mjx_pih.pearl.train import input_scales

    env, pearl = EnvConfig(variant="orientation"), PearlConfig(latent_size=5)
    nets = make_networks(pearl.latent_size, env.action_size)
    params = nets.init(jax.random.PRNGKey(1), env.obs_size, env.action_size,
                       context_size(env.obs_size, env.action_size))
    out = str(tmp_path / "yaw")
    export_params(params, pearl, env, out)
    policy = PearlPolicy.load(out)
    expected = input_scales(env.obs_units, env.max_step_mm * 1e-3, pearl)["obs"]
    np.testing.assert_allclose(policy.obs_scale, expected, rtol=1e-6)
    assert policy.obs_scale[3] == pytest.approx(180 / (2 * np.pi))  # 1 / 2° in radians
    o = np.array([1e-3, -2e-3, 5e-3, np.deg2rad(10.0)])
    z = np.linspace(-1, 1, pearl.latent_size)
    j_mean, _ = nets.policy.apply(params["policy"], jnp.asarray(o * expected, jnp.float32),
                                  jnp.asarray(z, jnp.float32))
    np.testing.assert_allclose(policy.action(o, z), np.tanh(np.asarray(j_mean)), atol=1e-5)


def test_format_1_export_reads_with_its_one_scale(exported, tmp_path):
    """A version-1 export (one obs_scale for all dimensions) reads as what it trained with."""
    _, _, out, _ = exported
    old = str(tmp_path / "v1")
    shutil.copytree(out, old)
    path = os.path.join(old, export_format.MANIFEST_FILE)
    with open(path) as f:
        manifest = json.load(f)
    manifest.update(format_version=1, obs_scale=500.0)
    with open(path, "w") as f:
        json.dump(manifest, f)
    with pytest.raises(export_format.ExportError, match="not covered by a checksum"):
        PearlPolicy.load(old)  # unsigned: the robot's loader refuses it by default
    policy = PearlPolicy.load(old, allow_unsigned=True)
    np.testing.assert_allclose(policy.obs_scale, [500.0] * ENV.obs_size)
    assert policy.manifest["upgraded_from_version"] == 1
    manifest["obs_scale"] = "500"
    with open(path, "w") as f:
        json.dump(manifest, f)
    with pytest.raises(export_format.ExportError, match="obs_scale must be a number"):
        PearlPolicy.load(old, allow_unsigned=True)


@pytest.mark.parametrize("variant", ["OP", "MP"])
def test_runner_context_is_the_trainers_context(variant, tmp_path):
    """The runner's (o, a, o′, r|m) and policy input are the trainer's own
    (``context.context_features`` at ``train.input_scales``), per dimension with yaw: OP's
    signal r, MP's m, each dimension at its own scale."""
    from mjx_pih.env import PegInHoleEnv
    from mjx_pih.pearl.context import Transition, context_features
    from mjx_pih.pearl.train import input_scales

    env_config = EnvConfig(variant="orientation")
    pearl = PearlConfig(variant=variant, latent_size=5)
    env = PegInHoleEnv(env_config)
    nets = make_networks(pearl.latent_size, env.action_size)
    params = nets.init(jax.random.PRNGKey(1), env.observation_size, env.action_size,
                       context_size(env.observation_size, env.action_size))
    export_params(params, pearl, env_config, str(tmp_path / "e"))
    policy = PearlPolicy.load(str(tmp_path / "e"))
    scales = input_scales(env.obs_units, env.unit, pearl)
    assert len(set(np.round(scales["obs"], 6))) > 1  # yaw's scale is not the position's
    rng = np.random.default_rng(2)
    n, size = 20, env.observation_size
    t = Transition(obs=rng.uniform(-5e-3, 5e-3, (n, size)), action=rng.uniform(-1, 1, (n, size)),
                   reward=rng.uniform(-9e-3, 0, n), motion=rng.uniform(-2e-3, 2e-3, n),
                   next_obs=rng.uniform(-5e-3, 5e-3, (n, size)), done=np.zeros(n))
    signal = t.reward if variant == "OP" else t.motion
    want = context_features(variant, jax.tree.map(jnp.asarray, t), scales["obs"],
                            scales["signal"])
    np.testing.assert_allclose(policy.context_features(t.obs, t.action, t.next_obs, signal),
                               want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(policy.obs_scale, scales["obs"], rtol=1e-6)
