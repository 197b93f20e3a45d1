"""The PEARL update alone: gradient steps per second by seed count and update option, and
where a step's time goes on the device.

The update is the iteration's second half (``Trainer.update``: ``grad_steps`` steps in one
``lax.scan``), here timed on replay and encoder buffers filled with random transitions:
sampling and arithmetic do not depend on the data, so no env steps and only the update
compiles. Options (``--options``, each a set of PearlConfig fields, see OPTIONS):

* ``base``: the preset as it is;
* ``flat``: ``flat_optimizer`` (each Adam over one flattened vector);
* ``unroll4``: ``update_unroll=4``;
* ``flat_unroll4``: both.

For every option and seed count (seeds vmapped, as in training): compile seconds, seconds
per call, updates/s per network and in all. With ``--profile``, one more call of each option
at the fewest seeds runs under ``jax.profiler`` and the trace is summarised per device thread: ops per
gradient step, their summed duration per step beside the wall time per step, and the ops
that take longest. A latency-bound update has device time per step far below its wall time.

  python -m benchmarks.update_latency --preset paper --seeds 1 3 --profile \\
      --out benchmarks/results/update_latency.json
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import glob
import gzip
import json
import os
import sys
import tempfile
import time

import jax
import jax.numpy as jnp

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih.env import PegInHoleEnv
from mjx_pih.env_config import EnvConfig
from mjx_pih.pearl import buffers
from mjx_pih.pearl.config import preset
from mjx_pih.pearl.train import make_trainer

OPTIONS = {
    "base": {},
    "flat": {"flat_optimizer": True},
    "unroll4": {"update_unroll": 4},
    "flat_unroll4": {"flat_optimizer": True, "update_unroll": 4},
}


def random_fill(buffer: buffers.TaskBuffers, key) -> buffers.TaskBuffers:
    """``buffer`` full of standard-normal transitions (leaves keep shape and dtype)."""
    leaves, tree = jax.tree.flatten(buffer.data)
    keys = jax.random.split(key, len(leaves))
    data = jax.tree.unflatten(tree, [jax.random.normal(k, x.shape, x.dtype)
                                     for k, x in zip(keys, leaves)])
    return buffers.filled(data)


def filled_states(trainer, seeds: int):
    """Initial states of ``seeds`` seeds (vmapped) with both buffers full of random data."""
    def one(key):
        k_init, k_rl, k_enc = jax.random.split(key, 3)
        state = trainer.init(k_init)
        return state._replace(rl_buffer=random_fill(state.rl_buffer, k_rl),
                              encoder_buffer=random_fill(state.encoder_buffer, k_enc))
    return jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(0), seeds))


def time_update(trainer, seeds: int, calls: int, trace_dir: str | None = None) -> dict:
    """Compile the vmapped update for ``seeds`` seeds and time ``calls`` calls of it; with
    ``trace_dir``, then trace one more call and summarise it (``summarise_trace``)."""
    state = filled_states(trainer, seeds)
    keys = jax.random.split(jax.random.PRNGKey(1), seeds)
    t0 = time.perf_counter()
    update = jax.jit(jax.vmap(trainer.update)).lower(state, keys).compile()
    compile_s = time.perf_counter() - t0
    state, _ = update(state, keys)  # warm-up
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    for _ in range(calls):
        state, metrics = update(state, keys)
    jax.block_until_ready((state, metrics))
    per_call = (time.perf_counter() - t0) / calls
    steps = trainer.config.grad_steps
    row = {"seeds": seeds, "compile_s": compile_s, "seconds_per_call": per_call,
           "ms_per_grad_step": 1e3 * per_call / steps,
           "grad_steps_per_s_per_network": steps / per_call,
           "grad_steps_per_s_all": seeds * steps / per_call,
           "finite": bool(jnp.isfinite(metrics["critic_loss"]).all())}
    if trace_dir is not None:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            t0 = time.perf_counter()
            state, _ = update(state, keys)
            jax.block_until_ready(state)
            wall = time.perf_counter() - t0
        row["profile"] = summarise_trace(trace_dir, steps, wall)
    return row


def summarise_trace(trace_dir: str, steps: int, wall_s: float, top: int = 12) -> dict:
    """Per (process, thread) of the newest perfetto trace under ``trace_dir``: op count and
    summed duration per gradient step, and the longest ops by total time."""
    paths = sorted(glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"),
                             recursive=True), key=os.path.getmtime)
    if not paths:
        return {"error": f"no perfetto_trace.json.gz under {trace_dir}"}
    with gzip.open(paths[-1]) as f:
        trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    process, thread = {}, {}
    for e in events:
        if e.get("ph") == "M" and e.get("name") == "process_name":
            process[e["pid"]] = e["args"]["name"]
        if e.get("ph") == "M" and e.get("name") == "thread_name":
            thread[(e["pid"], e.get("tid"))] = e["args"]["name"]
    per_thread = collections.defaultdict(lambda: {"ops": 0, "us": 0.0,
                                                  "by_name": collections.Counter()})
    for e in events:
        if e.get("ph") != "X":
            continue
        name = f"{process.get(e['pid'], e['pid'])} / {thread.get((e['pid'], e.get('tid')), e.get('tid'))}"
        t = per_thread[name]
        t["ops"] += 1
        t["us"] += float(e.get("dur", 0.0))
        t["by_name"][e.get("name", "?")] += float(e.get("dur", 0.0))
    threads = {}
    for name, t in sorted(per_thread.items(), key=lambda kv: -kv[1]["ops"]):
        threads[name] = {
            "ops_per_grad_step": t["ops"] / steps,
            "busy_us_per_grad_step": t["us"] / steps,
            "longest_ops_us_per_grad_step": {
                k: v / steps for k, v in t["by_name"].most_common(top)}}
    return {"wall_us_per_grad_step": 1e6 * wall_s / steps, "threads": threads}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 3])
    parser.add_argument("--options", nargs="+", default=list(OPTIONS), choices=list(OPTIONS))
    parser.add_argument("--calls", type=int, default=3, help="timed calls per measurement")
    parser.add_argument("--grad-steps", type=int, default=None,
                        help="gradient steps per call (default: the preset's)")
    parser.add_argument("--profile", action="store_true",
                        help="also trace one call of each option at the fewest seeds")
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/update_latency.json")
    args = parser.parse_args(argv)
    if args.calls < 1 or min(args.seeds) < 1 or (args.grad_steps or 1) < 1:
        parser.error("--calls, --seeds and --grad-steps must be >= 1")
    overrides = {} if args.grad_steps is None else {"grad_steps": args.grad_steps}
    base = preset(args.preset, **overrides)
    env = PegInHoleEnv(EnvConfig())
    train_tasks = base.training_tasks(env.config)
    print(f"device {jax.devices()[0].device_kind}; preset={args.preset} grad_steps="
          f"{base.grad_steps} meta_batch={base.meta_batch} batch={base.batch_size}",
          flush=True)
    result = {**run_header("update_latency", "benchmarks.update_latency", argv, args.commit),
              "pearl_config": dataclasses.asdict(base), "options": {}}
    for name in args.options:
        config = dataclasses.replace(base, **OPTIONS[name])
        trainer = make_trainer(env, config, train_tasks)
        rows = []
        for seeds in args.seeds:
            with tempfile.TemporaryDirectory() as trace_dir:
                traced = args.profile and seeds == min(args.seeds)
                row = time_update(trainer, seeds, args.calls, trace_dir if traced else None)
            rows.append(row)
            print(f"{name:>12} seeds={seeds}: {row['ms_per_grad_step']:.2f} ms per step, "
                  f"{row['grad_steps_per_s_per_network']:,.1f} updates/s per network, "
                  f"{row['grad_steps_per_s_all']:,.1f} in all (compile "
                  f"{row['compile_s']:.0f} s)", flush=True)
            busiest = next(iter(row.get("profile", {}).get("threads", {}).items()), None)
            if busiest:
                print(f"{name:>12} traced: wall {row['profile']['wall_us_per_grad_step']:.0f}"
                      f" us per step; {busiest[0]}: {busiest[1]['ops_per_grad_step']:.0f} "
                      f"ops, {busiest[1]['busy_us_per_grad_step']:.0f} us busy", flush=True)
        entry = {"fields": OPTIONS[name], "runs": rows}
        result["options"][name] = entry
        write_result(args.out, result)  # after every option: a cut-off run keeps the rest
    return 0


if __name__ == "__main__":
    sys.exit(main())
