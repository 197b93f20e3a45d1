"""Where the critic's Bellman error sits: train PEARL briefly, then bucket per-transition errors.

Trains one seed at a preset, then scores every transition in the replay buffer with the
trained twin Q against its soft Bellman target (z = each task's posterior mean from its
encoder buffer), and splits the error by where the transition happened: episode end, peg
in the hole, on the plate near / far from the hole, above the plate (buckets may overlap,
so their shares need not sum to 1). The largest errors
are listed with their poses; an impossible jump (a move longer than one action allows)
points at the physics, not the learner. This found the 4-iteration solver's ejections
(``EnvConfig.solver_iterations``).

  python -m benchmarks.bellman_errors --iterations 40 --out benchmarks/results/bellman.json

With ``--probe-every N`` it also scores the buffer every N iterations, and it splits the error
into the critic's fit error and the sampled target's own noise. Each task's posterior is
listed too. That is how the late critic-loss growth was traced to drop-in transitions, in
tasks whose z does not place the hole (benchmarks/README.md):

  python -m benchmarks.bellman_errors --iterations 160 --probe-every 20 \
      --set num_train_tasks=16 envs_per_task=1 grad_steps=50 motion_source=camera seed=2
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih import overrides
from mjx_pih.env import PegInHoleEnv
from mjx_pih.env_config import EnvConfig
from mjx_pih.pearl import buffers, loop
from mjx_pih.pearl.config import preset
from mjx_pih.pearl.context import context_features, reward_signal
from mjx_pih.pearl.posterior import product_of_gaussians
from mjx_pih.pearl.train import make_trainer

MM = 1e-3


def transition_errors(trainer, state, tasks, target_keys: int = 8) -> dict[str, np.ndarray]:
    """Per-transition squared Bellman error (mean over the twin Q) and the poses, (tasks, n).

    The soft target is stochastic (the next action is sampled), so the critic's loss splits
    into a fit error and the target's own noise: E_k[(Q − T_k)²] = (Q − E_k T_k)² + Var_k T_k.
    ``target_keys`` draws of the next action estimate both ("fit", "noise"); "error" is the
    first draw's, as one training update sees it. "sat" is the fraction of the policy's
    next-action dimensions with |tanh(mean)| > 0.99 (the squash saturated)."""
    config, networks, scales = trainer.config, trainer.networks, trainer.scales
    ctx = buffers.sample(state.encoder_buffer, jax.random.PRNGKey(1),
                         jnp.arange(tasks.shape[0]), config.context_batch)
    mean, var = networks.encoder.apply(
        state.params["encoder"],
        context_features(config.variant, ctx, scales["obs"], scales["signal"]))
    posterior = product_of_gaussians(mean, var)
    z = posterior.mean
    n = int(state.rl_buffer.size)
    data = jax.tree.map(lambda x: x[:, :n], state.rl_buffer.data)
    obs, next_obs = data.obs * scales["obs"], data.next_obs * scales["obs"]
    reward = reward_signal(config.variant, data) * scales["reward"]
    z = jnp.repeat(z[:, None], n, axis=1)
    q = networks.q.apply(state.params["q"], obs, data.action, z)
    scaled = data._replace(obs=obs, next_obs=next_obs, reward=reward)
    target_params = state.target_v if config.sac_form == "v_network" else state.target_q
    targets = jax.vmap(lambda key: trainer.bellman_target(
        target_params, state.params["policy"], state.log_alpha, scaled, z, key))(
        jax.random.split(jax.random.PRNGKey(2), target_keys))
    target = targets[0]
    mean_target = jnp.mean(targets, axis=0)
    next_mean, next_log_std = networks.policy.apply(state.params["policy"], next_obs, z)
    return {"error": np.asarray(jnp.mean((q - target[..., None]) ** 2, axis=-1)),
            "fit": np.asarray(jnp.mean((q - mean_target[..., None]) ** 2, axis=-1)),
            "noise": np.asarray(jnp.var(targets, axis=0)),
            "sat": np.asarray(jnp.mean(jnp.abs(jnp.tanh(next_mean)) > 0.99, axis=-1)),
            "next_log_std": np.asarray(jnp.mean(next_log_std, axis=-1)),
            "q": np.asarray(jnp.mean(q, -1)), "target": np.asarray(target),
            "z_mean": np.asarray(posterior.mean), "z_var": np.asarray(posterior.variance),
            "obs": np.asarray(data.obs), "next_obs": np.asarray(data.next_obs),
            "done": np.asarray(data.done)}


def buckets(e: dict, tasks: np.ndarray, max_step_mm: float) -> dict:
    err = e["error"]
    dxy = np.linalg.norm(e["obs"][..., :2] - tasks[:, None, :2], axis=-1) / MM
    z, z_next = e["obs"][..., 2] / MM, e["next_obs"][..., 2] / MM
    jump = np.abs(e["next_obs"] - e["obs"]).max(-1) / MM
    masks = {
        "episode end (success)": e["done"] > 0,
        "ends in the hole, not done": (z_next < -0.3) & (e["done"] == 0),
        "on the plate, < 1 mm off the hole": (np.abs(z) < 0.3) & (dxy < 1),
        "on the plate, >= 1 mm off": (np.abs(z) < 0.3) & (dxy >= 1),
        "above the plate": z > 0.3,
        f"impossible jump (> {max_step_mm + 1:g} mm)": jump > max_step_mm + 1,
    }
    out = {}
    for name, mask in masks.items():
        out[name] = {"fraction": float(mask.mean()),
                     "mean_error": float(err[mask].mean()) if mask.any() else None,
                     "share_of_error": float(err[mask].sum() / err.sum()),
                     "mean_target_noise": float(e["noise"][mask].mean()) if mask.any() else None}
    return out


def summary(e: dict, alpha: float) -> dict:
    """Buffer-wide means of ``transition_errors``: the error, its fit / noise split, and the
    policy's saturation and log-std at the next observations."""
    return {"alpha": alpha, "mean_error": float(e["error"].mean()),
            "mean_fit_error": float(e["fit"].mean()),
            "mean_target_noise": float(e["noise"].mean()),
            "noise_share": float(e["noise"].mean() / (e["fit"].mean() + e["noise"].mean())),
            "saturated_fraction": float(e["sat"].mean()),
            "next_log_std": float(e["next_log_std"].mean()),
            "mean_q": float(e["q"].mean())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="smoke")
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument("--solver-iterations", type=int, default=None,
                        help="override EnvConfig.solver_iterations")
    parser.add_argument("--top", type=int, default=10, help="largest errors to list")
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="PearlConfig overrides, e.g. num_train_tasks=16 grad_steps=50")
    parser.add_argument("--probe-every", type=int, default=0,
                        help="also score the buffer every N iterations (0: only at the end)")
    parser.add_argument("--target-keys", type=int, default=8,
                        help="next-action draws per transition for the fit / noise split")
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/bellman_errors.json")
    args = parser.parse_args(argv)
    if args.iterations < 1 or args.top < 0 or args.probe_every < 0 or args.target_keys < 2:
        parser.error("--iterations must be >= 1, --top and --probe-every >= 0, "
                     "--target-keys >= 2")
    try:
        config = overrides.apply(preset(args.preset, iterations=args.iterations), args.set)
    except ValueError as err:
        parser.error(str(err))
    env_config = EnvConfig()
    if args.solver_iterations is not None:
        env_config = dataclasses.replace(env_config, solver_iterations=args.solver_iterations)
    env = PegInHoleEnv(env_config)
    tasks = config.training_tasks(env_config)
    trainer = make_trainer(env, config, tasks)  # the analysis's pure functions
    header = run_header("bellman_errors", "benchmarks.bellman_errors", argv, args.commit)
    trace, timeline = [], []

    def probe(state, done: int) -> dict:
        """Score the buffer now; its summary goes on the timeline."""
        e = transition_errors(trainer, state, jnp.asarray(tasks), args.target_keys)
        timeline.append({"iteration": done, "critic_loss": trace[-1],
                         **summary(e, float(jnp.exp(state.log_alpha)))})
        return e

    def progress(p):
        trace.append(p.row["critic_loss"])
        done = p.iteration
        if done % 10 == 0 or done == args.iterations:
            print(f"iter {done}/{args.iterations}: critic {trace[-1]:.3f}", flush=True)
        if args.probe_every and done % args.probe_every == 0 and done < args.iterations:
            probe(p.state, done)
            row = timeline[-1]
            write_result(args.out, {**header, "complete": False, "iterations_done": done,
                                    "pearl_config": dataclasses.asdict(config),
                                    "critic_loss_trace": trace, "timeline": timeline})
            print(f"  probe @ {done}: fit {row['mean_fit_error']:.3f} noise "
                  f"{row['mean_target_noise']:.3f} saturated {row['saturated_fraction']:.2f} "
                  f"log-std {row['next_log_std']:.2f}", flush=True)

    state = loop.run(env, config, train_tasks=tasks, progress=progress, shard_tasks=False,
                     options=loop.LoopOptions(progress=False)).state
    e = probe(state, args.iterations)
    table = buckets(e, np.asarray(tasks), env_config.max_step_mm)
    n = e["error"].shape[1]
    top = []
    for flat in np.argsort(e["error"].ravel())[::-1][:args.top]:
        t, j = divmod(int(flat), n)
        top.append({"error": float(e["error"][t, j]), "hole_mm": (tasks[t, :2] / MM).tolist(),
                    "obs_mm": (e["obs"][t, j] / MM).tolist(),
                    "next_obs_mm": (e["next_obs"][t, j] / MM).tolist(),
                    "done": float(e["done"][t, j]), "q": float(e["q"][t, j]),
                    "target": float(e["target"][t, j])})
    per_task = [{"hole_mm": (tasks[t, :2] / MM).tolist(),
                 "mean_error": float(e["error"][t].mean()),
                 "share_of_error": float(e["error"][t].sum() / e["error"].sum()),
                 "success_fraction": float(e["done"][t].mean()),
                 "z_mean": e["z_mean"][t].tolist(), "z_var": e["z_var"][t].tolist()}
                for t in range(tasks.shape[0])]
    for t, row in enumerate(per_task):
        print(f"task {t:2d} hole {np.round(row['hole_mm'], 2)}: {row['share_of_error']:6.1%} "
              f"of the error, z {np.round(row['z_mean'], 2)} ± "
              f"{np.round(np.sqrt(row['z_var']), 3)}")
    for name, row in table.items():
        print(f"{name:36s} {row['fraction']:6.1%} of transitions, "
              f"{row['share_of_error']:6.1%} of the error")
    result = {
        **header, "complete": True,
        "preset": args.preset, "iterations": args.iterations,
        "solver_iterations": env_config.solver_iterations,
        "pearl_config": dataclasses.asdict(config),
        "transitions": int(e["error"].size),
        "mean_error": float(e["error"].mean()), "max_error": float(e["error"].max()),
        "critic_loss_trace": trace, "buckets": table, "per_task": per_task, "largest": top,
        "target_keys": args.target_keys, "timeline": timeline,
    }
    write_result(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
