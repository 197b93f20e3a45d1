"""Cheaper contacts with the same physics: each contact option's scene facts and env speed.

For each option (a set of ``EnvConfig`` fields, ``OPTIONS``) and MJX implementation, a
batch of ``--batch`` envs runs a fixed script (``fact_batch()`` envs, repeated to fill the
batch) through the env's own jitted step, and the scene's facts are read from its first
copy (the criteria are those of tests/test_env.py):

  * aligned peg enters: pegs up to 0.6 mm off the hole axis (the clearance, and 0.1 mm
    of compliance) are inserted after 8 downward steps, pegs 0.7 mm and more off are not;
  * offset peg rests on top: pegs 1 mm and more off rest on the plate (z within 0.2 mm of
    the surface), reading 3-5 N upward on the wrist;
  * walls stop a sideways push at the clearance: a full +x step of the centred, inserted
    peg moves it by (0.3, 0.55] mm; on the plate the same step slides the full 2 mm;
  * random sideways pushes inside the hole never move the peg more than a step nor out of
    the clearance (the probe that rejected 4 solver iterations);
  * settle error: a free-space step lands within 0.1 mm of its target.

Besides, host-side in classic MuJoCo (``classic_facts``): the capture range and, in the
orientation variant, where a peg ends on holes turned by 0-15°, each as the default scene's.

Then the same compiled step's agent steps/s at the same batch (training tasks, random
actions that press down more than they lift, as in benchmarks/env_throughput.py), after a
warm-up pass: one compile per option and implementation. The JSON is written after every
option, so a time cap (``--time-cap-s``) leaves the finished ones.

  python -m benchmarks.contact_options --impl jax warp --steps 5 --device-label CPU \\
      --out benchmarks/results/archive/contact_options_cpu.json
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from benchmarks import env_throughput
from benchmarks.common import default_commit, run_header, write_result
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import (
    BackendUnavailable,
    PegInHoleEnv,
    overflow_names,
    warp_missing,
    warp_overflow,
)
from mjx_pih.env_config import MJX_IMPLS, EnvConfig
from mjx_pih.scene import cpsh_model

MM = 1e-3

# Each option: the EnvConfig fields it changes from the default.
OPTIONS = {  # in the order they run, so a time cap drops the least likely last
    "default": {},
    "corners": {"peg_collision": "corners"},
    "max_contacts_8": {"max_contact_points": 8},
    "corners_max_contacts_8": {"peg_collision": "corners", "max_contact_points": 8},
    "solver_6_4": {"solver_iterations": 6, "ls_iterations": 4},
    "substeps_11": {"substeps_per_phase": 11},
    "elliptic": {"cone": "elliptic"},
    "cg": {"solver": "cg"},
    "euler": {"integrator": "euler"},
    "substeps_10": {"substeps_per_phase": 10},
}

# Hole offsets (mm) of the insertion scenarios; within the 0.5 mm clearance the peg goes in.
# 0.6 mm (in by compliance) and 0.7 mm bound the default scene's capture range; a peg
# 0.7 mm off jams part way in (3.4 mm down after 8 steps), so only pegs 1 mm and more off
# count as resting on the plate.
SCENARIOS_MM = np.array([[0.0, 0.0], [0.3, -0.2], [0.6, 0.0], [1.0, 0.0], [2.0, 2.0],
                         [0.0, -3.0], [4.0, 4.0], [-1.5, 0.5], [-0.7, 0.0], [10.0, 0.0]])
INSERTS = np.array([True, True, True, False, False, False, False, False, False, False])
ON_PLATE = ~INSERTS & (np.abs(SCENARIOS_MM).max(axis=1) >= 1.0)
# Hole yaw errors of the classic-MuJoCo yaw facts (the peg starts at yaw 0).
YAW_DEG = (0.0, 3.0, 5.0, 6.0, 7.0, 8.0, 10.0, 15.0)
PROBE_ENVS = 16
DOWN_STEPS = 8  # 10 mm start height: 5 steps to the surface, 3 more pressing / inserting
PROBE_STEPS = 12
FREE_ACTION = np.array([1.0, -0.5, -0.25])
# Contact slots per env given to MuJoCo Warp: 4 walls × 8 (its box-box returns up to 8).
WARP_CONTACTS_PER_ENV = 32


def fact_batch() -> int:
    """Envs in the facts script: the scenarios, one free-space env, the in-hole probe."""
    return len(SCENARIOS_MM) + 1 + PROBE_ENVS


def _script(batch: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Tasks (batch, 3) and actions (steps, batch, 3): the facts script's envs, repeated."""
    rng = np.random.default_rng(seed)
    n_s = len(SCENARIOS_MM)
    probe_xy = rng.uniform(-0.3, 0.3, (PROBE_ENVS, 2))  # within clearance: goes in
    xy = np.concatenate([SCENARIOS_MM, [[10.0, 0.0]], probe_xy]) * MM
    tasks = np.column_stack([xy, np.zeros(len(xy))]).astype(np.float32)
    steps = DOWN_STEPS + 1 + PROBE_STEPS
    actions = np.zeros((steps, len(xy), 3), np.float32)
    actions[:DOWN_STEPS, :n_s] = (0.0, 0.0, -1.0)
    actions[DOWN_STEPS, :n_s] = (1.0, 0.0, 0.0)  # the sideways push
    actions[0, n_s] = FREE_ACTION  # free space: one step, then hold
    probe = slice(n_s + 1, None)
    actions[:6, probe] = (0.0, 0.0, -1.0)  # 5 steps to the surface, 1 into the hole
    pushes = np.concatenate([rng.uniform(-1, 1, (steps - 6, PROBE_ENVS, 2)),
                             rng.uniform(-0.2, 0.0, (steps - 6, PROBE_ENVS, 1))], axis=-1)
    actions[6:, probe] = pushes
    copies = np.arange(batch) % len(tasks)
    return tasks[copies], actions[:, copies]


def contacts_in_use(data) -> int:
    """Contacts of the whole batch that the last collision step found touching."""
    impl = data._impl
    if hasattr(impl, "nacon"):  # MuJoCo Warp keeps only contacts within the margin (0)
        return int(np.asarray(impl.nacon).sum())
    return int(jnp.sum(impl.contact.dist < 0))  # MJX's JAX keeps every candidate


def scene_facts(env: PegInHoleEnv, step, batch: int) -> dict:
    """Run the facts script at ``batch`` envs through ``step`` (jit(vmap(env.step))) and
    read the facts from its first copy; ``first_step_s`` is mostly the step's compile."""
    config = env.config
    tasks, actions = _script(batch)
    n_f = fact_batch()
    n_s = len(SCENARIOS_MM)
    free, probe = n_s, slice(n_s + 1, n_f)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    state = jax.jit(jax.vmap(env.reset_task))(keys, jnp.asarray(tasks))
    obs = [np.asarray(state.obs)[:n_f]]
    wrench, success, contacts = None, None, []
    resets, overflow, first_step_s = 0.0, 0, 0.0
    for t, action in enumerate(actions):
        t0 = time.perf_counter()
        state = jax.block_until_ready(step(state, jnp.asarray(action)))
        first_step_s = first_step_s or time.perf_counter() - t0
        obs.append(np.asarray(state.obs)[:n_f])
        contacts.append(contacts_in_use(state.pipeline_state))
        overflow |= warp_overflow(state.pipeline_state)
        resets += float(np.asarray(state.metrics["nonfinite_reset"]).sum())
        if t == DOWN_STEPS - 1:
            success = np.asarray(state.info["success"])[:n_f].astype(bool)
            wrench = np.asarray(state.info["force_torque"] - state.info["ft_bias"])[:n_f]
    obs = np.asarray(obs) / MM  # (steps + 1, fact envs, 3), mm
    tasks = tasks[:n_f]
    pressed = obs[DOWN_STEPS]
    pushed = obs[DOWN_STEPS + 1] - pressed
    blocked = ON_PLATE
    free_moved = obs[1, free] - obs[0, free]
    settle = float(np.max(np.abs(free_moved - FREE_ACTION * config.max_step_mm)))
    in_hole = obs[6:, probe]
    probe_moves = np.abs(np.diff(in_hole, axis=0))
    off_axis = np.abs(in_hole[:, :, :2] - tasks[probe, :2][None] / MM)
    facts = {
        "inserted": success[:n_s].tolist(),
        "inserted_depth_mm": pressed[:n_s][INSERTS, 2].round(4).tolist(),
        "rest_height_on_plate_mm": pressed[:n_s][blocked, 2].round(4).tolist(),
        "plate_force_z_n": wrench[:n_s][blocked, 2].round(3).tolist(),
        "wall_stop_x_mm": round(float(pushed[0, 0]), 4),
        "plate_slide_x_mm": pushed[:n_s][blocked, 0].round(4).tolist(),
        "settle_error_mm": round(settle, 4),
        "probe_in_hole_at_end": bool(np.all(in_hole[-1, :, 2] < -1.0)),
        "probe_max_move_mm": round(float(probe_moves.max()), 4),
        "probe_max_off_axis_mm": round(float(off_axis.max()), 4),
        "nonfinite_resets": resets,
        "contacts_per_env_mean": float(np.mean(contacts)) / batch,
        "contacts_in_batch_max": int(np.max(contacts)),
        "warp_overflow": overflow_names(overflow),
    }
    clearance, step_mm = config.clearance_mm, config.max_step_mm
    checks = {
        "aligned_enters_offset_does_not": bool(np.array_equal(success[:n_s], INSERTS))
        and bool(np.all(pressed[:n_s][INSERTS, 2] <= -config.success_depth_mm)),
        "offset_rests_on_top": bool(np.all(np.abs(pressed[:n_s][blocked, 2]) <= 0.2)),
        "plate_force_3_to_5_n": bool(np.all((wrench[:n_s][blocked, 2] > 3.0)
                                            & (wrench[:n_s][blocked, 2] < 5.0))),
        "wall_stops_push_at_clearance": bool(0.3 < pushed[0, 0] <= clearance + 0.05),
        "plate_slides_full_step": bool(np.all(np.abs(pushed[:n_s][blocked, 0] - step_mm)
                                              <= 0.1)),
        "probe_stays_in_hole": facts["probe_in_hole_at_end"]
        and facts["probe_max_move_mm"] <= step_mm + 0.05
        and facts["probe_max_off_axis_mm"] <= clearance + 0.05,
        "settles_within_0p1_mm": settle < 0.1,
        "no_nonfinite_reset": resets == 0,
        # Iteration limits are the solver's budget; a full contact or row buffer loses contacts.
        "no_buffer_overflow": not set(facts["warp_overflow"]) - {"ITERATIONS", "LS_ITERATIONS"},
    }
    return {"facts": facts, "checks": checks, "all_hold": all(checks.values()),
            "first_step_s": first_step_s}


def throughput(env: PegInHoleEnv, step, batch: int, steps: int, repeats: int = 3,
               seed: int = 0) -> dict:
    """Agent steps/s of ``step`` (compiled for ``batch`` envs by the facts script) on
    training tasks: the best of ``repeats`` timed passes after a warm-up pass."""
    tasks = jnp.asarray(tasks_lib.training_tasks(env.config, batch, seed=seed))
    keys = jax.random.split(jax.random.PRNGKey(seed), batch)
    state = jax.jit(jax.vmap(env.reset_task))(keys, tasks)
    actions = jax.random.uniform(jax.random.PRNGKey(seed + 1), (steps, batch, 3),
                                 minval=jnp.array([-1.0, -1.0, -1.0]),
                                 maxval=jnp.array([1.0, 1.0, 0.5]))

    def run(state):
        for t in range(steps):
            state = step(state, actions[t])
        return state

    jax.block_until_ready(run(state))  # warm-up pass
    passes = []
    for _ in range(repeats):  # the best pass: a shared host's load only slows one down
        t0 = time.perf_counter()
        final = jax.block_until_ready(run(state))
        passes.append(batch * steps / (time.perf_counter() - t0))
    return {"batch": batch, "steps": steps, "env_agent_steps_per_s": max(passes),
            "passes_agent_steps_per_s": passes,
            "nonfinite_resets": float(np.asarray(final.metrics["nonfinite_reset"]).sum())}


def classic_facts(config: EnvConfig) -> dict:
    """Capture range and yaw tolerance of ``config``'s scene in classic MuJoCo (host-side;
    the same physics as MJX's JAX implementation to ~1e-5 mm, without MJX-only fields such
    as ``max_contact_points``).

    Yaw: the orientation variant's peg, 8 downward steps onto a hole turned by each of
    ``YAW_DEG``; each ends 'in' (past the success depth), 'plate' (within 0.1 mm of the
    surface, as tests/test_env_orientation.py asks of a misaligned peg) or 'jammed' between.
    """
    facts = env_throughput.scene_facts(config)
    yaw_config = dataclasses.replace(config, variant="orientation")
    model = cpsh_model(yaw_config)
    data = mujoco.MjData(model)
    down = np.array([0.0, 0.0, -config.max_step_mm * MM])
    depths, states = [], []
    for deg in YAW_DEG:
        mujoco.mj_resetData(model, data)
        half = math.radians(deg) / 2
        data.mocap_quat[0] = [math.cos(half), 0.0, 0.0, math.sin(half)]
        data.qpos[:3] = [0.0, 0.0, config.start_height_mm * MM]
        data.ctrl[:] = data.qpos
        mujoco.mj_forward(model, data)
        for _ in range(DOWN_STEPS):
            env_throughput._act(model, data, down, config.substeps_per_phase)
        z = data.qpos[2] / MM
        depths.append(round(float(z), 4))
        states.append("in" if z <= -config.success_depth_mm else
                      "plate" if abs(z) <= 0.1 else "jammed")
    return {"capture_range_mm": facts["capture_range_mm"],
            "rest_height_on_plate_mm": facts["rest_height_on_plate_mm"],
            "yaw_deg": list(YAW_DEG), "yaw_depth_mm": depths, "yaw_outcome": states}


def option_config(fields: dict, impl: str, batch: int) -> EnvConfig:
    """The default EnvConfig with ``fields`` changed, on ``impl`` sized for ``batch`` envs."""
    return dataclasses.replace(EnvConfig(), **fields, mjx_impl=impl,
                               warp_naconmax=WARP_CONTACTS_PER_ENV * batch)


def measure_option(fields: dict, impl: str, batch: int, steps: int, repeats: int = 3,
                   reference: dict | None = None) -> dict:
    """Facts and speed of one option on one implementation (an error entry if it cannot run).

    ``reference``: the default scene's ``classic_facts``; the option's must match them."""
    if impl == "warp" and warp_missing():
        return {"error": f"BackendUnavailable: {warp_missing()}"}
    row: dict = {}
    if reference is not None:
        classic = classic_facts(dataclasses.replace(EnvConfig(), **fields))
        row["classic"] = classic
        row["classic_checks"] = {
            "capture_range_as_default": bool(classic["capture_range_mm"]
                                             == reference["capture_range_mm"]),
            "yaw_outcomes_as_default": classic["yaw_outcome"] == reference["yaw_outcome"]}
    try:
        t0 = time.perf_counter()
        env = PegInHoleEnv(option_config(fields, impl, batch))
        step = jax.jit(jax.vmap(env.step))
        row.update(scene_facts(env, step, batch))
        if "classic_checks" in row:
            row["all_hold"] = row["all_hold"] and all(row["classic_checks"].values())
        row["facts_s"] = time.perf_counter() - t0
        row["throughput"] = throughput(env, step, batch, steps, repeats)
    except BackendUnavailable as err:
        row["error"] = f"BackendUnavailable: {err}"
    except Exception as err:  # noqa: BLE001 - one failing backend must not lose the others
        row["error"] = f"{type(err).__name__}: {err}"
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--options", nargs="+", default=list(OPTIONS),
                        help=f"options to measure, of {list(OPTIONS)}")
    parser.add_argument("--impl", nargs="+", default=["jax"],
                        help=f"MJX implementations, of {list(MJX_IMPLS)}")
    parser.add_argument("--batch", type=int, default=fact_batch(),
                        help=f"envs of the facts script and the steps/s (>= {fact_batch()})")
    parser.add_argument("--steps", type=int, default=5, help="agent steps per timed pass")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes (the best counts)")
    parser.add_argument("--time-cap-s", type=float, default=0.0,
                        help="start no option after this many seconds (0: no cap); the JSON "
                             "holds what finished")
    parser.add_argument("--device-label", default=None,
                        help="the device field (default: JAX's device kind)")
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/contact_options.json")
    args = parser.parse_args(argv)
    unknown = [o for o in args.options if o not in OPTIONS]
    if unknown:
        parser.error(f"unknown option(s) {unknown}; expected some of {list(OPTIONS)}")
    bad = [i for i in args.impl if i not in MJX_IMPLS]
    if bad:
        parser.error(f"unknown --impl {bad}; expected some of {list(MJX_IMPLS)}")
    if args.batch < fact_batch() or min(args.steps, args.repeats) < 1 or args.time_cap_s < 0:
        parser.error(f"--batch must be >= {fact_batch()} (the facts script's envs), --steps "
                     "and --repeats >= 1, --time-cap-s >= 0")

    start = time.perf_counter()
    result = run_header("contact_options", "benchmarks.contact_options", argv, args.commit)
    if args.device_label:
        result["device"] = args.device_label
    # A shared host's load makes its steps/s comparable only within one run.
    result["load_average_at_start"] = list(os.getloadavg())
    result.update({"batch": args.batch, "steps": args.steps, "repeats": args.repeats,
                   "fact_batch": fact_batch(),
                   "options": {name: OPTIONS[name] for name in args.options},
                   "results": {impl: {} for impl in args.impl}, "skipped": []})
    # The default scene's classic facts: what every option must keep (host-side, fast).
    reference = classic_facts(EnvConfig())
    result["default_classic_facts"] = reference
    for name in args.options:
        for impl in args.impl:
            if args.time_cap_s and time.perf_counter() - start > args.time_cap_s:
                result["skipped"].append(f"{name}/{impl}")
                continue
            row = measure_option(OPTIONS[name], impl, args.batch, args.steps, args.repeats,
                                 reference)
            result["results"][impl][name] = row
            if "error" in row:
                print(f"{name:>24} {impl}: {row['error']}", flush=True)
            else:
                failed = [k for k, ok in {**row["checks"], **row["classic_checks"]}.items()
                          if not ok]
                print(f"{name:>24} {impl}: {row['throughput']['env_agent_steps_per_s']:10,.0f}"
                      f" agent steps/s at {args.batch}; facts "
                      f"{'hold' if row['all_hold'] else 'FAIL: ' + ', '.join(failed)}; wall "
                      f"{row['facts']['wall_stop_x_mm']} mm, settle "
                      f"{row['facts']['settle_error_mm']} mm; first step (compile) "
                      f"{row['first_step_s']:.1f} s", flush=True)
            result["elapsed_s"] = time.perf_counter() - start
            write_result(args.out, result)
    result["elapsed_s"] = time.perf_counter() - start
    result["load_average_at_end"] = list(os.getloadavg())
    write_result(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
