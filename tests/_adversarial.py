"""Shared pieces of the adversarial batteries: small valid exports, a recording fake robot,
manifest mutation, and one deploy attempt through the real CLI."""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import os
import shutil

import numpy as np

from mjx_pih.deploy import cli
from mjx_pih.deploy import export_format as ef
from mjx_pih.deploy.robot import SENSORS, RobotGeometry

MISSING = object()  # "delete this key / element"
HIDDEN = (8, 8)


def small_params(obs: int, act: int, latent: int, seed: int = 0) -> dict:
    """Encoder + policy params in the trainer's layout (numpy; tiny hidden layers)."""
    rng = np.random.default_rng(seed)

    def mlp(sizes):
        return {"params": {"MLP_0": {
            f"Dense_{i}": {"kernel": rng.normal(0, 0.5, (a, b)).astype(np.float32),
                           "bias": rng.normal(0, 0.1, (b,)).astype(np.float32)}
            for i, (a, b) in enumerate(itertools.pairwise(sizes))}}}

    return {"encoder": mlp([2 * obs + act + 1, *HIDDEN, 2 * latent]),
            "policy": mlp([obs + latent, *HIDDEN, 2 * act])}


def make_export(out: str, variant: str = "position", **pearl_fields) -> dict:
    """A valid signed export of a random tiny agent; returns its manifest."""
    from mjx_pih.env_config import EnvConfig
    from mjx_pih.export import export_params
    from mjx_pih.pearl.config import PearlConfig

    env = EnvConfig(variant=variant)
    pearl = PearlConfig(latent_size=2 if variant == "position" else 5, hidden=HIDDEN,
                        **pearl_fields)
    params = small_params(env.obs_size, env.action_size, pearl.latent_size)
    return export_params(params, pearl, env, out, train_tasks=pearl.training_tasks(env))


def mutate(manifest, path: tuple, value):
    """A deep copy of ``manifest`` with the entry at ``path`` set to ``value`` (or removed)."""
    manifest = json.loads(json.dumps(manifest))
    node = manifest
    for key in path[:-1]:
        node = node[key]
    if value is MISSING:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return manifest


def sign(manifest):
    """The manifest re-signed, as a tool that recomputes the checksum would."""
    if isinstance(manifest, dict):
        manifest = dict(manifest, **{ef.CHECKSUM_FIELD: ef.manifest_digest(manifest)})
    return manifest


def write_variant(src: str, dst: str, manifest=None, manifest_text: str | None = None) -> str:
    """A copy of export ``src`` at ``dst`` with another manifest (JSON, NaN allowed)."""
    os.makedirs(dst)
    shutil.copy(os.path.join(src, ef.PARAMS_FILE), dst)
    text = manifest_text if manifest_text is not None else json.dumps(manifest)
    with open(os.path.join(dst, ef.MANIFEST_FILE), "w") as f:
        f.write(text)
    return dst


def leaf_paths(node, prefix=()) -> list[tuple]:
    """Every key / index path of a JSON tree (inner nodes included)."""
    paths = [prefix] if prefix else []
    if isinstance(node, dict):
        for key, value in node.items():
            paths += leaf_paths(value, (*prefix, key))
    elif isinstance(node, list):
        for i, value in enumerate(node[:3]):  # a few elements of long lists
            paths += leaf_paths(value, (*prefix, i))
    return paths


class RecordingRobot:
    """A robot that records every call; it starts at the export's start pose."""

    sensors = frozenset(SENSORS)

    def __init__(self, env_config, seed: int = 0):
        self.geometry = RobotGeometry.from_env_config(env_config)
        dims = env_config.action_size
        self.start = np.zeros(dims)
        self.start[2] = env_config.start_height_mm * 1e-3
        self.pose = self.start.copy()
        self.moves: list[np.ndarray] = []
        self.poses: list[np.ndarray] = []
        self.stopped = 0

    def reset(self, task) -> None:
        self.pose = self.start.copy()

    def read_pose(self):
        return self.pose.copy()

    def move(self, delta) -> None:
        delta = np.array(delta, np.float64)
        self.moves.append(delta)
        self.pose = self.pose + delta
        self.poses.append(self.pose.copy())

    def read_wrench(self):
        return np.zeros(6)

    def grab_image(self):
        return np.full((240, 320, 3), 200, np.uint8)

    def stop(self) -> None:
        self.stopped += 1


def deploy(export_dir: str, *args: str, episodes: int = 1, steps: int = 2):
    """Run mjx-pih-deploy on a RecordingRobot; (exit code, stderr, robots made).

    Any exception but SystemExit propagates: a traceback fails the calling test."""
    robots: list[RecordingRobot] = []

    def make(env_config, seed):
        robots.append(RecordingRobot(env_config, seed))
        return robots[-1]

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = cli.main([export_dir, "--episodes", str(episodes), "--steps", str(steps),
                           "--quiet", *args], make_robot=make)
        except SystemExit as exit_:
            rc = exit_.code
    return rc, err.getvalue(), robots


def assert_refused(rc, stderr: str, robots, *words: str) -> None:
    """A clean refusal: exit 2, a message (naming ``words``), no traceback, no robot made."""
    assert rc == 2, (rc, stderr)
    assert stderr.strip() and "Traceback" not in stderr, stderr
    assert robots == [], "a robot was made (it could have moved)"
    for word in words:
        assert word in stderr, (word, stderr)


def assert_moves_within(robots, step_bound, low, high) -> None:
    """Every move of every robot within the step bound, every pose inside the box."""
    step_bound, low, high = (np.asarray(x) for x in (step_bound, low, high))
    for robot in robots:
        for delta, pose in zip(robot.moves, robot.poses):
            assert np.all(np.isfinite(delta)), delta
            assert np.all(np.abs(delta) <= step_bound * (1 + 1e-9)), (delta, step_bound)
            assert np.all(pose >= low - 1e-9) and np.all(pose <= high + 1e-9), pose


def write_generation(out: str, generation: int, template: str, **kwargs) -> dict:
    """Write an export like ``template`` with new weights and ``generation`` in its manifest
    (numpy only: the kill tests run it in a subprocess)."""
    manifest = ef.read_manifest(template)
    params = small_params(manifest["obs_size"], manifest["action_size"],
                          manifest["latent_size"], seed=generation)
    arrays = {f"{net}/params/MLP_0/{layer}/{part}": value
              for net, tree in params.items()
              for layer, parts in tree["params"]["MLP_0"].items()
              for part, value in parts.items()}
    return ef.write(out, arrays, dict(manifest, generation=generation), **kwargs)
