"""FIELD=VALUE overrides: typed by the field, nested through dots, bad input named."""

import pytest

from mjx_pih import overrides
from mjx_pih.env_config import EnvConfig
from mjx_pih.pearl.config import PearlConfig, preset


def test_values_take_their_fields_types():
    config = overrides.apply(preset("smoke"), [
        "kl_weight=0.01", "grad_steps=50", "use_context=false", "hidden=64,64",
        "motion_source=camera", "context_mix=1:1:2", "concurrent_collection=yes"])
    assert config.kl_weight == 0.01 and isinstance(config.kl_weight, float)
    assert config.grad_steps == 50 and isinstance(config.grad_steps, int)
    assert config.use_context is False and config.concurrent_collection is True
    assert config.hidden == (64, 64) and config.motion_source == "camera"
    assert config.context_mix == (0.25, 0.25, 0.5)
    assert overrides.changed(preset("smoke"), config) == {
        "kl_weight": 0.01, "grad_steps": 50, "use_context": False, "hidden": (64, 64),
        "motion_source": "camera", "context_mix": (0.25, 0.25, 0.5),
        "concurrent_collection": True}


def test_nested_fields_through_dots():
    env = overrides.apply(EnvConfig(), ["camera.pixel_noise_px=1.5", "variant=orientation",
                                        "contact_solref=0.005,1"])
    assert env.camera.pixel_noise_px == 1.5 and env.orientation
    assert env.contact_solref == (0.005, 1.0)
    assert overrides.changed(EnvConfig(), env)["camera.pixel_noise_px"] == 1.5


@pytest.mark.parametrize("items, message", [
    (["kl_wieght=0.1"], "unknown PearlConfig field 'kl_wieght'; did you mean kl_weight"),
    (["grad_steps=ten"], "grad_steps takes int"),
    (["grad_steps=1.5"], "grad_steps takes int"),
    (["use_context=maybe"], "use_context takes true or false"),
    (["kl_weight"], "FIELD=VALUE"),
    (["=3"], "FIELD=VALUE"),
    (["seed=1", "seed=2"], "set twice"),
    (["grad_steps=0"], "grad_steps must be an integer >= 1"),
    (["variant=XX"], "unknown variant"),
    (["kl_weight.x=1"], "has no fields"),
])
def test_bad_overrides_are_named(items, message):
    with pytest.raises(ValueError, match=message):
        overrides.apply(PearlConfig(), items)


def test_a_group_is_not_one_value():
    with pytest.raises(ValueError, match="camera is a group"):
        overrides.apply(EnvConfig(), ["camera=1"])


def test_train_cli_sets_any_config_field():
    """The README's recipes: fields over the preset, an env field, a time cap."""
    from train.cli import parse_args

    args, config = parse_args(["--preset", "smoke", "--set", "grad_steps=50",
                               "motion_source=camera", "--env-set", "yaw_reward=false",
                               "camera.pixel_noise_px=1", "--env-variant", "orientation",
                               "--max-train-s", "60"])
    assert config.grad_steps == 50 and config.motion_source == "camera"
    assert config.latent_size == 5 and config.iterations == preset("smoke").iterations
    assert args.env_config.orientation and args.env_config.yaw_reward is False
    assert args.env_config.camera.pixel_noise_px == 1.0 and args.max_train_s == 60.0


@pytest.mark.parametrize("items, message", [
    (["camera.mount_offset_mm=0,0"], "mount_offset_mm takes 3 values, got 2"),
    (["camera.focal_px=250"], "focal_px takes 2 values, got 1"),
    (["ft_noise_std=0.1"], "ft_noise_std takes 2 values, got 1"),
])
def test_a_fixed_length_field_takes_its_number_of_values(items, message):
    with pytest.raises(ValueError, match=message):
        overrides.apply(EnvConfig(), items)
    assert overrides.apply(PearlConfig(), ["hidden=8,8,8,8"]).hidden == (8, 8, 8, 8)


def test_a_mix_summing_to_one_loads_back_as_stored():
    """A resume compares the stored config with the given one exactly: normalising a mix
    twice must not move it (0.7:0.2:0.1 used to come back 0.19999999999999998)."""
    import dataclasses

    given = overrides.apply(PearlConfig(), ["context_sampling=mixed",
                                            "context_mix=0.7:0.2:0.1"])
    assert given.context_mix == (0.7, 0.2, 0.1)
    again = dataclasses.replace(given, context_mix=list(given.context_mix))
    assert again.context_mix == given.context_mix


@pytest.mark.parametrize("item, flag", [("variant=OP", "--variant"), ("seed=5", "--seed")])
def test_train_cli_refuses_what_a_flag_sets(item, flag, capsys):
    """--set variant / seed would train one thing and name the run dir and result another."""
    from train.cli import parse_args

    with pytest.raises(SystemExit):
        parse_args(["--preset", "smoke", "--set", item])
    assert f"with {flag}" in capsys.readouterr().err
