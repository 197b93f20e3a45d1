"""ood_ascent benchmark: its hole sets, curves, reach distances, and bad-input errors."""

import numpy as np
import pytest

from benchmarks.ood_ascent import (
    CURVE_EVERY,
    curves,
    hole_sets,
    main,
    merge_results,
    parse_sweep,
    reach_config,
    reach_of_holes,
)
from mjx_pih.env_config import EnvConfig
from mjx_pih.ood_config import OODConfig
from mjx_pih.pearl.adaptation import NEVER

EXPORT = "benchmarks/results/record/exports/mp_paper_h100/seed0"


def test_hole_sets_lie_at_their_radii():
    sets = hole_sets(EnvConfig(), [10.0, 40.0], per_radius=3, ood_holes=5, seed=0)
    assert list(sets) == ["r10", "r40", "ood_5_8"]
    for name, radius in (("r10", 10.0), ("r40", 40.0)):
        np.testing.assert_allclose(np.linalg.norm(sets[name][:, :2], axis=1) * 1e3, radius,
                                   rtol=1e-5)
    ring = np.abs(sets["ood_5_8"][:, :2]).max(axis=1) * 1e3
    assert sets["ood_5_8"].shape == (5, 3) and np.all((ring >= 5 - 1e-3) & (ring <= 8 + 1e-3))


def test_curves_split_trials_by_set():
    sets = {"a": np.zeros((1, 3)), "b": np.zeros((2, 3))}
    trials, total = 2, 2 * CURVE_EVERY
    # set a: both trials solved at step 1; set b: one of four at the last step
    first = np.array([1, 1, total, NEVER, NEVER, NEVER])
    out = curves(first, sets, trials, total)
    assert out["a"]["success"] == 1.0 and out["a"]["steps_to_100"] == 1
    assert out["b"]["success"] == 0.25 and out["b"]["steps_to_100"] is None
    assert out["b"]["curve"] == [0.0, 0.25] and out["b"]["curve_steps"] == [50, 100]


def _pressed_height_mm(config, hole_mm, xy_mm) -> float:
    """Classic MuJoCo: the peg pressed down at ``xy_mm`` with the hole at the corner."""
    import mujoco

    from mjx_pih.scene import cpsh_model

    model = cpsh_model(config)
    data = mujoco.MjData(model)
    data.mocap_pos[0] = [-hole_mm * 1e-3, -hole_mm * 1e-3, 0.0]
    data.qpos[:3] = [xy_mm[0] * 1e-3, xy_mm[1] * 1e-3, 0.001]
    data.ctrl[:3] = [xy_mm[0] * 1e-3, xy_mm[1] * 1e-3, -config.hole_depth_mm * 1e-3]
    for _ in range(200):
        mujoco.mj_step(model, data)
    return data.qpos[2] * 1e3


def test_reach_plate_holds_the_peg_wherever_an_episode_goes():
    """The reach map's plate is under the peg at every point one episode can reach (the
    training config's corner hole leaves the + sides 15 mm of plate: a peg there falls)."""
    train = EnvConfig()
    reach_mm = train.episode_length * train.max_step_mm
    assert _pressed_height_mm(train, train.max_offset_mm, (20.0, 20.0)) < -1.0  # off the edge
    config, hole_mm = reach_config(train)
    for xy in ((reach_mm, reach_mm), (-reach_mm, reach_mm), (reach_mm, -reach_mm),
               (-reach_mm, -reach_mm), (0.0, 0.0)):
        assert abs(_pressed_height_mm(config, hole_mm, xy)) < 0.5, xy  # on the plate
    # and the hole lies beyond reach: its nearest edge farther than a peg's half side
    assert hole_mm - reach_mm > train.peg_size_mm / 2 + train.clearance_mm


def test_reach_of_holes_is_the_nearest_final_position():
    reach = {"final_xy_mm": [[0.0, 0.0], [10.0, 0.0]],
             "path_xy_mm": [[[0.0, -2.0], [0.0, 0.0]], [[11.0, 0.0], [10.0, 0.0]]]}
    holes = np.array([[12.0, 0.0], [0.0, -3.0]])
    np.testing.assert_allclose(reach_of_holes(reach, holes), [2.0, 3.0])
    np.testing.assert_allclose(reach_of_holes(reach, holes, "path_xy_mm"), [1.0, 1.0])


@pytest.mark.parametrize("flags", [
    ["--samples", "0"], ["--alphas", "1", "-1", "1"], ["--budget", "60"], ["--trials", "0"],
    ["--radii", "80"], ["--sweep", "1,1,1"], ["--sweep", "1,0,1,1e-3"],
    ["--alpha-2-decay", "0"], ["--sweep", "1,1,1,1e-3,0,normalised,round,0.9,1"],
])
def test_bad_inputs_stop_before_any_rollout(tmp_path, flags):
    with pytest.raises(SystemExit):
        main([EXPORT, *flags, "--out", str(tmp_path / "x.json")])
    assert not (tmp_path / "x.json").exists()


def test_not_an_export(tmp_path):
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--out", str(tmp_path / "x.json")])


def test_sweep_entries_keep_the_base_budget():
    base = OODConfig(samples=50, step_budget=500)
    (one,) = parse_sweep(["2,0.1,30,1e-3"], base)
    assert (one.alpha_1, one.alpha_2, one.alpha_3, one.learning_rate) == (2.0, 0.1, 30.0, 1e-3)
    assert (one.samples, one.step_budget, one.grad_steps) == (50, 500, base.grad_steps)
    (two,) = parse_sweep(["2,0.1,30,1e-3,1"], base)
    assert two.baseline and not one.baseline
    for bad in ("1,x,1,1", "1,1,1", "1,1,1,1,0.5", "1,1,1,1,0,log,round,x"):
        with pytest.raises(ValueError, match="A1,A2,A3,LR"):
            parse_sweep([bad], base)
    (three,) = parse_sweep(["2,0.1,30,1e-3,0,normalised,sampled"], base)
    assert (three.prob_form, three.posterior_context, three.baseline) == (
        "normalised", "sampled", False)
    assert parse_sweep(["2,0.1,30,1e-3,1,log"], base)[0].posterior_context == "round"
    (four,) = parse_sweep(["2,0.1,30,1e-3,0,normalised,round,0.9"], base)
    assert (four.alpha_2_decay, three.alpha_2_decay) == (0.9, base.alpha_2_decay)
    with pytest.raises(ValueError, match="OODConfig.alpha_2_decay"):
        parse_sweep(["2,0.1,30,1e-3,0,normalised,round,1.5"], base)
    with pytest.raises(ValueError, match="OODConfig.prob_form"):
        parse_sweep(["2,0.1,30,1e-3,0,densty"], base)


def _result(methods, holes=((10.0, 0.0),)):
    sets = {"r10": {"holes_mm": [list(h) for h in holes]}}
    return {"agents": [{"export": "e0", "sets": sets,
                        **{m: {"sets": {"r10": {"curve": [0.0, 1.0], "curve_steps": [50, 100]}}}
                           for m in methods}}]}


def test_merge_takes_each_method_from_the_run_that_measured_it(tmp_path):
    merged = merge_results([_result(["ascent"]), _result(["plain"])], ["a.json", "b.json"])
    assert set(merged["agents"][0]) >= {"ascent", "plain"}
    assert merged["merged_from"] == ["a.json", "b.json"]
    with pytest.raises(ValueError, match="other exports or holes"):
        merge_results([_result(["ascent"]), _result(["plain"], holes=((20.0, 0.0),))],
                      ["a.json", "b.json"])
    with pytest.raises(ValueError, match="ascent is in two"):
        merge_results([_result(["ascent"]), _result(["ascent"])], ["a.json", "b.json"])


def test_plot_from_refuses_exports_and_a_missing_prefix(tmp_path):
    with pytest.raises(SystemExit):
        main(["--plot-from", "a.json"])
    with pytest.raises(SystemExit):
        main([EXPORT, "--plot-from", "a.json", "--plot", str(tmp_path / "x")])
    with pytest.raises(SystemExit):
        main([EXPORT])  # no --out


def test_plot_from_refuses_other_files_and_files_without_an_ascent(tmp_path):
    import json

    other, plain = tmp_path / "other.json", tmp_path / "plain.json"
    other.write_text(json.dumps({"rows": []}))
    plain.write_text(json.dumps(_result(["plain"])))
    with pytest.raises(ValueError, match="not an ood_ascent result"):
        merge_results([{"rows": []}], ["other.json"])
    for files in ([str(other)], [str(plain)]):
        with pytest.raises(SystemExit):
            main(["--plot-from", *files, "--plot", str(tmp_path / "x")])
    assert not list(tmp_path.glob("x*"))
