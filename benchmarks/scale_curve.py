"""How the env and the learner's cost grow with the number of envs, per MJX implementation.

For each implementation (``--impl jax warp``) and each total env count E (``--envs``):
  * env: agent steps/s of the batched env and of its physics-only ceiling at E envs, and the
    env step's compile time (``env_throughput.measure_batch``: the same measurement);
  * learner: one PEARL iteration (collection + ``grad_steps`` updates) at the preset with
    ``envs_per_task = E / num_train_tasks``: its compile time and its time per iteration;
  * memory: the accelerator's peak bytes in use (``memory_stats``; none on a CPU).

Every point runs in its own process, so its compile time is its own, its peak memory is not
an earlier point's, and a point that runs out of memory loses only itself. The JSON is
rewritten after every point (``partial`` until the end); ``--time-cap-s`` starts no point
after that many seconds. ``--plot`` draws steps/s, iteration time and memory against E.

Where the curve bends is read off ``time_per_env_step_s``: while the batched step's time
stays flat as E grows the device is latency-bound (more envs come free); once it grows in
proportion to E the device is full and steps/s stops rising.

  python -m benchmarks.scale_curve --impl jax warp --envs 1024 4096 16384 65536 \\
      --out benchmarks/results/scale_curve.json --plot benchmarks/results/scale_curve.png
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time

POINT_PREFIX = "SCALE_POINT "


def _peak_bytes() -> int | None:
    import jax

    stats = jax.devices()[0].memory_stats()
    return None if not stats else int(stats.get("peak_bytes_in_use", 0))


def measure_point(impl: str, envs: int, preset: str, env_steps: int, iterations: int,
                  grad_steps: int | None, learner: bool) -> dict:
    """One (implementation, envs) point: env speed, learner iteration, peak memory."""
    import jax

    from benchmarks.env_throughput import WARP_CONTACTS_PER_ENV, measure_batch
    from mjx_pih.env import PegInHoleEnv
    from mjx_pih.env_config import EnvConfig
    from mjx_pih.pearl import config as pearl_config
    from mjx_pih.pearl.train import make_trainer

    base = pearl_config.preset(preset)
    tasks = base.num_train_tasks
    env_config = EnvConfig(mjx_impl=impl, warp_naconmax=WARP_CONTACTS_PER_ENV * envs)
    row = {"impl": impl, "envs": envs, "tasks": tasks, "envs_per_task": envs // tasks}
    env = measure_batch(env_config, envs, env_steps)
    row["env"] = env
    row["time_per_env_step_s"] = envs / env["env_agent_steps_per_s"]
    row["peak_bytes_after_env"] = _peak_bytes()
    if learner:
        overrides = {"envs_per_task": envs // tasks}
        if grad_steps is not None:
            overrides["grad_steps"] = grad_steps
        config = dataclasses.replace(base, **overrides)
        pearl_env = PegInHoleEnv(env_config)
        trainer = make_trainer(pearl_env, config, config.training_tasks(env_config))
        state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
        step = jax.jit(trainer.iteration)
        t0 = time.perf_counter()
        compiled = step.lower(state).compile()
        compile_s = time.perf_counter() - t0
        state, _ = jax.block_until_ready(compiled(state))  # warm-up: buffers fill once
        times = []
        for _ in range(iterations):
            t0 = time.perf_counter()
            state, _ = jax.block_until_ready(compiled(state))
            times.append(time.perf_counter() - t0)
        env_steps_per_iteration = int(jax.device_get(state.env_steps)) // (iterations + 1)
        row["learner"] = {
            "grad_steps": config.grad_steps,
            "compile_s": compile_s,
            "iteration_s": min(times),
            "iteration_s_all": times,
            "env_steps_per_iteration": env_steps_per_iteration,
            "env_steps_per_s": env_steps_per_iteration / min(times),
            "updates_per_s": config.grad_steps / min(times),
        }
    row["peak_bytes"] = _peak_bytes()
    return row


def _run_point(args, impl: str, envs: int, learner: bool) -> dict:
    """``measure_point`` in a child process; an error (OOM, a missing backend) is its row."""
    cmd = [sys.executable, "-m", "benchmarks.scale_curve", "--point", impl, str(envs),
           "--preset", args.preset, "--env-steps", str(args.env_steps),
           "--iterations", str(args.iterations)]
    if args.grad_steps is not None:
        cmd += ["--grad-steps", str(args.grad_steps)]
    if not learner:
        cmd.append("--no-learner")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, check=False, capture_output=True, text=True,
                              timeout=args.point_timeout_s)
    except subprocess.TimeoutExpired:
        return {"impl": impl, "envs": envs, "wall_s": time.perf_counter() - t0,
                "error": f"timed out after {args.point_timeout_s:.0f} s"}
    wall = time.perf_counter() - t0
    for line in proc.stdout.splitlines():
        if line.startswith(POINT_PREFIX):
            row = json.loads(line[len(POINT_PREFIX):])
            row["wall_s"] = wall
            return row
    tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
    return {"impl": impl, "envs": envs, "wall_s": wall,
            "error": f"exit {proc.returncode}: " + " | ".join(tail)}


def _print_row(row: dict) -> None:
    if "error" in row:
        print(f"{row['impl']:5s} {row['envs']:7d} envs: {row['error']}", flush=True)
        return
    learner = row.get("learner")
    lrn = (f" | iteration {learner['iteration_s']:.2f} s (compile {learner['compile_s']:.0f} s)"
           if learner else "")
    mem = f" | peak {row['peak_bytes'] / 2**30:.1f} GiB" if row.get("peak_bytes") else ""
    print(f"{row['impl']:5s} {row['envs']:7d} envs: env {row['env']['env_agent_steps_per_s']:11,.0f}"
          f" agent steps/s (step {row['time_per_env_step_s'] * 1e3:.1f} ms){lrn}{mem} "
          f"[{row['wall_s']:.0f} s]", flush=True)


def plot(result: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for impl in result["impls"]:
        rows = [r for r in result["points"] if r["impl"] == impl and "error" not in r]
        if not rows:
            continue
        envs = [r["envs"] for r in rows]
        axes[0].plot(envs, [r["env"]["env_agent_steps_per_s"] for r in rows], "o-",
                     label=f"{impl}: env")
        axes[0].plot(envs, [r["env"]["bare_agent_steps_per_s"] for r in rows], "x--",
                     label=f"{impl}: physics only")
        lrows = [r for r in rows if "learner" in r]
        if lrows:
            axes[1].plot([r["envs"] for r in lrows], [r["learner"]["iteration_s"] for r in lrows],
                         "o-", label=f"{impl}: iteration")
            axes[1].plot([r["envs"] for r in lrows], [r["learner"]["compile_s"] for r in lrows],
                         "x--", label=f"{impl}: compile")
        mrows = [r for r in rows if r.get("peak_bytes")]
        if mrows:
            axes[2].plot([r["envs"] for r in mrows], [r["peak_bytes"] / 2**30 for r in mrows],
                         "o-", label=impl)
    titles = ("env agent steps/s", "learner iteration / compile [s]", "peak device memory [GiB]")
    for ax, title in zip(axes, titles):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("envs (tasks × envs per task)")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=8)
    if not axes[2].lines:
        axes[2].text(0.5, 0.5, "no memory statistics on this device", ha="center",
                     transform=axes[2].transAxes)
    axes[0].set_yscale("log")
    fig.suptitle(f"scale curve, {result['device']}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--impl", nargs="+", default=["jax"], help="of 'jax', 'warp'")
    parser.add_argument("--envs", type=int, nargs="+", default=[1024, 4096, 16384],
                        help="total env counts, multiples of the preset's num_train_tasks")
    parser.add_argument("--learner-envs", type=int, nargs="*", default=None,
                        help="the env counts that also time a learner iteration "
                             "(default: all of --envs)")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--env-steps", type=int, default=20, help="agent steps timed per point")
    parser.add_argument("--iterations", type=int, default=2,
                        help="learner iterations timed after a warm-up one (the best counts)")
    parser.add_argument("--grad-steps", type=int, default=None,
                        help="updates per iteration (default: the preset's)")
    parser.add_argument("--time-cap-s", type=float, default=0.0,
                        help="start no point after this many seconds (0: no cap)")
    parser.add_argument("--point-timeout-s", type=float, default=600.0)
    parser.add_argument("--out", default=None)
    parser.add_argument("--plot", default=None, metavar="PNG")
    parser.add_argument("--point", nargs=2, metavar=("IMPL", "ENVS"), help=argparse.SUPPRESS)
    parser.add_argument("--no-learner", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    from benchmarks.common import check_at_least
    from mjx_pih.env_config import MJX_IMPLS
    from mjx_pih.pearl import config as pearl_config

    bad = [i for i in args.impl if i not in MJX_IMPLS]
    if bad:
        parser.error(f"--impl {bad[0]!r}: expected one of {list(MJX_IMPLS)}")
    try:
        tasks = pearl_config.preset(args.preset).num_train_tasks
    except ValueError as err:
        parser.error(str(err))
    for e in args.envs + (args.learner_envs or []):
        if e <= 0 or e % tasks:
            parser.error(f"--envs {e}: must be a positive multiple of the {args.preset} "
                         f"preset's num_train_tasks={tasks}")
    check_at_least(parser, args, 1, "env_steps", "iterations")
    if args.grad_steps is not None and args.grad_steps < 1:
        parser.error("--grad-steps must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.point:
        impl, envs = args.point[0], int(args.point[1])
        row = measure_point(impl, envs, args.preset, args.env_steps, args.iterations,
                            args.grad_steps, learner=not args.no_learner)
        print(POINT_PREFIX + json.dumps(row), flush=True)
        return 0
    from benchmarks.common import default_commit, run_header, write_result
    from mjx_pih.env import warp_missing

    result = run_header("scale_curve", "benchmarks.scale_curve", argv, default_commit())
    result.update({"preset": args.preset, "impls": args.impl, "env_steps": args.env_steps,
                   "iterations": args.iterations, "points": [], "partial": True})
    learner_envs = set(args.envs if args.learner_envs is None else args.learner_envs)
    start = time.perf_counter()
    for impl in args.impl:
        missing = warp_missing() if impl == "warp" else None
        for envs in args.envs:
            if missing:
                row = {"impl": impl, "envs": envs, "error": f"BackendUnavailable: {missing}"}
            elif args.time_cap_s and time.perf_counter() - start > args.time_cap_s:
                print(f"time cap: {impl} {envs} not started", flush=True)
                continue
            else:
                row = _run_point(args, impl, envs, envs in learner_envs)
            result["points"].append(row)
            _print_row(row)
            if args.out:
                write_result(args.out, result)
    result["partial"] = False
    result["wall_s"] = time.perf_counter() - start
    if args.out:
        write_result(args.out, result)
    if args.plot:
        plot(result, args.plot)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
