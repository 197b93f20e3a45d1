"""Adversarial battery of the training side: corrupted checkpoints, changed configs, foreign
run-dir files, bad CLI arguments, bad tasks and actions, success off the plate.

Every case asserts a clean refusal (the module's error naming the problem, or exit status 2
with one ``error:`` line and no traceback) or correct handling, and that the run's record is
left as it was. Generated cases are counted per class in ``CASES`` (printed with ``-s``).
"""

import collections
import dataclasses
import io
import json
import os
import shutil
import sys
from contextlib import redirect_stderr, redirect_stdout

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv, inserted
from mjx_pih.env_config import EnvConfig
from mjx_pih.pearl.adaptation import adapt
from mjx_pih.pearl.config import MAX_SEED, PearlConfig
from mjx_pih.pearl.loop import (
    CHECKSUMS,
    CheckpointError,
    LoopOptions,
    RunDirError,
    TrainingDiverged,
    best_iteration,
    check_run_dir,
    metrics_table,
    restore_params,
    train,
    verify_checkpoint,
)
from mjx_pih.pearl.train import make_trainer
from mjx_pih.probe import PointGoalEnv

MM = 1e-3
CASES = collections.Counter()
HYPOTHESIS = settings(deadline=None, max_examples=40, derandomize=True,
                      suppress_health_check=[HealthCheck.function_scoped_fixture,
                                             HealthCheck.too_slow])

TINY = PearlConfig(num_train_tasks=2, envs_per_task=1, grad_steps=2, meta_batch=2,
                   batch_size=16, context_batch=8, replay_capacity=200, hidden=(16,),
                   iterations=3, reward_scale=1.0)
OPTIONS = LoopOptions(checkpoint_every=1, eval_steps=10, eval_trials=1, num_test_tasks=2,
                      progress=False)


@pytest.fixture(scope="module", autouse=True)
def _report_counts():
    yield
    print("\nadversarial training cases by class:", dict(sorted(CASES.items())),
          "total", sum(CASES.values()), file=sys.stderr)


@pytest.fixture(scope="module")
def probe():
    return PointGoalEnv()


def _train(env, config, run_dir, **kwargs):
    return train(env, config, str(run_dir), train_tasks=env.tasks(config.num_train_tasks),
                 test_tasks=env.tasks(2, seed=1), **{"options": OPTIONS, **kwargs})


@pytest.fixture(scope="module")
def base_run(probe, tmp_path_factory):
    """A finished 3-iteration run with checkpoints 1, 2, 3 and a best snapshot."""
    run = tmp_path_factory.mktemp("base") / "run"
    _train(probe, TINY, run)
    return run


def _copy(base, tmp_path, name="run"):
    dest = tmp_path / name
    shutil.copytree(base, dest)
    return dest


def _snapshot_files(run):
    """Bytes of the run's record files (what a refusal must leave untouched)."""
    return {name: (run / name).read_bytes() for name in ("config.json", "metrics.csv")
            if (run / name).exists()}


def _files(step_dir):
    return sorted(str(p.relative_to(step_dir)) for p in step_dir.rglob("*")
                  if p.is_file() and p.name != CHECKSUMS)


def _corrupt(path, mode, offset=None, mask=0xFF):
    data = path.read_bytes()
    if mode == "truncate":
        path.write_bytes(data[:len(data) // 2])
    elif mode == "delete":
        path.unlink()
    elif mode == "flip":
        i = len(data) // 2 if offset is None else offset % max(len(data), 1)
        path.write_bytes(data[:i] + bytes([data[i] ^ mask]) + data[i + 1:] if data
                         else b"\x00")
    elif mode == "append":
        path.write_bytes(data + b"\x00")
    return data


# --- checkpoints --------------------------------------------------------------------------
def test_intact_checkpoints_verify_and_list_every_file(base_run):
    for step in (1, 2, 3):
        step_dir = base_run / "checkpoints" / str(step)
        assert verify_checkpoint(str(step_dir)) is None
        listed = json.loads((step_dir / CHECKSUMS).read_text())["files"]
        assert sorted(listed) == _files(step_dir)
    assert verify_checkpoint(str(base_run / "best" / str(best_iteration(str(base_run))))) is None


@pytest.mark.parametrize("mode", ["truncate", "delete", "flip", "append"])
def test_every_damaged_file_of_the_latest_checkpoint_is_named(base_run, tmp_path, mode):
    """Each file of checkpoint 3, damaged in turn: verification names it."""
    run = _copy(base_run, tmp_path)
    step_dir = run / "checkpoints" / "3"
    for rel in _files(step_dir):
        original = _corrupt(step_dir / rel, mode)
        reason = verify_checkpoint(str(step_dir))
        assert reason is not None and rel in reason, (mode, rel, reason)
        (step_dir / rel).write_bytes(original)
        CASES["checkpoint: damaged file (verify)"] += 1
    assert verify_checkpoint(str(step_dir)) is None


@HYPOTHESIS
@given(data=st.data())
def test_flipped_bits_anywhere_are_detected(base_run, tmp_path_factory, data):
    run = tmp_path_factory.mktemp("flip") / "run"
    if not run.exists():
        shutil.copytree(base_run / "checkpoints" / "3", run)
    rel = data.draw(st.sampled_from(_files(run)))
    path = run / rel
    original = path.read_bytes()
    offset = data.draw(st.integers(0, max(len(original) - 1, 0)))
    mask = data.draw(st.integers(1, 255))
    _corrupt(path, "flip", offset, mask)
    try:
        assert verify_checkpoint(str(run)) is not None
    finally:
        path.write_bytes(original)
    CASES["checkpoint: flipped bits (verify)"] += 1


@pytest.mark.parametrize("mode", ["truncate", "delete", "flip"])
@pytest.mark.parametrize("which", ["data", "metadata"])
def test_restore_falls_back_to_the_newest_intact_checkpoint(probe, base_run, tmp_path, mode,
                                                            which, capsys):
    run = _copy(base_run, tmp_path)
    step_dir = run / "checkpoints" / "3"
    files = _files(step_dir)
    data = [f for f in files if "/d/" in f]
    rel = max(data, key=lambda f: (step_dir / f).stat().st_size) if which == "data" else \
        "default/_METADATA"
    _corrupt(step_dir / rel, mode)
    _, state = restore_params(str(run), probe, TINY, probe.tasks(TINY.num_train_tasks))
    assert int(state.grad_steps) == 2 * TINY.grad_steps  # checkpoint 2's
    assert "checkpoint 3" in capsys.readouterr().err
    with pytest.raises(CheckpointError, match=f"3 .*{rel.split('/')[-1]}"):
        restore_params(str(run), probe, TINY, probe.tasks(TINY.num_train_tasks), step=3)
    CASES["checkpoint: restore falls back"] += 1


def test_resume_skips_damaged_latest_and_keeps_the_record(probe, base_run, tmp_path, capsys):
    run = _copy(base_run, tmp_path)
    _corrupt(run / "checkpoints" / "3" / "default" / "_METADATA", "flip")
    before = _snapshot_files(run)
    cut = dataclasses.replace(TINY, iterations=2)  # resumed at its end: no iteration runs
    row = _train(probe, cut, run, resume=True)
    out = capsys.readouterr().out
    assert "skipped checkpoint 3" in out and "resumed from iteration 2" in out
    assert row["iteration"] == 2
    assert not (run / "checkpoints" / "3").exists()
    assert len(os.listdir(run / "corrupt_checkpoints")) == 1
    # config.json is the run's, with the new stopping point.
    stored, previous = (json.loads(t) for t in ((run / "config.json").read_text(),
                                                 before["config.json"]))
    previous["pearl"]["iterations"] = 2
    assert stored == previous
    CASES["checkpoint: resume falls back"] += 1


@pytest.mark.slow
def test_resume_after_damage_continues_to_the_uninterrupted_result(probe, base_run, tmp_path):
    """Resumed from checkpoint 2 after 3 was damaged, iteration 3 is recomputed bit-equal."""
    run = _copy(base_run, tmp_path)
    (run / "checkpoints" / "3" / "default" / "manifest.ocdbt").unlink()
    row = _train(probe, TINY, run, resume=True)
    base_rows = metrics_table(str(base_run))
    strip = [{k: v for k, v in r.items() if not k.endswith("_s")}
             for r in (row, base_rows[-1])]
    assert strip[0] == strip[1]
    assert verify_checkpoint(str(run / "checkpoints" / "3")) is None
    CASES["checkpoint: resume falls back"] += 1


@pytest.mark.parametrize("mode", ["truncate", "delete", "flip"])
def test_all_checkpoints_damaged_is_a_clean_error(probe, base_run, tmp_path, mode):
    run = _copy(base_run, tmp_path)
    for step in (1, 2, 3):
        _corrupt(run / "checkpoints" / str(step) / "default" / "_METADATA", mode)
    before = _snapshot_files(run)
    with pytest.raises(CheckpointError, match="no intact checkpoint.*3 .*2 .*1 "):
        _train(probe, TINY, run, resume=True)
    assert _snapshot_files(run) == before
    CASES["checkpoint: all damaged"] += 1


def test_missing_checksums_count_as_unfinished(probe, base_run, tmp_path, capsys):
    """A kill between orbax's rename and the checksums: that step is skipped."""
    run = _copy(base_run, tmp_path)
    (run / "checkpoints" / "3" / CHECKSUMS).unlink()
    _, state = restore_params(str(run), probe, TINY, probe.tasks(TINY.num_train_tasks))
    assert int(state.grad_steps) == 2 * TINY.grad_steps
    assert "no checksums" in capsys.readouterr().err
    (run / "checkpoints" / "2" / CHECKSUMS).write_text("{not json")
    assert "unreadable" in verify_checkpoint(str(run / "checkpoints" / "2"))
    CASES["checkpoint: missing / bad checksums"] += 2


def test_checkpoints_without_any_checksums_restore_with_a_note(probe, base_run, tmp_path,
                                                                capsys):
    """Runs written before checksums existed still restore, flagged as unverified."""
    run = _copy(base_run, tmp_path)
    for step in (1, 2, 3):
        (run / "checkpoints" / str(step) / CHECKSUMS).unlink()
    _, state = restore_params(str(run), probe, TINY, probe.tasks(TINY.num_train_tasks))
    assert int(state.grad_steps) == 3 * TINY.grad_steps
    assert "restored unverified" in capsys.readouterr().err
    CASES["checkpoint: missing / bad checksums"] += 1


def test_damaged_best_snapshot_is_not_used(probe, base_run, tmp_path):
    run = _copy(base_run, tmp_path)
    best = best_iteration(str(run))
    _corrupt(run / "best" / str(best) / "default" / "_METADATA", "truncate")
    assert best_iteration(str(run)) is None
    with pytest.raises(CheckpointError, match="no intact checkpoint"):
        restore_params(str(run), probe, TINY, probe.tasks(TINY.num_train_tasks), best=True)
    CASES["checkpoint: damaged best"] += 1


# --- configs and run dirs -------------------------------------------------------------------
def test_resume_with_mr_instead_of_mp_is_refused_before_anything_is_written(probe, base_run,
                                                                           tmp_path):
    run = _copy(base_run, tmp_path)
    before = _snapshot_files(run)
    with pytest.raises(RunDirError, match="pearl.variant: run 'MP', given 'MR'"):
        _train(probe, dataclasses.replace(TINY, variant="MR"), run, resume=True)
    assert _snapshot_files(run) == before
    CASES["config: changed on resume"] += 1


def test_override_is_accepted_and_recorded(probe, base_run, tmp_path):
    run = _copy(base_run, tmp_path)
    changed = dataclasses.replace(TINY, variant="MR", iterations=3)
    _train(probe, changed, run, resume=True, override_config=True)
    record = json.loads((run / "config_overrides.json").read_text())
    assert record[-1]["differences"] == ["pearl.variant: run 'MP', given 'MR'"]
    assert json.loads(record[-1]["previous_config_json"])["pearl"]["variant"] == "MP"
    assert json.loads((run / "config.json").read_text())["pearl"]["variant"] == "MR"
    CASES["config: override recorded"] += 1


# Same-shape changes: every one restores onto the same state, so only the check stops it.
SAME_SHAPE = {
    "variant": st.sampled_from(["OP", "MR"]),
    "seed": st.integers(1, MAX_SEED),
    "kl_weight": st.floats(0.0, 10.0).filter(lambda v: v != TINY.kl_weight),
    "learning_rate": st.floats(1e-6, 1.0).filter(lambda v: v != TINY.learning_rate),
    "gamma": st.floats(0.01, 0.999).filter(lambda v: v != TINY.gamma),
    "reward_scale": st.floats(0.01, 1e3).filter(lambda v: v != TINY.reward_scale),
    "task_layout": st.just("uniform"),
    "motion_source": st.just("camera"),
    "grad_steps": st.integers(3, 1000),
    "max_grad_norm": st.floats(0.1, 100.0),
    "target_entropy_per_dim": st.floats(-5.0, 0.0).filter(
        lambda v: v != TINY.target_entropy_per_dim),
}


@HYPOTHESIS
@given(field=st.sampled_from(sorted(SAME_SHAPE)), data=st.data())
def test_any_changed_field_is_refused_by_name(probe, base_run, field, data):
    value = data.draw(SAME_SHAPE[field])
    changed = dataclasses.replace(TINY, **{field: value})
    with pytest.raises(RunDirError, match=f"pearl.{field}: run "):
        check_run_dir(str(base_run), changed, probe.config, resume=True)
    CASES["config: changed on resume"] += 1


def test_extending_iterations_is_not_a_config_change(probe, base_run):
    assert check_run_dir(str(base_run), dataclasses.replace(TINY, iterations=10),
                         probe.config, resume=True) == []


def test_a_run_saved_before_a_field_existed_resumes_as_it_trained(probe, base_run, tmp_path):
    run = _copy(base_run, tmp_path)
    stored = json.loads((run / "config.json").read_text())
    for field in ("context_sampling", "flat_optimizer", "update_unroll"):  # default = old
        stored["pearl"].pop(field)
    (run / "config.json").write_text(json.dumps(stored))
    assert check_run_dir(str(run), TINY, probe.config, resume=True) == []
    # a field whose absence means other behaviour (pre-field runs scaled uniformly)
    stored["pearl"].pop("obs_scaling")
    (run / "config.json").write_text(json.dumps(stored))
    with pytest.raises(RunDirError, match="pearl.obs_scaling: run 'uniform'"):
        check_run_dir(str(run), TINY, probe.config, resume=True)


@pytest.mark.parametrize("content", ["", "{", "[]", "null", '{"pearl": {}}', "\xff\xfe"])
def test_unreadable_config_json_is_refused(probe, base_run, tmp_path, content):
    run = _copy(base_run, tmp_path)
    (run / "config.json").write_bytes(content.encode("latin-1"))
    with pytest.raises(RunDirError, match="config.json"):
        check_run_dir(str(run), TINY, probe.config, resume=True)
    CASES["config: unreadable config.json"] += 1


@pytest.mark.parametrize("layout", ["empty dir", "empty checkpoints", "orbax temp only",
                                    "file named 1"])
def test_resume_with_nothing_to_resume_is_an_error(probe, tmp_path, layout):
    run = tmp_path / "run"
    run.mkdir()
    if layout != "empty dir":
        (run / "checkpoints").mkdir()
    if layout == "orbax temp only":
        (run / "checkpoints" / "1.orbax-checkpoint-tmp-123").mkdir()
    if layout == "file named 1":
        (run / "checkpoints" / "1").write_text("x")
    with pytest.raises(RunDirError, match="nothing to resume"):
        _train(probe, TINY, run, resume=True)
    assert not (run / "config.json").exists() and not (run / "metrics.csv").exists()
    CASES["run dir: nothing to resume"] += 1


METRICS = st.one_of(
    st.text(max_size=200),
    st.binary(max_size=200).map(lambda b: b.decode("latin-1")),
    st.lists(st.sampled_from(["a,b\n", "1,2\n", "iteration\n", "iteration,x\n1,oops\n",
                              "x,iteration\n1,2\n", "iteration,a\n1,2,3\n"]), min_size=1,
             max_size=4).map("".join),
)


@HYPOTHESIS
@given(content=METRICS, with_config=st.booleans())
def test_foreign_metrics_csv_is_never_overwritten(probe, tmp_path_factory, content,
                                                  with_config):
    run = tmp_path_factory.mktemp("foreign")
    (run / "metrics.csv").write_bytes(content.encode("utf-8", "surrogateescape"))
    if with_config:
        from mjx_pih.pearl.loop import run_record

        (run / "config.json").write_text(json.dumps(run_record(TINY, probe.config)))
    before = (run / "metrics.csv").read_bytes()
    try:
        check_run_dir(str(run), TINY, probe.config)
    except RunDirError as err:
        assert "metrics" in str(err)
    else:  # only a table this loop could have written passes: header 'iteration' first
        assert with_config and content.startswith("iteration")
    assert (run / "metrics.csv").read_bytes() == before
    CASES["run dir: foreign metrics.csv"] += 1


def test_foreign_metrics_csv_survives_a_train_call(probe, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("epoch,loss\n1,0.5\n")
    with pytest.raises(RunDirError, match="no config.json"):
        _train(probe, TINY, run)
    assert (run / "metrics.csv").read_text() == "epoch,loss\n1,0.5\n"
    assert not (run / "config.json").exists()
    CASES["run dir: foreign metrics.csv"] += 1


def test_best_or_checkpoints_without_config_are_foreign(probe, base_run, tmp_path):
    run = _copy(base_run, tmp_path)
    (run / "config.json").unlink()
    shutil.rmtree(run / "checkpoints")
    (run / "metrics.csv").unlink()
    with pytest.raises(RunDirError, match="best"):
        check_run_dir(str(run), TINY, probe.config)
    CASES["run dir: foreign best"] += 1


# --- CLIs ---------------------------------------------------------------------------------
def _call(main, argv):
    """(exit status, stderr) of a CLI's main run in-process."""
    err, out = io.StringIO(), io.StringIO()
    with redirect_stderr(err), redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as exit_:
            code = exit_.code
    return code, err.getvalue()


def _assert_clean(code, err, prog):
    assert code == 2, err
    assert "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith(f"{prog}: error:")]
    assert len(errors) == 1 and err.rstrip().endswith(errors[0].rstrip()), err


def _cli_train(argv):
    from train.cli import main

    code, err = _call(main, argv)
    _assert_clean(code, err, "mjx-pih-train")
    return code, err


BAD_INT = st.one_of(st.integers(max_value=-1), st.integers(min_value=MAX_SEED + 1))
NOT_INT = st.sampled_from(["", "x", "1.5", "2**70", "nan", "1e3", "--", "0x10", " "])

TRAIN_BAD = st.one_of(
    BAD_INT.map(lambda s: ["--seed", str(s)]),
    NOT_INT.map(lambda s: ["--seed", s]),
    st.integers(max_value=0).map(lambda n: ["--iterations", str(n)]),
    NOT_INT.map(lambda s: ["--iterations", s]),
    st.integers(max_value=0).map(lambda n: ["--checkpoint-every", str(n)]),
    st.integers(max_value=0).map(lambda n: ["--seeds", str(n)]),
    st.integers(max_value=-1).map(lambda n: ["--eval-every", str(n)]),
    st.sampled_from(["--adapt-steps", "--trials", "--test-tasks", "--paper-trials",
                     "--paper-trajectories"]).flatmap(
        lambda flag: st.sampled_from(["0", "-3", "x", "1.5"]).map(lambda v: [flag, v])),
    st.sampled_from([["--select-by", "best"], ["--export-snapshot", "latest"],
                     ["--out", "/"], ["--out", "/proc/mjx_pih/result.json"]]),
    st.text(min_size=1, max_size=8).filter(lambda s: s not in ("smoke", "paper")
                                           and not s.startswith("-")).map(
        lambda s: ["--preset", s]),
    st.sampled_from(["op", "XP", "", "MP "]).map(lambda s: ["--variant", s]),
    st.sampled_from(["pos", "", "yaw"]).map(lambda s: ["--env-variant", s]),
    st.sampled_from([["--bogus"], ["--seed"], ["positional"], ["--run-dir", ""]]),
    st.sampled_from(["kl_wieght=1", "grad_steps=x", "grad_steps=0", "kl_weight", "=1",
                     "use_context=maybe", "hidden=a,b", "variant=XX"]).map(
        lambda s: ["--set", s]),
    st.sampled_from(["camera=1", "camera.nope=1", "substeps_per_phase=0", "nope=1",
                     "variant=orientation"]).map(lambda s: ["--env-set", s]),
    st.sampled_from(["0", "-5", "nan", "x"]).map(lambda s: ["--max-train-s", s]),
)


@HYPOTHESIS
@given(argv=TRAIN_BAD)
def test_train_cli_refuses_bad_arguments_in_one_line(argv):
    _cli_train(argv)
    CASES["cli: mjx-pih-train bad argument"] += 1


@pytest.mark.parametrize("case", ["file", "under a file", "proc", "resume empty",
                                  "distributed", "foreign metrics"])
def test_train_cli_refuses_bad_run_dirs_before_work(tmp_path, case):
    (tmp_path / "f").write_text("x")
    run = {"file": tmp_path / "f", "under a file": tmp_path / "f" / "run",
           "proc": "/proc/mjx_pih_run"}.get(case, tmp_path / "run")
    argv = ["--run-dir", str(run), "--iterations", "1"]
    if case == "resume empty":
        argv.append("--resume")
    if case == "distributed":
        argv.append("--distributed")
    if case == "foreign metrics":
        run.mkdir()
        (run / "metrics.csv").write_text("mine\n")
    _, err = _cli_train(argv)
    assert {"distributed": "--distributed", "resume empty": "nothing to resume",
            "foreign metrics": "no config.json"}.get(case, "run dir") in err
    CASES["cli: mjx-pih-train bad run dir / cluster"] += 1


@pytest.mark.parametrize("error", [
    TrainingDiverged("non-finite loss at iteration 3"), CheckpointError("no intact checkpoint"),
    RunDirError("another config"), FileExistsError("holds a run"),
    OSError(28, "No space left on device")], ids=lambda e: type(e).__name__)
def test_train_cli_turns_run_errors_into_one_line(tmp_path, monkeypatch, error):
    """What ``loop.run`` raises for a run that cannot go on reaches the user as one line."""
    from mjx_pih.pearl import loop

    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(loop, "run", fail)
    _, err = _cli_train(["--run-dir", str(tmp_path / "run"), "--iterations", "1"])
    assert str(error.args[-1]) in err
    CASES["cli: mjx-pih-train run error"] += 1


DEMO_BAD = st.one_of(
    st.integers(max_value=0).map(lambda n: ["--tasks", str(n)]),
    st.integers(max_value=0).map(lambda n: ["--envs-per-task", str(n)]),
    st.integers(1 << 11, 1 << 40).map(lambda n: ["--tasks", str(n), "--envs-per-task",
                                                 str(1 << 10)]),
    BAD_INT.map(lambda s: ["--seed", str(s)]),
    NOT_INT.map(lambda s: ["--tasks", s]),
    st.sampled_from(["pos", "", "MP"]).map(lambda s: ["--variant", s]),
)


@HYPOTHESIS
@given(argv=DEMO_BAD)
def test_demo_cli_refuses_bad_arguments_in_one_line(argv):
    from train.demo import main

    code, err = _call(main, argv)
    _assert_clean(code, err, "mjx-pih-demo")
    CASES["cli: mjx-pih-demo bad argument"] += 1


# --- tasks, actions, success ----------------------------------------------------------------
@pytest.fixture(scope="module")
def peg_env():
    return PegInHoleEnv(EnvConfig())


BAD_TASK = st.one_of(
    st.tuples(st.sampled_from([np.nan, np.inf, -np.inf]), st.floats(-0.004, 0.004),
              st.just(0.0)),
    st.tuples(st.floats(-0.004, 0.004), st.sampled_from([np.nan, np.inf]), st.just(0.0)),
    st.tuples(st.floats(0.0502, 10.0), st.floats(-0.004, 0.004), st.just(0.0)),  # off the plate
    st.tuples(st.floats(-0.004, 0.004), st.floats(-10.0, -0.0502), st.just(0.0)),
    st.tuples(st.just(0.0), st.just(0.0), st.floats(0.01, 0.7)),  # yaw in the position variant
)


@HYPOTHESIS
@given(task=BAD_TASK)
def test_bad_concrete_tasks_are_refused_where_batches_are_built(peg_env, task):
    task = np.asarray(task, np.float32)
    with pytest.raises(ValueError, match="task"):
        peg_env.reset_task(jax.random.PRNGKey(0), task)
    good = tasks_lib.training_tasks(peg_env.config, 2)
    batch = np.stack([good[0], task])
    with pytest.raises(ValueError, match="task"):
        make_trainer(peg_env, dataclasses.replace(TINY, num_train_tasks=2), batch)
    CASES["env: bad task"] += 2


def test_adaptation_refuses_a_bad_task_set(peg_env):
    config = dataclasses.replace(TINY, num_train_tasks=2)
    trainer = make_trainer(peg_env, config, tasks_lib.training_tasks(peg_env.config, 2))
    with pytest.raises(ValueError, match="non-finite"):
        adapt(trainer, None, np.array([[np.nan, 0.0, 0.0]], np.float32),
              jax.random.PRNGKey(0), 5, "single")
    with pytest.raises(ValueError, match="max_offset_mm"):
        adapt(trainer, None, np.array([[0.2, 0.0, 0.0]], np.float32),
              jax.random.PRNGKey(0), 5, "single")
    CASES["env: bad task"] += 2


@pytest.mark.parametrize("shape", [(2,), (4,), (1, 3), ()])
def test_wrong_action_width_fails_when_traced(peg_env, shape):
    state = peg_env.reset_task(jax.random.PRNGKey(0), np.zeros(3, np.float32))
    with pytest.raises(ValueError, match=r"action must have shape \(3,\)"):
        jax.jit(peg_env.step).lower(state, jnp.zeros(shape))
    CASES["env: bad action width"] += 1


@pytest.mark.parametrize("shape", [(2,), (4,), (1, 3)])
def test_wrong_task_shape_is_refused(peg_env, shape):
    with pytest.raises(ValueError, match=r"task must have shape \(3,\)"):
        peg_env.reset_task(jax.random.PRNGKey(0), np.zeros(shape, np.float32))
    CASES["env: bad task"] += 1


def test_success_needs_the_peg_in_the_hole_in_the_holes_yawed_frame():
    from mjx_pih.insertion import CONTACT_GIVE_MM

    config = EnvConfig(variant="orientation")
    half = (config.clearance_mm + CONTACT_GIVE_MM) * MM  # how far the walls let the centre go
    deep = -config.success_depth_mm * MM - 1e-4
    yaw = np.deg2rad(12.0)
    task = jnp.array([1e-3, -2e-3, yaw])
    # A point just inside that square's corner, in the hole's frame, to the world frame.
    local = np.array([0.98 * half, 0.98 * half])
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    world = np.asarray(task[:2]) + rot @ local
    assert bool(inserted(jnp.array([*world, deep, yaw]), task, config))
    # The same world point is outside the square of the un-yawed hole.
    assert not bool(inserted(jnp.array([*world, deep, 0.0]), task.at[2].set(0.0), config))
    # In the square but not deep enough; deep but beside it (in the plate, or a seam).
    assert not bool(inserted(jnp.array([*world, deep + 2e-4, yaw]), task, config))
    beside = np.asarray(task[:2]) + rot @ np.array([1.05 * half, 0.0])
    assert not bool(inserted(jnp.array([*beside, deep, yaw]), task, config))


@pytest.mark.slow
def test_peg_walked_off_the_plate_is_no_success_an_aligned_insertion_is(peg_env):
    """Env 0 walks +x off the plate's edge (65 mm) and drops; env 1 goes into its hole."""
    config = peg_env.config
    steps = config.episode_length
    reach = config.plate_half_extent_mm + config.peg_size_mm / 2 + 2 * config.max_step_mm
    walk = int(np.ceil(reach / config.max_step_mm))
    actions = np.zeros((steps, 2, 3), np.float32)
    actions[:, 0, 2] = -1.0
    actions[:walk, 0, 0] = 1.0  # over the edge, then only down
    actions[:, 1, 2] = -1.0  # aligned: straight down
    tasks = jnp.array([[0.0, 0.0, 0.0], [0.2e-3, -0.1e-3, 0.0]])

    @jax.jit
    def rollout(tasks, actions):
        state = jax.vmap(peg_env.reset_task)(jax.random.split(jax.random.PRNGKey(0), 2), tasks)

        def body(s, a):
            s = jax.vmap(peg_env.step)(s, a)
            return s, (s.pipeline_state.qpos[:, :3], s.info["success"])

        return jax.lax.scan(body, state, actions)[1]

    qpos, success = map(np.asarray, rollout(tasks, jnp.asarray(actions)))
    assert walk < steps
    # Env 0 left the plate and sank below the depth that alone used to count as success.
    assert qpos[-1, 0, 0] > config.plate_half_extent_mm * MM
    assert qpos[:, 0, 2].min() <= -config.success_depth_mm * MM
    assert success[:, 0].max() == 0.0
    # Env 1 is in its hole, deep enough: success.
    assert success[:, 1].max() == 1.0
    CASES["env: success off the plate / aligned"] += 2


def test_env_fields_added_later_are_not_changes():
    from mjx_pih.env_config import EnvConfig
    from mjx_pih.pearl import loop

    env_config = EnvConfig()
    given = loop.run_record(TINY, env_config)
    stored = json.loads(json.dumps(given))
    for field in ("mjx_impl", "peg_collision", "solver", "cone"):  # defaults = the old scene
        stored["env"].pop(field)
    assert loop.config_differences(loop._as_loaded(stored, env_config), given) == []
    stored["env"]["substeps_per_phase"] = 11
    assert loop.config_differences(loop._as_loaded(stored, env_config), given) == [
        "env.substeps_per_phase: run 11, given 12"]
