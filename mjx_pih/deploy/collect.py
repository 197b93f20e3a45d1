"""Distillation data collected on a robot: the actual and the alternative context, per task.

The robot-side twin of ``mjx_pih.pearl.distill.collect``: a meta-trained m agent (an export,
run by the NumPy ``runner.PearlPolicy``) acts on each task's hole for a number of env runs;
every move is stored twice, as actual context (o, a, o′, m) and as alternative context
(o, a, o′, f), f the wrist F/T reading after the move (``SafeRobot.wrench``, the one the
deployment runner feeds a force export). z is drawn as in the MJX collection: each run first
acts on z ~ prior for ``prior_episodes`` episodes, then on z from the teacher's posterior of
its task (``context_batch`` actual-context transitions drawn from the task's prior phase) for
``posterior_episodes`` episodes; actions are sampled from the policy.

m is, by ``motion``, the privileged m from the robot's true hole (``privileged_motion_terms``,
summed over axes, as the env's ``motion_to_hole``; a simulated robot) or camera m from the
wrist images before and after each move (``session.CameraSense``), as the paper collected on
its real robot (the detector finds a hole, or GPCS's shaft: ``vision``). A move whose
features were missed is handled as deployment handles it for this teacher
(``session.missed_m_for``): for a teacher trained on privileged m it has no camera m, stays
in the alternative context (f is read every move) and is marked unknown in
``RobotCollection.known``, so the teacher's posteriors leave it out; a camera-m teacher was
trained on 0 terms for it, so it is known with those.

``collect_adaptive`` stores the same two contexts from deployment-like trials instead: an
actor adapts online (``runner.Adapter``, single-transition) from its own context — the F/T
student fed f (a DAgger round: the states the student reaches, labelled by the teacher's m)
or an m agent fed the privileged m. ``merge`` joins collections per task.

NumPy only (no jax): the buffers come back as arrays (tasks, n, ...) for
``mjx_pih.pearl.distill.robot_buffers``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mjx_pih.deploy.robot import SafeRobot, SafetyStop
from mjx_pih.deploy.runner import Adapter, PearlPolicy
from mjx_pih.deploy.session import (
    CameraSense,
    detect_success,
    missed_m_for,
    return_to_start,
    setup_from_manifest,
)

ACTUAL_FIELDS = ("obs", "action", "reward", "motion", "next_obs", "done")  # context.Transition
ALTERNATIVE_FIELDS = ("obs", "action", "force_torque", "next_obs")  # force_context.ForceContext
MOTIONS = ("privileged", "camera")  # where the actual context's m comes from


class RobotCollection(NamedTuple):
    actual: dict[str, np.ndarray]  # ACTUAL_FIELDS, leaves (tasks, n, ...)
    alternative: dict[str, np.ndarray]  # ALTERNATIVE_FIELDS, leaves (tasks, n, ...)
    # runs that inserted in the prior phase (collect_adaptive: of the trials that ran to
    # their end; None where none did)
    prior_success: float | None
    posterior_success: float  # the same in the posterior phase (0 without one)
    safety_stops: int  # moves the safety layer halted (not stored; the episode restarted)
    known: np.ndarray  # (tasks, n) bool: the move's m is known (camera m: both detections)


def runs_per_task(samples: int, num_tasks: int, prior_episodes: int, posterior_episodes: int,
                  episode_length: int) -> int:
    """Runs per task that spend exactly ``samples`` moves (as ``DistillConfig.envs_per_task``).

    Raises:
      ValueError when ``samples`` is not a whole number of runs' episodes."""
    for name, value, low in (("samples", samples, 1), ("num_tasks", num_tasks, 1),
                             ("prior_episodes", prior_episodes, 1),
                             ("posterior_episodes", posterior_episodes, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    per_set = num_tasks * (prior_episodes + posterior_episodes) * episode_length
    if samples % per_set:
        raise ValueError(f"samples={samples} must be a multiple of num_tasks · "
                         f"(prior_episodes + posterior_episodes) · episode_length = {per_set}")
    return samples // per_set


def _reward(pose: np.ndarray, task: np.ndarray, hole_depth: float) -> float:
    """r = −‖p_peg − p_hole‖ with the hole point at the hole floor (the env's, position only;
    stored to fill the transition: an m agent's context does not use it)."""
    return -float(np.linalg.norm(pose[:3] - np.array([task[0], task[1], -hole_depth])))


class _Motion:
    """Each move's m for the actual context: privileged, or camera m (``CameraSense``) with
    missed features as the teacher was trained (``session.missed_m_for``: a camera-m teacher
    saw 0 terms, so the move counts; else the move's m is unknown and left out)."""

    def __init__(self, robot, setup, motion: str, manifest: dict):
        self.robot = robot
        self.camera = (CameraSense(robot, setup, "camera", missed_m_for(manifest))
                       if motion == "camera" else None)

    def start(self, pose) -> None:
        """A new episode (or trial) starts at ``pose``: the camera's first image."""
        if self.camera is not None:
            self.camera.start(pose)

    def after_move(self, pose, nxt, safe) -> tuple[float, bool]:
        """(m, known) of the move pose → nxt."""
        if self.camera is None:
            return float(np.sum(self.robot.privileged_motion_terms(pose, nxt))), True
        m, known, _ = self.camera.after_move(pose, nxt, safe)
        return m, bool(known)


class _Stops:
    """Safety stops tolerated up to ``limit``: the one past it is raised."""

    def __init__(self, limit: int):
        self.count, self.limit = 0, limit

    def tolerate(self, err: SafetyStop) -> None:
        self.count += 1
        if self.count > self.limit:
            raise err


def _phase(policy: PearlPolicy, safe: SafeRobot, task, z: np.ndarray, moves: int, setup,
           rng: np.random.Generator, max_stops: int, tare: int, sense: _Motion
           ) -> tuple[list, bool, int]:
    """``moves`` stored moves of one run on ``z`` from the start pose, episodes of
    ``setup.episode_length`` (restarted on insertion, as the env's auto-reset).

    Returns:
      (rows of (o, a, r, m, o′, done, f, known), whether any episode inserted, safety
      stops)."""
    robot = safe.robot
    rows, inserted, stops, in_episode = [], False, _Stops(max_stops), 0

    def restart():  # a new episode at the start pose; the F/T tared there if asked
        while True:
            robot.reset(task)
            try:
                if tare:
                    safe.tare(tare)
                break
            except SafetyStop as err:  # a force while taring: a tolerated stop, reset again
                stops.tolerate(err)
        sense.start(safe.pose())

    restart()
    hole_depth = -setup.hole_height
    while len(rows) < moves:
        pose = safe.pose()
        action = policy.action(pose, z, rng)
        try:
            safe.command(action)
            nxt = safe.pose()
        except SafetyStop as err:
            stops.tolerate(err)
            restart()  # the halted move is not stored; a new episode starts
            in_episode = 0
            continue
        m, known = sense.after_move(pose, nxt, safe)
        done = detect_success(safe.robot, nxt, setup)
        rows.append((pose, action, _reward(nxt, task, hole_depth), m, nxt, float(done),
                     safe.wrench.copy(), known))
        in_episode += 1
        inserted |= done
        if done:
            restart()
            in_episode = 0
        elif in_episode >= setup.episode_length and len(rows) < moves:
            try:
                return_to_start(safe, setup.start)
                if tare:
                    safe.tare(tare)
                sense.start(safe.pose())
            except SafetyStop as err:  # could not return or tare: a tolerated stop, a reset
                stops.tolerate(err)
                restart()
            in_episode = 0
    return rows, inserted, stops.count


def _stack(rows: list) -> tuple[dict, dict, np.ndarray]:
    obs, action, reward, motion, next_obs, done, wrench, known = (np.asarray(x)
                                                                 for x in zip(*rows))
    actual = {"obs": obs, "action": action, "reward": reward, "motion": motion,
              "next_obs": next_obs, "done": done}
    return (actual, {"obs": obs, "action": action, "force_torque": wrench, "next_obs": next_obs},
            known.astype(bool))


def collect_on_robot(policy: PearlPolicy, robot, tasks, samples: int, prior_episodes: int = 1,
                     posterior_episodes: int = 1, context_batch: int = 100, seed: int = 0,
                     force_limit: float = 30.0, max_stops: int = 20,
                     ft_tare: int = 0, motion: str = "privileged") -> RobotCollection:
    """The actual and the alternative context of ``samples`` moves on ``tasks``.

    Args:
      policy: the teacher, an m export (sensor 'camera': its context is (o, a, o′, m)).
      robot: a simulated robot (``reset``) with the wrist F/T, and ``privileged_motion_terms``
        or the wrist camera by ``motion``.
      tasks: (num_tasks, 3) hole offsets (metres, radians).
      samples: moves over all tasks (a whole number of runs: ``runs_per_task``).
      prior_episodes, posterior_episodes: episodes per run on z ~ prior, then on z ~ the
        teacher's posterior of the task.
      context_batch: transitions per posterior (drawn with replacement from the prior phase).
      seed: z, action noise and posterior draws.
      force_limit: the safety layer's |F| limit, N.
      max_stops: safety stops tolerated per run before the collection gives up.
      ft_tare: > 0 tares the F/T on that many readings at the start pose before each
        episode (``SafeRobot.tare``), as ``session.run_trial`` does with the same setting.
      motion: the actual context's m, ``"privileged"`` or ``"camera"`` (``MOTIONS``); the
        posterior phase's posteriors draw from the prior phase's known moves only (none
        known: z ~ prior); a camera-m teacher's missed moves count, with 0 terms.
    Returns:
      ``RobotCollection``; each task's runs one after another, each run's moves in order
      (prior phase of every run, then the posterior phase).
    Raises:
      ValueError for a force or reward-context export, a robot without F/T or the m source,
      or bad sizes; ``SafetyStop`` past ``max_stops`` in one run."""
    manifest = policy.manifest
    if manifest["sensor"] == "force" or manifest["variant"] == "OP":
        raise ValueError(f"the teacher must be an m agent (variant MP or MR, sensor 'camera'), "
                         f"got variant {manifest['variant']!r}, sensor {manifest['sensor']!r}")
    _check_robot(robot, motion)
    tasks = np.asarray(tasks, np.float64)
    if tasks.ndim != 2 or tasks.shape[1] != 3 or not np.all(np.isfinite(tasks)):
        raise ValueError(f"tasks must be finite (num_tasks, 3), got shape {tasks.shape}")
    if isinstance(context_batch, bool) or not isinstance(context_batch, int) or context_batch < 1:
        raise ValueError(f"context_batch must be an integer >= 1, got {context_batch!r}")
    setup = setup_from_manifest(manifest, robot.geometry)
    length = setup.episode_length
    runs = runs_per_task(samples, len(tasks), prior_episodes, posterior_episodes, length)
    safe = SafeRobot(robot, manifest["step_bound"], manifest["workspace_low"],
                     manifest["workspace_high"], force_limit)
    rng = np.random.default_rng(seed)
    sense = _Motion(robot, setup, motion, manifest)
    latent = policy.latent_size
    actual, alternative, known = [], [], []
    prior_hits = posterior_hits = stops = 0
    for task in tasks:
        prior_rows = []
        for _ in range(runs):
            rows, hit, s = _phase(policy, safe, task, rng.standard_normal(latent),
                                  prior_episodes * length, setup, rng, max_stops, ft_tare, sense)
            prior_rows += rows
            prior_hits += hit
            stops += s
        task_rows = list(prior_rows)
        if posterior_episodes:
            prior_actual, _, prior_known = _stack(prior_rows)
            features = policy.context_features(prior_actual["obs"], prior_actual["action"],
                                               prior_actual["next_obs"], prior_actual["motion"])
            usable = np.flatnonzero(prior_known)
            for _ in range(runs):  # each run's z: the posterior of its own draw of the context
                if usable.size:  # the draws in the order of before camera m: runs reproduce
                    idx = usable[rng.integers(0, usable.size, context_batch)]
                    mean, var = policy.posterior(*policy.encode(features[idx]))
                    z = mean + np.sqrt(var) * rng.standard_normal(latent)
                else:
                    z = rng.standard_normal(latent)
                rows, hit, s = _phase(policy, safe, task, z, posterior_episodes * length, setup,
                                      rng, max_stops, ft_tare, sense)
                task_rows += rows
                posterior_hits += hit
                stops += s
        a, f, k = _stack(task_rows)
        actual.append(a)
        alternative.append(f)
        known.append(k)
    total = runs * len(tasks)
    return RobotCollection(
        {k: np.stack([a[k] for a in actual]) for k in ACTUAL_FIELDS},
        {k: np.stack([f[k] for f in alternative]) for k in ALTERNATIVE_FIELDS},
        prior_hits / total, posterior_hits / total if posterior_episodes else 0.0, stops,
        np.stack(known))



def _check_robot(robot, motion: str) -> None:
    if "force" not in getattr(robot, "sensors", ()):
        raise ValueError(f"robot {type(robot).__name__} has no wrist F/T sensor: no f to collect")
    if motion not in MOTIONS:
        raise ValueError(f"motion must be one of {MOTIONS}, got {motion!r}")
    if motion == "camera" and "camera" not in robot.sensors:
        raise ValueError(f"motion='camera' needs the robot's wrist camera; robot "
                         f"{type(robot).__name__} has sensors {sorted(robot.sensors)}")
    if motion == "privileged" and not hasattr(robot, "privileged_motion_terms"):
        raise ValueError(f"robot {type(robot).__name__} has no privileged_motion_terms: "
                         "privileged m needs the true hole (a simulated robot); "
                         "motion='camera' takes m from the wrist images")


def collect_adaptive(actor: PearlPolicy, robot, tasks, samples: int, trial_steps: int = 150,
                     seed: int = 0, force_limit: float = 30.0,
                     max_stops: int = 20, ft_tare: int = 0,
                     motion: str = "privileged") -> RobotCollection:
    """The actual and the alternative context of ``samples`` moves of deployment-like trials.

    Per task, trials one after another until the task's share of moves is spent: each trial
    starts a fresh ``runner.Adapter`` (single-transition, z and actions sampled) on the
    start pose and runs up to ``trial_steps`` moves in episodes of the export's length
    (back to the start between them) or until it inserts, as ``mjx-pih-deploy`` does. The
    actor adapts from its own context: f for a force export, the actual context's m
    otherwise (a missed camera m as deployment handles it for this agent,
    ``session.missed_m_for``).

    Args:
      actor: the acting export (a force export: the student; an m export: the teacher).
      robot: a simulated robot with the wrist F/T, and ``privileged_motion_terms`` or the
        wrist camera by ``motion``.
      tasks: (num_tasks, 3) hole offsets (metres, radians).
      samples: moves over all tasks, a multiple of ``len(tasks)``.
      trial_steps: the trials' step limit (deployment's ``--steps``).
      seed: z, action noise and the F/T noise of the actor's draws.
      force_limit: the safety layer's |F| limit, N.
      max_stops: safety stops tolerated per task before the collection gives up.
      ft_tare: > 0 tares the F/T on that many readings at the start pose before each
        episode (``SafeRobot.tare``).
      motion: the actual context's m, ``"privileged"`` or ``"camera"`` (``MOTIONS``).
    Returns:
      ``RobotCollection``; ``prior_success`` is the fraction of the trials that ran to
      their end (inserted, or spent ``trial_steps``) that inserted, None if none did:
      trials cut by the task's share of moves or by a safety stop count neither way
      (``posterior_success`` 0).
    Raises:
      ValueError for a reward-context actor, a robot without F/T or the m source, or bad
      sizes; ``SafetyStop`` past ``max_stops`` on one task."""
    manifest = actor.manifest
    if manifest["variant"] == "OP" and manifest["sensor"] != "force":
        raise ValueError("variant OP puts r in its context: no r on a robot")
    _check_robot(robot, motion)
    tasks = np.asarray(tasks, np.float64)
    if tasks.ndim != 2 or tasks.shape[1] != 3 or not np.all(np.isfinite(tasks)):
        raise ValueError(f"tasks must be finite (num_tasks, 3), got shape {tasks.shape}")
    for name, value in (("samples", samples), ("trial_steps", trial_steps)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if samples % len(tasks):
        raise ValueError(f"samples={samples} must be a multiple of the {len(tasks)} tasks")
    per_task = samples // len(tasks)
    setup = setup_from_manifest(manifest, robot.geometry)
    safe = SafeRobot(robot, manifest["step_bound"], manifest["workspace_low"],
                     manifest["workspace_high"], force_limit)
    force = actor.sensor == "force"
    rng = np.random.default_rng(seed)
    sense = _Motion(robot, setup, motion, manifest)
    actual, alternative, known = [], [], []
    complete = hits = stops = 0
    for task in tasks:
        rows, task_stops = [], _Stops(max_stops)  # a tolerated stop ends the trial
        while len(rows) < per_task:
            adapter = Adapter(actor, "single", seed=int(rng.integers(2**31)))
            robot.reset(task)
            try:
                if ft_tare:
                    safe.tare(ft_tare)
            except SafetyStop as err:
                task_stops.tolerate(err)
                continue
            sense.start(safe.pose())
            in_episode = 0
            for step in range(trial_steps):
                if len(rows) >= per_task:
                    break  # the task's share is spent: a cut trial, neither hit nor miss
                pose = safe.pose()
                action = adapter.act(pose)
                try:
                    safe.command(action)
                except SafetyStop as err:
                    task_stops.tolerate(err)
                    break  # the halted move is not stored; a new trial starts
                nxt = safe.pose()
                m, m_known = sense.after_move(pose, nxt, safe)
                done = detect_success(safe.robot, nxt, setup)
                wrench = safe.wrench.copy()
                rows.append((pose, action, _reward(nxt, task, -setup.hole_height), m, nxt,
                             float(done), wrench, m_known))
                in_episode += 1
                ended = done or in_episode >= setup.episode_length
                if force:
                    adapter.observe(pose, action, nxt, wrench, ended)
                else:
                    adapter.observe(pose, action, nxt, m, ended, informative=m_known)
                if done:
                    hits += 1
                    complete += 1
                    break
                if step + 1 == trial_steps:
                    complete += 1  # ran its whole budget without inserting
                elif in_episode >= setup.episode_length and len(rows) < per_task:
                    try:
                        return_to_start(safe, setup.start)
                        if ft_tare:
                            safe.tare(ft_tare)
                    except SafetyStop as err:
                        task_stops.tolerate(err)
                        break
                    sense.start(safe.pose())
                    in_episode = 0
        stops += task_stops.count
        a, f, k = _stack(rows)
        actual.append(a)
        alternative.append(f)
        known.append(k)
    return RobotCollection(
        {k: np.stack([a[k] for a in actual]) for k in ACTUAL_FIELDS},
        {k: np.stack([f[k] for f in alternative]) for k in ALTERNATIVE_FIELDS},
        hits / complete if complete else None, 0.0, stops, np.stack(known))


def merge(*collections: RobotCollection) -> RobotCollection:
    """The collections' moves joined per task (their n axes concatenated, ``known`` too); the
    success fractions of the first, the stops summed.

    Raises:
      ValueError when the collections hold different task counts."""
    counts = {c.actual["obs"].shape[0] for c in collections}
    if len(counts) != 1:
        raise ValueError(f"collections hold different task counts {sorted(counts)}")
    def join(side):
        return {k: np.concatenate([getattr(c, side)[k] for c in collections], axis=1)
                for k in getattr(collections[0], side)}

    first = collections[0]
    return RobotCollection(join("actual"), join("alternative"), first.prior_success,
                           first.posterior_success, sum(c.safety_stops for c in collections),
                           np.concatenate([c.known for c in collections], axis=1))


def tasks_with_known_m(collection: RobotCollection) -> tuple[RobotCollection, np.ndarray]:
    """The collection restricted to the tasks with at least one move of known m, and their
    indices: a task whose every camera m missed a feature gives its teacher no posterior
    beyond the prior, so it teaches the student nothing about f.

    Raises:
      ValueError when no task has a move of known m."""
    kept = np.flatnonzero(collection.known.any(axis=1))
    if not kept.size:
        raise ValueError("no task has a move with a known m (every camera m missed a "
                         "feature): collect more moves or use privileged m")
    def take(side):
        return {k: v[kept] for k, v in side.items()}

    return collection._replace(actual=take(collection.actual),
                               alternative=take(collection.alternative),
                               known=collection.known[kept]), kept
