"""``mjx-pih-train`` end to end on a tiny peg-in-hole run: the run writes its result
(``<run_dir>/result.json`` and ``--out``) with every field of the learner's record, and
exports each seed's best snapshot."""

import json

import numpy as np
import pytest

RECORD_FIELDS = (
    "benchmark", "device", "platform", "host", "jax", "mujoco", "mujoco_mjx", "commit",
    "command", "complete", "iterations_done", "variant", "preset", "pearl_config", "env_config",
    "run_dir", "seeds", "adapt_steps", "trials_per_task", "wall_clock_s", "compile_cache",
    "compile_s", "train_s", "eval_s", "eval_during_training_s", "env_steps_all_seeds",
    "grad_steps_all_seeds", "env_steps_per_s", "grad_steps_per_s", "train_success_per_seed",
    "test_success_per_seed", "actions", "train_success_per_seed_mean_actions",
    "test_success_per_seed_mean_actions", "train_success_per_seed_trajectory",
    "test_success_per_seed_trajectory", "final_train_paper_return_per_seed",
    "final_train_paper_success_per_seed", "paper_test", "best_selected_by",
    "best_iteration_per_seed", "best_selection_score_per_seed", "best_train_success_per_seed",
    "best_test_success_per_seed", "best_train_success_per_seed_trajectory",
    "best_test_success_per_seed_trajectory", "best_note", "train_success_per_task",
    "test_success_per_task", "history", "trace")
"""What the learner's result JSON of record holds (the fields its index and analyses read)."""

TINY = ["--preset", "smoke", "--seeds", "2", "--iterations", "2", "--eval-every", "1",
        "--set", "num_train_tasks=2", "envs_per_task=1", "grad_steps=1", "meta_batch=2",
        "batch_size=16", "context_batch=8", "hidden=16,16", "replay_capacity=500",
        "--adapt-steps", "5", "--trials", "1", "--test-tasks", "1", "--paper-trials", "1",
        "--paper-trajectories", "1"]


@pytest.mark.slow  # compiles the MJX trainer and its evaluations (minutes on 2 cores)
def test_a_run_writes_its_result_and_exports_each_seeds_best(tmp_path, capsys):
    from mjx_pih.deploy.export_format import MANIFEST_FILE, PARAMS_FILE
    from train.cli import main

    run_dir, out, export = tmp_path / "run", tmp_path / "out" / "r.json", tmp_path / "exp"
    argv = [*TINY, "--run-dir", str(run_dir), "--out", str(out), "--export", str(export),
            "--export-snapshot", "best"]
    assert main(argv) == 0
    said = capsys.readouterr().out
    for line in ("compiling the training iteration", "evaluating iteration 1: periodic",
                 "evaluating iteration 2: final", "evaluating the best snapshot", "eval @ 1",
                 "success within 5 steps, per seed", "done:"):
        assert line in said, line
    with open(run_dir / "result.json") as f:
        result = json.load(f)
    with open(out) as f:
        assert json.load(f) == result
    assert sorted(set(RECORD_FIELDS) - set(result)) == []
    assert result["benchmark"] == "mjx-pih-train" and result["complete"] is True
    assert result["command"] == "mjx-pih-train " + " ".join(argv)
    assert result["iterations_done"] == 2 and result["seeds"] == 2
    assert [h["iteration"] for h in result["history"]] == [1]
    assert len(result["trace"]["critic_loss"]) == 2
    assert np.shape(result["train_success_per_task"]) == (2, 2)
    assert np.shape(result["test_success_per_task"]) == (2, 1)
    assert result["wall_clock_s"] > result["compile_s"] > 0
    for i in range(2):
        seed = export / f"seed{i}"
        assert (seed / PARAMS_FILE).is_file()
        with open(seed / MANIFEST_FILE) as f:
            manifest = json.load(f)
        assert manifest["checkpoint"] == "best" and manifest["instance"] == i
        assert manifest["iteration"] == result["best_iteration_per_seed"][i]
        assert manifest["test_success"] == result["best_test_success_per_seed"][i]
    # mjx-pih-export of a batch run: one instance, named, or a clear refusal
    from train.export_cli import main as export_main

    assert export_main(["--run-dir", str(run_dir), "--out", str(tmp_path / "x"),
                        "--best"]) == 2
    assert "batch run of 2 instances" in capsys.readouterr().err
    assert export_main(["--run-dir", str(run_dir), "--out", str(tmp_path / "x"), "--best",
                        "--instance", "1"]) == 0
    with open(tmp_path / "x" / MANIFEST_FILE) as f:  # the training's provenance, as --export's
        exported = json.load(f)
    assert {k: exported[k] for k in ("device", "jax", "commit", "command")} == {
        k: result[k] for k in ("device", "jax", "commit", "command")}
    with np.load(tmp_path / "x" / PARAMS_FILE) as a, np.load(export / "seed1" / PARAMS_FILE) as b:
        assert sorted(a.files) == sorted(b.files)
        for name in a.files:
            np.testing.assert_array_equal(a[name], b[name])
    # mjx-pih-eval of the batch run: its two seeds are the curves' seeds
    from eval.cli import main as eval_main

    assert eval_main(["--run-dir", str(run_dir), "--out", str(tmp_path / "ev"), "--steps", "5",
                      "--trials", "1", "--test-tasks", "1", "--ood-tasks", "1", "--best"]) == 0
    with open(tmp_path / "ev" / "curves.json") as f:
        curves = json.load(f)
    assert curves["seeds"] == 2
    assert np.shape(curves["sets"]["test"]["single"]["per_seed"]) == (2, 5)


def test_the_evaluation_defaults_to_the_presets_and_flags_override_it():
    from mjx_pih.pearl.result import EVAL_PRESETS, EvalSpec
    from train.cli import parse_args

    assert parse_args(["--preset", "paper"])[0].spec == EvalSpec() == EVAL_PRESETS["paper"]
    smoke = parse_args(["--preset", "smoke"])[0].spec
    assert smoke == EVAL_PRESETS["smoke"] and smoke.trials < EvalSpec().trials
    record = ["--trials", "20", "--paper-trials", "10", "--paper-trajectories", "10"]
    assert parse_args(["--preset", "smoke", *record])[0].spec == EvalSpec()
    spec = parse_args(["--eval-every", "3", "--select-by", "single", "--adapt-steps", "50"])[0].spec
    assert (spec.eval_every, spec.select_by, spec.adapt_steps) == (3, "single", 50)


def test_an_export_of_a_context_free_agent_is_refused_before_training(tmp_path, capsys):
    from train.cli import parse_args

    with pytest.raises(SystemExit):
        parse_args(["--set", "use_context=false", "--export", str(tmp_path / "e")])
    assert "use_context=false" in capsys.readouterr().err


def test_a_comparison_run_dirs_provenance_is_what_an_export_copies(tmp_path):
    """write_run_provenance (compare_variants --run-dir) records the command's device, jax,
    commit and command as the run's result.json; run_provenance reads them back for
    mjx-pih-export, and the header's other fields stay out."""
    from mjx_pih.export import PROVENANCE, run_provenance, write_run_provenance

    header = {"benchmark": "compare_variants", "device": "NVIDIA H200", "jax": "0.11.2",
              "commit": "abc1234", "host": "gpu1",
              "command": "python -m benchmarks.compare_variants --variants OP"}
    write_run_provenance(str(tmp_path), header)
    assert run_provenance(str(tmp_path)) == {k: header[k] for k in PROVENANCE}
    saved = json.loads((tmp_path / "result.json").read_text())
    assert saved["benchmark"] == "compare_variants" and "host" not in saved


def test_an_export_of_a_run_carries_the_trainings_provenance(tmp_path):
    """mjx-pih-export copies the training's device, jax, commit and command from the run's
    result.json (what mjx-pih-train --export records); a run without one gives none, and
    fields of the wrong type are not copied."""
    from mjx_pih.export import run_provenance

    assert run_provenance(str(tmp_path)) == {}
    header = {"device": "NVIDIA H200", "jax": "0.11.2", "commit": "abc1234",
              "command": "mjx-pih-train --preset paper"}
    (tmp_path / "result.json").write_text(json.dumps({**header, "seeds": 3}))
    assert run_provenance(str(tmp_path)) == header
    (tmp_path / "result.json").write_text(json.dumps({**header, "device": None}))
    assert "device" not in run_provenance(str(tmp_path))
    (tmp_path / "result.json").write_text("[1, 2")
    assert run_provenance(str(tmp_path)) == {}


def test_the_compile_cache_follows_its_environment_variable(tmp_path, monkeypatch):
    """mjx-pih-train, mjx-pih-eval and compare_variants cache their compiles in
    $MJX_PIH_JAX_CACHE (default ~/.cache/mjx_pih_jax); "off" leaves JAX's setting alone."""
    import jax

    from mjx_pih import compile_cache

    before = jax.config.jax_compilation_cache_dir
    try:
        monkeypatch.setenv(compile_cache.ENV_VAR, "off")
        assert compile_cache.enable() is None
        assert jax.config.jax_compilation_cache_dir == before
        monkeypatch.setenv(compile_cache.ENV_VAR, str(tmp_path))
        assert compile_cache.enable() == str(tmp_path)
        assert jax.config.jax_compilation_cache_dir == str(tmp_path)
        monkeypatch.delenv(compile_cache.ENV_VAR)
        assert compile_cache.enable() == compile_cache.DEFAULT_DIR
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
