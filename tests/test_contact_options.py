"""Contact and backend options of EnvConfig: validation, the scene they build, their facts."""

import json

import mujoco
import numpy as np
import pytest

from benchmarks import contact_options, env_throughput
from mjx_pih.env import BackendUnavailable, PegInHoleEnv, warp_missing
from mjx_pih.env_config import EnvConfig
from mjx_pih.scene import cpsh_model


@pytest.mark.parametrize("kwargs, message", [
    ({"mjx_impl": "cuda"}, "mjx_impl"),
    ({"peg_collision": "mesh"}, "peg_collision"),
    ({"integrator": "implicit"}, "integrator"),
    ({"solver": "pgs"}, "solver"),
    ({"cone": "round"}, "cone"),
    ({"max_contact_points": -1}, "max_contact_points"),
    ({"max_contact_points": 2.5}, "max_contact_points"),
    ({"corner_radius_mm": 5.0}, "corner_radius_mm"),
    ({"warp_naconmax": 0}, "warp_naconmax"),
])
def test_bad_option_raises_naming_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        EnvConfig(**kwargs)


def _colliding(model):
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(model.ngeom)
            if model.geom_contype[g] or model.geom_conaffinity[g]]


def test_default_scene_keeps_its_physics_options():
    model = cpsh_model(EnvConfig())
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert model.nnumeric == 0  # no contact cap
    assert _colliding(model) == ["wall_xp", "wall_xn", "wall_yp", "wall_yn", "peg"]


def test_option_fields_reach_the_model():
    config = EnvConfig(integrator="euler", solver="cg", cone="elliptic", max_contact_points=8)
    model = cpsh_model(config)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert model.opt.solver == mujoco.mjtSolver.mjSOL_CG
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    numeric = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, "max_contact_points")
    assert model.numeric_data[model.numeric_adr[numeric]] == 8


def test_large_corner_spheres_chamfer_the_peg():
    """0.5 mm corner spheres let a peg 0.9 mm off the axis slide in (the box: 0.6 mm)."""
    box = contact_options.classic_facts(EnvConfig())
    rounded = contact_options.classic_facts(
        EnvConfig(peg_collision="corners", corner_radius_mm=0.5))
    assert rounded["capture_range_mm"] > box["capture_range_mm"]
    assert rounded["yaw_outcome"] != box["yaw_outcome"]


def test_corner_spheres_touch_for_the_peg_and_keep_its_mass():
    box, corners = cpsh_model(EnvConfig()), cpsh_model(EnvConfig(peg_collision="corners"))
    assert _colliding(corners) == ["wall_xp", "wall_xn", "wall_yp", "wall_yn"] + [
        f"peg_corner_{i}" for i in range(4)]
    np.testing.assert_array_equal(corners.body_mass, box.body_mass)
    np.testing.assert_array_equal(corners.body_inertia, box.body_inertia)
    peg = mujoco.mj_name2id(corners, mujoco.mjtObj.mjOBJ_GEOM, "peg")
    half, r = corners.geom_size[peg][0], EnvConfig().corner_radius_mm * 1e-3
    for i in range(4):
        g = mujoco.mj_name2id(corners, mujoco.mjtObj.mjOBJ_GEOM, f"peg_corner_{i}")
        # Tangent to the peg's bottom face and both side faces at its corner.
        np.testing.assert_allclose(np.abs(corners.geom_pos[g]), [half - r, half - r, r])
        assert corners.geom_size[g][0] == pytest.approx(r)


def test_missing_warp_names_the_package(monkeypatch):
    import mujoco.mjx.warp as mjx_warp

    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    assert "warp-lang" in warp_missing()
    with pytest.raises(BackendUnavailable, match="mjx_impl='warp'.*warp-lang"):
        PegInHoleEnv(EnvConfig(mjx_impl="warp"))
    # The throughput benchmark records it and goes on.
    entry = env_throughput.measure_impl(EnvConfig(), "warp", [4], 1)
    assert entry["sizes"] == [] and "warp-lang" in entry["error"]


@pytest.mark.slow
def test_corner_contacts_keep_the_scene_facts(tmp_path):
    """The corner spheres pass every fact of the default scene; a missing Warp is an entry."""
    out = tmp_path / "options.json"
    assert contact_options.main(["--options", "corners", "--impl", "jax", "warp",
                                 "--steps", "1", "--repeats", "1", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    row = result["results"]["jax"]["corners"]
    assert row["all_hold"], row["checks"]
    # The spheres rest the peg on the plate and stop it at the wall as the box does, and
    # they capture and block offset and turned pegs as the box does.
    assert abs(row["facts"]["wall_stop_x_mm"] - 0.5) < 0.05
    assert max(abs(z) for z in row["facts"]["rest_height_on_plate_mm"]) < 0.2
    assert row["classic_checks"] == {"capture_range_as_default": True,
                                     "yaw_outcomes_as_default": True}
    assert row["throughput"]["env_agent_steps_per_s"] > 0
    warp = result["results"]["warp"]["corners"]
    if warp_missing():
        assert "warp-lang" in warp["error"]
    else:
        assert warp["all_hold"], warp.get("checks", warp)
