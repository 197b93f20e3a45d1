"""The claims table of benchmarks/compare_variants.py on hand-made curves."""

import json

import numpy as np
import pytest

from benchmarks.compare_variants import claims


def _curve(reach_at, steps=150):
    """Success 0 before ``reach_at``, 1 from it on (None: never)."""
    mean = np.zeros(steps)
    if reach_at is not None:
        mean[reach_at - 1:] = 1.0
    return {"mean": mean.tolist(), "std": [0.0] * steps}


def _variant(train, test, ood):
    return {"sets": {name: {"trajectory": _curve(at), "single": _curve(at)}
                     for name, at in (("training", train), ("test", test), ("OOD", ood))}}


def test_claims_reached_and_missed():
    result = {"settings": {"position": {
        "adapt_steps": 150,
        "curves": {"MP": _variant(40, 60, 120), "OP": _variant(None, None, None),
                   "MR": _variant(None, None, None)},
        "sac": {"env_steps": [[100 * (i + 1) for i in range(30)]],
                "success": [_curve(5, 30)["mean"]]},  # SAC reaches 90% at 500 env steps
    }}}
    rows = {r["claim"]: r for r in claims(result)}
    assert all(rows[c]["reached"] for c in rows if c.startswith("MP 100%"))
    assert rows["MP >= 80% on OOD tasks where OP fails"]["reached"]
    assert rows["MR below MP (test, single, 100 steps)"]["reached"]
    sac = rows["SAC from scratch needs >= 5x MP's steps (to 90%)"]
    assert sac["measured"]["ratio"] == 500 / 60 and sac["reached"]
    assert sac["measured"]["SAC_tasks"] == 1
    assert "SAC from scratch needs >= 5x MP's steps (to 90%) (reward r)" not in rows
    json.dumps(rows)  # the table goes into the results JSON as it is

    result["settings"]["position"]["curves"]["MP"] = _variant(40, 130, None)  # test too slow
    rows = {r["claim"]: r for r in claims(result)}
    assert not rows["MP 100% on test tasks within ~100 steps (single)"]["reached"]
    assert rows["MP 100% on training tasks within ~100 steps (single)"]["reached"]
    assert not rows["MP >= 80% on OOD tasks where OP fails"]["reached"]


def test_sac_with_reward_r_has_its_own_row_over_its_own_tasks():
    result = {"settings": {"position": {
        "adapt_steps": 150,
        "curves": {"MP": _variant(40, 60, 120)},
        "sac": {"env_steps": [[100 * (i + 1) for i in range(30)]] * 2,
                "success": [_curve(5, 30)["mean"], _curve(None, 30)["mean"]]},
        "sac_r": {"env_steps": [[100 * (i + 1) for i in range(30)]] * 2,
                  "success": [_curve(2, 30)["mean"], _curve(3, 30)["mean"]]},
    }}}
    rows = {r["claim"]: r for r in claims(result)}
    m = rows["SAC from scratch needs >= 5x MP's steps (to 90%)"]["measured"]
    r = rows["SAC from scratch needs >= 5x MP's steps (to 90%) (reward r)"]["measured"]
    assert (m["SAC_tasks_reaching_90pct"], m["SAC_tasks"], m["ratio"]) == (1, 2, 500 / 60)
    assert (r["SAC_tasks_reaching_90pct"], r["SAC_tasks"], r["ratio"]) == (2, 2, 250 / 60)


def test_orientation_claim():
    result = {"settings": {"orientation": {
        "adapt_steps": 150,
        "curves": {"MP": _variant(50, 50, None), "OP": _variant(None, None, None)}}}}
    rows = claims(result)
    assert len(rows) == 2 and all(r["reached"] for r in rows)


def test_merge_joins_split_runs_into_one_table_and_figure(tmp_path):
    """compare_variants --merge: one file per variant become one setting with both
    variants' curves, the claims over both, and the merged success figure."""
    from benchmarks import compare_variants

    paths = []
    for variant, curves in (("MP", _variant(40, 60, 120)), ("OP", _variant(None, None, None))):
        part = {"device": "cpu", "wall_clock_s": 1.0, "settings": {"position": {
            "adapt_steps": 150, "curves": {variant: curves}, "timing_s": {variant: {}}}}}
        paths.append(str(tmp_path / f"compare_position_{variant}.json"))
        with open(paths[-1], "w") as f:
            json.dump(part, f)
    out = tmp_path / "merged"
    assert compare_variants.main(["--merge", *paths, "--out-dir", str(out)]) == 0
    with open(out / "compare_merged.json") as f:
        merged = json.load(f)
    assert set(merged["settings"]["position"]["curves"]) == {"MP", "OP"}
    rows = {r["claim"]: r for r in merged["claims"]}
    assert rows["MP >= 80% on OOD tasks where OP fails"]["reached"]
    assert (out / "success_position_merged.png").stat().st_size > 10_000


def test_merge_refuses_parts_run_on_different_envs(tmp_path, capsys):
    """Two variants of one setting trained on different env configs (say with and without the
    yaw reward) do not make one claims table."""
    import pytest

    from benchmarks import compare_variants

    paths = []
    for variant, yaw_reward in (("MP", True), ("OP", False)):
        part = {"device": "cpu", "wall_clock_s": 1.0, "settings": {"orientation": {
            "adapt_steps": 150, "curves": {variant: _variant(50, 50, None)},
            "timing_s": {variant: {}}, "env_config": {"yaw_reward": yaw_reward}}}}
        paths.append(str(tmp_path / f"compare_orientation_{variant}.json"))
        with open(paths[-1], "w") as f:
            json.dump(part, f)
    with pytest.raises(SystemExit):
        compare_variants.main(["--merge", *paths, "--out-dir", str(tmp_path / "merged")])
    assert "another env config" in capsys.readouterr().err
    assert not (tmp_path / "merged" / "compare_merged.json").exists()


def test_bad_env_override_is_a_clear_error(tmp_path, capsys):
    import pytest

    from benchmarks import compare_variants

    with pytest.raises(SystemExit):
        compare_variants.main(["--setting", "orientation", "--env-set", "yaw_rewards=false",
                               "--out-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert "--env-set" in err and "yaw_rewards" in err


def test_best_instance_rows_beside_final():
    """With best-instance curves the table has a 'best' row beside each 'final' one, naming
    the best's iteration per seed of the variants it measures."""
    result = {"settings": {"orientation": {
        "adapt_steps": 150,
        "curves": {"MP": _variant(None, None, None), "OP": _variant(None, None, None)},
        "curves_best": {"MP": _variant(50, 50, None), "OP": _variant(None, None, None)},
        "best": {"MP": {"iteration_per_seed": [20, 40]},
                 "OP": {"iteration_per_seed": [10, 60]}}}}}
    rows = claims(result)
    assert [r["instance"] for r in rows] == ["final", "final", "best", "best"]
    assert not any(r["reached"] for r in rows[:2]) and all(r["reached"] for r in rows[2:])
    assert rows[2]["best_iteration_per_seed"] == {"MP": [20, 40], "OP": [10, 60]}
    assert "best_iteration_per_seed" not in rows[0]
    json.dumps(rows)


def test_sweep_grid_and_its_errors():
    import pytest

    from benchmarks.compare_variants import point_name, sweep_points
    from mjx_pih.pearl.config import PearlConfig

    base = PearlConfig(context_sampling="mixed")
    grid = sweep_points(base, ["kl_weight=0.001,0.1", "context_mix=1:1:2,0:0:1"])
    assert [(p.kl_weight, p.context_mix) for p in grid] == [
        (0.001, (0.25, 0.25, 0.5)), (0.001, (0.0, 0.0, 1.0)),
        (0.1, (0.25, 0.25, 0.5)), (0.1, (0.0, 0.0, 1.0))]
    assert all(p.learning_rate == base.learning_rate for p in grid)
    assert point_name(grid[1]) == "kl_weight=0.001,context_mix=0:0:1"
    assert len({point_name(p) for p in grid}) == 4
    for items, match in ((["learning_rate=1e-3,1e-4"], "cannot be swept"),
                         (["kl_weight"], "FIELD=V1,V2"),
                         (["kl_weight=a,b"], "cannot read"),
                         (["kl_weight=0.1", "kl_weight=0.2"], "twice")):
        with pytest.raises(ValueError, match=match):
            sweep_points(base, items)
    with pytest.raises(ValueError, match="context_sampling=mixed"):
        sweep_points(PearlConfig(), ["context_mix=1:0:0,0:0:1"])
    # a pooled encoder never sees the mix: its points are named by what they vary
    assert [point_name(p) for p in sweep_points(PearlConfig(), ["kl_weight=0.001,0.1"])] == [
        "kl_weight=0.001", "kl_weight=0.1"]


def test_sweep_table_prints_each_point_and_instance(capsys):
    from benchmarks.compare_variants import print_sweep, summary

    curves = {"steps": 150, "sets": {name: {"trajectory": _curve(40), "single": _curve(120)}
                                     for name in ("training", "test", "OOD")}}
    sigma = {name: {"single_after_100": [0.05, 0.07], "trajectory_after_1": [0.4, 0.2]}
             for name in ("training", "test", "OOD")}
    point = {"name": "kl_weight=0.1", "summary": summary(curves), "posterior_std": sigma,
             "summary_best": summary(curves), "posterior_std_best": sigma}
    assert point["summary"]["test"]["single"] == {"at_100": 0.0, "at_last": 1.0}
    print_sweep({"variant": "MP", "points": [point]}, 150)
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 and "final" in lines[1] and "best" in lines[2]
    assert "train 1.00 / 0.00" in lines[1] and "OOD 1.00" in lines[1]
    assert "sigma 0.060 / 0.300" in lines[1]


def _part(tmp_path, variant, name=None, **fields):
    """One variant's result file for --merge, at the setting's fields ``fields``."""
    setting = {"adapt_steps": 150, "trials": 20, "seeds": 3,
               "pearl_config": {"variant": variant, "kl_weight": 0.1},
               "curves": {variant: _variant(40, 60, 120)}, "timing_s": {variant: {}}}
    setting.update(fields)
    path = tmp_path / f"compare_position_{name or variant}.json"
    path.write_text(json.dumps({"device": f"gpu-{variant}", "commit": f"c{variant}",
                                "command": f"train {variant}", "wall_clock_s": 1.0,
                                "settings": {"position": setting}}))
    return str(path)


def test_merge_refuses_parts_of_another_evaluation(tmp_path, capsys):
    """Parts evaluated at other step budgets, trials, seeds, tasks or learner settings do
    not make one table; the variant's own fields and unrecorded ones may differ."""
    import pytest

    from benchmarks import compare_variants

    ours, other_tasks = _variant(40, 60, 120), _variant(40, 60, 120)
    ours["sets"]["test"]["tasks_mm"] = [[0.0, 2.0]]
    other_tasks["sets"]["test"]["tasks_mm"] = [[1.0, 2.0]]
    mp = _part(tmp_path, "MP", curves={"MP": ours})
    for fields, message in (({"adapt_steps": 100}, "adapt_steps 100 against 150"),
                            ({"trials": 10}, "trials 10 against 20"),
                            ({"seeds": 2}, "seeds 2 against 3"),
                            ({"curves": {"OP": other_tasks}}, "other test tasks"),
                            ({"pearl_config": {"variant": "OP", "kl_weight": 1.0}},
                             "other learner settings: kl_weight")):
        op = _part(tmp_path, "OP", **fields)
        with pytest.raises(SystemExit):
            compare_variants.main(["--merge", mp, op, "--out-dir", str(tmp_path / "m")])
        assert message in capsys.readouterr().err
    assert not (tmp_path / "m" / "compare_merged.json").exists()
    # a baseline-only part (no curves) of the same evaluation, and an unrecorded field
    sac = _part(tmp_path, "OP", name="sac", curves={}, seeds=1, pearl_config={"hidden": 1},
                sac={"env_steps": [[100]], "success": [[1.0]]})
    op = _part(tmp_path, "OP", pearl_config={"variant": "OP"})
    assert compare_variants.main(["--merge", mp, op, sac, "--out-dir",
                                  str(tmp_path / "m")]) == 0
    merged = json.loads((tmp_path / "m" / "compare_merged.json").read_text())
    assert merged["device"] == "gpu-MP + gpu-OP"
    assert [p["commit"] for p in merged["parts"]] == ["cMP", "cOP", "cOP"]
    assert merged["commit"] not in ("cMP", "cOP")  # the merge's own, which made the claims
    assert [p["command"] for p in merged["parts"]] == ["train MP", "train OP", "train OP"]
    assert [p["variants"] for p in merged["parts"]] == [["MP"], ["OP"], []]
    assert merged["settings"]["position"]["seeds"] == 3
    assert "--merge" in merged["command"]


def test_ood_claim_needs_op_to_fail_and_rows_name_their_steps():
    def ood(at):  # success `at` on the OOD tasks from step 1
        curve = _variant(40, 60, None)
        curve["sets"]["OOD"]["single"]["mean"] = [at] * 150
        return curve

    result = {"settings": {"position": {"adapt_steps": 150,
                                        "curves": {"MP": ood(0.85), "OP": ood(0.79)}}}}
    rows = {r["claim"]: r for r in claims(result)}
    assert not rows["MP >= 80% on OOD tasks where OP fails"]["reached"]  # OP did not fail
    assert rows["MP >= 80% on OOD tasks where OP fails"]["steps"] == 150
    assert rows["MP 100% on test tasks within ~100 steps (single)"]["steps"] == 100
    result["settings"]["position"]["curves"]["OP"] = ood(0.1)
    assert {r["claim"]: r for r in claims(result)}[
        "MP >= 80% on OOD tasks where OP fails"]["reached"]


def test_sac_claim_without_a_task_reaching_90_needs_5x_the_budget():
    """No SAC task reaching 90 % supports "SAC needs >= 5x" only if SAC had the steps."""
    for budget, reached in ((200, False), (300, True)):  # MP reaches 90 % at step 60
        result = {"settings": {"position": {
            "adapt_steps": 150, "curves": {"MP": _variant(40, 60, 120)},
            "sac": {"env_steps": [[budget // 2, budget]], "success": [[0.0, 0.5]]}}}}
        row = {r["claim"]: r for r in claims(result)}[
            "SAC from scratch needs >= 5x MP's steps (to 90%)"]
        assert row["reached"] is reached and "steps" not in row


TINY_SWEEP = ["--setting", "position", "--preset", "smoke", "--seeds", "1", "--variants", "MP",
              "--iterations", "2", "--eval-every", "1", "--adapt-steps", "5", "--trials", "1",
              "--test-tasks", "1", "--ood-tasks", "1", "--sac-tasks", "0",
              "--spiral-pitch", "0", "--paper-trials", "1", "--paper-trajectories", "1",
              "--set", "num_train_tasks=2", "envs_per_task=1", "grad_steps=1", "meta_batch=2",
              "batch_size=16", "context_batch=8", "hidden=16,16", "replay_capacity=500",
              "--sweep", "kl_weight=0.001,0.1"]


@pytest.mark.slow  # compiles the MJX trainer (minutes on 2 cores)
def test_a_sweep_keeps_its_paper_tests_when_its_evaluation_is_cut(tmp_path, monkeypatch):
    """compare_variants --sweep: both points trained in one run; the result file holds each
    point's paper tests during training before the long evaluation starts, so a run cut off
    there (here the evaluation fails) keeps them, marked incomplete."""
    from benchmarks import compare_variants

    def cut(*args, **kwargs):
        raise KeyboardInterrupt("cut off")

    monkeypatch.setattr(compare_variants, "grouped_adaptation_curves", cut)
    with pytest.raises(KeyboardInterrupt):
        compare_variants.main([*TINY_SWEEP, "--out-dir", str(tmp_path)])
    result = json.loads((tmp_path / "compare_position.json").read_text())
    assert result["complete"] is False
    sweep = result["settings"]["position"]["sweep"]
    assert [p["name"].split(",")[0] for p in sweep["points"]] == ["kl_weight=0.001",
                                                                  "kl_weight=0.1"]
    for point in sweep["points"]:
        assert point["paper_test"]["iterations"] == [1, 2]
        assert len(point["paper_test"]["success_per_seed"][0]) == 1  # one seed
    assert sweep["timing_s"]["train"] > 0
