"""A training run's result: each instance's adaptation success, its best snapshot, the
run's speed; what ``mjx-pih-train`` writes to ``<run_dir>/result.json``.

``LearnerEvaluation`` is ``loop.run``'s evaluator. Every ``eval_every`` iterations before
the last it measures success within ``adapt_steps`` single-transition steps (``trials`` per
task; actions sampled from the policy, and its mean) on the training and the test tasks, and
the paper's test on the training tasks (``evaluation.paper_test``); after the last iteration
(or the time cap's stop) the final evaluation adds trajectory-based adaptation. The paper
test's average return (``select_by="paper"``) or the single-transition training success
(``"single"``) chooses each instance's best snapshot: training tasks only, never the test
tasks. ``final`` then evaluates the best snapshot afresh (new keys: its selection score is
biased upwards) and returns every number of the result; ``run_summary`` adds the run's
iterations, timings, rates, the periodic evaluations and the traced losses.

Keys are fixed (``PERIODIC_KEY + iteration - 1``, ``FINAL_KEY``, ``BEST_KEY``, the paper
test's from ``loop.paper_selection``), so one config gives the same numbers on every rerun.
Training and test tasks go through one function, sampled or mean actions a traced flag: one
compile for every single-transition evaluation (four functions made the first evaluation on
an H100 take ≈ 60 s more than later ones).
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_pih.pearl.adaptation import adapt
from mjx_pih.pearl.loop import Evaluator, RunResult, Snapshot, paper_selection

SELECT_BY = ("paper", "single")
PERIODIC_KEY, FINAL_KEY, BEST_KEY = 1000, 7, 8
TRACED = ("critic_loss", "q_mean", "alpha", "entropy", "kl", "prior_success",
          "posterior_success", "critic_grad_norm")
"""Training metrics the result traces per iteration (means over instances)."""
PERIODIC = ("train_success", "test_success", "train_success_mean_actions",
            "test_success_mean_actions", "train_paper_return", "train_paper_success")
"""A periodic evaluation's values in the metrics row (per instance)."""
FINAL = ("final_train_success", "final_test_success", "final_train_success_mean_actions",
         "final_test_success_mean_actions", "final_train_success_trajectory",
         "final_test_success_trajectory", "final_train_paper_return",
         "final_train_paper_success")
"""The final evaluation's values in the last metrics row (per instance)."""


@dataclasses.dataclass(frozen=True)
class EvalSpec:
    """How a run is evaluated (``LearnerEvaluation``)."""

    adapt_steps: int = 100
    """Cumulative adaptation steps within which a trial must succeed."""
    trials: int = 20
    """Trials per task of the single-transition and trajectory-based evaluations."""
    eval_every: int = 0
    """Also evaluate every this many iterations before the last (0: only after it)."""
    select_by: str = "paper"
    """What chooses the best snapshot on the training tasks: 'paper' (the paper test's
    average return) or 'single' (single-transition success within ``adapt_steps``)."""
    paper_trials: int = 10
    paper_trajectories: int = 10
    """The paper test's trials per task and trajectories per trial."""

    def __post_init__(self):
        for name in ("adapt_steps", "trials", "paper_trials", "paper_trajectories"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not isinstance(self.eval_every, int) or self.eval_every < 0:
            raise ValueError(f"eval_every must be an integer >= 0, got {self.eval_every!r}")
        if self.select_by not in SELECT_BY:
            raise ValueError(f"select_by must be one of {SELECT_BY}, got {self.select_by!r}")


EVAL_PRESETS = {
    # The record's: 20 trials per task, the paper test at its 10 × 10.
    "paper": EvalSpec(),
    # A CPU's: the env steps of 20 trials per task took 22 of a smoke run's 27 minutes on 2
    # busy cores; 2 trials, as the per-iteration evaluation had before.
    "smoke": EvalSpec(trials=2, paper_trials=2, paper_trajectories=2),
}
"""The evaluation each ``PearlConfig`` preset runs by default (``eval_preset``)."""


def eval_preset(name: str, **overrides) -> EvalSpec:
    """The evaluation of preset ``name`` with field overrides (unknown names: the record's)."""
    return dataclasses.replace(EVAL_PRESETS.get(name, EvalSpec()), **overrides)


def spec_record(spec: EvalSpec, test_tasks: int) -> dict[str, Any]:
    """The evaluation's settings as a run dir records them (a resume with others is refused:
    they choose the best snapshot and make the history)."""
    return {**dataclasses.asdict(spec), "test_tasks": int(test_tasks)}


class Final(NamedTuple):
    """What ``LearnerEvaluation.final`` returns."""

    fields: dict[str, Any]
    """The result's evaluation numbers (JSON values; per-seed lists)."""
    best: Any
    """The run's ``BestSnapshot``, the final params offered to it (what to export)."""


class LearnerEvaluation:
    """``loop.run``'s evaluator of a result run, then its final numbers (``final``).

    Host-side; it keeps the compiled evaluation functions of the trainer ``loop.run`` gives
    it, so the final evaluation reuses them, and the last iteration's final evaluation.
    """

    def __init__(self, train_tasks, test_tasks, spec: EvalSpec, iterations: int, seed: int,
                 say: Callable[[str], None] | None = None):
        """Args:
          train_tasks: (train tasks, 3), the run's training tasks.
          test_tasks: (test tasks, 3), held-out tasks of the training distribution.
          spec: the evaluation's sizes and selection.
          iterations: the run's last iteration (``config.iterations``).
          seed: the run's ``config.seed`` (the paper test's keys).
          say: told a line before each evaluation (the first of each kind compiles).
        """
        self.train_tasks = np.asarray(train_tasks)
        self.test_tasks = np.asarray(test_tasks)
        self.spec, self.iterations, self.seed = spec, iterations, seed
        self.say = say or (lambda line: None)
        self.fns = None
        self.instances = None
        self.final_values = None  # (iteration, values, seconds) of the final evaluation

    def record(self) -> dict[str, Any]:
        """This evaluation's settings (``spec_record``), for the run dir's config.json."""
        return spec_record(self.spec, len(self.test_tasks))

    def __call__(self, trainer, instances: int | None) -> Evaluator:
        """Compile-ready evaluation functions of ``trainer``; the Evaluator for ``loop.run``."""
        spec, count = self.spec, instances or 1
        self.instances, self.final_values = instances, None

        def success(params, tasks, key, deterministic, mode="single"):
            result = adapt(trainer, params, tasks, key, spec.adapt_steps, mode, spec.trials,
                           deterministic)
            per_task = (result.first_success <= spec.adapt_steps).reshape(tasks.shape[0], -1)
            return jnp.mean(per_task, axis=1)  # (tasks,)

        paper = paper_selection(self.train_tasks, count, trials=spec.paper_trials,
                                trajectories=spec.paper_trajectories, seed=self.seed)
        self.fns = {
            "single": jax.jit(jax.vmap(success, in_axes=(0, None, 0, None))),
            "trajectory": jax.jit(jax.vmap(
                lambda p, t, k: success(p, t, k, False, "trajectory"), in_axes=(0, None, 0))),
            "paper": paper(trainer, count).evaluate,
        }
        return Evaluator(self._evaluate, "score")

    # --- evaluations (params with a leading instance axis; per-task arrays) ------------
    def success(self, params, keys, deterministic: bool = False):
        """Single-transition success (instances, tasks) on the training and the test tasks."""
        per_task = np.asarray(self.fns["single"](params, self._all_tasks(), keys,
                                                 jnp.asarray(deterministic)))
        return per_task[:, :len(self.train_tasks)], per_task[:, len(self.train_tasks):]

    def trajectory(self, params, keys):
        """As ``success``, with trajectory-based adaptation."""
        per_task = np.asarray(self.fns["trajectory"](params, self._all_tasks(), keys))
        return per_task[:, :len(self.train_tasks)], per_task[:, len(self.train_tasks):]

    def paper(self, params, iteration: int):
        """The paper's test on the training tasks per instance: (average return, success)."""
        values = self.fns["paper"](params, iteration, False)
        return values["paper_return"], values["paper_success"]

    def _all_tasks(self):
        return jnp.asarray(np.concatenate([self.train_tasks, self.test_tasks]))

    def _keys(self, base: int):
        return jax.random.split(jax.random.PRNGKey(base), self.instances or 1)

    def _batched(self, tree):
        """A one-instance run's tree with the instance axis the evaluations take."""
        return tree if self.instances else jax.tree.map(lambda x: jnp.asarray(x)[None], tree)

    def _row(self, values: dict) -> dict:
        """Values for the metrics row: per instance, or one float for a one-instance run."""
        return {k: (np.asarray(v) if self.instances else float(np.asarray(v)[0]))
                for k, v in values.items()}

    def _score(self, train_success, paper_return):
        return paper_return if self.spec.select_by == "paper" else train_success

    def _evaluate(self, params, done: int, last: bool):
        """``loop.run``'s evaluation after iteration ``done``: periodic (every
        ``eval_every`` before the last), final (the last, or the time cap's stop)."""
        every = self.spec.eval_every
        periodic = bool(every) and done % every == 0 and done < self.iterations
        if not (periodic or last):
            return None
        batch = self._batched(params)
        values, scores = {}, []
        self.say(f"evaluating iteration {done}: " + " and ".join(
            ["periodic"] * periodic + ["final"] * last) + " ...")
        if periodic:
            k = self._keys(PERIODIC_KEY + done - 1)
            tr, te = (x.mean(1) for x in self.success(batch, k))
            tr_d, te_d = (x.mean(1) for x in self.success(batch, k, True))
            paper_return, paper_success = self.paper(batch, done)
            values.update(zip(PERIODIC, (tr, te, tr_d, te_d, paper_return, paper_success)))
            scores.append(self._score(tr, paper_return))
        if last:
            t0 = time.perf_counter()
            final = self._final_values(batch, done)
            self.final_values = (done, final, time.perf_counter() - t0)
            values.update({k: final[k].mean(1) if final[k].ndim == 2 else final[k]
                           for k in FINAL})
            scores.append(self._score(final["final_train_success"].mean(1),
                                      final["final_train_paper_return"]))
        # A stop on a periodic iteration offers both scores of the same params: their max.
        values["score"] = np.max(np.stack(scores), axis=0)
        return self._row(values)

    def _final_values(self, batch, done: int) -> dict[str, np.ndarray]:
        """The final evaluation of params ``batch`` after iteration ``done`` (per task where
        the result keeps it)."""
        k = self._keys(FINAL_KEY)
        self.say("  single-transition, actions sampled and the policy's mean ...")
        train, test = self.success(batch, k)
        train_mean, test_mean = self.success(batch, k, True)
        self.say("  trajectory-based ...")
        train_traj, test_traj = (x.mean(1) for x in self.trajectory(batch, k))
        self.say("  the paper's test on the training tasks ...")
        paper_return, paper_success = self.paper(batch, done)
        return dict(zip(FINAL, (train, test, train_mean, test_mean, train_traj, test_traj,
                                np.asarray(paper_return), np.asarray(paper_success))))

    def final(self, run: RunResult) -> Final:
        """The result's evaluation numbers of a finished ``run`` (this evaluator's).

        The final evaluation is the last iteration's (evaluated afresh if this process
        trained nothing: a resume of a finished run); the best snapshot, the final params
        offered to it, is evaluated with new keys."""
        if self.fns is None:
            raise ValueError("final needs a run that this evaluator evaluated (loop.run's "
                             "evaluator=)")
        t0 = time.perf_counter()
        state, done, best = run.state, run.done, copy.copy(run.best)
        in_loop = self.final_values is not None and self.final_values[0] == done
        if in_loop:
            final, final_s = self.final_values[1], self.final_values[2]
        else:
            self.say(f"evaluating iteration {done}: final ...")
            final = self._final_values(self._batched(state.params), done)
            score = self._score(final["final_train_success"].mean(1),
                                final["final_train_paper_return"])
            best.offer(Snapshot(state.params, state.env_steps, state.grad_steps),
                       score if self.instances else score[0], done)
            final_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        self.say("evaluating the best snapshot ...")
        k = self._keys(BEST_KEY)
        best_params = self._batched(best.params)
        best_train, best_test = (x.mean(1) for x in self.success(best_params, k))
        best_train_traj, best_test_traj = (x.mean(1) for x in self.trajectory(best_params, k))
        spec = self.spec
        per_seed = lambda x: np.atleast_1d(np.asarray(x)).tolist()
        fields = {
            "adapt_steps": spec.adapt_steps,
            "trials_per_task": spec.trials,
            "eval_s": final_s + time.perf_counter() - t1,
            "eval_during_training_s": run.eval_s - (final_s if in_loop else 0.0),
            "train_success_per_seed": final["final_train_success"].mean(1).tolist(),
            "test_success_per_seed": final["final_test_success"].mean(1).tolist(),
            "actions": "sampled from the policy (the *_mean_actions fields: its mean)",
            "train_success_per_seed_mean_actions":
                final["final_train_success_mean_actions"].mean(1).tolist(),
            "test_success_per_seed_mean_actions":
                final["final_test_success_mean_actions"].mean(1).tolist(),
            "train_success_per_seed_trajectory": final["final_train_success_trajectory"].tolist(),
            "test_success_per_seed_trajectory": final["final_test_success_trajectory"].tolist(),
            "final_train_paper_return_per_seed": final["final_train_paper_return"].tolist(),
            "final_train_paper_success_per_seed": final["final_train_paper_success"].tolist(),
            "paper_test": {"tasks": "training", "trials": spec.paper_trials,
                           "trajectories": spec.paper_trajectories},
            "best_selected_by": spec.select_by,
            "best_iteration_per_seed": per_seed(best.iteration),
            "best_selection_score_per_seed": per_seed(best.score),
            "best_train_success_per_seed": best_train.tolist(),
            "best_test_success_per_seed": best_test.tolist(),
            "best_train_success_per_seed_trajectory": best_train_traj.tolist(),
            "best_test_success_per_seed_trajectory": best_test_traj.tolist(),
            "best_note": "best snapshot: per seed the evaluation (every eval_every "
                         "iterations and the final) with the highest score on the training "
                         "tasks — " + ("the paper's test, average return per trajectory of "
                                       "trajectory-based adaptation" if spec.select_by ==
                                       "paper" else "single-transition success within "
                                       "adapt_steps") +
                         " (test tasks never choose it); its success re-evaluated with new keys",
            "train_success_per_task": final["final_train_success"].tolist(),
            "test_success_per_task": final["final_test_success"].tolist(),
        }
        return Final(fields, best)


def trace_value(row, name):
    """A row's metric as the trace keeps it: the mean over instances (None: not measured), in
    float32 as the metrics are, so rows read back from metrics.csv give the same means."""
    return float(np.mean(np.asarray(row[name], np.float32))) if name in row else None


def history_entry(row, train_seconds: float) -> dict[str, Any]:
    """One periodic evaluation of the history, from its metrics row."""
    return {"iteration": int(row["iteration"]), "env_steps": int(row["env_steps"]),
            "train_seconds": train_seconds,
            **{k: np.atleast_1d(np.asarray(row[k])).tolist() for k in PERIODIC}}


def rows_summary(rows) -> dict[str, Any]:
    """The periodic evaluations (``history``, each with the training seconds up to it) and
    the traced metrics (``trace``) of a run's rows (``RunResult.rows``, ``Progress.rows``)."""
    history, seconds = [], 0.0
    for r in rows:
        seconds += r["iteration_s"]
        if PERIODIC[0] in r:
            history.append(history_entry(r, seconds))
    return {"history": history,
            "trace": {k: [trace_value(r, k) for r in rows] for k in TRACED}}


def run_summary(run: RunResult) -> dict[str, Any]:
    """A run's iterations, timings, step counts and rates (all instances), periodic
    evaluations (``history``) and traced metrics (``trace``), the whole run's: a resume's
    earlier rows come from its metrics.csv (compile_s: this process's)."""
    instances = int(np.size(run.state.env_steps))
    env_steps = int(np.asarray(run.state.env_steps).reshape(-1)[0]) * instances
    grad_steps = int(np.asarray(run.state.grad_steps).reshape(-1)[0]) * instances
    return {
        "iterations_done": run.done,
        "stopped_by_time_cap": run.capped,
        "seeds": instances,
        "compile_s": run.compile_s,
        "train_s": run.train_s,
        "env_steps_all_seeds": env_steps,
        "grad_steps_all_seeds": grad_steps,
        # the whole run's steps over its training seconds (None: no iteration was trained)
        "env_steps_per_s": env_steps / run.train_s if run.train_s else None,
        "grad_steps_per_s": grad_steps / run.train_s if run.train_s else None,
        **rows_summary(run.rows),
    }
