"""The host loop (not jitted): runs the jitted iteration, evaluates, logs, checkpoints.

``run`` trains a batch of instances on a leading axis — seeds × variants or seeds ×
hyperparameter points, one compile (``jax.vmap``) — or one instance without that axis, and
keeps per instance the best snapshot by an ``Evaluator`` (``single_transition``,
``paper_selection``, ``result.LearnerEvaluation``, or the caller's). ``train`` is ``run``
with a run dir and the basic evaluation. ``mjx-pih-train`` and the benchmarks call ``run``.

Run directory layout::

    run_dir/config.json       the PearlConfig and EnvConfig of the run
    run_dir/config_overrides.json   resumes that changed the config (``override_config``)
    run_dir/metrics.csv       one row per iteration (training + adaptation metrics); a
                              batch's: one per iteration and instance (column ``instance``)
    run_dir/tb/               TensorBoard events (if tensorboardX is installed)
    run_dir/checkpoints/N/    orbax checkpoints (atomic: written to a temp dir, then renamed),
                              each with ``checksums.json``: the sha256 of every file in it
    run_dir/corrupt_checkpoints/N/   checkpoints that failed verification on resume, kept
                              for inspection (their step is written anew)
    run_dir/best/N/           a Snapshot (params and step counts, no buffers) of the
                              iteration N with the highest score of the evaluator's
                              ``select`` so far (training-task success, or the paper test's
                              return: training tasks only; test tasks never choose it).
                              Late-training falls then cost nothing.
    run_dir/result.json       ``mjx-pih-train``'s result (``mjx_pih.pearl.result``); from
                              ``compare_variants``, its command's provenance only

Nothing is written before the run dir has been checked (``check_run_dir``): a resume with
another config is refused naming the differing fields, and files that are not this run's
(a metrics.csv or checkpoints without its config.json) are never overwritten.

Checksums: orbax's atomic rename guards against a kill mid-save, not against a file truncated,
deleted or altered afterwards, which restored silently or failed deep inside orbax. A file
manifest, written once orbax has finished a save, is checked before any restore; it needs no
restore to verify and names the damaged file.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import functools
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from mjx_pih import tasks as tasks_lib
from mjx_pih.evaluation import make_paper_test
from mjx_pih.pearl.adaptation import adapt
from mjx_pih.pearl.config import VARIANTS, PearlConfig
from mjx_pih.pearl.context import variant_code
from mjx_pih.pearl.networks import sample_action
from mjx_pih.pearl.train import (
    Trainer,
    TrainingState,
    make_trainer,
    place,
    stack_hypers,
    task_mesh,
)


class Snapshot(NamedTuple):
    """What the best snapshot keeps of a TrainingState: enough to evaluate and export."""

    params: dict[str, Any]
    env_steps: jax.Array
    grad_steps: jax.Array


def _snapshot(state) -> dict[str, Any]:
    """A state's Snapshot fields, as the dict orbax saves and restores."""
    return Snapshot(state.params, state.env_steps, state.grad_steps)._asdict()


def _snapshot_of(state) -> Snapshot:
    return Snapshot(state.params, state.env_steps, state.grad_steps)


def _best_dir(run_dir: str) -> str:
    return os.path.abspath(os.path.join(run_dir, "best"))


class TrainingDiverged(RuntimeError):
    """Non-finite losses or parameters; the last verified checkpoint is kept."""


class RunDirError(ValueError):
    """The run dir cannot take this run: another config, foreign files, nothing to resume."""


class CheckpointError(RuntimeError):
    """No checkpoint that passes verification and restores."""


CHECKSUMS = "checksums.json"
# Fields that may change on resume: where the run stops is not what it is.
RESUMABLE_FIELDS = ("pearl.iterations", "evaluation.eval_every")


def run_record(config, env_config, batch: dict | None = None,
               evaluation: dict | None = None) -> dict[str, Any]:
    """The config.json content of a run: its PearlConfig and env config (and a batch's
    seeds and groups, and the evaluator's settings: they choose the best snapshot), as JSON
    values."""
    record = {"pearl": dataclasses.asdict(config), "env": dataclasses.asdict(env_config)}
    if batch is not None:
        record["batch"] = batch
    if evaluation is not None:
        record["evaluation"] = evaluation
    return json.loads(json.dumps(record))


def evaluation_record(evaluator) -> dict | None:
    """What an evaluator says it is (its ``record()``, e.g. ``result.LearnerEvaluation``'s),
    or None for one that does not say."""
    record = getattr(evaluator, "record", None)
    return dict(record()) if callable(record) else None


def _flat(tree, prefix=""):
    if not isinstance(tree, dict):
        return {prefix: tree}
    out = {}
    for key, value in tree.items():
        out.update(_flat(value, f"{prefix}.{key}" if prefix else str(key)))
    return out


def config_differences(stored: dict, given: dict) -> list[str]:
    """Fields (dotted names) where two run records differ, as 'name: run X, given Y' lines.

    ``RESUMABLE_FIELDS`` are not compared.
    """
    a, b = _flat(stored), _flat(given)
    lines = []
    for name in sorted(set(a) | set(b)):
        if name in RESUMABLE_FIELDS:
            continue
        old, new = a.get(name, "<absent>"), b.get(name, "<absent>")
        if old != new:
            lines.append(f"{name}: run {old!r}, given {new!r}")
    return lines


def _as_loaded(stored: dict, env_config) -> dict:
    """A stored run record with the fields its configs lacked filled as loading fills them
    (a run saved before a field existed trained with that field's old behaviour, so only a
    given value that differs from it is a change); a config that cannot load stays as
    written."""
    from mjx_pih.export import pearl_config_from_dict

    loaded = dict(stored)
    try:
        loaded["pearl"] = dataclasses.asdict(pearl_config_from_dict(stored["pearl"]))
    except (TypeError, ValueError, KeyError):
        pass
    from_dict = getattr(type(env_config), "from_dict", None)
    try:
        if from_dict is not None:
            loaded["env"] = dataclasses.asdict(from_dict(dict(stored["env"])))
    except (TypeError, ValueError, KeyError):
        pass
    return json.loads(json.dumps(loaded))


def _steps(directory: str) -> list[int]:
    """Finished orbax steps in ``directory`` (dirs named by an integer), ascending."""
    if not os.path.isdir(directory):
        return []
    return sorted(int(n) for n in os.listdir(directory)
                  if n.isdigit() and os.path.isdir(os.path.join(directory, n)))


def _writable_dir(path: str) -> str | None:
    """Why ``path`` cannot be (made) a writable directory, or None; creates it if absent.

    Tried, not inferred from permission bits (root passes ``os.access`` everywhere).
    """
    if os.path.exists(path) and not os.path.isdir(path):
        return f"{path} exists and is not a directory"
    try:
        os.makedirs(path, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write_probe", dir=path)
        os.close(fd)
        os.remove(probe)
    except OSError as err:
        return f"{path} is not a writable directory ({err.strerror or err})"
    return None


def _metrics_problem(path: str) -> str | None:
    """Why the metrics.csv at ``path`` is not one this loop wrote, or None."""
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            if not reader.fieldnames or reader.fieldnames[0] != "iteration":
                return "its first column is not 'iteration'"
            for number, r in enumerate(reader, start=2):
                if None in r or None in r.values():
                    return f"line {number} does not match the header"
                for v in r.values():
                    if v != "":
                        float(v)
    except (OSError, UnicodeDecodeError, ValueError, TypeError, csv.Error) as err:
        return f"it cannot be read as this loop's table ({type(err).__name__}: {err})"
    return None


def check_run_dir(run_dir: str, config, env_config, resume: bool = False,
                  override_config: bool = False, batch: dict | None = None,
                  evaluation: dict | None = None) -> list[str]:
    """Host-side checks of ``run_dir`` for a run, before anything is written.

    Args:
      run_dir: the run's directory (created later by ``train``).
      config: the PearlConfig of the run.
      env_config: the env's config (``env.config``).
      resume: continue the run in ``run_dir`` (there must be a checkpoint).
      override_config: accept a config that differs from the run's ``config.json``.
      batch: a batch run's seeds and groups (``run``), compared like the config.
      evaluation: the evaluator's settings (``evaluation_record``), compared likewise.

    Returns:
      The config differences ``override_config`` accepted ('name: run X, given Y').

    Raises:
      RunDirError: not a writable dir (an absent one is created, empty); nothing to resume; another config (names the
        fields); files that are not this run's (a metrics.csv this loop did not write, or
        checkpoints / metrics without a config.json).
      FileExistsError: ``run_dir`` holds checkpoints and ``resume`` is False.
    """
    problem = _writable_dir(run_dir)
    if problem:
        raise RunDirError(f"run dir: {problem}")
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    steps = _steps(ckpt_dir)
    if not resume and steps:
        raise FileExistsError(f"{run_dir} already holds a run; pass resume=True (--resume) "
                              "or choose another run dir")
    if resume and not steps:
        raise RunDirError(f"nothing to resume: no checkpoint in {ckpt_dir}")
    config_path = os.path.join(run_dir, "config.json")
    metrics_path = os.path.join(run_dir, "metrics.csv")
    differences: list[str] = []
    if os.path.exists(config_path):
        try:
            with open(config_path) as f:
                stored = json.load(f)
            if not isinstance(stored, dict) or not ({"pearl", "env"} <= set(stored) <= {
                    "pearl", "env", "batch", "evaluation"}):
                raise ValueError("expected an object with keys 'pearl', 'env' (and 'batch', "
                                 "'evaluation')")
        except (OSError, UnicodeDecodeError, ValueError) as err:
            if not override_config:
                raise RunDirError(f"{config_path} is unreadable ({err}); pass "
                                  "override_config (--override-config) to replace it") from None
            differences = [f"config.json: unreadable ({err})"]
        else:
            differences = config_differences(_as_loaded(stored, env_config),
                                             run_record(config, env_config, batch,
                                                        evaluation))
            if evaluation is not None and "evaluation" not in stored:
                # A run dir from before runs recorded their evaluation: say so in one line.
                legacy = ("evaluation: not recorded in this run's config.json (written before "
                          f"runs recorded it), given {evaluation}")
                differences = [d for d in differences
                               if not d.startswith("evaluation.")] + [legacy]
            if differences and not override_config:
                raise RunDirError(
                    f"the config differs from the run's {config_path} in "
                    f"{len(differences)} field(s): " + "; ".join(differences) +
                    ". Use another run dir, or pass override_config (--override-config) to "
                    "continue with the new config (recorded in config_overrides.json)")
    else:
        best_steps = _steps(os.path.join(run_dir, "best"))
        foreign = [name for name, there in (("checkpoints", steps), ("best", best_steps),
                                            ("metrics.csv", os.path.exists(metrics_path)))
                   if there]
        if foreign:
            raise RunDirError(f"{run_dir} holds {', '.join(foreign)} but no config.json: not "
                              "a run of this loop, or its record is lost; refusing to write "
                              "over it")
    if os.path.exists(metrics_path):
        problem = _metrics_problem(metrics_path)
        if problem:
            raise RunDirError(f"{metrics_path} is not this run's metrics table ({problem}); "
                              "move it away or choose another run dir")
    return differences


# --- checkpoint verification --------------------------------------------------------------
def _file_digests(step_dir: str) -> dict[str, str]:
    digests = {}
    for root, _, files in os.walk(step_dir):
        for name in files:
            path = os.path.join(root, name)
            rel = os.path.relpath(path, step_dir)
            if rel in (CHECKSUMS, CHECKSUMS + ".tmp"):  # the manifest, or one a kill left
                continue
            h = hashlib.sha256()
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            digests[rel] = h.hexdigest()
    return digests


def write_checksums(step_dir: str) -> None:
    """Write ``checksums.json`` (sha256 of every file) into a finished checkpoint dir."""
    digests = _file_digests(step_dir)
    tmp = os.path.join(step_dir, CHECKSUMS + ".tmp")
    with open(tmp, "w") as f:
        json.dump({"algorithm": "sha256", "files": digests}, f, indent=1, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, os.path.join(step_dir, CHECKSUMS))


def verify_checkpoint(step_dir: str) -> str | None:
    """Why the checkpoint in ``step_dir`` fails verification, or None if it is intact."""
    path = os.path.join(step_dir, CHECKSUMS)
    if not os.path.exists(path):
        return "has no checksums (its save did not finish)"
    try:
        with open(path) as f:
            listed = json.load(f)["files"]
        if not isinstance(listed, dict):
            raise TypeError("'files' is not a mapping")
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as err:
        return f"has an unreadable {CHECKSUMS} ({type(err).__name__}: {err})"
    actual = _file_digests(step_dir)
    for rel in sorted(listed):
        if rel not in actual:
            return f"lacks its file {rel}"
        if actual[rel] != listed[rel]:
            return f"has a damaged file {rel} (sha256 differs)"
    extra = sorted(set(actual) - set(listed))
    if extra:
        return f"has a file its checksums do not list: {extra[0]}"
    return None


def _legacy(directory: str, steps) -> bool:
    """No checkpoint in ``directory`` has checksums: written before they existed."""
    return not any(os.path.exists(os.path.join(directory, str(s), CHECKSUMS)) for s in steps)


def _restore_verified(directory: str, target, steps=None, restore=None):
    """The newest checkpoint of ``directory`` that verifies and restores onto ``target``.

    Returns:
      (step, restored, skipped): ``skipped`` lists (step, reason) of newer ones that failed.

    Raises:
      CheckpointError: none passes (names each and why).
    """
    steps = _steps(directory) if steps is None else steps
    legacy = _legacy(directory, steps)
    if legacy and steps:
        print(f"note: the checkpoints in {directory} have no checksums (written before "
              "they existed, or all removed): restored unverified", file=sys.stderr)
    manager = ocp.CheckpointManager(directory)
    skipped = []
    for step in sorted(steps, reverse=True):
        step_dir = os.path.join(directory, str(step))
        reason = None if legacy else verify_checkpoint(step_dir)
        if reason is None:
            try:
                restored = (restore or _restore)(manager, step, target)
                return step, restored, skipped
            except Exception as err:  # noqa: BLE001 -- any orbax failure means unusable
                reason = f"does not restore ({type(err).__name__}: {str(err).splitlines()[0]})"
        skipped.append((step, reason))
    raise CheckpointError(f"no intact checkpoint in {directory}: " + "; ".join(
        f"{step} {reason}" for step, reason in skipped) if skipped else
        f"no checkpoint in {directory}")


def _skipped_note(skipped) -> str:
    return "; ".join(f"checkpoint {step} {reason}" for step, reason in skipped)


def _newest_verified(directory: str) -> int | None:
    """The newest step of ``directory`` that passes verification (None if none)."""
    steps = _steps(directory)
    legacy = _legacy(directory, steps)
    for step in reversed(steps):
        if legacy or verify_checkpoint(os.path.join(directory, str(step))) is None:
            return step
    return None


def _set_aside(run_dir: str, directory: str, skipped) -> list[str]:
    """Move failed checkpoints out of ``directory`` (orbax writes their steps anew)."""
    moved = []
    aside = os.path.join(run_dir, "corrupt_checkpoints")
    if jax.process_index() != 0:  # one process moves the shared directory's entries
        return moved
    for step, _ in skipped:
        os.makedirs(aside, exist_ok=True)
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S")
        dest = os.path.join(aside, f"{os.path.basename(directory)}_{step}_{stamp}")
        shutil.move(os.path.join(directory, str(step)), dest)
        moved.append(dest)
    return moved


class _Sealer:
    """Writes each save's checksums once orbax has finished it (saves are async).

    orbax's post-finalization callback runs before its rename of the step's temp dir, so
    the loop polls instead: after every iteration (``poll``), before the next save, and
    before the NaN stop and the end (``seal``). A kill in between leaves a finished
    checkpoint without checksums, which a resume skips as unfinished.
    """

    def __init__(self, directory: str, max_to_keep: int | None):
        self.directory, self.pending = directory, None
        self.manager = ocp.CheckpointManager(
            directory, options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep))

    def save(self, step: int, item) -> None:
        self.seal()  # orbax finishes the previous save before starting this one anyway
        self.manager.save(step, args=ocp.args.StandardSave(item))
        self.pending = step

    def poll(self) -> None:
        """Seal the pending save if orbax is done with it (no waiting)."""
        if self.pending is not None and not self.manager.is_saving_in_progress():
            self.seal()

    def seal(self) -> None:
        """Wait for the pending save, then write its checksums (primary process only)."""
        if self.pending is None:
            return
        self.manager.wait_until_finished()
        step_dir = os.path.join(self.directory, str(self.pending))
        if jax.process_index() == 0 and os.path.isdir(step_dir):
            write_checksums(step_dir)
        self.pending = None

    def close(self) -> None:
        self.seal()
        self.manager.close()


@dataclasses.dataclass(frozen=True)
class LoopOptions:
    """What the host loop does around the jitted iterations."""

    checkpoint_every: int = 5
    """Save a checkpoint every this many iterations (and after the last)."""
    eval_every: int = 1
    """Evaluate every this many iterations (and after the last; 0: only after the last)."""
    eval_steps: int = 100
    """Cumulative adaptation steps of the basic evaluation (single-transition)."""
    eval_trials: int = 2
    """Trials per task of the basic evaluation."""
    num_test_tasks: int = 8
    """In-distribution test tasks evaluated during training."""
    max_to_keep: int = 3
    """Checkpoints kept on disk."""
    progress: bool = True
    """Print a progress line per iteration."""
    max_train_s: float | None = None
    """Stop after the iteration that passes this many training seconds of the run (the
    iterations' own time, a resume's earlier iterations included: compile, evaluation and
    checkpoint writes excluded), evaluated and with a checkpoint; a resume with a larger cap
    continues where it stopped, and a resume with the same cap trains nothing more."""
    fault_at_iteration: int | None = None
    """Testing only: poison the params with NaN after this iteration."""


def _finite(tree) -> jax.Array:
    """True if every floating leaf of ``tree`` is finite (jitted: no host sync per leaf)."""
    flags = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)
             if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)]
    return jnp.all(jnp.stack(flags)) if flags else jnp.asarray(True)


class Evaluator(NamedTuple):
    """How ``run`` evaluates its instances, and which value keeps each one's best snapshot."""

    evaluate: Callable[[Any, int, bool], dict[str, Any] | None]
    """(params, iteration, last) -> values for the metrics row (per instance on a batch's
    leading axis), or None for no evaluation at this iteration."""
    select: str
    """The value whose highest (ties: the earlier) chooses an instance's best snapshot."""


class BestSnapshot:
    """Per instance, the Snapshot (or any pytree) of the evaluation with the highest score.

    Ties keep the earlier snapshot. ``instances`` None: one instance, no leading axis.
    """

    def __init__(self, tree, instances: int | None):
        self.tree = tree
        shape = () if instances is None else (instances,)
        self.score = np.full(shape, -np.inf)  # any score beats none (returns are < 0)
        self.iteration = np.zeros(shape, dtype=int)

    @property
    def params(self):
        return self.tree.params if isinstance(self.tree, Snapshot) else self.tree

    def offer(self, tree, score, iteration: int) -> bool:
        """Keep ``tree`` for the instances whose ``score`` beats theirs; True if any did."""
        better = np.asarray(score) > self.score
        if not better.any():
            return False
        self.score = np.where(better, score, self.score)
        self.iteration = np.where(better, iteration, self.iteration)
        mask = jnp.asarray(better)
        self.tree = jax.tree.map(
            lambda new, old: jnp.where(mask.reshape(mask.shape + (1,) * (new.ndim - mask.ndim)),
                                       new, old), tree, self.tree)
        return True


class Progress(NamedTuple):
    """What ``run`` tells its progress callback after every iteration."""

    iteration: int
    total: int
    start: int  # the iteration this process began at (a resume's checkpoint)
    train_s: float  # training seconds of the run so far (a resume's earlier iterations
    # included; compile and evaluation excluded)
    elapsed_s: float  # wall seconds since the loop began (everything included)
    env_steps_per_s: float  # of this iteration, per instance
    compile_s: float  # the iteration's compile (0 if nothing was left to train)
    eval_s: float  # evaluation seconds so far in this process
    row: dict[str, Any]  # this iteration's metrics (and evaluation, if one ran)
    state: Any  # the TrainingState after this iteration (for analyses of the buffers)
    rows: list[dict[str, Any]]  # the run's rows so far (a resume's earlier ones included)


class RunResult(NamedTuple):
    """What ``run`` returns (cf. brax's ``train``: policy factory, params, metrics)."""

    make_policy: Callable
    """params -> policy(obs, z, key, deterministic=False) -> action (one instance's params)."""
    trainer: Trainer
    state: TrainingState
    """The final state; a leading axis of instances (group-major) for a batch."""
    best: BestSnapshot | None
    """Per instance the best Snapshot by the evaluator's ``select`` (None without one)."""
    rows: list[dict[str, Any]]
    """One row per iteration of the run (a resume's earlier ones included)."""
    names: list[str]
    """The groups' names (variants, sweep points, or the config's variant)."""
    done: int
    train_s: float
    """Training seconds of the whole run (a resume's earlier iterations included)."""
    compile_s: float
    """This process's compile (0 where it trained nothing)."""
    eval_s: float
    """This process's evaluation seconds during training."""
    capped: bool = False
    """The time cap stopped the run before its last iteration."""

    @property
    def params(self):
        return self.state.params


def instance_groups(config: PearlConfig, seeds: int, variants=None, points=None):
    """Names, variant codes and ``Hyper``s of a batch's instances: groups × seeds,
    group-major. Plain seeds: codes and hypers None (the config's, the variant static);
    variants or points: traced codes (the points' all ``config.variant``)."""
    if variants is not None and points is not None:
        raise ValueError("pass variants or points, not both")
    if variants is not None:
        unknown = [v for v in variants if v not in VARIANTS]
        if unknown or not variants:
            raise ValueError(f"variants must be some of {list(VARIANTS)}, got {variants}")
        codes = jnp.repeat(jnp.asarray([variant_code(v) for v in variants]), seeds)
        return list(variants), codes, None
    if points is not None:
        hypers = jax.tree.map(lambda x: jnp.repeat(x, seeds, axis=0), stack_hypers(points))
        codes = jnp.full((len(points) * seeds,), variant_code(config.variant))
        return [point_name(p) for p in points], codes, hypers
    return [config.variant], None, None


def batch_of(config: PearlConfig, seeds: int | None, variants=None, points=None):
    """What config.json records of a batch (its seeds and group names; None: one instance)."""
    if seeds is None:
        return None
    names = (list(variants) if variants is not None else
             [point_name(p) for p in points] if points is not None else [config.variant])
    return {"seeds": seeds, "groups": names}


SWEEPABLE = ("kl_weight", "context_mix")
"""The PearlConfig fields a batch's points may vary (``train.Hyper``'s: traced)."""


def point_name(point: PearlConfig) -> str:
    """A sweep point's name: its swept values, e.g. ``kl_weight=0.01,context_mix=0.5:0:0.5``
    (the mix only where the encoder trains on it: ``context_sampling="mixed"``)."""
    parts = []
    for field in SWEEPABLE:
        if field == "context_mix" and point.context_sampling != "mixed":
            continue
        value = getattr(point, field)
        text = ":".join(f"{x:.3g}" for x in value) if field == "context_mix" else f"{value:g}"
        parts.append(f"{field}={text}")
    return ",".join(parts)


def seed_keys(config: PearlConfig, seeds: int, groups: int = 1) -> jax.Array:
    """The init keys of a batch: ``seeds`` split from ``config.seed``, the same for each
    group, so every group's instances equal separate runs of that group."""
    return jnp.tile(jax.random.split(jax.random.PRNGKey(config.seed), seeds), (groups, 1))


def policy_factory(trainer: Trainer) -> Callable:
    """brax-style ``make_policy``: params -> policy(obs, z, key, deterministic) -> action."""
    def make_policy(params):
        def policy(obs, z, key, deterministic=False):
            mean, log_std = trainer.networks.policy.apply(params["policy"],
                                                          obs * trainer.scales["obs"], z)
            return jnp.tanh(mean) if deterministic else sample_action(key, mean, log_std)[0]
        return policy
    return make_policy


def single_transition(train_tasks, test_tasks, steps: int = 100, trials: int = 2,
                      seed: int = 0) -> Callable[[Trainer, int | None], Evaluator]:
    """The basic evaluation: success within ``steps`` of single-transition adaptation and the
    trials' mean return on the training and test tasks (keys from ``seed + 10_000`` and the
    iteration); the best snapshot by training-task success. For ``run``'s ``evaluator``."""
    eval_key = jax.random.PRNGKey(seed + 10_000)

    def build(trainer: Trainer, instances: int | None) -> Evaluator:
        def one(params, tasks, key):
            result = adapt(trainer, params, tasks, key, steps, "single", trials)
            return jnp.mean(result.first_success <= steps), jnp.mean(result.returns)

        batched = instances is not None
        fn = jax.jit(jax.vmap(one, in_axes=(0, None, None)) if batched else one)
        sets = (("train", jnp.asarray(train_tasks)), ("test", jnp.asarray(test_tasks)))

        def evaluate(params, iteration, last):
            k = jax.random.fold_in(eval_key, iteration)
            values = {}
            for name, tasks in sets:
                success, ret = jax.device_get(fn(params, tasks, k))
                values[f"{name}_success"] = np.asarray(success) if batched else float(success)
                values[f"{name}_return"] = np.asarray(ret) if batched else float(ret)
            return values

        return Evaluator(evaluate, "train_success")

    return build


def paper_selection(train_tasks, seeds: int, groups: int = 1, codes=None, trials: int = 10,
                    trajectories: int = 10, seed: int = 0) -> Callable[[Trainer, int | None], Evaluator]:
    """The paper's test (``evaluation.paper_test``) of a batch on the TRAINING tasks: values
    ``paper_return`` and ``paper_success`` per instance, the best by the average return.
    Keys from ``seed + 20_000`` and the iteration, each group's the same; ``codes``: the
    instances' variant codes (None: the config's variant)."""
    def build(trainer: Trainer, instances: int | None) -> Evaluator:
        if instances != groups * seeds:
            raise ValueError(f"paper_selection of {groups} group(s) x {seeds} seeds, the run "
                             f"has {instances} instances")
        test = make_paper_test(trainer, train_tasks, trials, trajectories)
        run_codes = (jnp.full((groups * seeds,), variant_code(trainer.config.variant))
                     if codes is None else codes)

        def evaluate(params, iteration, last):
            k = jnp.tile(jax.random.split(jax.random.fold_in(
                jax.random.PRNGKey(seed + 20_000), iteration), seeds), (groups, 1))
            result = jax.device_get(test(params, k, run_codes))
            return {"paper_return": np.asarray(result.average_return).mean(1),
                    "paper_success": np.asarray(result.success).mean(1)}

        return Evaluator(evaluate, "paper_return")

    return build


def run(env, config: PearlConfig, *, seeds: int | None = None, variants=None, points=None,
        keys=None, train_tasks=None, evaluator: Callable[[Trainer, int | None], Evaluator] | None = None,
        options: LoopOptions | None = None, run_dir: str | None = None, resume: bool = False,
        override_config: bool = False,
        progress: Callable[[Progress], None] | None = None,
        shard_tasks: bool = True) -> RunResult:
    """Meta-train a batch of PEARL instances in one compile: the one host loop.

    Args:
      env: the task-as-data env (``PegInHoleEnv`` or the point-goal probe).
      config: the PearlConfig (``iterations``: where the run ends).
      seeds: instances per group on a leading axis (``jax.vmap``); None: one instance and
        no axis (the state as ``make_trainer``'s ``init`` gives it).
      variants: train these variants' seeds together (traced variant codes); the instances
        are variant-major: ``variants[k]``'s seeds are ``k·seeds … (k+1)·seeds − 1``.
      points: configs differing in ``train.Hyper``'s fields, trained together likewise.
      keys: init keys ((instances, 2), or one key without ``seeds``); default
        ``seed_keys`` (batch) or ``PRNGKey(config.seed)``.
      train_tasks: (num_train_tasks, 3); default ``config.training_tasks``.
      evaluator: trainer -> Evaluator (``single_transition``, ``paper_selection``, your
        own); it runs every ``options.eval_every`` iterations (0: never) and after the last
        (the time cap's stop included), and keeps each instance's best snapshot.
      options: checkpoints, evaluation period, time cap (``LoopOptions``).
      run_dir: where checkpoints, metrics.csv and the best snapshot go (None: nothing
        written, nothing resumable).
      resume: continue the run in ``run_dir`` from its newest verified checkpoint.
      override_config: accept a config that differs from the run dir's.
      progress: called after every iteration with a ``Progress`` (default: a printed line
        when ``options.progress``).
      shard_tasks: with several local devices, shard one instance's tasks over them.

    Returns:
      A RunResult.

    Raises:
      ValueError: a bad batch (variants and points together, unknown variants, seeds < 1).
      TrainingDiverged: a loss or parameter became non-finite (names the iteration, the
        instances and the newest verified checkpoint).
      FileExistsError, RunDirError, CheckpointError: see ``check_run_dir`` and ``train``.
    """
    options = options or LoopOptions()
    if seeds is not None and (not isinstance(seeds, int) or seeds < 1):
        raise ValueError(f"seeds must be an integer >= 1 or None, got {seeds!r}")
    if seeds is None and (variants is not None or points is not None):
        raise ValueError("variants and points train on a batch axis: pass seeds")
    batched = seeds is not None
    names, codes, hypers = (instance_groups(config, seeds, variants, points) if batched
                            else ([config.variant], None, None))
    instances = len(names) * seeds if batched else None
    batch_record = batch_of(config, seeds, variants, points)
    if train_tasks is None:
        train_tasks = config.training_tasks(env.config)
    evaluation = evaluation_record(evaluator)
    differences = []
    if run_dir is not None:
        differences = check_run_dir(run_dir, config, env.config, resume, override_config,
                                    batch=batch_record, evaluation=evaluation)
    elif resume:
        raise RunDirError("resume needs a run dir")
    # Several local devices: one instance's tasks (envs and buffers) are sharded over them.
    mesh = (task_mesh() if shard_tasks and not batched and jax.local_device_count() > 1
            else None)
    trainer = make_trainer(env, config, train_tasks, mesh=mesh)
    if batched:
        keys = seed_keys(config, seeds, len(names)) if keys is None else jnp.asarray(keys)
        if keys.shape != (instances, 2):
            raise ValueError(f"keys must have shape ({instances}, 2), got {keys.shape}")
        state = jax.jit(jax.vmap(trainer.init))(keys)
        step = jax.jit(jax.vmap(trainer.iteration))
        finite = jax.jit(jax.vmap(_finite))
    else:
        state = jax.jit(trainer.init)(jax.random.PRNGKey(config.seed) if keys is None else keys)
        step = jax.jit(trainer.iteration)
        finite = jax.jit(_finite)
    say = functools.partial(_log, options)
    if mesh is not None:
        state = place(state, mesh)
        say(f"sharding {config.num_train_tasks} tasks over {mesh.size} devices")
    ev = evaluator(trainer, instances) if evaluator is not None else None

    start, rows, best_intact = 0, [], True
    primary = jax.process_index() == 0
    ckpt_dir = best_dir = None
    if run_dir is not None:
        ckpt_dir = os.path.abspath(os.path.join(run_dir, "checkpoints"))
        best_dir = _best_dir(run_dir)
        if resume:
            start, state, best_intact = _resume(run_dir, ckpt_dir, best_dir, state, options)
        # The run dir is this run's (checked above) and the restore worked: now write.
        os.makedirs(run_dir, exist_ok=True)
        if primary:  # several hosts share the run dir: one writes its files
            if differences:
                _record_override(run_dir, differences, resume)
            config_path = os.path.join(run_dir, "config.json")
            with open(config_path + ".tmp", "w") as f:  # a kill leaves the old record or new
                json.dump(run_record(config, env.config, batch_record, evaluation), f, indent=2)
            os.replace(config_path + ".tmp", config_path)
        rows = _untable(_read_rows(run_dir, upto=start), instances)
    best = BestSnapshot(_snapshot_of(state), instances) if ev is not None else None
    saver = best_saver = None
    if run_dir is not None:
        # Best snapshots are pruned by _prune_best, not by orbax: one that a kept checkpoint
        # may resume to must outlive the next one's save.
        saver, best_saver = _Sealer(ckpt_dir, options.max_to_keep), _Sealer(best_dir, None)
        # A best snapshot from past the resumed checkpoint belongs to the lost part of the run.
        for s in best_saver.manager.all_steps():
            if s > start:
                best_saver.manager.delete(s)
        if best is not None and best_intact and best_saver.manager.all_steps():
            _restore_best(best, best_saver.manager, rows, ev.select)
    writer = _tensorboard(run_dir) if run_dir is not None and primary else None
    progress = progress or (lambda p: say(progress_line(p)))

    args = (state,) if codes is None and hypers is None else (state, codes, hypers)
    # The cap counts the whole run, so a resume after a kill ends where an uninterrupted
    # run would have.
    train_s = float(sum(r["iteration_s"] for r in rows))

    def over_cap() -> bool:
        return options.max_train_s is not None and train_s > options.max_train_s

    capped = over_cap() and start < config.iterations
    if capped:
        say(f"the {options.max_train_s:.0f} s time cap was reached at iteration {start} "
            f"({train_s:.0f} s trained): nothing more to train; a larger --max-train-s "
            "continues", force=True)
    compile_s = 0.0
    if start < config.iterations and not capped:
        say("compiling the training iteration ...")
        t0 = time.perf_counter()
        compiled = step.lower(*args).compile()
        compile_s = time.perf_counter() - t0
        say(f"compiled in {compile_s:.1f} s")
    t_loop = time.perf_counter()
    eval_s = 0.0
    done = start
    try:
        for i in range(start, start if capped else config.iterations):
            t0 = time.perf_counter()
            new_state, metrics = compiled(state, *args[1:])
            metrics = jax.device_get(metrics)
            if options.fault_at_iteration is not None and i + 1 == options.fault_at_iteration:
                new_state = new_state._replace(params=jax.tree.map(
                    lambda x: x * jnp.nan, new_state.params))
            ok = np.asarray(finite(new_state.params)) & np.all(
                [np.isfinite(np.asarray(v)) for v in metrics.values()], axis=0)
            if not np.all(ok):
                _diverged(i + 1, ok, saver, best_saver, ckpt_dir)
            state, done = new_state, i + 1
            iteration_s = time.perf_counter() - t0
            train_s += iteration_s
            row = {"iteration": done, "env_steps": _first(state.env_steps),
                   "grad_steps": _first(state.grad_steps), "iteration_s": iteration_s,
                   **{k: (np.asarray(v) if batched else float(v)) for k, v in metrics.items()}}
            capped = over_cap()
            last = done == config.iterations or capped
            if ev is not None and ((options.eval_every and done % options.eval_every == 0)
                                   or last):
                t_eval = time.perf_counter()
                values = ev.evaluate(state.params, done, last)
                eval_s += time.perf_counter() - t_eval
                if values:
                    row.update(values)
                    if best.offer(_snapshot_of(state), values[ev.select], done) and best_saver:
                        best_saver.save(done, best.tree._asdict())
            rows.append(row)
            if run_dir is not None:
                if primary:
                    _write_rows(run_dir, _table(rows, instances))
                if writer is not None:
                    for name, value in row.items():
                        writer.add_scalar(name, float(np.mean(value)), done)
                    writer.flush()
                if done % options.checkpoint_every == 0 or last:
                    saver.save(done, state)
                saver.poll()
                best_saver.poll()
                _prune_best(best_saver, saver)
            previous = rows[-2]["env_steps"] if len(rows) > 1 else 0
            progress(Progress(done, config.iterations, start, train_s,
                              time.perf_counter() - t_loop,
                              (row["env_steps"] - previous) / max(iteration_s, 1e-9),
                              compile_s, eval_s, row, state, rows))
            if capped and done < config.iterations:
                say(f"stopped after iteration {done}: the {options.max_train_s:.0f} s time "
                    "cap" + ("; a resume with a larger cap continues from its checkpoint"
                             if run_dir else ""), force=True)
                break
    finally:
        for sealer in (saver, best_saver):
            if sealer is not None:
                sealer.close()
        if writer is not None:
            if rows:  # the configs beside the last row's metrics (a batch: their mean)
                final = {f"hparam/{k}": float(np.mean(v)) for k, v in rows[-1].items()
                         if k != "iteration" and np.size(v) and np.all(np.isfinite(v))}
                writer.add_hparams(hparams(config, env.config), final, name="hparams")
            writer.close()
    jax.block_until_ready(state)
    return RunResult(policy_factory(trainer), trainer, state, best, rows, names, done,
                     train_s, compile_s, eval_s, capped and done < config.iterations)


def _first(x) -> int:
    """A step count of the state (the same for every instance of a batch)."""
    return int(np.asarray(x).reshape(-1)[0])


def _diverged(iteration, ok, saver, best_saver, ckpt_dir):
    """Seal the pending saves and raise TrainingDiverged naming what is kept."""
    for sealer in (saver, best_saver):
        if sealer is not None:
            sealer.seal()
    which = "" if np.ndim(ok) == 0 else (
        f" (instance{'s' if np.sum(~ok) > 1 else ''} "
        f"{', '.join(str(i) for i in np.flatnonzero(~ok))})")
    if ckpt_dir is None:
        kept = "no run dir: nothing was kept"
    else:
        good = _newest_verified(ckpt_dir)
        kept = (f"the last verified checkpoint (iteration {good}) is kept in {ckpt_dir}; "
                "resume from it with --resume after fixing the cause" if good is not None
                else f"no verified checkpoint was written to {ckpt_dir}")
    raise TrainingDiverged(f"non-finite loss or parameters at iteration {iteration}"
                           f"{which}; {kept}")


def _resume(run_dir, ckpt_dir, best_dir, state, options):
    """The newest verified checkpoint restored onto ``state``'s structure, failed ones and
    damaged best snapshots set aside. Returns (start, state, best snapshot intact)."""
    start, state, skipped = _restore_verified(ckpt_dir, state)
    if skipped:
        moved = _set_aside(run_dir, ckpt_dir, skipped)
        _log(options, f"skipped {_skipped_note(skipped)}; moved to {', '.join(moved)}",
             force=True)
    _log(options, f"resumed from iteration {start} in {ckpt_dir}", force=bool(skipped))
    best_steps = [s for s in _steps(best_dir) if s <= start]
    bad = [(s, r) for s in best_steps if not _legacy(best_dir, best_steps)
           and (r := verify_checkpoint(os.path.join(best_dir, str(s))))]
    # Only the newest at or before the checkpoint is the best of the run up to it.
    intact = not best_steps or best_steps[-1] not in {s for s, _ in bad}
    if bad:
        moved = _set_aside(run_dir, best_dir, bad)
        _log(options, "best snapshot " + "; ".join(f"{s} {r}" for s, r in bad) +
             f"; moved to {', '.join(moved)}" +
             ("" if intact else "; the next evaluation chooses anew"), force=True)
    return start, state, intact


def _prune_best(best_saver: _Sealer, saver: _Sealer) -> None:
    """Delete the best snapshots no kept checkpoint can resume to: those older than the
    newest one at or before the oldest checkpoint on disk (a resume from checkpoint c
    restores the newest best snapshot at or before c)."""
    if best_saver.pending is not None:
        return
    checkpoints = saver.manager.all_steps()
    if not checkpoints:
        return
    floor = min(checkpoints)
    steps = sorted(best_saver.manager.all_steps())
    kept = [s for s in steps if s <= floor][-1:]
    for s in steps:
        if s < floor and s not in kept:
            best_saver.manager.delete(s)


def _restore_best(best: BestSnapshot, manager, rows, select: str) -> None:
    """Load the kept best snapshot into ``best``, its scores from the metrics rows."""
    step = max(manager.all_steps())
    try:
        best.tree = Snapshot(**manager.restore(step, args=ocp.args.StandardRestore(
            best.tree._asdict())))
    except Exception as err:  # noqa: BLE001 -- any orbax failure: the next evaluation chooses
        print(f"note: the best snapshot {step} does not restore ({type(err).__name__}); "
              "the next evaluation chooses anew", file=sys.stderr)
        return
    scored = [(r["iteration"], np.asarray(r[select], float)) for r in rows if select in r]
    for iteration, score in scored:  # the first of equals, as during the run
        better = np.nan_to_num(score, nan=-np.inf) > best.score
        best.score = np.where(better, score, best.score)
        best.iteration = np.where(better, int(iteration), best.iteration)


def _table(rows, instances):
    """Per-iteration rows as metrics.csv rows: one per (iteration, instance) for a batch."""
    if instances is None:
        return rows
    out = []
    for r in rows:
        for i in range(instances):
            # .item(): the float32's exact value, so the table reads back bit for bit
            out.append({"iteration": r["iteration"], "instance": i,
                        **{k: (np.asarray(v)[i].item() if np.ndim(v) else v)
                           for k, v in r.items() if k != "iteration"}})
    return out


def _untable(rows, instances):
    """metrics.csv rows back as per-iteration rows (a batch's values per instance)."""
    if instances is None:
        return rows
    grouped: dict[float, list] = {}
    for r in rows:
        grouped.setdefault(r["iteration"], []).append(r)
    out = []
    for iteration, group in sorted(grouped.items()):
        group = sorted(group, key=lambda r: r["instance"])
        row = {"iteration": iteration}
        for k in group[0]:
            if k in ("iteration", "instance"):
                continue
            values = np.asarray([g[k] for g in group])
            row[k] = values[0] if k in ("env_steps", "grad_steps", "iteration_s") else values
        out.append(row)
    return out


def default_task_sets(env, config: PearlConfig, num_test_tasks: int):
    """Training and in-distribution test tasks of the peg-in-hole env for ``config.seed``."""
    return (config.training_tasks(env.config),
            tasks_lib.test_tasks(env.config, num_test_tasks, config.seed))


def train(env, config: PearlConfig, run_dir: str, resume: bool = False,
          options: LoopOptions | None = None, train_tasks=None,
          test_tasks=None, override_config: bool = False,
          seeds: int | None = None) -> dict[str, Any]:
    """Meta-train PEARL on ``env`` into ``run_dir``; returns the final metrics row.

    ``run`` with the basic evaluation (``single_transition``): one instance, or with
    ``seeds`` that many on a batch axis (the row's values then per instance).
    ``train_tasks`` / ``test_tasks`` default to the peg-in-hole sets (``default_task_sets``).
    ``run_dir`` is checked first (``check_run_dir``); a resume continues from the newest
    checkpoint that passes verification, and says which it skipped and why.

    Raises:
      TrainingDiverged: a loss or parameter became non-finite (names the iteration and the
        newest verified checkpoint).
      FileExistsError: ``run_dir`` holds a run and ``resume`` is False.
      RunDirError: see ``check_run_dir``.
      CheckpointError: ``resume`` and no checkpoint verifies and restores.
    """
    options = options or LoopOptions()
    check_run_dir(run_dir, config, env.config, resume, override_config,  # before task sets
                  batch=batch_of(config, seeds))
    if train_tasks is None or test_tasks is None:
        train_tasks, test_tasks = default_task_sets(env, config, options.num_test_tasks)
    test_tasks = jnp.asarray(tasks_lib.check_batch(env.config, test_tasks))
    result = run(env, config, seeds=seeds, train_tasks=train_tasks, options=options,
                 run_dir=run_dir,
                 resume=resume, override_config=override_config,
                 evaluator=single_transition(train_tasks, test_tasks, options.eval_steps,
                                             options.eval_trials, config.seed))
    return result.rows[-1] if result.rows else {}


def _record_override(run_dir: str, differences: list[str], resume: bool) -> None:
    """Append the accepted config differences to ``config_overrides.json``."""
    path = os.path.join(run_dir, "config_overrides.json")
    previous_path = os.path.join(run_dir, "config.json")
    try:
        with open(previous_path) as f:
            previous = f.read()
    except OSError:
        previous = None
    records = []
    if os.path.exists(path):
        try:
            with open(path) as f:
                records = json.load(f)
        except (OSError, ValueError):
            records = [{"unreadable_previous_record": True}]
    records.append({"time": datetime.datetime.now(datetime.timezone.utc).isoformat(),
                    "resume": resume, "differences": differences,
                    "previous_config_json": previous})
    with open(path + ".tmp", "w") as f:
        json.dump(records, f, indent=2)
    os.replace(path + ".tmp", path)


def run_batch(run_dir: str) -> dict | None:
    """A batch run's seeds and groups from its config.json (None: one instance)."""
    try:
        with open(os.path.join(run_dir, "config.json")) as f:
            return json.load(f).get("batch")
    except (OSError, ValueError, AttributeError):
        return None


def batch_instances(batch: dict) -> int:
    """The instances of a batch run (``run_batch``): seeds × groups, group-major."""
    return batch["seeds"] * len(batch["groups"])


def restore_params(run_dir: str, env, config: PearlConfig, train_tasks=None,
                   step: int | None = None, best: bool = False, instance: int | None = None):
    """Trainer and training state of a run's checkpoint (latest by default).

    A batch run (``run`` with seeds) restores with its leading axis of instances, or only
    instance ``instance`` (then as a one-instance run's state).

    ``best``: the Snapshot (params, env_steps, grad_steps) of the iteration whose training-task
    evaluation scored best (``run_dir/best``; the run's ``select_by``) instead; ``step``
    must then be None.
    A checkpoint is verified against its checksums first; without ``step`` the newest one
    that verifies is taken (stderr says which were skipped and why).

    Raises:
      FileNotFoundError: no checkpoint (or no best snapshot).
      CheckpointError: ``step`` fails verification, or none verifies.
    """
    if best and step is not None:
        raise ValueError("pass either step or best, not both")
    if train_tasks is None:
        train_tasks = default_task_sets(env, config, 1)[0]
    trainer = make_trainer(env, config, train_tasks)
    batch = run_batch(run_dir)
    if batch is None:
        if instance is not None:
            raise ValueError(f"{run_dir} is a run of one instance: there is no instance to "
                             "choose")
        abstract = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
    else:
        instances = batch_instances(batch)
        if instance is not None and not 0 <= instance < instances:
            raise ValueError(f"instance={instance}: {run_dir} has instances 0 … {instances - 1}")
        abstract = jax.eval_shape(jax.vmap(trainer.init),
                                  jnp.zeros((instances, 2), jnp.uint32))
    where = _best_dir(run_dir) if best else os.path.abspath(os.path.join(run_dir, "checkpoints"))
    steps = _steps(where)
    if not steps:
        raise FileNotFoundError(f"no {'best snapshot' if best else 'checkpoint'} in {run_dir}")
    if step is not None:
        if step not in steps:
            raise FileNotFoundError(f"no checkpoint {step} in {where}; there are {steps}")
        steps = [step]
    target, restore = abstract, None
    if best:
        target = _snapshot(abstract)

        def restore(manager, s, t):
            return Snapshot(**manager.restore(s, args=ocp.args.StandardRestore(t)))
    found, restored, skipped = _restore_verified(where, target, steps, restore)
    if skipped:
        print(f"restore_params: {_skipped_note(skipped)}; using {found}", file=sys.stderr)
    if batch is not None and instance is not None:
        restored = jax.tree.map(lambda x: x[instance], restored)
    return trainer, restored


def best_iteration(run_dir: str) -> int | None:
    """The iteration of the run's best snapshot that passes verification (None if none);
    for a batch, the last iteration at which any instance improved."""
    return _newest_verified(_best_dir(run_dir))


def _restore(manager, step: int, target) -> TrainingState:
    """Checkpoint ``step`` restored onto ``target``'s structure, as a TrainingState."""
    state = manager.restore(step, args=ocp.args.StandardRestore(target))
    return state if isinstance(state, TrainingState) else TrainingState(*state)


def progress_line(p: Progress) -> str:
    """One progress line: bar, time, ETA (from the iterations done in this process), env
    steps/s of this iteration, losses and the latest evaluation (means over instances)."""
    width, row = 20, p.row
    filled = int(width * p.iteration / p.total)
    bar = "#" * filled + "-" * (width - filled)
    eta = p.elapsed_s / max(p.iteration - p.start, 1) * (p.total - p.iteration)

    def mean(name):
        return float(np.mean(row.get(name, np.nan)))

    parts = [f"[{bar}] {p.iteration}/{p.total}", f"{p.elapsed_s:6.0f}s eta {eta:5.0f}s",
             f"{p.env_steps_per_s:,.0f} env steps/s", f"critic {mean('critic_loss'):.3f}",
             f"kl {mean('kl'):.2f}", f"prior {mean('prior_success'):.2f}",
             f"post {mean('posterior_success'):.2f}"]
    blowups = float(np.sum(row.get("nonfinite_resets", 0.0)))  # over instances
    if blowups > 0:  # shown only when there are some
        parts.append(f"blow-ups {blowups:.0f}")
    if "train_success" in row:
        parts.append(f"train@K {mean('train_success'):.2f} test@K {mean('test_success'):.2f}")
    return " | ".join(parts)


def _log(options, line, force=False):
    """Print ``line`` if progress is on (``force``: always, for what the user must know)."""
    if options.progress or force:
        print(line, flush=True, file=sys.stdout)


def _read_rows(run_dir, upto):
    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path) or upto == 0:
        return []
    with open(path, newline="") as f:
        # an empty cell: not measured at that iteration (no key, as in the run's own rows)
        rows = [{k: float(v) for k, v in r.items() if v != ""} for r in csv.DictReader(f)]
    return [r for r in rows if r["iteration"] <= upto]


def _write_rows(run_dir, rows):
    keys = sorted({k for r in rows for k in r}, key=lambda k: (k != "iteration", k))
    tmp = os.path.join(run_dir, "metrics.csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    os.replace(tmp, os.path.join(run_dir, "metrics.csv"))


def hparams(config, env_config) -> dict[str, Any]:
    """The run's configs as TensorBoard hparams: dotted field names, lists as text."""
    flat = _flat(run_record(config, env_config))
    return {k: v if isinstance(v, (bool, int, float, str)) else json.dumps(v)
            for k, v in flat.items() if v is not None}


def _tensorboard(run_dir):
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(os.path.join(run_dir, "tb"))


def metrics_table(run_dir: str) -> list[dict[str, float]]:
    """The metrics rows of a run (for plots and tests)."""
    return _read_rows(run_dir, upto=np.inf)
