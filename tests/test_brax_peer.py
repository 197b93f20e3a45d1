"""benchmarks/brax_sac_peer.py: a bad --env-set answers before any compile; the contact
fractions tell a near-random policy from one that slides on the plate."""

import jax
import jax.numpy as jnp
import pytest

from benchmarks import brax_sac_peer
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv
from mjx_pih.env_config import EnvConfig


@pytest.mark.parametrize("item, message", [
    ("start_height_mm=-1", "start_height_mm must be > 0"),
    ("no_such_field=1", "no_such_field"),
])
def test_bad_env_set_exits_2_naming_the_field(item, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        brax_sac_peer.main(["--env-set", item, "--out", "/nonexistent/x.json"])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_pressing_env_keeps_random_actions_on_the_plate():
    tasks = jnp.asarray(tasks_lib.training_tasks(EnvConfig(), 8, seed=1))
    plain = brax_sac_peer.contact_fractions(PegInHoleEnv(EnvConfig()), tasks,
                                            jax.random.PRNGKey(0))
    pressing = brax_sac_peer.contact_fractions(brax_sac_peer.PressingEnv(EnvConfig()), tasks,
                                               jax.random.PRNGKey(0))
    # From 10 mm, 50 uniform random 2 mm steps seldom reach the plate; the spiral goes down
    # in 5 steps and then slides on it; pressing random actions go down in about 10.
    assert plain["random_actions"] < 0.1, plain
    assert plain["spiral_search"] > 0.5, plain
    assert pressing["random_actions"] > 0.5, pressing
