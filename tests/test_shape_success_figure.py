"""The per-shape success figure on small synthetic result files: what it counts and draws."""

import json

import numpy as np
import pytest

from benchmarks import shape_success_figure as ssf


def _episodes(*pairs):
    return [{"task_mm": [0.0, 0.0], "success": ok, "steps": n, "safety_stop": None}
            for ok, n in pairs]


def deploy_sim(variant="MP", sensor="camera", motion="camera", shape=None, steps=150,
               train=((True, 10), (True, 30), (False, 150), (True, 150)),
               test=((True, 5), (False, 150))):
    """A benchmarks.deploy_sim record (older ones have no shape: CPSH)."""
    def summary(pairs):
        row = {"variant": variant, "sensor": sensor, "motion": motion, "steps": steps,
               "per_episode": _episodes(*pairs)}
        return row if shape is None else {**row, "shape": shape}

    return {"benchmark": "deploy_sim", "summaries": {"train": summary(train),
                                                     "test": summary(test)}}


def distill_shapes(shape, train, test=None, per_episode=True, motion=None):
    """A benchmarks.distill_shapes record; ``per_episode=False`` as written before;
    ``motion`` its ``motion_source`` (None: absent, as written before)."""
    def row(pairs):
        out = {"success_rate": float(np.mean([ok for ok, _ in pairs])), "episodes": len(pairs)}
        return {**out, "per_episode": _episodes(*pairs)} if per_episode else out

    return {"benchmark": "distill_shapes", "shape": shape, "adapt_steps": 150,
            **({} if motion is None else {"motion_source": motion}),
            "success": {"train": {"mp_force_own": row(train)},
                        "test": {"mp_force_own": row(test or train)}}}


def _write(tmp_path, name, record):
    path = tmp_path / name
    path.write_text(json.dumps(record))
    return str(path)


def test_success_curve_counts_episodes_inserted_within_n_steps():
    curve = ssf.success_curve([(True, 10), (True, 30), (False, 150), (True, 150)], 150)
    assert curve.shape == (150,)
    assert curve[8] == 0.0 and curve[9] == 0.25  # n = 9, 10
    assert curve[28] == 0.25 and curve[29] == 0.5  # n = 29, 30
    assert curve[148] == 0.5 and curve[149] == 0.75  # inserted on the last step counts


def test_runs_are_labelled_by_what_the_file_says(tmp_path):
    camera, _ = ssf.runs_of("c.json", deploy_sim())
    assert {(r.agent, r.shape, r.tasks) for r in camera} == {("MP-Camera", "CPSH", "train"),
                                                             ("MP-Camera", "CPSH", "test")}
    op, _ = ssf.runs_of("o.json", deploy_sim(variant="OP", motion="sparse success r",
                                             shape="GPGH", steps=1000))
    assert {r.agent for r in op} == {"OP"} and {r.shape for r in op} == {"GPGH"}
    force, _ = ssf.runs_of("f.json", deploy_sim(sensor="force", motion="F/T", shape="GPCS"))
    assert {r.agent for r in force} == {"MP-Force"}
    runs, skipped = ssf.runs_of("p.json", deploy_sim(motion="privileged"))
    assert runs == [] and len(skipped) == 2 and skipped[0].agent is None  # a diagnosis
    runs, skipped = ssf.runs_of("old.json", distill_shapes("GPGH", [(True, 3)],
                                                           per_episode=False))
    assert runs == [] and {s.reason for s in skipped} == {ssf.NO_STEPS}


def test_a_camera_m_teacher_is_its_own_curve_drawn_only_where_it_exists(tmp_path):
    """distill_shapes with camera m as the actual context: its own agent, drawn beside
    MP-Force on CPSH; the GPGH panel, which has none, does not name it."""
    runs, _ = ssf.runs_of("c.json", distill_shapes("CPSH", [(True, 40)], motion="camera"))
    assert {r.agent for r in runs} == {ssf.CAMERA_TAUGHT}
    runs, _ = ssf.runs_of("p.json", distill_shapes("CPSH", [(True, 40)], motion="privileged"))
    assert {r.agent for r in runs} == {"MP-Force"}
    paths = [_write(tmp_path, "cam.json", distill_shapes("CPSH", [(True, 40)], motion="camera")),
             _write(tmp_path, "mpf.json", distill_shapes("CPSH", [(True, 20)])),
             _write(tmp_path, "gpgh.json", distill_shapes("GPGH", [(True, 30)]))]
    runs, skipped = ssf.collect(paths)
    shown = ssf.figure(ssf.curves(runs), str(tmp_path / "fig.png"), skipped)
    assert shown["CPSH"]["train"]["drawn"] == ["MP-Force", ssf.CAMERA_TAUGHT]
    assert ssf.CAMERA_TAUGHT not in shown["GPGH"]["train"]["absent"]
    assert shown["GPGH"]["train"]["drawn"] == ["MP-Force"]


def test_curves_average_over_runs_with_their_spread():
    runs = [ssf.Run("MP-Force", "GPGH", "train", 150, "a", [(True, 20), (False, 150)]),
            ssf.Run("MP-Force", "GPGH", "train", 150, "b", [(True, 20), (True, 40)])]
    curve = ssf.curves(runs)["GPGH"]["train"]["MP-Force"]
    assert curve["runs"] == 2 and curve["episodes"] == [2, 2] and curve["budget"] == 150
    assert curve["mean"][18] == 0.0 and curve["mean"][19] == 0.5  # both at 1/2 from n = 20
    assert curve["mean"][39] == pytest.approx(0.75)  # (1/2 + 1) / 2 from n = 40
    assert curve["std"][39] == pytest.approx(0.25)
    assert curve["success_at"] == {"50": 0.75, "100": 0.75, "150": 0.75}
    shorter = ssf.Run("MP-Force", "GPGH", "train", 100, "c", [(True, 90)])
    assert ssf.curves([*runs, shorter])["GPGH"]["train"]["MP-Force"]["budget"] == 100


def test_figure_draws_what_exists_and_names_what_is_absent(tmp_path):
    paths = [_write(tmp_path, "cam.json", deploy_sim()),
             _write(tmp_path, "gpgh.json", distill_shapes("GPGH", [(True, 30), (True, 60)])),
             _write(tmp_path, "gpcs_old.json", distill_shapes("GPCS", [(True, 3)],
                                                              per_episode=False)),
             # OP on CPSH for 1,000 steps: 1 of 4 in by 400, 3 of 4 by 1,000
             _write(tmp_path, "op.json", deploy_sim(
                 variant="OP", motion="sparse success r", shape="CPSH", steps=1000,
                 train=((True, 400), (True, 700), (True, 1000), (False, 1000)),
                 test=((False, 1000),)))]
    runs, skipped = ssf.collect(paths)
    data = ssf.curves(runs)
    png = tmp_path / "fig.png"
    shown = ssf.figure(data, str(png), skipped)
    assert png.stat().st_size > 10_000
    cpsh = shown["CPSH"]["train"]
    assert cpsh["drawn"] == ["MP-Camera", "OP"]
    assert cpsh["absent"] == {"MP-Force": "no result file"}
    assert cpsh["op_long"] == pytest.approx(0.75)  # the dashed line after 1,000 steps
    assert cpsh["x_max"] == ssf.OP_X_LIMIT  # OP's curve is cut at 500 steps
    assert data["CPSH"]["train"]["OP"]["success_at"]["500"] == pytest.approx(0.25)
    assert shown["CPSH"]["test"]["op_long"] == 0.0
    gpgh = shown["GPGH"]["train"]
    assert gpgh["drawn"] == ["MP-Force"] and gpgh["op_long"] is None and gpgh["x_max"] == 150
    assert set(gpgh["absent"]) == {"MP-Camera", "OP"}
    assert shown["GPCS"]["test"]["absent"] == {"MP-Camera": "no result file",
                                               "MP-Force": ssf.NO_STEPS,
                                               "OP": "no result file"}


def test_main_writes_the_figure_and_its_numbers(tmp_path, capsys):
    path = _write(tmp_path, "cam.json", deploy_sim())
    out_json = tmp_path / "numbers.json"
    assert ssf.main([path, "--out-png", str(tmp_path / "f.png"),
                     "--out-json", str(out_json)]) == 0
    numbers = json.loads(out_json.read_text())
    assert numbers["inputs"] == [path]
    train = numbers["curves"]["CPSH"]["train"]["MP-Camera"]
    assert train["success_at"]["150"] == 0.75 and train["episodes"] == [4]
    assert "CPSH train: MP-Camera 75 % within 150" in capsys.readouterr().out


@pytest.mark.parametrize("record, word", [
    ({"benchmark": "other"}, "neither"),
    (deploy_sim(train=((True, 0),)), "steps >= 1"),
    (deploy_sim(train=((1, 10),)), "bool success"),
    (deploy_sim(train=()), "empty"),
], ids=["unknown format", "zero steps", "success not bool", "no episodes"])
def test_bad_result_files_are_refused_by_name(tmp_path, capsys, record, word):
    path = _write(tmp_path, "bad.json", record)
    with pytest.raises(SystemExit) as exit_:
        ssf.main([path, "--out-png", str(tmp_path / "f.png")])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert word in err and "bad.json" in err and "Traceback" not in err
    assert not (tmp_path / "f.png").exists()


def test_a_missing_file_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        ssf.main([str(tmp_path / "nothing.json"), "--out-png", str(tmp_path / "f.png")])
    assert "no such file" in capsys.readouterr().err


def test_a_partial_deploy_sim_run_is_skipped():
    record = {**deploy_sim(), "partial": True}
    runs, skipped = ssf.runs_of("p.json", record)
    assert runs == [] and {s.reason for s in skipped} == {ssf.PARTIAL}
