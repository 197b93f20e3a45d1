"""The success figure's baselines: the spiral search as a dashed curve on the adaptation-steps
axis, SAC from scratch (training env steps) as a note, and only on the panels they name."""

import os

import matplotlib.colors as mcolors
import matplotlib.pyplot as plt
import numpy as np
import pytest

from eval import plots


def _curves():
    entry = {"mean": np.linspace(0, 1, 5).tolist(), "std": np.zeros(5).tolist()}
    return {"sets": {name: {"trajectory": entry, "single": entry} for name in ("test", "OOD")}}


def _baselines():
    return {
        "spiral": {"x": "episode_steps",
                   "sets": {"test": [0.0, 0.2, 0.5, 0.9], "OOD": [0.0, 0.0, 0.1, 0.2]}},
        "SAC": {"x": "training_env_steps",
                "sets": {"test": {"env_steps": [[1000, 2000, 3000], [1000, 2000, 3000]],
                                  "success": [[0.1, 0.95, 1.0], [0.0, 0.5, 0.92]]}}},
    }


def test_baselines_drawn_on_their_panels_in_their_colours(tmp_path):
    fig = plots.success_axes({"MP": _curves()}, _baselines())
    try:
        axes = {ax.get_title(): ax for ax in fig.axes}
        assert len(axes) == 4
        spiral = mcolors.to_hex(plots.VARIANT_COLOURS["spiral"])
        sac = mcolors.to_hex(plots.VARIANT_COLOURS["SAC"])
        for title, ax in axes.items():
            lines = {line.get_label(): line for line in ax.get_lines()}
            line = lines["spiral (one episode)"]
            assert mcolors.to_hex(line.get_color()) == spiral and line.get_linestyle() == "--"
            expected = [0.0, 20.0, 50.0, 90.0] if title.startswith("test") else [0, 0, 10, 20]
            np.testing.assert_allclose(line.get_ydata(), expected)
            notes = [t for t in ax.texts if t.get_text().startswith("SAC")]
            # SAC trained on test tasks only; its steps are training steps: a note, no line.
            assert not any(label.startswith("SAC") for label in lines)
            if title.startswith("test"):
                assert len(notes) == 1 and mcolors.to_hex(notes[0].get_color()) == sac
                # Mean over both tasks of the env steps where each first reached 90 %.
                assert "2,500 training env steps (2/2 tasks)" in notes[0].get_text()
            else:
                assert not notes
    finally:
        plt.close(fig)
    path = plots.success_figure({"MP": _curves()}, str(tmp_path / "s.png"), _baselines())
    assert os.path.getsize(path) > 0


def test_sac_below_level_says_so():
    baselines = {"SAC": {"x": "training_env_steps",
                         "sets": {"test": {"env_steps": [[500, 1000]],
                                           "success": [[0.1, 0.4]]}}}}
    fig = plots.success_axes({"MP": _curves()}, baselines)
    try:
        texts = [t.get_text() for ax in fig.axes for t in ax.texts]
        note = "SAC from scratch: below 90 % (best 40 %)\nafter 1,000 training env steps"
        assert texts == [note] * 2
    finally:
        plt.close(fig)


@pytest.mark.parametrize("baseline, match", [
    ({"x": "episode_steps", "sets": {"training": [0.5]}}, "training"),
    ({"x": "seconds", "sets": {"test": [0.5]}}, "seconds"),
])
def test_bad_baseline_is_an_error(baseline, match):
    with pytest.raises(ValueError, match=match):
        plots.success_axes({"MP": _curves()}, {"spiral": baseline})


def test_compare_variants_passes_its_spiral_and_sac_results():
    from benchmarks.compare_variants import figure_baselines

    sac = {"env_steps": [[1000, 2000]], "success": [[0.5, 1.0]]}
    setting = {"spiral": {"pitch_mm": 1.0, "sets": {"test": [0.1, 0.3], "OOD": [0.0, 0.1]}},
               "sac": sac, "sac_r": sac}
    baselines = figure_baselines(setting)
    assert set(baselines) == {"spiral", "SAC", "SAC (reward r)"}
    assert baselines["SAC"] == {"x": "training_env_steps", "sets": {"test": sac}}
    fig = plots.success_axes({"MP": _curves()}, baselines)
    try:
        test_panel = next(ax for ax in fig.axes if ax.get_title().startswith("test"))
        colours = {mcolors.to_hex(t.get_color()) for t in test_panel.texts}
        assert colours == {mcolors.to_hex(plots.VARIANT_COLOURS["SAC"])}
        assert len(test_panel.texts) == 2
    finally:
        plt.close(fig)
    assert figure_baselines({}) == {}


@pytest.mark.slow
def test_spiral_curves_per_task_set():
    """One rollout for all sets; each set's curve is cumulative over one episode's steps."""
    import dataclasses

    import jax

    from benchmarks.compare_variants import spiral_curves
    from mjx_pih import tasks as tasks_lib
    from mjx_pih.env import PegInHoleEnv
    from mjx_pih.env_config import EnvConfig

    config = dataclasses.replace(EnvConfig(), episode_length=40)
    env = PegInHoleEnv(config)
    sets = {"test": tasks_lib.test_tasks(config, 3, 0), "OOD": tasks_lib.ood_tasks(config, 2, 0)}
    curves = spiral_curves(env, sets, 60, 1.0, jax.random.PRNGKey(0))
    assert set(curves) == {"test", "OOD"}
    for curve in curves.values():
        curve = np.asarray(curve)
        assert curve.size == 40  # the episode, not the longer adaptation axis
        assert np.all(np.diff(curve) >= 0) and 0 <= curve.min() and curve.max() <= 1
    # 40 steps of 1 mm along a 1 mm pitch spiral end ~3.6 mm out: short of any OOD hole (>= 5 mm).
    assert curves["OOD"][-1] == 0.0
    assert spiral_curves(env, sets, 10, 1.0, jax.random.PRNGKey(0))["test"] == \
        curves["test"][:10]


def test_merge_keeps_the_spiral_for_the_merged_figure(tmp_path):
    import json

    from benchmarks import compare_variants

    paths = []
    for variant in ("MP", "OP"):
        setting = {"adapt_steps": 5, "curves": {variant: _curves()}, "timing_s": {variant: {}}}
        if variant == "OP":  # the later part: merge must carry it over the first's
            setting["spiral"] = {"pitch_mm": 1.0, "sets": {"test": [0.1, 0.4]}}
        paths.append(str(tmp_path / f"compare_position_{variant}.json"))
        with open(paths[-1], "w") as f:
            json.dump({"device": "cpu", "settings": {"position": setting}}, f)
    out = tmp_path / "merged"
    assert compare_variants.main(["--merge", *paths, "--out-dir", str(out)]) == 0
    with open(out / "compare_merged.json") as f:
        merged = json.load(f)["settings"]["position"]
    assert merged["spiral"]["sets"] == {"test": [0.1, 0.4]}
    assert (out / "success_position_merged.png").stat().st_size > 0


def test_eval_cli_checks_its_baselines_file_before_work(tmp_path, capsys):
    import json

    from eval.cli import parse_args

    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    good.write_text(json.dumps(_baselines()))
    bad.write_text(json.dumps({"spiral": {"x": "episode_steps", "sets": {"val": [0.5]}}}))
    common = ["--run-dir", str(tmp_path / "no_run"), "--out", str(tmp_path / "out")]
    for path, message in ((bad, "--baselines: baseline 'spiral': task sets ['val']"),
                          (tmp_path / "absent.json", "--baselines: [Errno 2]"),
                          (good, "--run-dir")):  # a good file passes on to the next check
        with pytest.raises(SystemExit):
            parse_args([*common, "--baselines", str(path)])
        assert message in capsys.readouterr().err
