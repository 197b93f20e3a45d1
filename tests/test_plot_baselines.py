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
        note = "SAC from scratch: below 90 % (best 40 %) after 1,000 training env steps"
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
