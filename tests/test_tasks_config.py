"""Task-set builders and configuration errors."""

import dataclasses

import numpy as np
import pytest

from mjx_pih import tasks as tasks_lib
from mjx_pih.env_config import CameraConfig, EnvConfig

MM = 1e-3


def test_builders_are_deterministic_and_in_range():
    cfg = EnvConfig()
    train = tasks_lib.training_tasks(cfg, 40, seed=3)
    np.testing.assert_array_equal(train, tasks_lib.training_tasks(cfg, 40, seed=3))
    test = tasks_lib.test_tasks(cfg, 40, seed=3)
    assert not np.allclose(train, test)
    assert train.shape == (40, 3) and train.dtype == np.float32
    assert np.all(np.abs(train[:, :2]) <= 4 * MM) and np.all(np.abs(test[:, :2]) <= 4 * MM)
    assert np.all(train[:, 2] == 0)  # position variant: no yaw error
    ood = tasks_lib.ood_tasks(cfg, 200, seed=3)
    cheb = np.max(np.abs(ood[:, :2]), axis=1) / MM
    assert np.all((cheb >= 5 - 1e-4) & (cheb <= 8 + 1e-4))
    adapt, radius = tasks_lib.ood_adaptation_tasks(cfg, per_radius=5, seed=1)
    np.testing.assert_allclose(np.linalg.norm(adapt[:, :2], axis=1) / MM, radius, rtol=1e-5)
    assert sorted(set(radius.tolist())) == [10, 20, 30, 40]


def test_stratified_training_tasks_cover_the_square():
    cfg = EnvConfig()
    # 9 tasks: exactly one in each cell of the 3 × 3 grid over [-4, 4]² mm.
    xy = tasks_lib.training_tasks(cfg, 9, seed=5)[:, :2] / MM
    cell = np.floor((xy + 4.0) / (8.0 / 3)).astype(int)
    assert sorted(map(tuple, cell)) == [(i, j) for i in range(3) for j in range(3)]
    # 8 tasks: 8 distinct cells of the 3 × 3 grid, so every half of the square has some.
    xy = tasks_lib.training_tasks(cfg, 8, seed=0)[:, :2] / MM
    cell = np.floor((xy + 4.0) / (8.0 / 3)).astype(int)
    assert len(set(map(tuple, cell))) == 8 and np.all(np.abs(xy) <= 4.0)
    for axis in (0, 1):
        assert np.sum(xy[:, axis] < 0) >= 2 and np.sum(xy[:, axis] > 0) >= 2
    # Yaw is stratified too: 4 tasks, one per 7.5° bin of ±15°.
    yaw = np.rad2deg(tasks_lib.training_tasks(EnvConfig(variant="orientation"), 4)[:, 2])
    assert sorted(np.floor((yaw + 15.0) / 7.5).astype(int)) == [0, 1, 2, 3]
    uniform = tasks_lib.training_tasks(cfg, 8, seed=0, layout="uniform")
    assert not np.allclose(uniform, tasks_lib.training_tasks(cfg, 8, seed=0))
    with pytest.raises(ValueError, match="task layout"):
        tasks_lib.training_tasks(cfg, 8, layout="grid")


def test_run_configs_without_new_fields_load_as_they_trained(tmp_path):
    """Runs written before ``task_layout`` / ``target_entropy_per_dim`` existed trained on
    uniform draws with an entropy target of −dim A."""
    import json

    from mjx_pih.export import load_run_configs
    from mjx_pih.pearl.config import PearlConfig

    old = dataclasses.asdict(PearlConfig())
    del old["task_layout"], old["target_entropy_per_dim"]
    (tmp_path / "config.json").write_text(
        json.dumps({"pearl": old, "env": dataclasses.asdict(EnvConfig())}))
    pearl, env = load_run_configs(str(tmp_path))
    assert pearl.task_layout == "uniform"
    assert pearl.target_entropy_per_dim == -1.0  # their α aimed at −dim A
    assert PearlConfig().target_entropy_per_dim == -0.5
    np.testing.assert_array_equal(
        pearl.training_tasks(env), tasks_lib.training_tasks(env, pearl.num_train_tasks,
                                                            layout="uniform"))
    with pytest.raises(ValueError, match="task_layout"):
        PearlConfig(task_layout="grid")


def test_orientation_tasks_have_yaw_within_range():
    cfg = EnvConfig(variant="orientation")
    train = tasks_lib.training_tasks(cfg, 500)
    yaw = np.rad2deg(train[:, 2])
    assert np.all(np.abs(yaw) <= 15) and yaw.std() > 5


@pytest.mark.parametrize("kwargs, message", [
    ({"clearance_mm": -0.1}, "clearance_mm"),
    ({"clearance_mm": 0.0}, "clearance_mm"),
    ({"variant": "tilted"}, "unknown variant"),
    ({"success_depth_mm": 12.0}, "success_depth_mm"),
    ({"train_offset_mm": 60.0}, "train_offset_mm"),
    ({"plate_margin_mm": 1.0}, "plate_margin_mm"),
    ({"substeps_per_phase": 0}, "substeps_per_phase"),
    ({"timestep": 0.004}, "solref"),
    ({"variant": "orientation", "yaw_range_deg": 50.0}, "yaw_range_deg"),
    ({"peg_size_mm": 0.0}, "peg_size_mm"),
    ({"max_yaw_step_deg": 0.0}, "max_yaw_step_deg"),  # a zero scale divides the yaw input
    ({"yaw_motion_scale": -1e-3}, "yaw_motion_scale"),  # flips the yaw term of m
    ({"ft_noise_std": (-0.1, 0.0)}, "ft_noise_std"),
    ({"ft_bias_std": (0.1,)}, "ft_bias_std must be 2 numbers"),
    ({"contact_solref": (0.004, 1.0, 2.0)}, "contact_solref must be 2 numbers"),
    ({"contact_solimp": (0.99, 1.5, 0.00005)}, "contact_solimp"),
    ({"contact_solimp": (0.99, 0.999, 0.0)}, "contact_solimp"),
])
def test_bad_env_config_raises(kwargs, message):
    with pytest.raises(ValueError, match=message):
        EnvConfig(**kwargs)


@pytest.mark.parametrize("kwargs, message", [
    ({"focal_px": (500.0, 100.0)}, "focal_px"),
    ({"dropout_prob": 1.0}, "dropout_prob"),
    ({"pixel_noise_px": -1.0}, "pixel_noise_px"),
    ({"mount_offset_mm": (0.0, 0.0, -5.0)}, "above"),
    ({"min_rim_px": -1.0}, "min_rim_px"),
    ({"aspect_jitter": 1.0}, "aspect_jitter"),  # fy could reach 0
    ({"mount_offset_jitter_mm": 130.0}, "mount_offset_jitter_mm"),  # down to the tip
    ({"principal_jitter_px": -1.0}, "principal_jitter_px"),
    ({"focal_px": (250.0,)}, "focal_px must be 2 numbers"),
])
def test_bad_camera_config_raises(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CameraConfig(**kwargs)


def test_check_tasks_errors():
    cfg = EnvConfig(max_offset_mm=20.0)
    good = tasks_lib.training_tasks(cfg, 4)
    np.testing.assert_array_equal(tasks_lib.check_tasks(cfg, good), good)
    with pytest.raises(ValueError, match="beyond max_offset_mm"):
        tasks_lib.check_tasks(cfg, np.array([[25 * MM, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        tasks_lib.check_tasks(cfg, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        tasks_lib.check_tasks(cfg, np.array([[np.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="yaw"):
        tasks_lib.check_tasks(cfg, np.array([[0.0, 0.0, 0.1]]))
    with pytest.raises(ValueError, match="OOD adaptation radii"):
        tasks_lib.ood_adaptation_tasks(cfg, radii_mm=(10.0, 30.0))
    # 5 mm passes the ±4 mm square's side but not its corner (5.66 mm): some directions
    # would put the hole inside the training distribution
    with pytest.raises(ValueError, match="corner"):
        tasks_lib.ood_adaptation_tasks(cfg, radii_mm=(5.0,))
    holes, _ = tasks_lib.ood_adaptation_tasks(cfg, radii_mm=(5.7,), per_radius=200)
    assert np.all(np.max(np.abs(holes[:, :2]), axis=1) > cfg.train_offset_mm * MM)
    with pytest.raises(ValueError, match="OOD range"):
        tasks_lib.ood_tasks(cfg, 4, low_mm=3.0)
    with pytest.raises(ValueError, match=">= 1"):
        tasks_lib.training_tasks(cfg, 0)


def test_plate_covers_largest_offset():
    cfg = EnvConfig()
    assert cfg.plate_half_extent_mm >= cfg.max_offset_mm + cfg.peg_size_mm / 2
    bigger = dataclasses.replace(cfg, max_offset_mm=80.0)
    assert bigger.plate_half_extent_mm > cfg.plate_half_extent_mm


@pytest.mark.parametrize("variant", ["position", "orientation"])
def test_peg_footprint_lies_on_the_turned_plate_for_every_allowed_task(variant):
    """The peg's start footprint (its four corners, the peg unturned at the origin), put in
    the frame of the plate (centred on the hole, turned by the task's yaw), lies on the
    plate's solid part for tasks at the largest offset and yaw; a yaw past the range that
    would put it off is refused."""
    cfg = EnvConfig(variant=variant)
    m, half = cfg.max_offset_mm, cfg.peg_size_mm / 2
    yaws = [0.0] if variant == "position" else np.radians([-cfg.yaw_range_deg, 0.0,
                                                           cfg.yaw_range_deg])
    corners = np.array([[sx * half, sy * half] for sx in (-1, 1) for sy in (-1, 1)])
    solid = cfg.plate_half_extent_mm - cfg.plate_margin_mm
    for dx in (-m, 0.0, m):
        for dy in (-m, 0.0, m):
            for yaw in yaws:
                tasks_lib.check_tasks(cfg, np.array([[dx * MM, dy * MM, yaw]]))
                rot = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
                in_plate = (corners - [dx, dy]) @ rot.T  # R(-yaw) (p - hole)
                assert np.all(np.abs(in_plate) <= solid + 1e-6), (dx, dy, yaw)
    if variant == "orientation":
        with pytest.raises(ValueError, match="turned plate"):
            tasks_lib.check_tasks(cfg, np.array([[m * MM, m * MM, np.radians(40.0)]]))
