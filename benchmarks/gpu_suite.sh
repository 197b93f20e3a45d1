#!/usr/bin/env bash
# The GPU benchmarks, in the stages one 10-minute device command holds.
#
#   benchmarks/gpu_suite.sh STAGE OUT_DIR [MAX_TRAIN_S]
#
# Stages:
#   learner      MP × 3 seeds at the paper preset (mjx-pih-train), alone (its wall clock is a
#                result), with per-seed exports of the best snapshots. On an H200: 54–57 s
#                compile, 60 iterations in 261 s of training, 157 s of periodic and 154 s of
#                final evaluation: over one 10-minute call, so run it again with RESUME=1 on
#                the warm machine (its checkpoints are in RUNS), as the record's run was
#                resumed (by the same mjx-pih-train command with --resume).
#   peer         brax SAC beside our learner (a timing, alone too), then the env
#                throughput at 1k / 4k / 16k envs (8 solver iterations), and 4 beside it.
#   position     compare_variants, position setting, for VARIANT=OP|MP|MR (× 3 seeds, exported) or
#                VARIANT=SAC (SAC from scratch, reward m, on test tasks).
#                VARIANT=joint: OP, MP and MR (× SEEDS, default 3) in one compiled run.
#   orientation  the same with ±15° yaw uncertainty, VARIANT=OP|MP|joint (joint: OP and MP).
#   camera       the MP agent trained with camera m (× 3 seeds, mjx-pih-train), exported for
#                deployment.
#
# Each process gets a time limit so the stage ends inside one command. Everything is written
# straight into OUT_DIR/STAGE[_VARIANT]/ (results JSONs, figures, exports, logs), so a command
# cut off from outside (a machine taken back, a device budget running out) still returns the
# JSON of its last evaluation.
# Every stage runs alone on the GPU, so its timings are clean. Merge the comparison's parts
# with compare_variants --merge. The trainings' run dirs (checkpoints hold the replay buffers:
# large) go under RUNS (default /tmp/mjx_pih_runs), not OUT_DIR; RESUME=1 continues them.
set -u
stage=${1:?stage}
out=${2:?out dir}
max_train_s=${3:-300}
preset=${PRESET:-paper}  # PRESET=smoke: a CPU dry run of a stage
work=$out/$stage${VARIANT:+_$VARIANT}
mkdir -p "$work"
export PYTHONUNBUFFERED=1
budget=$((max_train_s + 200))  # training, then compile and evaluation
runs=${RUNS:-/tmp/mjx_pih_runs}
resume=${RESUME:+--resume}

run() {  # run NAME ARGS...: a time-limited python -m, logged
    local name=$1
    shift
    timeout "$budget" python -m "$@" >"$work/$name.log" 2>&1
    echo "$name: exit $? ($(tail -n 1 "$work/$name.log"))"
}

case $stage in
learner)
    # shellcheck disable=SC2086  # $resume is no argument or one
    run train_mp train.cli --preset "$preset" --variant MP --seeds 3 --eval-every 20 \
        --test-tasks 16 --max-train-s "$max_train_s" --checkpoint-every 20 \
        --run-dir "$runs/learner" $resume --export "$work/export_mp" --export-snapshot best \
        --out "$work/learner_mp_paper.json"
    ;;
peer)
    budget=${BRAX_S:-300} run brax_peer benchmarks.brax_sac_peer --preset "$preset" \
        --out "$work/brax_sac_peer.json"
    budget=${THROUGHPUT_S:-200} run env_throughput benchmarks.env_throughput \
        --sizes 1024 4096 16384 --solver-sweep 4/6 --out "$work/env_throughput.json"
    ;;
position | orientation)
    # One variant per command: at the paper preset one variant's 3 seeds alone fill it
    # (MP, concurrent collection, 60 iterations: 371 s on an H100; sequential collection
    # stopped at 53 iterations by MAX_TRAIN_S 385, 458 s).
    variant=${VARIANT:?VARIANT=OP, MP or MR (orientation: OP or MP), SAC (position), or joint}
    if [ "$variant" = joint ]; then
        # All variants × seeds in one compiled run (compare_variants --joint): one seed leaves
        # the GPU mostly idle, so the variants may fit one command together.
        variants="OP MP MR"
        [ "$stage" = orientation ] && variants="OP MP"
        # compile, then the evaluation of all variants in one rollout per mode: 64 s for
        # OP, MP and MR × 2 seeds on an H200 (compare_h200/), inside the default budget.
        # shellcheck disable=SC2086  # the variants are separate arguments
        run cmp_joint benchmarks.compare_variants --setting "$stage" --variants $variants \
            --joint --preset "$preset" --seeds "${SEEDS:-3}" --max-train-s "$max_train_s" \
            --sac-tasks 0 --tag _joint --out-dir "$work"
    elif [ "$variant" = SAC ]; then
        run cmp_sac benchmarks.compare_variants --setting "$stage" --variants --preset "$preset" \
            --sac-tasks 4 --max-train-s "$max_train_s" --tag _sac --out-dir "$work"
    else
        # 456-460 s for 3 seeds on an H200 at MAX_TRAIN_S 300 (60 iterations, final params);
        # checkpointed in RUNS, so RESUME=1 continues a cut one. The seeds are exported from
        # the run dir (OP's exports are the robot's OP agents).
        # shellcheck disable=SC2086  # $resume is no argument or one
        run "cmp_$variant" benchmarks.compare_variants --setting "$stage" --variants "$variant" \
            --preset "$preset" --seeds 3 --max-train-s "$max_train_s" --sac-tasks 0 \
            --spiral-pitch 0 --run-dir "$runs/$stage" $resume --tag "_$variant" --out-dir "$work"
        for i in 0 1 2; do
            budget=60 run "export_$i" train.export_cli --run-dir "$runs/$stage/$variant" \
                --instance "$i" --out "$work/export_$variant/seed$i" --force
        done
    fi
    ;;
camera)
    # The MP agent trained with camera m, exported for deployment on the CPU sim robot.
    # shellcheck disable=SC2086  # $resume is no argument or one
    run train_mp_camera train.cli --preset "$preset" --variant MP --seeds 3 \
        --set motion_source=camera --eval-every 20 --max-train-s "$max_train_s" \
        --checkpoint-every 20 --run-dir "$runs/camera" $resume --export "$work/export_mp_camera" \
        --export-snapshot best --out "$work/learner_mp_paper_camera.json"
    ;;
*)
    echo "unknown stage $stage (learner | peer | position | orientation | camera)" >&2
    exit 2
    ;;
esac
# The device tool leaves out folders nested this deep (export_*/seed<i>/): one tar each.
for d in "$work"/export_*/; do
    [ -d "$d" ] && tar -C "$work" -cf "${d%/}.tar" "$(basename "$d")" && echo "packed ${d%/}.tar"
done
echo "results in $work"
