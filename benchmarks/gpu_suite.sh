#!/usr/bin/env bash
# The GPU benchmarks, in the stages one 10-minute device command holds.
#
#   benchmarks/gpu_suite.sh STAGE OUT_DIR [MAX_TRAIN_S]
#
# Stages:
#   learner      MP × 3 seeds at the paper preset, alone (its wall clock is a result), with
#                per-seed exports. 60 iterations take ≈ 520 s on an H100 (49 s compile,
#                ≈ 330 s training, the rest evaluation): pass MAX_TRAIN_S 330.
#   peer         brax SAC beside our learner (a timing, alone too), then the env
#                throughput at 1k / 4k / 16k envs (8 solver iterations), and 4 beside it.
#   position     compare_variants, position setting: OP, MP and MR (× 3 seeds) and SAC from
#                scratch as four concurrent processes on the one GPU, plus the MP-camera agent
#                for deployment (train_pearl, motion_source=camera, exported).
#   orientation  compare_variants, yaw setting: OP and MP concurrently.
#
# Each process gets a time limit so the stage always ends in time to pack its results:
# everything lands in OUT_DIR/STAGE.tar (results JSONs, figures, exports, logs). Concurrent
# processes share the GPU, so only the "learner" stage's timings are clean; the others record
# their own wall clock, which is the benchmark's.
set -u
stage=${1:?stage}
out=${2:?out dir}
max_train_s=${3:-300}
preset=${PRESET:-paper}  # PRESET=smoke: a CPU dry run of a stage
work=/tmp/gpu_suite/$stage
mkdir -p "$work" "$out"
export PYTHONUNBUFFERED=1
budget=$((max_train_s + 200))  # training, then compile and evaluation

run() {  # run NAME ARGS...: a time-limited python -m, logged
    local name=$1
    shift
    timeout "$budget" python -m "$@" >"$work/$name.log" 2>&1
    echo "$name: exit $? ($(tail -n 1 "$work/$name.log"))"
}

case $stage in
learner)
    run train_mp benchmarks.train_pearl --preset "$preset" --variant MP --seeds 3 --eval-every 20 \
        --test-tasks 16 --max-train-s "$max_train_s" --export-dir "$work/export_mp" \
        --out "$work/train_pearl_mp_paper.json"
    ;;
peer)
    budget=${BRAX_S:-300} run brax_peer benchmarks.brax_sac_peer --preset "$preset" \
        --out "$work/brax_sac_peer.json"
    budget=${THROUGHPUT_S:-200} run env_throughput benchmarks.env_throughput \
        --sizes 1024 4096 16384 --solver-sweep 4/6 --out "$work/env_throughput.json"
    ;;
position)
    export XLA_PYTHON_CLIENT_PREALLOCATE=false
    for v in OP MP MR; do
        run "cmp_$v" benchmarks.compare_variants --setting position --variants "$v" \
            --preset "$preset" --seeds 3 --max-train-s "$max_train_s" --sac-tasks 0 \
            --tag "_$v" --out-dir "$work/compare" &
    done
    run cmp_sac benchmarks.compare_variants --setting position --variants --preset "$preset" \
        --sac-tasks 4 --tag _sac --out-dir "$work/compare" &
    run train_mp_camera benchmarks.train_pearl --preset "$preset" --variant MP --seeds 3 \
        --set motion_source=camera --eval-every 20 --max-train-s "$max_train_s" \
        --export-dir "$work/export_mp_camera" --out "$work/train_pearl_mp_paper_camera.json" &
    wait
    ;;
orientation)
    export XLA_PYTHON_CLIENT_PREALLOCATE=false
    for v in OP MP; do
        run "cmp_$v" benchmarks.compare_variants --setting orientation --variants "$v" \
            --preset "$preset" --seeds 3 --max-train-s "$max_train_s" --sac-tasks 0 \
            --tag "_$v" --out-dir "$work/compare" &
    done
    wait
    ;;
*)
    echo "unknown stage $stage (learner | peer | position | orientation)" >&2
    exit 2
    ;;
esac
tar -C "$(dirname "$work")" -cf "$out/$stage.tar" "$stage"
echo "packed $out/$stage.tar"
