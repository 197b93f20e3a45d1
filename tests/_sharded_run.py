"""Helper run in a subprocess with 2 host devices: PEARL on 1 device vs sharded over 2."""

import json

import jax
import numpy as np

from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.train import make_trainer, place, task_mesh
from mjx_pih.probe import PointGoalEnv

config = PearlConfig(num_train_tasks=4, envs_per_task=2, grad_steps=5, meta_batch=4,
                     batch_size=32, context_batch=16, replay_capacity=1000, hidden=(32, 32),
                     reward_scale=1.0)
env = PointGoalEnv()
tasks = env.tasks(config.num_train_tasks)
out = {"devices": jax.device_count()}
for name, mesh in (("single", None), ("sharded", task_mesh())):
    trainer = make_trainer(env, config, tasks, mesh=mesh)
    state = trainer.init(jax.random.PRNGKey(0))
    if mesh is not None:
        state = place(state, mesh)
    step = jax.jit(trainer.iteration)
    for _ in range(2):
        state, metrics = step(state)
    out[name] = {"params": [np.asarray(x).ravel()[:50].tolist()
                            for x in jax.tree.leaves(state.params)],
                 "critic_loss": float(metrics["critic_loss"]),
                 "buffer_devices": len(state.rl_buffer.data.obs.sharding.device_set)}
print("\n" + json.dumps(out))
