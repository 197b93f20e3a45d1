"""Peer ratio: brax's SAC beside our PEARL learner on the same env, device, batch and networks.

Both train on ``PegInHoleEnv`` with hidden layers ``--hidden``. Equal batch: brax's SAC batch
is ``meta_batch · batch_size`` transitions, what one of our gradient steps consumes (besides
the encoder's context). Equal data ratio: brax collects ``num_envs`` steps per training step
and makes ``grad_updates_per_step`` updates, chosen so env steps per update match ours.

Measured (compile excluded on both sides):

* brax SAC: env steps/s and updates/s of its last training epoch (``training/sps``; the first
  epoch carries the compile);
* ours: env steps/s and updates/s of whole iterations, and the update rate alone, from the
  time difference of iterations with ``grad_steps`` and ``2 · grad_steps``.

Like with like: the physics costs more while the peg touches the plate, and the timed epochs
of both learners run near-random policies, which from the 10 mm start rarely touch it (about
1 % of steps with |F_z| > 1 N), while a trained policy goes down and slides on the plate (the
spiral search, a stand-in: about 60 %). ``--pressing`` times both learners on
``PressingEnv``, whose vertical action is mapped from [−1, 1] to [−1, 0] (press or hold, never
lift), so near-random actions stay on the plate too; the JSON records the contact fractions
of random actions on the env that was timed and of the spiral search. ``--env-set`` changes
any ``EnvConfig`` field for both (``mjx_impl=warp``: the other backend).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import jax
import jax.numpy as jnp

from benchmarks.common import default_commit, run_header, write_result
from mjx_pih import brax_compat, overrides
from mjx_pih import tasks as tasks_lib
from mjx_pih.env import PegInHoleEnv
from mjx_pih.env_config import EnvConfig
from mjx_pih.pearl import loop
from mjx_pih.pearl.config import preset


def install_device_put_replicated_shim() -> bool:
    """Give jax back ``device_put_replicated`` for brax's agents; True if it was missing."""
    if hasattr(jax, "device_put_replicated"):
        return False

    def device_put_replicated(x, devices):
        # A leading device axis; brax's pmapped functions then put one copy on each device.
        return jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)

    jax.device_put_replicated = device_put_replicated
    return True


class PressingEnv(PegInHoleEnv):
    """The env with its vertical action mapped to [−1, 0]: any policy presses or holds."""

    def step(self, state, action):
        return super().step(state, action.at[2].set(0.5 * (action[2] - 1.0)))


def contact_fractions(env, tasks, key) -> dict:
    """Mean fraction of agent steps with |F_z| > 1 N over one episode per task: uniform random
    actions (the timed epochs' near-random policies) and the spiral search (a trained-like
    contact profile: down onto the plate, then sliding on it)."""
    from mjx_pih.scripted import spiral_search

    length = env.config.episode_length
    k_reset, k_act, k_spiral = jax.random.split(key, 3)

    @jax.jit
    def random_rollout(tasks):
        state = jax.vmap(env.reset_task)(jax.random.split(k_reset, tasks.shape[0]), tasks)
        actions = jax.random.uniform(k_act, (length, tasks.shape[0], env.action_size),
                                     minval=-1.0, maxval=1.0)

        def body(state, action):
            state = jax.vmap(env.step)(state, action)
            return state, jnp.abs(state.info["force_torque"][:, 2]) > 1.0

        return jax.lax.scan(body, state, actions)[1].mean()

    spiral = jax.jit(lambda t: spiral_search(env, t, k_spiral).contact_fraction.mean())
    return {"random_actions": float(random_rollout(tasks)), "spiral_search": float(spiral(tasks))}


def time_ours(config, env, train_tasks, iterations: int) -> dict:
    """Steady-state rates of our jitted iteration (one seed), compile excluded: the mean
    time of ``loop.run``'s iterations after a warm-up one (the first buffer fill)."""
    run = loop.run(env, dataclasses.replace(config, iterations=iterations + 1),
                   keys=jax.random.PRNGKey(0), train_tasks=train_tasks, shard_tasks=False,
                   options=loop.LoopOptions(progress=False))
    seconds = sum(r["iteration_s"] for r in run.rows[1:]) / iterations
    length = env.config.episode_length
    env_steps = (config.num_train_tasks * config.envs_per_task * length
                 * (config.prior_episodes + config.posterior_episodes))
    return {"seconds_per_iteration": seconds, "env_steps_per_iteration": env_steps,
            "grad_steps_per_iteration": config.grad_steps}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper", help="our learner's preset")
    parser.add_argument("--iterations", type=int, default=3, help="timed iterations of ours")
    parser.add_argument("--num-envs", type=int, default=1024, help="brax SAC envs")
    parser.add_argument("--brax-epoch-steps", type=int, default=50,
                        help="brax training steps per epoch (each: num_envs env steps)")
    parser.add_argument("--no-update-only", action="store_true",
                        help="skip timing ours at 2 · grad_steps (the update rate alone): "
                             "one compile less")
    parser.add_argument("--pressing", action="store_true",
                        help="time both learners on PressingEnv (actions never lift the peg)")
    parser.add_argument("--env-set", nargs="*", default=[], metavar="FIELD=VALUE",
                        help="EnvConfig fields for both learners, e.g. start_height_mm=0.5 "
                             "mjx_impl=warp")
    parser.add_argument("--commit", default=default_commit())
    parser.add_argument("--out", default="benchmarks/results/brax_sac_peer.json")
    args = parser.parse_args(argv)
    if args.iterations < 1 or args.num_envs < 1 or args.brax_epoch_steps < 1:
        parser.error("--iterations, --num-envs and --brax-epoch-steps must be >= 1")
    try:
        env_config = overrides.apply(EnvConfig(), args.env_set)
    except ValueError as err:
        parser.error(f"--env-set: {err}")
    shimmed = install_device_put_replicated_shim()
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac_train

    config = preset(args.preset)
    env = (PressingEnv if args.pressing else PegInHoleEnv)(env_config)
    train_tasks = config.training_tasks(env.config)
    device = jax.devices()[0].device_kind
    print(f"device {device}; ours: preset={args.preset}", flush=True)
    contact = contact_fractions(env, jnp.asarray(
        tasks_lib.training_tasks(env.config, 64, seed=1)), jax.random.PRNGKey(2))
    print(f"contact fraction (|F_z| > 1 N): random actions {contact['random_actions']:.2f}, "
          f"spiral search {contact['spiral_search']:.2f}", flush=True)

    # Ours: whole iterations, and the update cost alone from grad_steps vs 2 · grad_steps.
    base = time_ours(config, env, train_tasks, args.iterations)
    double = None if args.no_update_only else time_ours(
        dataclasses.replace(config, grad_steps=2 * config.grad_steps), env, train_tasks,
        args.iterations)
    update_s = (None if double is None else
                (double["seconds_per_iteration"] - base["seconds_per_iteration"])
                / config.grad_steps)
    ours = {
        **base,
        "env_steps_per_s": base["env_steps_per_iteration"] / base["seconds_per_iteration"],
        "grad_steps_per_s": config.grad_steps / base["seconds_per_iteration"],
        "update_only_grad_steps_per_s": 1.0 / update_s if update_s and update_s > 0 else None,
        "seconds_per_iteration_2x_grad_steps": double and double["seconds_per_iteration"],
    }
    print(f"ours: {ours['env_steps_per_s']:,.0f} env steps/s, {ours['grad_steps_per_s']:,.1f} "
          f"grad steps/s (updates alone {ours['update_only_grad_steps_per_s'] or 0:,.1f}/s)",
          flush=True)

    # brax SAC: same env, equal batch, same hidden sizes, same env steps per update.
    batch = config.meta_batch * config.batch_size
    env_steps_per_update = base["env_steps_per_iteration"] / config.grad_steps
    updates_per_step = max(1, round(args.num_envs / env_steps_per_update))
    epochs = 2  # the first carries the compile; the second is timed
    prefill = -(-batch // args.num_envs) * args.num_envs  # brax's prefill of min_replay_size
    num_timesteps = prefill + epochs * args.brax_epoch_steps * args.num_envs
    epoch_metrics = []

    def progress(step, metrics):
        if "training/sps" in metrics:
            epoch_metrics.append({k: float(v) for k, v in metrics.items()
                                  if k.startswith("training/")})
            print(f"brax SAC @ {step}: {metrics['training/sps']:,.0f} env steps/s", flush=True)

    t0 = time.perf_counter()
    sac_train.train(
        environment=env, num_timesteps=num_timesteps, episode_length=env.config.episode_length,
        num_envs=args.num_envs, num_eval_envs=args.num_envs, batch_size=batch,
        grad_updates_per_step=updates_per_step, discounting=config.gamma,
        learning_rate=config.learning_rate, tau=config.tau, reward_scaling=1.0,
        min_replay_size=batch, max_replay_size=config.replay_capacity * config.num_train_tasks,
        num_evals=epochs + 1, seed=0, progress_fn=progress, wrap_env_fn=brax_compat.wrap,
        network_factory=lambda *a, **kw: sac_networks.make_sac_networks(
            *a, hidden_layer_sizes=config.hidden, **kw))
    brax_wall = time.perf_counter() - t0
    last = epoch_metrics[-1]
    brax_sps = last["training/sps"]
    brax = {"num_envs": args.num_envs, "batch_size": batch,
            "grad_updates_per_step": updates_per_step, "hidden": list(config.hidden),
            "env_steps_per_s": brax_sps,
            "grad_steps_per_s": brax_sps / args.num_envs * updates_per_step,
            "wall_clock_s": brax_wall, "epochs": epoch_metrics}
    ratio = ours["grad_steps_per_s"] / brax["grad_steps_per_s"]
    result = {
        **run_header("brax_sac_peer", "benchmarks.brax_sac_peer", argv, args.commit),
        "shim_device_put_replicated": shimmed,
        "pearl_config": dataclasses.asdict(config),
        "env_config_changes": overrides.changed(EnvConfig(), env_config),
        "pressing": args.pressing,
        "contact_fraction": contact,
        "ours": ours, "brax_sac": brax,
        "updates_per_s_ratio_ours_over_brax": ratio,
        "env_steps_per_s_ratio_ours_over_brax": ours["env_steps_per_s"] / brax_sps,
    }
    print(f"brax SAC: {brax_sps:,.0f} env steps/s, {brax['grad_steps_per_s']:,.1f} updates/s; "
          f"ours/brax updates/s = {ratio:.2f}", flush=True)
    write_result(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
