"""mjx-pih-deploy: run an exported agent on a robot (by default the simulated one).

  mjx-pih-deploy runs/mp/export --tasks test --episodes 20 --steps 150

Each episode is one adaptation trial on one hole (``train``: the export's training tasks in
turn; ``test``: fresh uniform draws within ±δ). The default robot is ``SimRobot``, classic
MuJoCo with a rendered eye-in-hand camera; m comes from OpenCV detections in those images and
forward kinematics, never from the simulator's ground truth. A force export (MP-Force, an
F/T encoder distilled by ``mjx_pih.pearl.distill``) runs on the wrist F/T reading alone:
the simulated robot is then made without a camera. Prints per-step progress and a
success summary; ``--frames DIR`` saves every frame with the detections drawn; ``--out``
writes a JSON record.

``--robot module:Class`` drives any implementation of the ``deploy.robot.Robot`` protocol
instead (the module found on the Python path or in the working directory), made as ``Class(**options)`` from ``--robot-option KEY=VALUE`` (VALUE read as JSON
where it parses, else as text); its ``geometry`` (peg, hole, camera) and ``sensors`` are used,
and an export whose sensor it lacks is refused before any move:

  mjx-pih-deploy exports/mp --robot my_lab.ur5:Ur5Robot --robot-option host='"10.0.0.2"'

An OP export (context reward r, which needs the true hole) runs the sparse-success procedure
(``deploy.session.sparse_reward``): r from whether the peg is inserted, read from forward
kinematics alone, and the posterior updated after each trajectory (``--mode`` defaults to,
and must be, ``trajectory``); the simulated robot is then made without a camera:

  mjx-pih-deploy runs/op/export --tasks test --episodes 20 --steps 1000

``--ood`` runs the OOD latent ascent (``deploy.ood.OODAdapter``) instead, on holes
``--ood-radius-mm`` from the estimated hole in random directions, for ``--steps`` cumulative
steps (default: the ascent's step budget):

  mjx-pih-deploy runs/mp/export --ood --ood-radius-mm 20 --episodes 10
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import platform
import sys
import time

import numpy as np

from mjx_pih import provenance
from mjx_pih.cli_args import (
    bounded_int,
    output_dir_problem,
    output_file_problem,
    parse_arguments,
    positive_float,
    write_text_atomically,
)
from mjx_pih.deploy.m_agreement import MotionAgreement
from mjx_pih.ood_config import POSTERIOR_CONTEXTS, PROB_FORMS

MM = 1e-3


def _task_set(manifest: dict, which: str, count: int, seed: int) -> np.ndarray:
    """Hole offsets (count, 3) in metres.

    ``train``: the export's training tasks (``train_tasks`` in its manifest), cycled;
    ``test``: fresh in-distribution draws (uniform ±δ, numpy: no jax on the robot side)."""
    from mjx_pih.deploy.export_format import env_config_from

    env = env_config_from(manifest["env_config"])  # defaults filled in
    if which == "train":
        if "train_tasks" not in manifest:
            raise ValueError("this export does not list its training tasks; use --tasks test")
        train = np.asarray(manifest["train_tasks"], np.float64)
        return train[np.arange(count) % len(train)]
    rng = np.random.default_rng(20_000 + seed)
    delta = env.train_offset_mm * MM
    xy = rng.uniform(-delta, delta, (count, 2))
    yaw = np.zeros((count, 1))
    if int(manifest["action_size"]) == 4:
        yaw = rng.uniform(-1, 1, (count, 1)) * np.deg2rad(env.yaw_range_deg)
    return np.concatenate([xy, yaw], axis=1)


def _ood_setup(args, manifest: dict):
    """The ascent's settings and holes from the command line; ValueError names a bad one."""
    from mjx_pih import tasks as tasks_lib
    from mjx_pih.deploy import export_format
    from mjx_pih.ood_config import OODConfig

    if manifest["variant"] == "OP" or manifest["sensor"] == "force":
        raise ValueError("--ood needs m in the context (variant MP or MR, sensor camera): "
                         f"got variant {manifest['variant']}, sensor {manifest['sensor']}")
    fields = {"samples": args.ood_samples, "learning_rate": args.ood_lr,
              "grad_steps": args.ood_grad_steps, "step_budget": args.steps,
              "baseline": args.ood_baseline or None, "prob_form": args.ood_prob_form,
              "posterior_context": args.ood_posterior_context,
              "alpha_2_decay": args.ood_alpha_2_decay}
    if args.ood_alphas is not None:
        fields.update(zip(("alpha_1", "alpha_2", "alpha_3"), args.ood_alphas))
    config = OODConfig(**{k: v for k, v in fields.items() if v is not None})
    config.rounds(int(manifest["episode_length"]))  # room for exploration and one round
    env_config = export_format.env_config_from(manifest["env_config"])
    tasks, _ = tasks_lib.ood_adaptation_tasks(env_config, (args.ood_radius_mm,),
                                              per_radius=args.episodes, seed=args.seed)
    reach = np.minimum(-np.asarray(manifest["workspace_low"][:2]),
                       np.asarray(manifest["workspace_high"][:2]))
    if np.any(np.abs(tasks[:, :2]) >= reach):
        raise ValueError(f"holes {args.ood_radius_mm} mm away lie outside the export's "
                         f"workspace (±{reach / MM} mm)")
    return config, tasks.astype(np.float64)


def _agreement_split(results) -> dict | None:
    """Camera m against privileged m over all episodes, the successes and the failures."""
    groups = {"all": results, "successes": [r for r in results if r.success],
              "failures": [r for r in results if not r.success]}
    if all(r.m_agreement is None for r in results):
        return None
    out = {}
    for name, group in groups.items():
        total = MotionAgreement()
        for r in group:
            if r.m_agreement is not None:
                total = total.merge(r.m_agreement)
        out[name] = total.summary()
    return out


MAX_EPISODES = 100_000
MAX_STEPS = 100_000
MAX_FORCE_N = 1000.0
MAX_TARE = 1000  # F/T readings per tare


def parse_args(argv=None) -> argparse.Namespace:
    """The checked arguments: every number bounded, every output path writable."""
    parser = argparse.ArgumentParser(prog="mjx-pih-deploy", description=__doc__.splitlines()[0])
    parser.add_argument("export_dir")
    parser.add_argument("--tasks", choices=["train", "test"], default="test")
    parser.add_argument("--episodes", type=bounded_int(1, MAX_EPISODES), default=20)
    parser.add_argument("--steps", type=bounded_int(1, MAX_STEPS), default=None,
                        help="adaptation steps per trial (default 150; with --ood the "
                             "ascent's step budget)")
    parser.add_argument("--mode", choices=["single", "trajectory"], default=None,
                        help="when the posterior is updated: after every step or after each "
                             "trajectory (default: single; trajectory for an OP export, "
                             "whose sparse-success procedure needs it)")
    parser.add_argument("--prior-segment", type=int, default=None, metavar="K",
                        help="--mode trajectory: a new z ~ prior every K moves of the first "
                             "trajectory (default: one z, PEARL's)")
    parser.add_argument("--seed", type=bounded_int(0, 2**32 - 1), default=0)
    parser.add_argument("--force-limit", type=positive_float(MAX_FORCE_N), default=30.0,
                        help="N")
    parser.add_argument("--ft-tare", type=bounded_int(0, MAX_TARE), default=None, metavar="N",
                        help="force exports: tare the F/T on N readings at the start pose "
                             "before each episode (0: no tare; default: the export's "
                             "ft_tare, the setting its data was collected with, else 0)")
    parser.add_argument("--frames", default=None, help="save annotated frames into DIR")
    parser.add_argument("--quiet", action="store_true", help="no per-step lines")
    parser.add_argument("--continue-after-stop", action="store_true",
                        help="with --robot: go on to the next episode after a safety stop "
                             "(default: the run ends there, its record written)")
    parser.add_argument("--privileged-m", action="store_true",
                        help="diagnosis: feed m from the simulator's true hole, not the camera")
    parser.add_argument("--missed-m", choices=["auto", "zero", "skip"], default="auto",
                        help="a move whose camera features were missed: m's horizontal terms "
                             "0 (as the training camera model), or the move kept out of the "
                             "context; auto: zero for agents trained with camera m, else skip")
    from mjx_pih.deploy import shapes

    parser.add_argument("--shape", choices=list(shapes.SHAPES), default="CPSH",
                        help="the simulated robot's peg and hole (mjx_pih.deploy.shapes)")
    parser.add_argument("--out", default=None, help="write the summary JSON here")
    parser.add_argument("--force", action="store_true", help="replace an existing --out file")
    parser.add_argument("--allow-unsigned", action="store_true",
                        help="also run exports of the format before manifests were signed "
                             "(their fields are still checked)")
    parser.add_argument("--robot", default=None, metavar="MODULE:CLASS",
                        help="drive this Robot implementation instead of the simulated robot")
    parser.add_argument("--robot-option", action="append", default=[], metavar="KEY=VALUE",
                        help="keyword argument of the --robot class (VALUE as JSON, else "
                             "text); repeatable")
    ood = parser.add_argument_group("OOD latent ascent")
    ood.add_argument("--ood", action="store_true",
                     help="adapt by the OOD latent ascent, on holes --ood-radius-mm away")
    # plain numbers here: OODConfig (and the radius check) refuse bad ones by name
    ood.add_argument("--ood-radius-mm", type=float, default=20.0)
    ood.add_argument("--ood-samples", type=int, default=None, help="N per round")
    ood.add_argument("--ood-alphas", type=float, nargs=3, default=None,
                     metavar=("A1", "A2", "A3"), help="α₁ α₂ α₃ of L_OOD")
    ood.add_argument("--ood-alpha-2-decay", type=float, default=None,
                     help="α₂'s factor per round (OODConfig.alpha_2_decay; 1: constant)")
    ood.add_argument("--ood-lr", type=float, default=None, help="Adam learning rate")
    ood.add_argument("--ood-grad-steps", type=int, default=None, help="Adam steps per round")
    ood.add_argument("--ood-baseline", action="store_true",
                     help="subtract the round's mean m in L_OOD (OODConfig.baseline)")
    ood.add_argument("--ood-prob-form", choices=PROB_FORMS, default=None,
                     help="how prob(z_n) enters L_OOD (OODConfig.prob_form; paper: density)")
    ood.add_argument("--ood-posterior-context", choices=POSTERIOR_CONTEXTS, default=None,
                     help="whose context gives L_OOD's posterior (OODConfig."
                          "posterior_context; paper: round)")
    args = parse_arguments(parser, argv)
    if args.shape != "CPSH" and args.robot is not None:
        parser.error("--shape picks the simulated robot's peg and hole; a --robot brings "
                     "its own")
    if args.out is not None:
        problem = output_file_problem(args.out, args.force)
        if problem:
            parser.error(f"--out: {problem}")
    if args.frames is not None:
        problem = output_dir_problem(args.frames)
        if problem:
            parser.error(f"--frames: {problem}")
    if args.robot_option and args.robot is None:
        parser.error("--robot-option needs --robot")
    try:
        args.robot_options = robot_options(args.robot_option)
        if args.robot is not None:
            _split_robot(args.robot)
    except ValueError as err:
        parser.error(str(err))
    return args


def robot_options(items) -> dict:
    """{KEY: VALUE} of ``KEY=VALUE`` strings, VALUE parsed as JSON where it parses."""
    options = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"--robot-option must be KEY=VALUE with KEY a Python name, got "
                             f"{item!r}")
        if key in options:
            raise ValueError(f"--robot-option {key} is given twice")
        try:
            options[key] = json.loads(text)
        except ValueError:
            options[key] = text
    return options


def _split_robot(spec: str) -> tuple[str, str]:
    module, sep, name = spec.partition(":")
    if not (sep and module and name and all(p.isidentifier() for p in module.split("."))
            and name.isidentifier()):
        raise ValueError(f"--robot must be MODULE:CLASS (e.g. my_lab.robot:Ur5), got {spec!r}")
    return module, name


def load_robot(spec: str, options: dict):
    """``Class(**options)`` of ``spec`` = "module:Class", checked against the ``Robot``
    protocol; ValueError naming what is wrong (import, construction, missing members)."""
    from mjx_pih.deploy.robot import missing_members

    module_name, name = _split_robot(spec)
    # As a console script the working directory is not on the path; a lab's robot module
    # usually lives there.
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.append(os.getcwd())
    try:
        factory = getattr(importlib.import_module(module_name), name)
    except ImportError as err:
        raise ValueError(f"--robot {spec}: cannot import {module_name} ({err})") from None
    except AttributeError:
        raise ValueError(f"--robot {spec}: {module_name} has no {name}") from None
    if not callable(factory):
        raise ValueError(f"--robot {spec}: {name} is not a class or factory")  # noqa: TRY004
    try:
        robot = factory(**options)
    except (TypeError, ValueError, OSError) as err:  # bad options, or no connection
        raise ValueError(f"--robot {spec}: {name}(**{options}) failed: "
                         f"{type(err).__name__}: {err}") from None
    missing = missing_members(robot)
    if missing:
        raise ValueError(f"--robot {spec}: {name} lacks the Robot protocol's {missing}")
    return robot


def default_robot(env_config, seed: int, camera: bool = True, shape: str = "CPSH"):
    """The simulated robot (classic MuJoCo) on the peg / hole ``shape``, with its camera or
    (``camera=False``) F/T only."""
    from mjx_pih.deploy.sim_robot import SimRobot

    return SimRobot(env_config, seed=seed, render=camera, shape=shape)


def main(argv=None, make_robot=None) -> int:
    """Run the export; ``make_robot(env_config, seed)`` builds the robot (tests pass fakes;
    None: ``--robot``, else the simulated robot, without a camera for a force or an OP
    export).

    Everything a user gives is checked before the robot is made: arguments, output paths,
    the export (signature, every field, every array) and its task set; the robot's sensors
    are checked against the export before it is reset or moved."""
    args = parse_args(argv)
    from mjx_pih.deploy import export_format
    from mjx_pih.deploy.ood import OODAdapter
    from mjx_pih.deploy.robot import SafeRobot, SafetyStop
    from mjx_pih.deploy.runner import Adapter, PearlPolicy, check_prior_segment
    from mjx_pih.deploy.session import (
        check_deployable,
        check_sensors,
        missed_m_for,
        return_to_start,
        run_trial,
        setup_from_manifest,
        sparse_reward_levels,
        uses_sparse_reward,
    )

    try:
        policy = PearlPolicy.load(args.export_dir, allow_unsigned=args.allow_unsigned)
        manifest = policy.manifest
        sparse = uses_sparse_reward(manifest)
        mode = args.mode or ("trajectory" if sparse else "single")
        check_deployable(manifest, mode)
        if args.ood and args.prior_segment is not None:
            raise ValueError("--ood explores with its own procedure: --prior-segment is for "
                             "--mode trajectory")
        check_prior_segment(args.prior_segment, mode)
        force = manifest["sensor"] == "force"
        camera = not (force or sparse)  # what else the context needs: the pose only
        if force and (args.privileged_m or args.frames):
            raise ValueError("a force export runs on F/T alone: --privileged-m and --frames "
                             "are for camera-m exports")
        if sparse and (args.privileged_m or args.frames or args.missed_m != "auto"):
            raise ValueError("an OP export runs on the sparse success reward from forward "
                             "kinematics alone: --privileged-m, --frames and --missed-m are "
                             "for camera-m exports")
        if (force and args.robot is not None and args.ft_tare is None
                and "ft_tare" not in manifest):
            # distilled in MJX, whose F/T has no standing offset; a real sensor has one
            raise ValueError("this force export names no F/T tare: on a robot of --robot "
                             "give --ft-tare N (readings at the start pose; 0: untared)")
        ft_tare = args.ft_tare if args.ft_tare is not None else manifest.get("ft_tare", 0)
        if isinstance(ft_tare, bool) or not isinstance(ft_tare, int) or not (
                0 <= ft_tare <= MAX_TARE):
            raise ValueError(f"the export's ft_tare must be an integer in [0, {MAX_TARE}], got "
                             f"{ft_tare!r}")
        ood_config = None
        if args.ood:  # every OOD setting checked here, before the robot exists
            ood_config, tasks = _ood_setup(args, manifest)
            # the steps the JAX loop counts: exploration and full rounds (no part round)
            args.steps = ood_config.total_steps(int(manifest["episode_length"]))
        else:
            args.steps = 150 if args.steps is None else args.steps
            tasks = _task_set(manifest, args.tasks, args.episodes, args.seed)
        env_config = export_format.env_config_from(manifest["env_config"])
        _check_floor(manifest, env_config.success_depth_mm, "the export's")  # no robot yet
    except (export_format.ExportError, ValueError) as err:
        print(f"mjx-pih-deploy: error: {err}", file=sys.stderr)
        return 2
    if not export_format.is_signed(manifest):
        print(f"mjx-pih-deploy: note: {args.export_dir} is an unsigned export of format "
              f"{manifest[export_format.UPGRADED_FIELD]}; its fields were checked, not its "
              "signature", file=sys.stderr)
    missed = missed_m_for(manifest) if args.missed_m == "auto" else args.missed_m
    motion = "privileged" if args.privileged_m else "camera"

    try:
        if make_robot is not None:
            # fakes passed by tests take (env_config, seed); only another shape needs the third
            robot = (make_robot(env_config, args.seed) if args.shape == "CPSH"
                     else make_robot(env_config, args.seed, args.shape))
        elif args.robot is not None:
            robot = load_robot(args.robot, args.robot_options)
        else:
            robot = default_robot(env_config, args.seed, camera=camera, shape=args.shape)
        check_sensors(manifest, robot)  # before the first reset or move
        _check_robot(robot, manifest, args.privileged_m)
        setup = setup_from_manifest(manifest, robot.geometry)
    except ValueError as err:
        print(f"mjx-pih-deploy: error: {err}", file=sys.stderr)
        return 2
    safe = SafeRobot(robot, manifest["step_bound"], manifest["workspace_low"],
                     manifest["workspace_high"], args.force_limit)
    if args.frames:
        os.makedirs(args.frames, exist_ok=True)

    results, stops, mean_paths = [], [], []
    t_start = time.perf_counter()
    aborted = None
    try:
        for episode, task in enumerate(tasks):
            if episode and args.robot is not None and stops[-1] is None:
                # a real arm: out of the hole in bounded moves before its own reset
                return_to_start(safe, setup.start)
            robot.reset(task)
            on_step = _step_printer(args, episode, sparse, force)
            trial_seed = args.seed * 1000 + episode
            adapter = (OODAdapter(policy, ood_config, setup.episode_length, seed=trial_seed)
                       if ood_config is not None else
                       Adapter(policy, mode, seed=trial_seed, prior_segment=args.prior_segment))
            try:
                result = run_trial(policy, safe, setup, mode, args.steps, seed=trial_seed,
                                   on_step=on_step, motion=motion, missed=missed,
                                   adapter=adapter, ft_tare=ft_tare if force else 0)
                stop = None
            except SafetyStop as err:  # the robot was halted; the episode counts as failed
                result = err.partial
                stop = str(err)
                print(f"  SAFETY STOP: {err}", flush=True)
            results.append(result)
            stops.append(stop)
            mean_paths.append(None if ood_config is None else
                              np.asarray(adapter.mean_path).tolist())
            print(f"episode {episode + 1}/{args.episodes}: hole ({task[0] / MM:+.2f}, "
                  f"{task[1] / MM:+.2f}) mm  {'success' if result.success else 'FAILED'} after "
                  f"{result.steps} steps"
                  + (f", hole seen in {result.detected:.0%} of moves"
                     if camera and result.detected is not None else "")
                  + (f"; {result.depth_only_successes} moves deep enough off the hole"
                     if result.depth_only_successes else ""), flush=True)
            if stop is not None and args.robot is not None and not args.continue_after_stop:
                aborted = (f"safety stop in episode {episode + 1}; a robot of --robot is not "
                           "driven on after one (--continue-after-stop)")
                break
    except (Exception, KeyboardInterrupt) as err:  # noqa: BLE001 -- stop the robot, keep the record
        _halt(robot)
        aborted = f"{type(err).__name__} in episode {len(results) + 1}: {err}"
        print(f"mjx-pih-deploy: error: {aborted}; the robot was told to stop", file=sys.stderr)
    if aborted is not None and not results:
        print("mjx-pih-deploy: no episode finished; nothing to record", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t_start
    success = np.array([r.success for r in results])
    steps = np.array([r.steps for r in results])
    total_steps = max(int(steps.sum()), 1)
    verified = all(r.depth_only_successes is not None for r in results)
    detected = [r.detected for r in results if r.detected is not None]
    summary = {
        # the NumPy runner and the simulated robot run on this host's CPU
        "device": "cpu", "host": platform.node(), "platform": platform.platform(),
        "commit": provenance.default_commit(),
        "command": provenance.command_line("mjx-pih-deploy", argv),
        "complete": aborted is None,
        "aborted": aborted,
        "export_dir": os.path.abspath(args.export_dir),
        "export_signed": export_format.is_signed(manifest),
        "variant": manifest["variant"], "sensor": manifest["sensor"], "shape": args.shape,
        "robot": args.robot or f"{type(robot).__module__}:{type(robot).__name__}",
        "robot_sensors": sorted(robot.sensors),
        "robot_geometry": dataclasses.asdict(robot.geometry),
        "tasks": None if ood_config is not None else args.tasks,
        "episodes": len(results),
        "steps": args.steps, "mode": None if ood_config is not None else mode,
        "prior_segment": args.prior_segment,
        "seed": args.seed,
        "motion": "F/T" if force else "sparse success r" if sparse else motion,
        # the two values of OP's context reward (metres of the trained r), else None
        "sparse_reward": (sparse_reward_levels(setup)._asdict() if sparse else None),
        "ft_tare": ft_tare if force else None,
        "missed_m": missed if camera else None,
        "ood": (None if ood_config is None else
                {"radius_mm": args.ood_radius_mm, **dataclasses.asdict(ood_config)}),
        # the robot's own ground truth (a simulated robot), else forward-kinematics depth
        "success_test": "simulation" if verified else "forward kinematics",
        "success_rate": float(success.mean()),
        # moves deep enough for the depth test but off the hole (None: no ground truth)
        "depth_only_successes": (sum(r.depth_only_successes for r in results)
                                 if verified else None),
        "mean_steps_to_success": float(steps[success].mean()) if success.any() else None,
        # the mean over episodes of each one's fraction of moves with both features seen
        "detected_fraction": float(np.mean(detected)) if camera and detected else None,
        "safety_stops": sum(s is not None for s in stops),
        "runner_ms_per_step": 1e3 * sum(r.runner_s for r in results) / total_steps,
        "vision_ms_per_frame": (1e3 * sum(r.vision_s for r in results) / total_steps
                                if camera else None),
        "wall_clock_s": wall,
        "m_agreement": _agreement_split(results),
        "per_episode": [{"task_mm": (t[:2] / MM).tolist(), **r._asdict(), "safety_stop": s,
                         "m_agreement": r.m_agreement.summary() if r.m_agreement else None,
                         **({"posterior_mean_path": path} if path is not None else {})}
                        for t, r, s, path in zip(tasks, results, stops, mean_paths)],
    }
    print(f"success {success.sum()}/{len(success)} ({success.mean():.0%}) within {args.steps} "
          f"steps on {args.tasks} tasks{' with F/T only' if force else ''}"
          f"{' with the sparse success reward' if sparse else ''}; runner "
          f"{summary['runner_ms_per_step']:.3f} ms/step"
          + (f", detection {summary['vision_ms_per_frame']:.1f} ms/frame" if camera else "")
          + f"; {wall:.0f} s")
    if verified and summary["depth_only_successes"]:
        print(f"success by the simulation's check; {summary['depth_only_successes']} moves "
              "passed the depth test off the hole (forward kinematics would have stopped)")
    if summary["m_agreement"]:
        summed = summary["m_agreement"]["all"]["summed_m"]
        seen = summed["detected"]["steps"]
        share = seen / max(seen + summed["missed"]["steps"], 1)
        print(f"camera m vs privileged m: features seen in {share:.0%} of moves; sign of m "
              f"agrees on {summed['detected']['sign_agreement'] or 0:.0%} of those, "
              f"{summed['missed']['sign_agreement'] or 0:.0%} of the others")
    if args.out:
        text = json.dumps(summary, indent=2, default=float)
        try:
            write_text_atomically(args.out, text)
        except OSError as err:  # checked before the run; should it fail now, keep the record
            print(f"mjx-pih-deploy: error: could not write {args.out} ({err}); the summary "
                  f"follows\n{text}", file=sys.stderr)
            return 1
        print(f"wrote {args.out}")
    return 0 if aborted is None else 1


def _check_robot(robot, manifest: dict, privileged_m: bool) -> None:
    """What the session needs of this robot and cannot get, refused before any move."""
    from mjx_pih.deploy.robot import RobotGeometry

    if not isinstance(getattr(robot, "geometry", None), RobotGeometry):
        raise ValueError(f"{type(robot).__name__}.geometry must be a RobotGeometry (the peg, "  # noqa: TRY004
                         f"hole and camera as data), got {getattr(robot, 'geometry', None)!r}")
    from mjx_pih.deploy.session import check_privileged

    check_privileged(robot, "privileged" if privileged_m else "camera")
    _check_floor(manifest, robot.geometry.success_depth_mm, "the robot's")


def _check_floor(manifest: dict, success_depth_mm: float, whose: str) -> None:
    """Refuse a success depth below the export's workspace floor: no trial could succeed."""
    floor_mm = -1e3 * float(manifest["workspace_low"][2])
    if success_depth_mm > floor_mm:
        raise ValueError(f"{whose} success depth ({success_depth_mm} mm) lies below the "
                         f"export's workspace floor ({floor_mm:g} mm): no trial could succeed")


def _halt(robot) -> None:
    """Tell the robot to stop after an error (a second error there changes nothing)."""
    try:
        robot.stop()
    except Exception as err:  # noqa: BLE001 -- reported; the first error is the one to raise
        print(f"mjx-pih-deploy: robot.stop() failed too: {type(err).__name__}: {err}",
              file=sys.stderr)


def _step_printer(args, episode: int, sparse: bool, force: bool):
    """The per-step progress line (and frame) of an episode, as ``run_trial``'s on_step."""
    from mjx_pih.deploy import vision

    def on_step(t, info):
        if not args.quiet and sparse:
            p = info["pose"] / MM
            print(f"  ep {episode} step {t + 1:3d}: tip ({p[0]:+6.2f}, {p[1]:+6.2f}, "
                  f"{p[2]:+6.2f}) mm  r {info['r'] / MM:+6.2f} mm"
                  f"{'  INSERTED' if info['success'] else ''}", flush=True)
        elif not args.quiet and force:
            p, f = info["pose"] / MM, info["wrench"]
            print(f"  ep {episode} step {t + 1:3d}: tip ({p[0]:+6.2f}, {p[1]:+6.2f}, "
                  f"{p[2]:+6.2f}) mm  F ({f[0]:+5.2f}, {f[1]:+5.2f}, {f[2]:+5.2f}) N"
                  f"{'  INSERTED' if info['success'] else ''}", flush=True)
        elif not args.quiet:
            p = info["pose"] / MM
            print(f"  ep {episode} step {t + 1:3d}: tip ({p[0]:+6.2f}, {p[1]:+6.2f}, "
                  f"{p[2]:+6.2f}) mm  m {info['m'] / MM:+5.2f} mm  "
                  f"{'hole seen' if info['detection'].valid else 'hole hidden'}"
                  f"{'  INSERTED' if info['success'] else ''}", flush=True)
        if args.frames:
            import cv2

            frame = vision.draw(info["image"], info["detection"])
            cv2.imwrite(os.path.join(args.frames, f"ep{episode:03d}_{t + 1:04d}.png"),
                        frame[:, :, ::-1])
    return on_step


if __name__ == "__main__":
    sys.exit(main())
