"""Adversarial battery of the safety layer, the console scripts' arguments and export writes.

SafeRobot: bad limits refused at construction, bad actions / readings stop the robot before
a move, fuzzed action streams never leave the step bound or the box. CLIs: every bad
argument of mjx-pih-deploy / -export / -eval is exit 2 with a message before any work (no
robot made, no export touched). Writes: a kill at any step leaves a readable export.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from _adversarial import (
    RecordingRobot,
    assert_moves_within,
    assert_refused,
    deploy,
    make_export,
    mutate,
    sign,
    write_generation,
    write_variant,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mjx_pih.deploy import export_format as ef
from mjx_pih.deploy.robot import SafeRobot, SafetyStop
from mjx_pih.env_config import EnvConfig

STEP = [2e-3, 2e-3, 2e-3]
LOW, HIGH = [-0.06, -0.06, -0.011], [0.06, 0.06, 0.03]


def robot_at(pose=(0.0, 0.0, 0.01)):
    robot = RecordingRobot(EnvConfig())
    robot.pose = np.asarray(pose, np.float64)
    return robot


# --- SafeRobot ----------------------------------------------------------------------------
BAD_LIMITS = {
    "step nan": {"step_bound": [math.nan, 2e-3, 2e-3]},
    "step inf": {"step_bound": [math.inf, 2e-3, 2e-3]},
    "step zero": {"step_bound": [0.0, 2e-3, 2e-3]},
    "step negative": {"step_bound": [-2e-3, 2e-3, 2e-3]},
    "step empty": {"step_bound": []},
    "step 2-d": {"step_bound": [[2e-3] * 3]},
    "step text": {"step_bound": ["0.002"] * 3},
    "step none": {"step_bound": None},
    "step ragged": {"step_bound": [2e-3, [2e-3], 2e-3]},
    "step bools": {"step_bound": [True] * 3},
    "step huge int": {"step_bound": [10**30] * 3},
    "low nan": {"workspace_low": [math.nan, -0.06, -0.011]},
    "high nan": {"workspace_high": [0.06, math.nan, 0.03]},
    "low -inf": {"workspace_low": [-math.inf, -0.06, -0.011]},
    "high inf": {"workspace_high": [math.inf, 0.06, 0.03]},
    "inverted": {"workspace_low": HIGH, "workspace_high": LOW},
    "equal": {"workspace_low": LOW, "workspace_high": LOW},
    "thinner than a tenth of a step": {"workspace_high": [LOW[0] + 1e-4, 0.06, 0.03]},
    "low too short": {"workspace_low": LOW[:2]},
    "high too long": {"workspace_high": [*HIGH, 0.1]},
    **{f"force {v!r}": {"force_limit": v}
       for v in (0.0, -1.0, math.nan, math.inf, -math.inf, None, "30", True, [30.0])},
}


@pytest.mark.parametrize("name", list(BAD_LIMITS))
def test_bad_limits_are_refused_at_construction(name):
    robot = robot_at()
    kwargs = {"step_bound": STEP, "workspace_low": LOW, "workspace_high": HIGH, "force_limit": 20.0}
    kwargs.update(BAD_LIMITS[name])
    with pytest.raises(ValueError):
        SafeRobot(robot, **kwargs)
    assert robot.moves == []


BAD_ACTIONS = {"nan": [math.nan, 0, 0], "inf": [math.inf, 0, 0], "-inf": [0, -math.inf, 0],
               "1.5": [1.5, 0, 0], "-1e9": [0, 0, -1e9], "short": [0.1, 0.1],
               "long": [0.1] * 4, "2-d": [[0.1] * 3], "scalar": 0.5, "text": ["a", "b", "c"],
               "none": None, "ragged": [0.1, [0.1], 0.1]}


@pytest.mark.parametrize("name", list(BAD_ACTIONS))
def test_bad_actions_stop_before_a_move(name):
    robot = robot_at()
    safe = SafeRobot(robot, STEP, LOW, HIGH, force_limit=20.0)
    with pytest.raises(SafetyStop):
        safe.command(BAD_ACTIONS[name])
    assert robot.moves == [] and robot.stopped == 1


BAD_POSES = {"nan": [math.nan, 0, 0.01], "inf": [0, math.inf, 0.01],
             "outside x": [0.07, 0, 0.01], "below": [0, 0, -0.02], "above": [0, 0, 0.5],
             "short": [0, 0], "long": [0, 0, 0.01, 0]}


@pytest.mark.parametrize("name", list(BAD_POSES))
def test_bad_pose_readings_stop_before_a_move(name):
    robot = robot_at()
    safe = SafeRobot(robot, STEP, LOW, HIGH, force_limit=20.0)
    robot.pose = np.asarray(BAD_POSES[name], np.float64)
    with pytest.raises(SafetyStop):
        safe.command([0.1, 0.1, 0.1])
    assert robot.moves == [] and robot.stopped == 1


@pytest.mark.parametrize("wrench", [[math.nan] * 6, [0.0] * 5, [0, 0, 25.0, 0, 0, 0],
                                    [math.inf, 0, 0, 0, 0, 0]],
                         ids=["nan", "short", "over the limit", "inf"])
def test_bad_wrench_stops_after_the_move(wrench):
    robot = robot_at()
    robot.read_wrench = lambda: np.asarray(wrench, np.float64)
    safe = SafeRobot(robot, STEP, LOW, HIGH, force_limit=20.0)
    with pytest.raises(SafetyStop):
        safe.command([0.0, 0.0, -0.5])
    assert len(robot.moves) == 1 and robot.stopped == 1


floats = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(step=st.lists(st.floats(1e-5, 1e-2), min_size=3, max_size=3),
       half=st.lists(st.floats(1e-3, 0.1), min_size=3, max_size=3),
       actions=st.lists(st.lists(floats | st.floats(-1, 1), min_size=3, max_size=3),
                        min_size=1, max_size=30))
def test_fuzzed_action_streams_stay_in_bounds(step, half, actions):
    """Any stream of actions (NaN, inf, huge, in range): each either stops the robot without
    a move, or moves within the step bound to a pose inside the box."""
    low, high = -np.asarray(half), np.asarray(half)
    robot = robot_at((0.0, 0.0, 0.0))
    safe = SafeRobot(robot, step, low, high, force_limit=20.0)
    for action in actions:
        before = len(robot.moves)
        try:
            safe.command(action)
        except SafetyStop:
            assert len(robot.moves) == before
            continue
        assert len(robot.moves) == before + 1
    assert_moves_within([robot], step, low, high)


# --- mjx-pih-deploy arguments ----------------------------------------------------------------
@pytest.fixture(scope="module")
def export(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("valid") / "mp")
    return out, make_export(out)


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    root = tmp_path_factory.mktemp("paths")
    afile = root / "afile"
    afile.write_text("user data")
    (root / "adir").mkdir()
    return {"file": str(afile), "under file": str(afile / "x" / "out.json"),
            "dir": str(root / "adir"), "root": str(root)}


DEPLOY_ARGS = {
    "episodes 0": (["--episodes", "0"], "--episodes"),
    "episodes -1": (["--episodes", "-1"], "--episodes"),
    "episodes 10**12": (["--episodes", str(10**12)], "--episodes"),
    "episodes text": (["--episodes", "abc"], "--episodes"),
    "episodes 1.5": (["--episodes", "1.5"], "--episodes"),
    "steps 0": (["--steps", "0"], "--steps"),
    "steps 10**12": (["--steps", str(10**12)], "--steps"),
    "seed -1": (["--seed", "-1"], "--seed"),
    "seed 2**70": (["--seed", str(2**70)], "--seed"),
    "seed text": (["--seed", "x"], "--seed"),
    "force 0": (["--force-limit", "0"], "--force-limit"),
    "force -1": (["--force-limit", "-1"], "--force-limit"),
    "force nan": (["--force-limit", "nan"], "--force-limit"),
    "force inf": (["--force-limit", "inf"], "--force-limit"),
    "force 1e9": (["--force-limit", "1e9"], "--force-limit"),
    "force text": (["--force-limit", "x"], "--force-limit"),
    "tasks bogus": (["--tasks", "bogus"], "--tasks"),
    "mode bogus": (["--mode", "bogus"], "--mode"),
    "missed-m bogus": (["--missed-m", "bogus"], "--missed-m"),
    "unknown option": (["--speed", "fast"], "--speed"),
    "frames is a file": (["--frames", "{file}"], "--frames"),
    "frames under a file": (["--frames", "{under file}"], "--frames"),
    "out exists": (["--out", "{file}"], "--out"),
    "out is a dir": (["--out", "{dir}"], "--out"),
    "out under a file": (["--out", "{under file}"], "--out"),
}


@pytest.mark.parametrize("name", list(DEPLOY_ARGS))
def test_bad_deploy_arguments(export, paths, name):
    args, word = DEPLOY_ARGS[name]
    args = [a.format(**paths) for a in args]
    assert_refused(*deploy(export[0], *args), word)
    with open(paths["file"]) as f:
        assert f.read() == "user data"  # nothing written over


@pytest.mark.parametrize("target", ["missing", "file", "dir"])
def test_deploy_of_what_is_not_an_export(paths, tmp_path, target):
    where = {"missing": str(tmp_path / "nothing"), "file": paths["file"],
             "dir": paths["dir"]}[target]
    assert_refused(*deploy(where), "mjx-pih-deploy")


@pytest.mark.parametrize("edit, word, args", [
    ((("variant",), "OP"), "trajectory", ("--mode", "single")),
    ((("sensor",), "force"), "sensor", ()),
    ((("train_tasks",), None), "training tasks", ())],
    ids=["OP single", "force sensor", "no tasks"])
def test_undeployable_exports(export, tmp_path, edit, word, args):
    """Valid exports a robot cannot run (OP's sparse reward adapts per trajectory only; a
    force label without an F/T encoder; --tasks train without training tasks)."""
    src, manifest = export
    (path, value) = edit
    changed = (mutate(manifest, path, value) if value is not None
               else {k: v for k, v in manifest.items() if k != "train_tasks"})
    if path == ("variant",):
        changed = mutate(changed, ("pearl_config", "variant"), value)
    bad = write_variant(src, str(tmp_path / "bad"), sign(changed))
    assert_refused(*deploy(bad, "--tasks", "train", *args), word)


def test_deploy_out_is_written_whole_and_only_with_force(export, paths, tmp_path):
    out = str(tmp_path / "summary.json")
    rc, err, _ = deploy(export[0], "--out", out)
    assert rc == 0, err
    first = json.loads(pathlib.Path(out).read_text())
    assert first["export_signed"] is True and first["episodes"] == 1
    assert_refused(*deploy(export[0], "--out", out), "--force")
    rc, err, _ = deploy(export[0], "--out", out, "--force", "--seed", "3")
    assert rc == 0 and json.loads(pathlib.Path(out).read_text())["seed"] == 3
    assert [p for p in os.listdir(tmp_path) if p.startswith(".")] == []  # no temp left


# --- mjx-pih-export and mjx-pih-eval arguments -----------------------------------------------
def run_cli(main, argv):
    """(exit code, stderr) of a console script's main; tracebacks propagate."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = main(argv)
        except SystemExit as exit_:
            rc = exit_.code
    return rc, err.getvalue()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Run directories: one with a valid config.json, and corrupt ones."""
    from mjx_pih.pearl.config import PearlConfig

    root = tmp_path_factory.mktemp("runs")
    good = {"pearl": dataclasses.asdict(PearlConfig()), "env": dataclasses.asdict(EnvConfig())}
    texts = {
        "good": json.dumps(good), "not json": "{pearl", "a list": "[1, 2]", "null": "null",
        "no pearl": json.dumps({"env": good["env"]}),
        "pearl is a list": json.dumps({**good, "pearl": [1]}),
        "unknown field": json.dumps({**good, "pearl": {**good["pearl"], "speed": 1}}),
        "bad variant": json.dumps({**good, "pearl": {**good["pearl"], "variant": "XX"}}),
        "bad env": json.dumps({**good, "env": {**good["env"], "max_step_mm": -1}}),
        "env text field": json.dumps({**good, "env": {**good["env"], "episode_length": "x"}}),
        "empty": "",
    }
    dirs = {}
    for name, text in texts.items():
        d = root / name.replace(" ", "_")
        d.mkdir()
        (d / "config.json").write_text(text)
        dirs[name] = str(d)
    (root / "no_config").mkdir()
    dirs["no config.json"] = str(root / "no_config")
    dirs["missing"] = str(root / "nowhere")
    return dirs


CORRUPT_RUNS = ["not json", "a list", "null", "no pearl", "pearl is a list", "unknown field",
                "bad variant", "bad env", "env text field", "empty", "no config.json",
                "missing"]


@pytest.mark.parametrize("run", CORRUPT_RUNS)
def test_export_cli_refuses_a_corrupt_run(runs, tmp_path, run):
    from train.export_cli import main

    rc, err = run_cli(main, ["--run-dir", runs[run], "--out", str(tmp_path / "e")])
    assert rc == 2 and "--run-dir" in err and "Traceback" not in err, err
    assert not os.path.exists(tmp_path / "e")


@pytest.mark.parametrize("name", ["existing export", "file", "under a file", "user dir",
                                  "user dir forced", "step -1", "step text",
                                  "step and best"])
def test_export_cli_refuses_bad_targets_before_work(runs, export, paths, name):
    from train.export_cli import main

    src, manifest = export
    out = {"existing export": src, "file": paths["file"], "under a file": paths["under file"],
           "user dir": paths["root"], "user dir forced": paths["root"]}.get(name, "/tmp/x")
    extra = {"user dir forced": ["--force"], "step -1": ["--step", "-1"],
             "step text": ["--step", "x"], "step and best": ["--step", "1", "--best"]}
    rc, err = run_cli(main, ["--run-dir", runs["good"], "--out", out, *extra.get(name, [])])
    assert rc == 2 and err.strip() and "Traceback" not in err, err
    assert ef.read(src)[1] == manifest  # the existing export is untouched
    with open(paths["file"]) as f:
        assert f.read() == "user data"


EVAL_ARGS = {
    "test-tasks -1": ["--test-tasks", "-1"], "test-tasks 0": ["--test-tasks", "0"],
    "ood-tasks 0": ["--ood-tasks", "0"], "ood-tasks 10**9": ["--ood-tasks", str(10**9)],
    "steps 0": ["--steps", "0"], "trials 10**12": ["--trials", str(10**12)],
    "latent 0": ["--latent-size", "0"], "variant XX": ["--variant", "XX"],
    "out is a file": ["--out", "{file}"], "out under a file": ["--out", "{under file}"],
    "out holds curves": ["--out", "{curves}"],
}


@pytest.mark.parametrize("name", list(EVAL_ARGS) + [f"run {r}" for r in CORRUPT_RUNS])
def test_eval_cli_refuses_bad_arguments_before_work(runs, paths, tmp_path, name):
    from eval.cli import main

    curves = tmp_path / "old"
    curves.mkdir()
    (curves / "curves.json").write_text("{}")
    run = runs[name[4:]] if name.startswith("run ") else runs["good"]
    extra = [a.format(curves=str(curves), **paths) for a in EVAL_ARGS.get(name, [])]
    rc, err = run_cli(main, ["--run-dir", run, "--out", str(tmp_path / "new"), *extra])
    assert rc == 2 and err.strip() and "Traceback" not in err, err
    assert (curves / "curves.json").read_text() == "{}"


# --- atomic writes ------------------------------------------------------------------------
class Killed(BaseException):
    """A kill -9 stand-in: nothing after it runs, not even cleanup (see ``killed_at``)."""


STAGES = ["savez", "manifest", "fsync", "install", "exchange", "cleanup"]


@pytest.mark.parametrize("stage", STAGES)
@pytest.mark.parametrize("exchange", [True, False], ids=["exchange", "two renames"])
def test_a_kill_at_any_step_leaves_an_export(export, tmp_path, monkeypatch, stage, exchange):
    src = export[0]
    out = str(tmp_path / "exp")
    write_generation(out, 1, template=src)
    real = {"savez": np.savez, "dump": json.dump, "fsync": ef._fsync_dir,
            "exchange": ef._exchange, "rename": os.rename, "rmtree": ef.shutil.rmtree}

    def killer(name):
        def hook(*args, **kwargs):
            monkeypatch.setattr(ef.shutil, "rmtree", lambda *a, **k: None)  # no cleanup
            raise Killed(name)
        return hook

    if not exchange:
        monkeypatch.setattr(ef, "_exchange", lambda a, b: False)
    if stage == "savez":
        monkeypatch.setattr(ef.np, "savez", killer(stage))
    elif stage == "manifest":
        monkeypatch.setattr(ef.json, "dump", killer(stage))
    elif stage == "fsync":
        monkeypatch.setattr(ef, "_fsync_dir", killer(stage))
    elif stage == "install":
        monkeypatch.setattr(ef, "_install", killer(stage))
    elif stage == "exchange":
        if exchange:
            monkeypatch.setattr(ef, "_exchange", killer(stage))
        else:  # between the two renames of the fallback
            calls = []

            def rename(a, b):
                calls.append((a, b))
                if len(calls) == 2:
                    killer(stage)()
                return real["rename"](a, b)
            monkeypatch.setattr(ef.os, "rename", rename)
    elif stage == "cleanup":
        monkeypatch.setattr(ef.shutil, "rmtree", killer(stage))
    with pytest.raises(Killed):
        write_generation(out, 2, template=src)
    monkeypatch.undo()
    if stage == "exchange" and not exchange:
        # The one gap without an atomic swap: the reader names where the old export is.
        with pytest.raises(ef.ExportError, match="interrupted write left the previous"):
            ef.read(out)
        return
    generation = ef.read(out)[1]["generation"]
    assert generation == (2 if stage == "cleanup" else 1)
    write_generation(out, 3, template=src)  # debris of the killed write does not block the next
    assert ef.read(out)[1]["generation"] == 3


def test_kill_9_while_exporting_keeps_a_usable_export(export, tmp_path):
    """A real SIGKILL at random moments of a process rewriting the export in a loop."""
    out = str(tmp_path / "exp")
    write_generation(out, 0, template=export[0])
    code = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from _adversarial import write_generation
        for generation in range(1, 10_000):
            write_generation({out!r}, generation, template={export[0]!r})
            print(generation, flush=True)
    """)
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(6):
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                                cwd=os.path.dirname(os.path.dirname(__file__)))
        proc.stdout.readline()  # it is writing
        time.sleep(rng.uniform(0.0, 0.05))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        seen.add(ef.read(out)[1]["generation"])  # whichever generation: whole and valid
    assert len(seen) > 1  # the kills landed while generations were being replaced


def test_write_refuses_bad_input_before_touching_the_old_export(export, tmp_path):
    src, manifest = export
    out = str(tmp_path / "exp")
    write_generation(out, 1, template=src)
    before = ef.read(out)[1]
    arrays = ef.read(src)[0]
    body = {k: v for k, v in manifest.items()
            if k not in ("format_version", "layers", ef.CHECKSUM_FIELD)}
    bad = [({**arrays, "policy/params/MLP_0/Dense_0/kernel": np.full((7, 8), np.nan)}, body,
            "NaN"),
           ({**arrays, "policy/params/MLP_0/Dense_0/kernel": np.ones((7, 8), np.int32)}, body,
            "int32"),
           (arrays, mutate(body, ("step_bound", 0), 0.02), "step_bound"),
           (arrays, mutate(body, ("workspace_high", 0), 1.0), "workspace_high"),
           (arrays, {**body, "extra": object()}, "JSON")]
    for arrays_, body_, word in bad:
        with pytest.raises(ef.ExportError, match=word):
            ef.write(out, arrays_, body_)
        assert ef.read(out)[1] == before
    with pytest.raises(ef.ExportError, match="--force"):
        ef.write(out, arrays, body, overwrite=False)
    for target in (os.path.join(out, ef.MANIFEST_FILE), str(tmp_path)):
        with pytest.raises(ef.ExportError, match="not a directory|not an export"):
            ef.write(target, arrays, body)
    os.symlink(out, str(tmp_path / "link"))
    with pytest.raises(ef.ExportError, match="symbolic link"):
        ef.write(str(tmp_path / "link"), arrays, body)
    assert ef.read(out)[1] == before


LEGACY = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                      "benchmarks", "results", "archive", "exports", "mp_camera_cpu")


def test_sign_upgrades_a_legacy_export_keeping_its_weights(tmp_path):
    """--sign: a committed format-1 export becomes a signed one the robot loader accepts."""
    import shutil

    from train.export_cli import main

    old = str(tmp_path / "legacy")
    shutil.copytree(LEGACY, old)
    before, manifest = ef.read(old, allow_unsigned=True)
    with pytest.raises(ef.ExportError, match="signed"):
        ef.read(old)
    bad = str(tmp_path / "bad")
    raw = json.loads(pathlib.Path(old, ef.MANIFEST_FILE).read_text())
    write_variant(old, bad, mutate(raw, ("step_bound", 0), 1.0))
    rc, err = run_cli(main, ["--sign", bad])
    assert rc == 2 and "step_bound" in err, err
    assert json.loads(pathlib.Path(bad, ef.MANIFEST_FILE).read_text()) == mutate(
        raw, ("step_bound", 0), 1.0)  # untouched
    rc, err = run_cli(main, ["--sign", old])
    assert rc == 0, err
    after, signed = ef.read(old)
    assert signed["signed_from_version"] == 1 and ef.is_signed(signed)
    assert signed["obs_scale"] == manifest["obs_scale"]
    for name in before:
        np.testing.assert_array_equal(after[name], before[name])
    for argv in (["--sign", old], ["--sign", old, "--out", str(tmp_path / "x")],
                 ["--sign", str(tmp_path / "nothing")]):
        rc, err = run_cli(main, argv)
        assert rc == 2 and err.strip() and "Traceback" not in err, (argv, err)


def test_written_exports_have_ordinary_permissions(export, tmp_path):
    """Built in a private temporary directory, the export still ends readable as usual."""
    mask = os.umask(0)
    os.umask(mask)
    out = str(tmp_path / "exp")
    write_generation(out, 1, template=export[0])
    assert os.stat(out).st_mode & 0o777 == 0o777 & ~mask


NUMBER_TEXT = (st.integers(-2**80, 2**80).map(str) | st.floats().map(repr) | st.text(max_size=6)
               | st.sampled_from(["nan", "inf", "-inf", "1e309", "0x10", "1_000", " 5", "", "-0"]))
DEPLOY_BOUNDS = {"--episodes": (1, 100_000), "--steps": (1, 100_000), "--seed": (0, 2**32 - 1),
                 "--force-limit": (0, 1000.0), "--ft-tare": (0, 1000)}


@pytest.mark.parametrize("module, argv", [
    ("mjx_pih.deploy.cli", ["EXPORT", "--episodes=--"]),
    ("train.cli", ["--iterations=--"]),
    ("train.export_cli", ["--run-dir=--"]),
    ("train.demo", ["--tasks=--"]),
    ("eval.cli", ["--run-dir", "r", "--out=--"]),
])
def test_an_option_given_the_separator_as_its_value_is_exit_2(module, argv, export, capsys):
    """``--opt=--``: argparse drops the ``--`` and hands the option an empty list, past its
    type (the fuzzed test above found ``--episodes=--`` parsed to [])."""
    import importlib

    argv = [export[0] if a == "EXPORT" else a for a in argv]
    with pytest.raises(SystemExit) as exit_:
        importlib.import_module(module).parse_args(argv)
    assert exit_.value.code == 2
    assert f"argument {argv[-1].split('=')[0]}: expected a value" in capsys.readouterr().err


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(option=st.sampled_from(sorted(DEPLOY_BOUNDS)), text=NUMBER_TEXT)
def test_fuzzed_deploy_numbers_parse_in_bounds_or_exit_2(export, option, text):
    """Any text for a numeric option: parsed to a value inside its bounds, or exit 2 with a
    message naming the option (never a traceback, never an unbounded value)."""
    from mjx_pih.deploy.cli import parse_args

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            args = parse_args([export[0], f"{option}={text}"])
        except SystemExit as exit_:
            assert exit_.code == 2 and option in err.getvalue(), err.getvalue()
            return
    value = getattr(args, option[2:].replace("-", "_"))
    low, high = DEPLOY_BOUNDS[option]
    assert math.isfinite(value) and low <= value <= high
    assert value > 0 if option == "--force-limit" else isinstance(value, int)
