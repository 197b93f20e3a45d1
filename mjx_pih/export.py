"""Export trained params to the NumPy runner's format (``mjx_pih.deploy.export_format``)."""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from mjx_pih.deploy import export_format
from mjx_pih.env_config import EnvConfig, tuples
from mjx_pih.pearl.config import PearlConfig
from mjx_pih.pearl.force_context import FORCE_ENCODER
from mjx_pih.pearl.train import input_scales
from mjx_pih.provenance import write_json

SENSORS = export_format.SENSORS

NO_FORCE_ENCODER = ("sensor 'force' needs a distilled F/T encoder (params['force_encoder'], "
                    "mjx_pih.pearl.distill); a training run's checkpoint holds only the m "
                    "encoder, which is exported with sensor 'camera'")
MM = 1e-3
# Re-exported: the box of the export's workspace, numpy only in export_format.
workspace = export_format.workspace


def flatten(tree, prefix: str) -> dict[str, np.ndarray]:
    """{'a': {'b': x}} → {'prefix/a/b': x}."""
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        keys = "/".join(str(getattr(p, "key", p)) for p in path)
        flat[f"{prefix}/{keys}"] = np.asarray(leaf)
    return flat


def export_params(params, pearl: PearlConfig, env_config: EnvConfig, out_dir: str,
                  sensor: str = "camera", extra: dict | None = None,
                  train_tasks=None, overwrite: bool = True) -> dict:
    """Write encoder + policy params and the signed manifest into ``out_dir``, atomically.

    ``train_tasks`` (tasks, 3), if given, goes into the manifest (metres, radians) so a
    deployment can be scored on the very holes the agent was trained on. ``overwrite=False``
    refuses an existing export (``export_format.ExportError``); with True it is replaced in
    one step. ``sensor="force"`` exports the distilled F/T encoder
    (``params["force_encoder"]``, ``mjx_pih.pearl.distill``) as the encoder, with its f scale;
    without one it is refused. Returns the manifest."""
    if sensor not in SENSORS:
        raise ValueError(f"sensor must be one of {SENSORS}, got {sensor!r}")
    if sensor == "force" and FORCE_ENCODER not in params:
        raise ValueError(NO_FORCE_ENCODER)
    unit = env_config.max_step_mm * MM
    scales = input_scales(env_config.obs_units, unit, pearl)  # as the trainer scaled
    step_bound = export_format.trained_step_bound(env_config).tolist()
    low, high = workspace(env_config)
    encoder = params[FORCE_ENCODER if sensor == "force" else "encoder"]
    arrays = {**flatten(encoder, "encoder"), **flatten(params["policy"], "policy")}
    manifest = {
        "variant": pearl.variant, "sensor": sensor, "latent_size": pearl.latent_size,
        "obs_size": env_config.obs_size, "action_size": env_config.action_size,
        "obs_scale": [float(x) for x in scales["obs"]], "signal_scale": scales["signal"],
        "step_bound": step_bound, "workspace_low": low, "workspace_high": high,
        "episode_length": env_config.episode_length,
        **({export_format.FORCE_SCALE_FIELD: export_format.force_scale(env_config).tolist()}
           if sensor == "force" else {}),
        "pearl_config": dataclasses.asdict(pearl), "env_config": dataclasses.asdict(env_config),
        **({"train_tasks": np.asarray(train_tasks, np.float64).tolist()}
           if train_tasks is not None else {}),
        **(extra or {}),
    }
    return export_format.write(out_dir, arrays, manifest, overwrite=overwrite)


def unflatten(arrays: dict[str, np.ndarray]) -> dict:
    """{'prefix/a/b': x} → {'prefix': {'a': {'b': x}}}, the inverse of ``flatten``."""
    tree: dict = {}
    for name, value in arrays.items():
        *parents, leaf = name.split("/")
        node = tree
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    return tree


def load_export(directory: str) -> tuple[dict, PearlConfig, EnvConfig]:
    """An export's encoder + policy params (as JAX arrays, the trainer's layout) and the
    configs it was trained with, to evaluate an exported agent in simulation. A force
    export's encoder comes back as ``force_encoder`` (``adapt(..., context_source="force")``)."""
    # Simulation only (the robot's loader refuses unsigned exports): older ones still load.
    arrays, manifest = export_format.read(directory, allow_unsigned=True)
    params = jax.tree.map(jnp.asarray, unflatten(arrays))
    if manifest["sensor"] == "force":
        params[FORCE_ENCODER] = params.pop("encoder")
    return (params, pearl_config_from_dict(manifest["pearl_config"]),
            EnvConfig.from_dict(manifest["env_config"]))


def pearl_config_from_dict(fields: dict) -> PearlConfig:
    """The PearlConfig ``dataclasses.asdict`` wrote (a run's config.json, a manifest)."""
    # Runs written before these fields existed drew their training tasks i.i.d. uniform,
    # aimed α at an entropy of −dim A, and scaled every observation by the position step.
    older = {"task_layout": "uniform", "target_entropy_per_dim": -1.0,
             "obs_scaling": "uniform"}
    return PearlConfig(**{**older, **tuples(fields)})


def load_run_configs(run_dir: str) -> tuple[PearlConfig, EnvConfig]:
    """The PearlConfig and EnvConfig a training run wrote into ``config.json``.

    Raises:
      ValueError naming the file for a missing, unreadable or invalid config."""
    path = os.path.join(run_dir, "config.json")
    try:
        with open(path, encoding="utf-8") as f:
            raw = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"{run_dir} is not a training run (no config.json)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise ValueError(f"{path} cannot be read as JSON: {err}") from None
    if not (isinstance(raw, dict) and isinstance(raw.get("pearl"), dict)
            and isinstance(raw.get("env"), dict)):
        raise ValueError(f"{path} must be an object with 'pearl' and 'env' configs")  # noqa: TRY004
    try:
        return pearl_config_from_dict(raw["pearl"]), EnvConfig.from_dict(raw["env"])
    except (TypeError, ValueError) as err:  # unknown or wrong-typed fields
        raise ValueError(f"{path} holds an invalid config: {err}") from None


PROVENANCE = ("device", "jax", "commit", "command")  # of the training, in every export


def run_provenance(run_dir: str) -> dict:
    """The training's device, jax version, commit and command from the run's ``result.json``
    (written at each evaluation), as ``mjx-pih-train --export`` records them; {} for a run
    that has none yet (stopped before its first evaluation)."""
    try:
        with open(os.path.join(run_dir, "result.json"), encoding="utf-8") as f:
            result = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return {}
    if not isinstance(result, dict):
        return {}
    return {k: result[k] for k in PROVENANCE if isinstance(result.get(k), str)}


def write_run_provenance(run_dir: str, header: dict) -> None:
    """Record a training's ``PROVENANCE`` (from ``header``) as ``run_dir``'s ``result.json``
    for a trainer other than ``mjx-pih-train`` (the comparison), so that ``run_provenance``
    finds it in an export of that run. Call it once the loop has accepted the run dir."""
    write_json(os.path.join(run_dir, "result.json"),
               {"benchmark": header.get("benchmark"), **{k: header[k] for k in PROVENANCE}})


def export_run(run_dir: str, out_dir: str, sensor: str = "camera", step: int | None = None,
               best: bool = False, overwrite: bool = True, instance: int | None = None):
    """Checkpoint of a training run → export directory.

    ``best``: export the run's best snapshot (by the score its evaluation selected with:
    training tasks only) instead of its latest checkpoint. ``overwrite=False`` refuses an
    existing export before the checkpoint is restored. ``sensor="force"`` is refused: a
    checkpoint has no F/T encoder. ``instance``: which instance of a batch run
    (``loop.run`` with seeds) to export; required for one, refused for a one-instance run."""
    if sensor == "force":
        raise ValueError(NO_FORCE_ENCODER)
    export_format.check_destination(out_dir, overwrite)
    from mjx_pih.env import PegInHoleEnv
    from mjx_pih.pearl.loop import batch_instances, restore_params, run_batch

    batch = run_batch(run_dir)
    if batch is not None and instance is None:
        n = batch_instances(batch)
        raise ValueError(f"{run_dir} is a batch run of {n} instances (seeds × groups); "
                         f"choose one with instance (--instance 0 … {n - 1})")

    pearl, env_config = load_run_configs(run_dir)
    _, state = restore_params(run_dir, PegInHoleEnv(env_config), pearl, step=step, best=best,
                              instance=instance)
    train_tasks = pearl.training_tasks(env_config)
    return export_params(state.params, pearl, env_config, out_dir, sensor,
                         extra={**run_provenance(run_dir), "run_dir": os.path.abspath(run_dir),
                                "checkpoint": "best" if best else "latest",
                                **({} if instance is None else {"instance": instance}),
                                "grad_steps": int(state.grad_steps)},
                         train_tasks=train_tasks, overwrite=overwrite)
