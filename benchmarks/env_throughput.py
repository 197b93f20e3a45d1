"""Throughput of the batched MJX peg-in-hole env, beside its ceiling and classic MuJoCo.

Measures, for each batch size:
  * env: agent steps/s of ``jit(vmap(env.step))`` (two phases × substeps of physics each);
  * bare: the same ``mjx.step`` calls on the same model, start data and servo targets (so the
    same contacts and solver work), and nothing else: the ceiling for this scene;
and once: classic MuJoCo stepping the same scene, same substeps, on one CPU core.
Also records the scene facts that chose the substeps and solver settings (classic MuJoCo,
same physics as MJX to ~1e-5 mm): settle error of a 2 mm free-space move after each number
of substeps, resting height on the plate, wall stop inside the hole, capture range.

With ``--impl jax warp`` each MJX implementation is timed at every size, side by side in
``impls`` (the first one's rows also stay at the top level, with the solver sweep); one
that cannot run here (no warp-lang) is an error entry.

  python -m benchmarks.env_throughput --out benchmarks/results/env_throughput.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv, overflow_names, warp_missing, warp_overflow
from mjx_pih.env_config import MJX_IMPLS, EnvConfig
from mjx_pih.scene import cpsh_model

MM = 1e-3
# Contact slots per env given to MuJoCo Warp: 4 walls × 8 (its box-box returns up to 8).
WARP_CONTACTS_PER_ENV = 32


def _servo(model, data, target, substeps):
    data.ctrl[:] = target
    for _ in range(substeps):
        mujoco.mj_step(model, data)


def _act(model, data, delta, substeps):
    """One agent step in classic MuJoCo: horizontal, then vertical (as PegInHoleEnv.step)."""
    target = data.qpos.copy()
    target[:2] += delta[:2]
    _servo(model, data, target, substeps)
    target = data.qpos.copy()
    target[2] += delta[2]
    _servo(model, data, target, substeps)


def scene_facts(config: EnvConfig, max_substeps: int = 30) -> dict:
    """Physics facts of the scene under ``config`` (classic MuJoCo, host-side)."""
    model = cpsh_model(config)
    data = mujoco.MjData(model)

    def reset(tip, hole=(0.0, 0.0)):
        mujoco.mj_resetData(model, data)
        data.mocap_pos[0] = [hole[0], hole[1], 0.0]
        data.qpos[:3] = tip
        data.ctrl[:3] = tip
        mujoco.mj_forward(model, data)

    step = config.max_step_mm * MM
    reset([0.0, 0.0, 0.02])
    data.ctrl[0] += step
    settle = []
    for _ in range(max_substeps):
        mujoco.mj_step(model, data)
        settle.append(abs(data.ctrl[0] - data.qpos[0]) / MM)
    k = config.substeps_per_phase
    down = np.array([0.0, 0.0, -step])
    offsets = np.round(np.arange(0.0, 1.21, 0.1), 2)
    inserted = []
    for off in offsets:
        reset([0.0, 0.0, config.start_height_mm * MM], hole=(off * MM, 0.0))
        for _ in range(12):
            _act(model, data, down, k)
        inserted.append(bool(data.qpos[2] < -config.success_depth_mm * MM))
    reset([0.0, 0.0, config.start_height_mm * MM], hole=(3 * MM, 0.0))
    for _ in range(8):
        _act(model, data, down, k)
    rest_z = data.qpos[2] / MM
    reset([0.0, 0.0, config.start_height_mm * MM])
    for _ in range(10):
        _act(model, data, down, k)
    _act(model, data, np.array([step, 0.0, 0.0]), k)
    wall_x = data.qpos[0] / MM
    capture = max((o for o, ok in zip(offsets, inserted) if ok), default=None)
    return {
        "substeps_per_phase": k,
        "solver_iterations": config.solver_iterations,
        "ls_iterations": config.ls_iterations,
        "settle_error_mm_by_substeps": [round(e, 4) for e in settle],
        "settle_error_mm_at_substeps": round(settle[k - 1], 4),
        "min_substeps_settled_0p1mm": next(i + 1 for i, e in enumerate(settle) if e < 0.1),
        "rest_height_on_plate_mm": round(float(rest_z), 4),
        "wall_stop_x_mm_clearance_0p5": round(float(wall_x), 4),
        "capture_range_mm": capture,
        "inserted_by_offset_mm": dict(zip([float(o) for o in offsets], inserted)),
    }


def measure_batch(config: EnvConfig, batch: int, steps: int) -> dict:
    env = PegInHoleEnv(config)
    tasks = jnp.asarray(tasks_lib.training_tasks(config, batch, seed=0))
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    state = jax.jit(jax.vmap(env.reset_task))(keys, tasks)
    key = jax.random.PRNGKey(1)
    # Random actions that press down more than they lift, so contacts happen as in training.
    lo = jnp.array([-1.0, -1.0, -1.0])
    hi = jnp.array([1.0, 1.0, 0.5])
    actions = jax.random.uniform(key, (steps, batch, 3), minval=lo, maxval=hi)

    step = jax.jit(jax.vmap(env.step))
    t0 = time.perf_counter()
    step_c = step.lower(state, actions[0]).compile()
    env_compile = time.perf_counter() - t0

    def run_env(state):
        for t in range(steps):
            state = step_c(state, actions[t])
        return state

    jax.block_until_ready(run_env(state))  # warm-up pass
    t0 = time.perf_counter()
    final = jax.block_until_ready(run_env(state))
    env_time = time.perf_counter() - t0
    resets = float(final.metrics["nonfinite_reset"].sum())

    # Ceiling: the env's own servo phases (the same mjx.step calls with the same targets from
    # the same actions, so the same contacts and solver work) and nothing else of the env.
    substeps = 2 * config.substeps_per_phase
    max_step = config.max_step_mm * MM

    def physics_only(data, action):
        data = env._servo(data, data.qpos.at[:2].add(action[:2] * max_step))
        return env._servo(data, data.qpos.at[2].add(action[2] * max_step))

    bare_j = jax.jit(jax.vmap(physics_only))
    t0 = time.perf_counter()
    bare_c = bare_j.lower(state.pipeline_state, actions[0]).compile()
    bare_compile = time.perf_counter() - t0

    def run_bare(data):
        for t in range(steps):
            data = bare_c(data, actions[t])
        return data

    jax.block_until_ready(run_bare(state.pipeline_state))  # warm-up pass
    t0 = time.perf_counter()
    jax.block_until_ready(run_bare(state.pipeline_state))
    bare_time = (time.perf_counter() - t0) / steps

    env_sps = batch * steps / env_time
    bare_sps = batch / bare_time
    return {
        "batch": batch,
        "agent_steps": batch * steps,
        "env_agent_steps_per_s": env_sps,
        "env_physics_steps_per_s": env_sps * substeps,
        "bare_agent_steps_per_s": bare_sps,
        "bare_physics_steps_per_s": bare_sps * substeps,
        "env_over_bare": env_sps / bare_sps,
        "env_compile_s": env_compile,
        "bare_compile_s": bare_compile,
        "nonfinite_resets": resets,
        "success_fraction_after_run": float(final.info["success"].mean()),
        # MuJoCo Warp ORs its flags into the data as it steps: a full contact or row
        # buffer (NARROWPHASE, NEFC) dropped contacts somewhere in the run.
        "warp_overflow": overflow_names(warp_overflow(final.pipeline_state)),
    }


def measure_classic(config: EnvConfig, agent_steps: int, seed: int = 0) -> dict:
    """Classic MuJoCo on one CPU core, same scene and substeps, random actions."""
    model = cpsh_model(config)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    actions = rng.uniform([-1, -1, -1], [1, 1, 0.5], (agent_steps, 3)) * config.max_step_mm * MM
    k = config.substeps_per_phase
    data.mocap_pos[0] = [1 * MM, -2 * MM, 0.0]
    data.qpos[:3] = [0.0, 0.0, config.start_height_mm * MM]
    data.ctrl[:3] = data.qpos[:3]
    mujoco.mj_forward(model, data)
    t0 = time.perf_counter()
    for t in range(agent_steps):
        if t % config.episode_length == 0:
            data.qpos[:3] = [0.0, 0.0, config.start_height_mm * MM]
            data.qvel[:] = 0.0
        _act(model, data, actions[t], k)
    elapsed = time.perf_counter() - t0
    return {"agent_steps": agent_steps, "agent_steps_per_s": agent_steps / elapsed,
            "physics_steps_per_s": agent_steps * 2 * k / elapsed}


def measure_impl(config: EnvConfig, impl: str, sizes, steps: int) -> dict:
    """Every size on one MJX implementation; a backend that cannot run is an error entry."""
    missing = warp_missing() if impl == "warp" else None
    if missing:
        print(f"{impl}: not measured ({missing})", flush=True)
        return {"error": f"BackendUnavailable: {missing}", "sizes": []}
    entry = {"sizes": [], "errors": []}
    for batch in sizes:
        cfg = dataclasses.replace(config, mjx_impl=impl,
                                  warp_naconmax=WARP_CONTACTS_PER_ENV * batch)
        try:
            row = measure_batch(cfg, batch, steps)
        except Exception as err:  # noqa: BLE001 - one failing size must not lose the others
            entry["errors"].append({"batch": batch, "error": f"{type(err).__name__}: {err}"})
            print(f"{impl} batch {batch:6d}: {entry['errors'][-1]['error']}", flush=True)
            continue
        entry["sizes"].append(row)
        print(f"{impl} batch {batch:6d}: env {row['env_agent_steps_per_s']:12,.0f} agent "
              f"steps/s | bare mjx.step {row['bare_agent_steps_per_s']:12,.0f} | env/bare "
              f"{row['env_over_bare']:.2f} | compile env {row['env_compile_s']:.1f} s "
              f"bare {row['bare_compile_s']:.1f} s", flush=True)
    return entry


def summary(sizes: list, classic: dict) -> dict | None:
    """Ratios at the reference size (16384 envs, else the largest measured); None if none ran."""
    if not sizes:
        return None
    ref = next((r for r in sizes if r["batch"] == 16384), sizes[-1])
    return {
        "reference_batch": ref["batch"],
        "env_over_bare_at_reference": ref["env_over_bare"],
        "env_over_classic_at_reference": ref["env_agent_steps_per_s"]
        / classic["agent_steps_per_s"],
        "best_env_agent_steps_per_s": max(r["env_agent_steps_per_s"] for r in sizes),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1024, 4096, 16384, 65536])
    parser.add_argument("--steps", type=int, default=20, help="agent steps timed per size")
    parser.add_argument("--impl", nargs="+", default=["jax"],
                        help=f"MJX implementations timed side by side, of {list(MJX_IMPLS)}; "
                             "the first also runs the solver sweep")
    parser.add_argument("--classic-steps", type=int, default=300)
    parser.add_argument("--solver-sweep", nargs="*", default=["1/4", "2/4"],
                        help="extra 'iterations/ls_iterations' settings timed at the ceiling "
                             "size (16384 or the largest size) with their scene facts")
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/env_throughput.json")
    args = parser.parse_args(argv)
    if min(args.sizes) < 1 or args.steps < 1:
        parser.error("--sizes and --steps must be >= 1")
    bad = [i for i in args.impl if i not in MJX_IMPLS]
    if bad:
        parser.error(f"unknown --impl {bad}; expected some of {list(MJX_IMPLS)}")

    config = EnvConfig()
    device = jax.devices()[0]
    print(f"device: {device.device_kind} ({device.platform}); jax {jax.__version__}, "
          f"mujoco {mujoco.__version__}", flush=True)
    result = {
        **run_header("env_throughput", "benchmarks.env_throughput", argv, args.commit),
        "config": {k: v for k, v in dataclasses.asdict(config).items() if k != "camera"},
        "scene_facts": scene_facts(config),
        "impls": {},
    }
    print("scene facts:", json.dumps(result["scene_facts"], indent=None)[:400], flush=True)
    for impl in args.impl:
        result["impls"][impl] = measure_impl(config, impl, args.sizes, args.steps)
        write_result(args.out, result)  # a later backend's crash keeps this one's rows
    classic = measure_classic(config, args.classic_steps)
    result["classic_mujoco_one_core"] = classic
    print(f"classic MuJoCo, one core: {classic['agent_steps_per_s']:,.0f} agent steps/s",
          flush=True)
    for entry in result["impls"].values():
        entry["summary"] = summary(entry["sizes"], classic)
    first = result["impls"][args.impl[0]]
    # The first implementation's rows stay where single-backend results keep them.
    result["sizes"] = first["sizes"]
    result["summary"] = first["summary"]
    if result["summary"] is None:
        write_result(args.out, result)
        print(f"no size ran on {args.impl[0]}; no solver sweep", flush=True)
        return 1
    ref_batch = result["summary"]["reference_batch"]
    sweep = []
    for setting in args.solver_sweep:
        iters, ls = (int(v) for v in setting.split("/"))
        cfg = dataclasses.replace(config, solver_iterations=iters, ls_iterations=ls,
                                  mjx_impl=args.impl[0],
                                  warp_naconmax=WARP_CONTACTS_PER_ENV * ref_batch)
        row = measure_batch(cfg, ref_batch, args.steps)
        row["scene_facts"] = scene_facts(cfg)
        sweep.append(row)
        print(f"solver {iters}/{ls} at {ref_batch}: env "
              f"{row['env_agent_steps_per_s']:,.0f} agent steps/s; wall stop "
              f"{row['scene_facts']['wall_stop_x_mm_clearance_0p5']} mm, rest "
              f"{row['scene_facts']['rest_height_on_plate_mm']} mm, capture "
              f"{row['scene_facts']['capture_range_mm']} mm", flush=True)
    result["solver_sweep"] = sweep
    s = result["summary"]
    print(f"summary @ {s['reference_batch']}: env/bare {s['env_over_bare_at_reference']:.2f}, "
          f"env/classic {s['env_over_classic_at_reference']:.1f}x", flush=True)
    write_result(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
