"""A force export: the F/T encoder with its f scale in the signed manifest, NumPy parity on
(o, a, o′, f), and every way to get a force label without an F/T encoder refused."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_pih.deploy import export_format
from mjx_pih.deploy.runner import PearlPolicy
from mjx_pih.env_config import EnvConfig
from mjx_pih.export import export_params, export_run, load_export
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.context import context_size
from mjx_pih.pearl.distill import init_student, with_force_encoder
from mjx_pih.pearl.force_context import FORCE_ENCODER, ForceContext, force_features, force_scale
from mjx_pih.pearl.networks import make_networks
from mjx_pih.pearl.train import input_scales

ENV = EnvConfig()
PEARL = PearlConfig(hidden=(32, 32))


@pytest.fixture(scope="module")
def agent():
    nets = make_networks(PEARL.latent_size, ENV.action_size, PEARL.hidden)
    params = nets.init(jax.random.PRNGKey(0), ENV.obs_size, ENV.action_size,
                       context_size(ENV.obs_size, ENV.action_size))
    student = init_student(jax.random.PRNGKey(1), nets.encoder, ENV.obs_size, ENV.action_size)
    # Random-init last layers are tiny; scale them so the parity test sees real outputs.
    student = jax.tree.map(lambda x: x * 3.0, student)
    return nets, with_force_encoder(params, student)


@pytest.fixture(scope="module")
def force_export(agent, tmp_path_factory):
    _, params = agent
    out = str(tmp_path_factory.mktemp("export") / "force")
    manifest = export_params(params, PEARL, ENV, out, sensor="force")
    return out, manifest


def test_force_export_carries_the_ft_encoder_and_its_scale(agent, force_export):
    _, params = agent
    out, manifest = force_export
    assert manifest["sensor"] == "force"
    np.testing.assert_allclose(manifest[export_format.FORCE_SCALE_FIELD], force_scale(ENV))
    shapes = {layer["name"]: layer["shape"] for layer in manifest["layers"]}
    assert shapes["encoder/params/MLP_0/Dense_0/kernel"][0] == 2 * 3 + 3 + 6
    loaded, _, _ = load_export(out)
    assert "encoder" not in loaded
    jax.tree.map(np.testing.assert_array_equal, jax.tree.map(np.asarray, params[FORCE_ENCODER]),
                 jax.tree.map(np.asarray, loaded[FORCE_ENCODER]))


def test_numpy_runner_matches_jax_on_the_force_context(agent, force_export):
    nets, params = agent
    policy = PearlPolicy.load(force_export[0])
    rng = np.random.default_rng(0)
    n = 30
    o = rng.uniform(-5e-3, 5e-3, (n, 3))
    a = rng.uniform(-1, 1, (n, 3))
    o2 = o + a * 2e-3
    f = np.concatenate([rng.normal(0, 1.0, (n, 3)), rng.normal(0, 0.01, (n, 3))], axis=1)
    mean, var = policy.encode(policy.context_features(o, a, o2, f))
    obs_scale = input_scales(ENV.obs_units, ENV.max_step_mm * 1e-3, PEARL)["obs"]
    c = ForceContext(*(jnp.asarray(x, jnp.float32) for x in (o, a, f, o2)))
    j_mean, j_var = nets.encoder.apply(params[FORCE_ENCODER],
                                       force_features(c, obs_scale, force_scale(ENV)))
    np.testing.assert_allclose(mean, j_mean, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(var, j_var, atol=1e-5, rtol=1e-5)
    assert np.std(mean) > 1e-3  # not a trivially constant output
    with pytest.raises(ValueError, match="F/T reading"):
        policy.context_features(o, a, o2, f[:, 0])  # a scalar m given to a force export


def test_force_without_an_ft_encoder_is_refused(agent, tmp_path):
    _, params = agent
    m_only = {k: v for k, v in params.items() if k != FORCE_ENCODER}
    with pytest.raises(ValueError, match="force_encoder"):
        export_params(m_only, PEARL, ENV, str(tmp_path / "x"), sensor="force")
    with pytest.raises(ValueError, match="force_encoder"):
        export_run(str(tmp_path / "no_run"), str(tmp_path / "y"), sensor="force")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_cli_refuses_sensor_force(tmp_path, capsys):
    from train.export_cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--run-dir", str(tmp_path), "--out", str(tmp_path / "out"), "--sensor", "force"])
    assert exit_info.value.code == 2
    assert "F/T encoder" in capsys.readouterr().err


def test_manifest_force_scale_is_validated(force_export, agent, tmp_path):
    _, manifest = force_export
    export_format.validate(manifest)
    wrong = list(manifest[export_format.FORCE_SCALE_FIELD])
    wrong[4] *= 2
    with pytest.raises(export_format.ExportError, match=r"force_scale\[4\]"):
        export_format.validate({**manifest, export_format.FORCE_SCALE_FIELD: wrong})
    with pytest.raises(export_format.ExportError, match="force_scale"):
        export_format.validate({k: v for k, v in manifest.items()
                                if k != export_format.FORCE_SCALE_FIELD})
    with pytest.raises(export_format.ExportError, match="force_scale"):
        export_format.validate({**manifest, export_format.FORCE_SCALE_FIELD: [1.0] * 5})
    _, params = agent
    camera = export_params(params, PEARL, ENV, str(tmp_path / "camera"))
    assert export_format.FORCE_SCALE_FIELD not in camera
    with pytest.raises(export_format.ExportError, match="belongs to a force export"):
        export_format.validate({**camera,
                                export_format.FORCE_SCALE_FIELD: manifest["force_scale"]})
    # A camera label on the F/T encoder's weights: the runner refuses the shapes.
    arrays, _ = export_format.read(force_export[0])
    relabelled = {k: v for k, v in manifest.items() if k != export_format.FORCE_SCALE_FIELD}
    with pytest.raises(export_format.ExportError, match="encoder shapes"):
        PearlPolicy(arrays, {**relabelled, "sensor": "camera"})


def test_runner_matches_the_distillation_trainers_own_features(tmp_path):
    """The NumPy runner's force context equals the one the distillation trains on
    (``distill.trainer_features`` over a trainer's scales), for an env of other step sizes
    and yaw: the export's scales come from the same configs as the trainer's, not a copy."""
    from mjx_pih.env import PegInHoleEnv
    from mjx_pih.pearl.distill import trainer_features
    from mjx_pih.pearl.train import make_trainer

    env_config = EnvConfig(variant="orientation", max_step_mm=1.5, max_yaw_step_deg=3.0)
    env = PegInHoleEnv(env_config)
    pearl = PearlConfig(num_train_tasks=2, meta_batch=2, hidden=(16, 16), envs_per_task=1)
    trainer = make_trainer(env, pearl, np.zeros((2, 3), np.float32))
    params = trainer.init(jax.random.PRNGKey(0)).params
    student = jax.tree.map(lambda x: x * 3.0, init_student(
        jax.random.PRNGKey(1), trainer.networks.encoder, env.observation_size,
        env.action_size))
    out = str(tmp_path / "force")
    export_params(with_force_encoder(params, student), pearl, env_config, out, sensor="force")
    policy = PearlPolicy.load(out)
    rng = np.random.default_rng(1)
    n = 20
    o = np.concatenate([rng.uniform(-5e-3, 5e-3, (n, 3)), rng.uniform(-0.2, 0.2, (n, 1))], 1)
    a = rng.uniform(-1, 1, (n, 4))
    o2 = o + a * np.array([1.5e-3] * 3 + [np.deg2rad(3.0)])
    f = np.concatenate([rng.normal(0, 1.0, (n, 3)), rng.normal(0, 0.01, (n, 3))], axis=1)
    mean, var = policy.encode(policy.context_features(o, a, o2, f))
    _, student_features = trainer_features(trainer)
    c = ForceContext(*(jnp.asarray(x, jnp.float32) for x in (o, a, f, o2)))
    j_mean, j_var = trainer.networks.encoder.apply(student, student_features(c))
    np.testing.assert_allclose(mean, j_mean, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(var, j_var, atol=1e-5, rtol=1e-5)
    assert np.std(mean) > 1e-3
