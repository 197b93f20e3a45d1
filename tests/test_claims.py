"""The claims table of benchmarks/compare_variants.py on hand-made curves."""

import json

import numpy as np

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
    json.dumps(rows)  # the table goes into the results JSON as it is

    result["settings"]["position"]["curves"]["MP"] = _variant(40, 130, None)  # test too slow
    rows = {r["claim"]: r for r in claims(result)}
    assert not rows["MP 100% on test tasks within ~100 steps (single)"]["reached"]
    assert rows["MP 100% on training tasks within ~100 steps (single)"]["reached"]
    assert not rows["MP >= 80% on OOD tasks where OP fails"]["reached"]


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
