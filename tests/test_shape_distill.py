"""Per-shape F/T encoders: distillation data collected on a shape's simulated robot, a
distillation from those buffers, and the per-shape force export's refusal of a robot
without F/T."""

import jax
import numpy as np
import pytest

from mjx_pih import geometry
from mjx_pih.deploy import cli
from mjx_pih.deploy.collect import (
    ACTUAL_FIELDS,
    ALTERNATIVE_FIELDS,
    RobotCollection,
    collect_adaptive,
    collect_on_robot,
    merge,
    tasks_with_known_m,
)
from mjx_pih.deploy.export_format import env_config_from
from mjx_pih.deploy.runner import PearlPolicy
from mjx_pih.deploy.sim_robot import SimRobot

MM = 1e-3
EXPORT = "benchmarks/results/record/exports/mp_paper_h100/seed0"  # the CPSH-trained MP agent
# Two of the export's training holes, one run each of a prior and a posterior episode.
TASKS = np.array([[3 * MM, -2 * MM, 0.0], [-4 * MM, 1 * MM, 0.0]])
SAMPLES = 2 * 2 * 50


@pytest.fixture(scope="module")
def teacher():
    return PearlPolicy.load(EXPORT)


@pytest.fixture(scope="module")
def env_config(teacher):
    return env_config_from(teacher.manifest["env_config"])


@pytest.fixture(scope="module")
def gpgh_data(teacher, env_config):
    robot = SimRobot(env_config, seed=0, render=False, shape="GPGH")
    return collect_on_robot(teacher, robot, TASKS, SAMPLES, seed=0)


def test_robot_collection_shapes_contact_f_and_m_from_the_shapes_hole(gpgh_data, env_config):
    """Buffers (tasks, n, ...) of the stated fields; f carries the press onto the gear plate,
    is small in free air and its torque is the contacts'; m is motion_to_hole_axes on the
    shape's true hole."""
    n = SAMPLES // len(TASKS)
    assert set(gpgh_data.actual) == set(ACTUAL_FIELDS)
    assert set(gpgh_data.alternative) == set(ALTERNATIVE_FIELDS)
    for side in (gpgh_data.actual, gpgh_data.alternative):
        assert side["obs"].shape == side["next_obs"].shape == (len(TASKS), n, 3)
        assert side["action"].shape == (len(TASKS), n, 3)
    assert gpgh_data.actual["motion"].shape == gpgh_data.actual["done"].shape == (len(TASKS), n)
    assert gpgh_data.alternative["force_torque"].shape == (len(TASKS), n, 6)
    # Both contexts are the same moves.
    np.testing.assert_array_equal(gpgh_data.actual["obs"], gpgh_data.alternative["obs"])
    f_z = np.abs(gpgh_data.alternative["force_torque"][..., 2])
    low = gpgh_data.actual["next_obs"][..., 2]
    free = low > 5 * MM  # far above the plate and the hole
    contact = (low > -1 * MM) & (low < 0.5 * MM)  # on the plate or the gear hole's lands
    assert free.any() and contact.any()
    assert np.median(f_z[free]) < 0.5  # bias and noise only (std 0.1, 0.05 N)
    assert np.median(f_z[contact]) > 1.0  # the servo pressing the peg onto the plate
    # torque of the contacts' scale (a 4 N press at the gear's 6 mm radius: 0.024 N·m), no
    # locked couples (shapes.TIMESTEP_DIVISOR: at 2 ms, 1 % of such moves read > 0.5 N·m)
    assert np.abs(gpgh_data.alternative["force_torque"][..., 3:]).max() < 0.2
    depth = env_config.hole_depth_mm * MM
    for i, task in enumerate(TASKS):
        hole = np.array([task[0], task[1], -depth])
        expected = [geometry.motion_to_hole_axes(o, o2, hole).sum() for o, o2 in
                    zip(gpgh_data.actual["obs"][i], gpgh_data.actual["next_obs"][i],
                        strict=True)]
        np.testing.assert_allclose(gpgh_data.actual["motion"][i], expected, atol=1e-9)


def test_collection_refuses_a_robot_without_ft_and_a_partial_run(teacher, env_config):
    class NoForce(SimRobot):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.sensors = frozenset({"camera"})

    with pytest.raises(ValueError, match="no wrist F/T"):
        collect_on_robot(teacher, NoForce(env_config, render=False, shape="GPCS"), TASKS,
                         SAMPLES)
    with pytest.raises(ValueError, match="multiple of"):
        collect_on_robot(teacher, SimRobot(env_config, render=False, shape="GPCS"), TASKS, 150)


def test_collection_refuses_camera_m_without_a_camera_and_an_unknown_motion(teacher,
                                                                           env_config):
    robot = SimRobot(env_config, render=False)  # F/T only
    with pytest.raises(ValueError, match="needs the robot's wrist camera"):
        collect_on_robot(teacher, robot, TASKS, SAMPLES, motion="camera")
    with pytest.raises(ValueError, match="needs the robot's wrist camera"):
        collect_adaptive(teacher, robot, TASKS, 2 * 30, motion="camera")
    with pytest.raises(ValueError, match="motion must be one of"):
        collect_on_robot(teacher, robot, TASKS, SAMPLES, motion="image")


class _BlindCamera:
    """A camera sense that never sees the features (every m unknown) and counts the
    episode starts it is told of."""
    starts = 0

    def __init__(self, robot, setup, motion, missed):
        pass

    def start(self, pose):
        type(self).starts += 1

    def after_move(self, pose, nxt, safe):
        return 0.0, False, {}


def test_camera_collection_that_never_sees_draws_z_from_the_prior_and_restarts_its_camera(
        teacher, env_config, monkeypatch):
    """No known move in a task's prior phase: its posterior phase acts on z ~ prior (and
    the collection completes, every move flagged unknown); the camera is told of every
    episode start — each phase's, and each after an insertion or a safety stop."""
    from mjx_pih.deploy import collect

    monkeypatch.setattr(collect, "CameraSense", _BlindCamera)
    _BlindCamera.starts = 0
    robot = SimRobot(env_config, seed=0, render=False)
    robot.sensors = frozenset({"camera", "force"})  # the stub needs no image
    data = collect_on_robot(teacher, robot, TASKS, SAMPLES, seed=0, motion="camera")
    assert data.known.shape == (len(TASKS), SAMPLES // len(TASKS)) and not data.known.any()
    phases = 2 * len(TASKS)  # one prior and one posterior run per task
    assert _BlindCamera.starts == phases + int(data.actual["done"].sum()) + data.safety_stops
    with pytest.raises(ValueError, match="no task has a move with a known m"):
        tasks_with_known_m(data)


def test_adaptive_collection_refuses_an_unknown_motion(teacher, env_config):
    with pytest.raises(ValueError, match="motion must be one of"):
        collect_adaptive(teacher, SimRobot(env_config, render=False), TASKS, 2 * 30,
                         motion="pixels")


def test_privileged_collection_knows_every_m(gpgh_data):
    assert gpgh_data.known.shape == gpgh_data.actual["done"].shape
    assert gpgh_data.known.dtype == bool and gpgh_data.known.all()


@pytest.fixture(scope="module")
def camera_data(teacher, env_config):
    robot = SimRobot(env_config, seed=0, render=True, shape="CPSH")
    return robot, collect_on_robot(teacher, robot, TASKS, SAMPLES, seed=0, motion="camera")


@pytest.mark.slow
def test_a_camera_m_teacher_keeps_its_missed_moves_with_zero_terms(camera_data, env_config):
    """A teacher trained on camera m saw 0 terms for a missed move (deployment's "zero"):
    collection marks every move known, where a privileged-m teacher's collection leaves
    some out."""
    _, privileged_teachers = camera_data
    assert not privileged_teachers.known.all()
    camera_teacher = PearlPolicy.load(EXPORT)
    manifest = camera_teacher.manifest
    camera_teacher.manifest = {**manifest, "pearl_config": {**manifest["pearl_config"],
                                                            "motion_source": "camera"}}
    robot = SimRobot(env_config, seed=0, render=True, shape="CPSH")
    data = collect_on_robot(camera_teacher, robot, TASKS, SAMPLES, seed=0, motion="camera")
    assert data.known.all()


@pytest.mark.slow
def test_camera_collection_takes_m_from_the_images(camera_data, env_config):
    """Camera m on CPSH: a move is known when both images showed the features (some are
    not: the peg hides the hole near it); a known move's m has the privileged m's sign on
    moves of more than 0.5 mm of it and is within a fraction of a mm of it."""
    _, data = camera_data
    depth = env_config.hole_depth_mm * MM
    assert data.known.shape == (len(TASKS), SAMPLES // len(TASKS))
    assert data.known.any() and not data.known.all()
    for i, task in enumerate(TASKS):
        hole = np.array([task[0], task[1], -depth])
        privileged = np.array([geometry.motion_to_hole_axes(o, o2, hole).sum() for o, o2 in
                               zip(data.actual["obs"][i], data.actual["next_obs"][i],
                                   strict=True)])
        known, camera = data.known[i], data.actual["motion"][i]
        large = known & (np.abs(privileged) > 0.5 * MM)
        assert large.sum() >= 10
        assert np.mean(np.sign(camera[large]) == np.sign(privileged[large])) > 0.9
        assert np.median(np.abs(camera[known] - privileged[known])) < 0.3 * MM


@pytest.mark.slow
def test_adaptive_camera_collection_marks_its_known_moves_and_merges(camera_data, teacher):
    robot, data = camera_data
    extra = collect_adaptive(teacher, robot, TASKS, 2 * 30, trial_steps=30, seed=0,
                             motion="camera")
    assert extra.known.shape == (len(TASKS), 30) and extra.known.dtype == bool
    joined = merge(data, extra)
    np.testing.assert_array_equal(joined.known, np.concatenate([data.known, extra.known], 1))


def test_tasks_with_known_m_keeps_the_tasks_a_teacher_can_infer():
    """Tasks whose every m is unknown are dropped from both contexts, the others kept whole
    and in order; none known is refused."""
    n = 4
    known = np.array([[False] * n, [True, False, False, False], [False] * n, [True] * n])
    side = {"obs": np.arange(4 * n * 3, dtype=float).reshape(4, n, 3)}
    data = RobotCollection(dict(side), dict(side), 0.5, 0.0, 1, known)
    kept_data, kept = tasks_with_known_m(data)
    assert kept.tolist() == [1, 3]
    np.testing.assert_array_equal(kept_data.actual["obs"], side["obs"][[1, 3]])
    np.testing.assert_array_equal(kept_data.alternative["obs"], side["obs"][[1, 3]])
    np.testing.assert_array_equal(kept_data.known, known[[1, 3]])
    assert (kept_data.prior_success, kept_data.safety_stops) == (0.5, 1)
    with pytest.raises(ValueError, match="no task has a move with a known m"):
        tasks_with_known_m(data._replace(known=np.zeros_like(known)))


def _check_motion(data, env_config):
    depth = env_config.hole_depth_mm * MM
    for i, task in enumerate(TASKS):
        hole = np.array([task[0], task[1], -depth])
        expected = [geometry.motion_to_hole_axes(o, o2, hole).sum() for o, o2 in
                    zip(data.actual["obs"][i], data.actual["next_obs"][i], strict=True)]
        np.testing.assert_allclose(data.actual["motion"][i], expected, atol=1e-9)


def test_adaptive_collection_stores_deployment_trials_and_merges(teacher, env_config,
                                                                  gpgh_data):
    """An m actor adapting online on each hole: its share of moves per task, every move with
    the privileged m of the true hole and f; a trial ends on insertion (done) or at its step
    limit, so a done move is followed by a start-pose move. ``merge`` joins the n axes."""
    robot = SimRobot(env_config, seed=1, render=False, shape="GPGH")
    data = collect_adaptive(teacher, robot, TASKS, 2 * 30, trial_steps=30, seed=0)
    assert data.alternative["force_torque"].shape == (len(TASKS), 30, 6)
    _check_motion(data, env_config)
    start_z = env_config.start_height_mm * MM
    done = data.actual["done"].astype(bool)
    assert np.all(data.actual["obs"][:, 0, 2] == pytest.approx(start_z))
    after_done = data.actual["obs"][:, 1:][done[:, :-1]]
    np.testing.assert_allclose(after_done[:, 2], start_z, atol=1e-6)
    # trial success counts the trials that ran to their end: inserted, or all 30 moves;
    # the last trial of a task that inserted earlier was cut by the task's 30 moves
    hits = int(done.sum())
    missed = sum(int(not d.any()) for d in done)  # whole 30-move trials without insertion
    want = hits / (hits + missed) if hits + missed else None
    assert data.prior_success == pytest.approx(want) if want is not None \
        else data.prior_success is None
    joined = merge(gpgh_data, data)
    assert joined.actual["obs"].shape[:2] == (len(TASKS), SAMPLES // len(TASKS) + 30)
    np.testing.assert_array_equal(joined.alternative["force_torque"][:, -30:],
                                  data.alternative["force_torque"])
    with pytest.raises(ValueError, match="multiple of the 2 tasks"):
        collect_adaptive(teacher, robot, TASKS, 31)
    with pytest.raises(ValueError, match="different task counts"):
        merge(gpgh_data, data._replace(actual={k: v[:1] for k, v in data.actual.items()}))


@pytest.fixture(scope="module")
def distilled(gpgh_data, tmp_path_factory):
    from mjx_pih.env import PegInHoleEnv
    from mjx_pih.export import export_params, load_export
    from mjx_pih.pearl.distill import DistillConfig, robot_buffers, train_from_buffers
    from mjx_pih.pearl.train import make_trainer

    params, pearl, env_config = load_export(EXPORT)
    tasks = pearl.training_tasks(env_config)
    trainer = make_trainer(PegInHoleEnv(env_config), pearl, tasks)
    config = DistillConfig(samples=SAMPLES, num_tasks=len(TASKS), meta_batch=2,
                           context_batch=20, steps=300, learning_rate=1e-3)
    actual, alternative = robot_buffers(gpgh_data.actual, gpgh_data.alternative)
    agent, metrics = train_from_buffers(trainer, params, actual, alternative,
                                        jax.random.PRNGKey(0), config)
    path = str(tmp_path_factory.mktemp("gpgh") / "force")
    export_params(agent, pearl, env_config, path, sensor="force", train_tasks=tasks)
    return params, agent, metrics, path


@pytest.mark.slow
def test_distillation_from_robot_buffers_lowers_the_kl(distilled):
    """KL(teacher ‖ student) over the last steps well below the first; policy untouched."""
    params, agent, metrics, _ = distilled
    kl = np.asarray(metrics["kl_mean"])
    assert np.all(np.isfinite(kl))
    assert kl[-30:].mean() < 0.5 * kl[:30].mean()
    for name in ("policy", "encoder"):  # the student is new; the teacher's nets are kept
        for a, b in zip(jax.tree.leaves(params[name]), jax.tree.leaves(agent[name]),
                        strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
def test_per_shape_export_is_refused_by_a_robot_without_ft(distilled, capsys):
    """``mjx-pih-deploy --shape GPGH`` with the per-shape force export on a camera-only robot
    exits 2 naming the F/T sensor, before the robot moves; on the F/T robot it runs."""
    _, _, _, path = distilled

    class CameraOnly(SimRobot):
        def __init__(self, config, seed, shape):
            super().__init__(config, seed=seed, render=False, shape=shape)
            self.sensors = frozenset({"camera"})
            self.moves = 0

        def move(self, delta):
            self.moves += 1
            super().move(delta)

    made = []

    def make(config, seed, shape):
        made.append(CameraOnly(config, seed, shape))
        return made[-1]

    rc = cli.main([path, "--shape", "GPGH", "--episodes", "1", "--quiet"], make_robot=make)
    assert rc == 2
    assert "wrist F/T sensor" in capsys.readouterr().err
    assert made[0].moves == 0
    rc = cli.main([path, "--shape", "GPGH", "--episodes", "1", "--steps", "5", "--quiet"])
    assert rc == 0


@pytest.mark.parametrize("flag, value", [("--dagger-samples", "-1"), ("--ft-tare", "-1"),
                                         ("--prior-episodes", "0"), ("--deploy-seed", "-1")])
def test_distill_shapes_refuses_bad_round_sizes(flag, value, capsys):
    """The benchmark's DAgger, tare, collection-split and deploy-seed flags: a bad value
    exits 2 naming the flag, before any collection."""
    from benchmarks import distill_shapes

    with pytest.raises(SystemExit) as exit_:
        distill_shapes.main(["--export", EXPORT, flag, value])
    assert exit_.value.code == 2 and flag in capsys.readouterr().err


def test_distill_shapes_refuses_a_round_that_does_not_split_over_the_holes(capsys):
    """A second round of 1,010 moves over 40 holes would fail after the teacher's collection
    and two distillations; it is refused before any."""
    from benchmarks import distill_shapes

    with pytest.raises(SystemExit) as exit_:
        distill_shapes.main(["--export", EXPORT, "--tasks", "40", "--samples", "2000",
                             "--posterior-episodes", "0", "--dagger-samples", "1000", "1010"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "--dagger-samples 1010" in err and "--tasks 40" in err


def test_dagger_rounds_keep_the_order_and_drop_empty_rounds():
    from benchmarks.distill_shapes import dagger_rounds

    assert dagger_rounds([0]) == []
    assert dagger_rounds([1000, 1000]) == [1000, 1000]
    assert dagger_rounds([20, 0, 10]) == [20, 10]


def test_distill_shapes_refuses_a_negative_round_among_several(capsys):
    from benchmarks import distill_shapes

    with pytest.raises(SystemExit) as exit_:
        distill_shapes.main(["--export", EXPORT, "--dagger-samples", "1000", "-1"])
    assert exit_.value.code == 2 and "--dagger-samples must be >= 0" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("motion", ["privileged", "camera"])
def test_distill_shapes_runs_each_dagger_round_from_the_latest_encoder(tmp_path, motion,
                                                                      capsys):
    """``--dagger-samples 10 6``: two rounds, each acting with the encoder trained on the data
    so far (its export written before the round with that sample count), the final encoder
    on all of it; the JSON lists the rounds and the total, and the m the actual context
    held (camera m: only some moves known)."""
    import json

    from benchmarks import distill_shapes

    out = tmp_path / "out"
    rc = distill_shapes.main([
        "--export", EXPORT, "--shapes", "CPSH", "--tasks", "2", "--samples", "100",
        "--posterior-episodes", "0", "--dagger-samples", "10", "6", "--steps", "20",
        "--meta-batch", "2", "--context-batch", "10", "--episodes", "1", "--adapt-steps", "5",
        "--ft-tare", "2", "--skip-baselines", "--export-dir", str(tmp_path / "exports"),
        "--out-dir", str(out), "--commit", "test", "--motion", motion])
    assert rc == 0
    said = capsys.readouterr().out  # progress before and after each long stage
    for line in (f"CPSH: the teacher collects 100 moves on 2 holes ({motion} m) ...",
                 "CPSH: collected in", "CPSH: training a fresh F/T encoder, 20 steps on",
                 "CPSH: DAgger round 1: the latest encoder collects 10 moves ...",
                 "CPSH round 2: loss", "CPSH train: deploying, 1 episodes of up to 5 moves"):
        assert line in said, line
    with open(out / "CPSH.json") as f:
        result = json.load(f)
    assert result["motion_source"] == motion
    known, fits = result["distillation"]["known_m_fraction"], result["distillation"]["fit_tasks"]
    if motion == "privileged":
        assert known == 1.0 and fits is None
    else:  # one hole's first run saw no hole: that fit trains on the other alone
        assert 0.0 < known < 1.0 and len(fits) == 3 and all(1 <= n <= 2 for n in fits)
    assert result["dagger_rounds"] == [10, 6]
    assert result["distill_samples_total"] == 116
    assert [r["samples"] for r in result["distillation"]["dagger"]] == [10, 6]
    for r in result["distillation"]["dagger"]:  # None: every trial was cut by the budget
        assert r["trial_success"] is None or 0.0 <= r["trial_success"] <= 1.0
    samples = {}
    for name in ("CPSH_round1", "CPSH_round2", "CPSH"):
        with open(tmp_path / "exports" / name / "manifest.json") as f:
            manifest = json.load(f)
        assert manifest["sensor"] == "force" and manifest["ft_tare"] == 2
        samples[name] = manifest["distill_samples"]
    assert samples == {"CPSH_round1": 100, "CPSH_round2": 110, "CPSH": 116}
    # each round's actor differs from the final encoder: a fresh one was trained after it
    params = [np.load(tmp_path / "exports" / n / "params.npz") for n in ("CPSH_round2", "CPSH")]
    assert any(not np.array_equal(params[0][k], params[1][k]) for k in params[0].files
               if k.startswith("encoder"))


def test_a_stop_while_returning_to_the_start_is_a_tolerated_stop(teacher, env_config,
                                                                 monkeypatch):
    """A safety stop on the way back to the start (or while taring there) counts as one of
    the tolerated stops and the collection goes on from a reset; past max_stops it ends."""
    from mjx_pih.deploy import collect
    from mjx_pih.deploy.robot import SafetyStop

    calls = []

    def refuse(safe, start):
        calls.append(1)
        raise SafetyStop("could not return")

    monkeypatch.setattr(collect, "return_to_start", refuse)
    robot = SimRobot(env_config, seed=3, render=False, shape="CPSH")
    length = env_config.episode_length
    far = np.array([[20 * MM, 20 * MM, 0.0]])  # out of the teacher's reach: episodes end
    for collector in (                         # by time, and a return to the start follows
            lambda **kw: collect_on_robot(teacher, robot, far, 2 * length, seed=0,
                                          prior_episodes=2, posterior_episodes=0, **kw),
            lambda **kw: collect_adaptive(teacher, robot, far, 2 * length,
                                          trial_steps=2 * length, seed=0, **kw)):
        calls.clear()
        data = collector()
        assert data.actual["obs"].shape[1] == 2 * length
        assert data.safety_stops == len(calls) >= 1
        with pytest.raises(SafetyStop, match="could not return"):
            collector(max_stops=0)


@pytest.mark.parametrize("deploy_seed, expected", [(None, "1"), (101, "101")])
def test_distill_shapes_deploys_on_the_deploy_seed(monkeypatch, deploy_seed, expected):
    """``--deploy-seed`` (held-out test holes) reaches mjx-pih-deploy; without it, ``--seed``."""
    import argparse
    import json

    from benchmarks import distill_shapes

    seen = []

    def fake_deploy(argv):
        seen.append(argv[argv.index("--seed") + 1])
        keys = ("success_rate", "success_test", "depth_only_successes",
                "mean_steps_to_success", "safety_stops", "episodes", "wall_clock_s")
        with open(argv[argv.index("--out") + 1], "w") as f:
            json.dump({**dict.fromkeys(keys, 0), "per_episode": []}, f)
        return 0

    monkeypatch.setattr(distill_shapes.cli, "main", fake_deploy)
    args = argparse.Namespace(seed=1, deploy_seed=deploy_seed, episodes=1, adapt_steps=5,
                              mode="single", ft_tare=0)
    distill_shapes.deploy("export", "CPSH", "test", args)
    assert seen == [expected] and distill_shapes.deploy_seed(args) == int(expected)
