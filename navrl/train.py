"""The training loop: collect → update → evaluate → checkpoint → log, resumable bit for bit.

A run's training is a pure function of its config and seed: :func:`train` started from a
checkpoint continues exactly as the uninterrupted run would have — same weights, same
metrics, same evaluations — because the checkpoint holds the learner's full state (weights,
targets, optimizers, replay, n-step buffers, generators, counters), the simulator's full
state (poses, layouts, generators), the loop's counters and metric windows, and the
process-wide generators. Only wall-clock metrics (``time/*``) differ between runs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from navrl.checkpoints import (
    Learner,
    decode,
    encode,
    make_learner,
    policy_weights,
    run_config,
    to_arrays,
    to_tensors,
)
from navrl.config import MAX_ENVS
from navrl.errors import NavrlError
from navrl.evaluate import EvalResult, EvaluationStopped, Evaluator, train_seed, validation_block_seed
from navrl.finetune import start_from_source
from navrl.learners.mirror import Mirror
from navrl.learners.registry import algorithm
from navrl.learners.state import global_rng_state, set_global_rng_state
from navrl.sim.robot import mirror_symmetry
from navrl.sim.tasks import make_vec_env
from navrl.stopping import StopFlag
from navrl.store import LEASE_RENEW_S, Checkpoint, Run, Store

MAX_STAGE_WINDOW = 100
"""Validation results of a stage kept for its promotion rule (its window is at most this)."""


def greedy_policy(learner: Learner) -> Callable[[np.ndarray], np.ndarray]:
    """The deterministic policy evaluations use: argmax Q, the actor's action, or a planner's
    (which is told when a robot starts an episode)."""

    def policy(obs: np.ndarray) -> np.ndarray:
        return learner.act(obs, explore=False)

    if hasattr(learner, "episode_started"):
        policy.episode_started = learner.episode_started  # type: ignore[attr-defined]
    return policy


# -- the loop's own state -----------------------------------------------------------------


@dataclass
class Window:
    """Sums of what happened since the last metrics row (a window of log_every steps)."""

    episodes: int = 0
    returns: float = 0.0
    lengths: float = 0.0
    outcomes: dict[str, int] = field(default_factory=lambda: {"success": 0, "collision": 0, "timeout": 0})
    updates: int = 0
    diagnostics: dict[str, float] = field(default_factory=dict)
    world_outcomes: dict[str, dict[str, int]] = field(default_factory=dict)
    """In a mix of worlds: the outcomes of the episodes of each world."""

    def add_diagnostics(self, diag: dict[str, float]) -> None:
        if not diag:
            return
        bad = next((key for key, value in diag.items() if not math.isfinite(value)), None)
        if bad is not None:
            raise Diverged(bad, diag[bad])
        self.updates += 1
        for key, value in diag.items():
            self.diagnostics[key] = self.diagnostics.get(key, 0.0) + value

    def rows(self) -> dict[str, float]:
        out: dict[str, float] = {}
        if self.episodes:
            out["train/episodes"] = float(self.episodes)
            out["train/episode_return"] = self.returns / self.episodes
            out["train/episode_length"] = self.lengths / self.episodes
            for outcome, count in self.outcomes.items():
                out[f"train/{outcome}_rate"] = count / self.episodes
        for world, outcomes in self.world_outcomes.items():
            episodes = sum(outcomes.values())
            out[f"train/{world}/episodes"] = float(episodes)
            for outcome, count in outcomes.items():
                out[f"train/{world}/{outcome}_rate"] = count / episodes
        for key, total in self.diagnostics.items():
            out[f"learner/{key}"] = total / self.updates
        return out

    def state(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes,
            "returns": self.returns,
            "lengths": self.lengths,
            "outcomes": dict(self.outcomes),
            "updates": self.updates,
            "diagnostics": dict(self.diagnostics),
            "world_outcomes": {world: dict(outcomes) for world, outcomes in self.world_outcomes.items()},
        }


class Diverged(Exception):
    """A learner diagnostic (loss, Q-values, |TD error|) became NaN or infinite."""

    def __init__(self, key: str, value: float) -> None:
        super().__init__(f"learner/{key} became {value}")
        self.key, self.value = key, value


@dataclass
class LoopState:
    """Counters of the loop that are not the learner's or the env's."""

    step: int = 0
    episodes: int = 0
    next_log: int = 0
    next_eval: int = 0
    next_checkpoint: int = 0
    best: tuple[float, float] = (-math.inf, -math.inf)
    """(success rate, mean return) of the best evaluation so far."""
    last_eval_step: int = -1
    last_success: float | None = None
    recent_success: list[float] = field(default_factory=list)
    """Validation success rates of the last stop_window periodic evaluations, oldest first."""
    evaluations: int = 0
    """Periodic evaluations run so far: the next one drives validation block number this."""
    window: Window = field(default_factory=Window)
    episode_return_N: np.ndarray = field(default_factory=lambda: np.zeros(0))
    episode_length_N: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    stage: int = 0
    """The curriculum stage being trained (0 without a curriculum)."""
    stage_start: int = 0
    """The step the stage began at."""
    stage_success: list[float] = field(default_factory=list)
    """Validation success rates of the stage's periodic evaluations, oldest first."""
    promote: bool = False
    """The stage's rule is met: the next step is its last, then the next stage begins."""

    def state(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "episodes": self.episodes,
            "next_log": self.next_log,
            "next_eval": self.next_eval,
            "next_checkpoint": self.next_checkpoint,
            "best": list(self.best),
            "last_eval_step": self.last_eval_step,
            "last_success": self.last_success,
            "recent_success": list(self.recent_success),
            "evaluations": self.evaluations,
            "window": self.window.state(),
            "episode_return_N": self.episode_return_N.copy(),
            "episode_length_N": self.episode_length_N.copy(),
            "stage": self.stage,
            "stage_start": self.stage_start,
            "stage_success": list(self.stage_success),
            "promote": self.promote,
        }

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> LoopState:
        w = s["window"]
        return cls(
            step=int(s["step"]),
            episodes=int(s["episodes"]),
            next_log=int(s["next_log"]),
            next_eval=int(s["next_eval"]),
            next_checkpoint=int(s["next_checkpoint"]),
            best=(float(s["best"][0]), float(s["best"][1])),
            last_eval_step=int(s["last_eval_step"]),
            last_success=s["last_success"],
            recent_success=[float(v) for v in s.get("recent_success", [])],
            evaluations=int(s.get("evaluations", 0)),
            window=Window(
                episodes=int(w["episodes"]),
                returns=float(w["returns"]),
                lengths=float(w["lengths"]),
                outcomes={k: int(v) for k, v in w["outcomes"].items()},
                updates=int(w["updates"]),
                diagnostics={k: float(v) for k, v in w["diagnostics"].items()},
                world_outcomes={
                    world: {k: int(v) for k, v in outcomes.items()}
                    for world, outcomes in w.get("world_outcomes", {}).items()
                },
            ),
            episode_return_N=np.asarray(s["episode_return_N"], dtype=np.float64),
            episode_length_N=np.asarray(s["episode_length_N"], dtype=np.int64),
            stage=int(s.get("stage", 0)),
            stage_start=int(s.get("stage_start", 0)),
            stage_success=[float(v) for v in s.get("stage_success", [])],
            promote=bool(s.get("promote", False)),
        )


# -- progress ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Progress:
    """What the CLI shows while training."""

    step: int
    total: int
    episodes: int
    sps: float
    last_success: float | None
    stage: str | None = None
    """The curriculum stage as "k/K" (None without a curriculum)."""


@dataclass(frozen=True)
class TrainResult:
    run_id: int
    status: str
    step: int
    evaluation: EvalResult | None
    wall_s: float
    stopped_early: bool = False
    """The stopping rule (train.stop_at_success) ended the run before its planned steps."""


# -- the loop ---------------------------------------------------------------------------


class Trainer:
    """Trains one stored run from where its latest checkpoint left it (or from scratch)."""

    def __init__(self, store: Store, run: Run, *, on_progress: Callable[[Progress], None] | None = None):
        self.store = store
        self.run = run
        self.cfg = run_config(run)
        self.on_progress = on_progress
        torch.set_num_threads(self.cfg.train.torch_threads)
        self.algorithm = algorithm(self.cfg.algo)
        self.stages = len(self.cfg.train.curriculum)
        self.env = make_vec_env(self._task(0), 1 if self.algorithm.plans else self.cfg.train.envs)
        mirror = Mirror(**mirror_symmetry(self.cfg.sim)) if self.cfg.train.mirror else None
        self.learner = make_learner(
            self.cfg, self.env.single_observation_space, self.env.single_action_space, mirror=mirror
        )
        self.evaluator = Evaluator(self._task(0))
        self.loop = LoopState()
        self.obs = np.zeros(0)
        self._logger = store.metric_logger(run.id, flush_every=5000)
        self._saved_step = -1
        """The step of the last checkpoint this trainer saved."""

    # -- state --------------------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        return {
            "format": "navrl-train-1",
            "learner": self.learner.state(),
            "env": to_tensors(self.env.state()),
            "loop": to_tensors(self.loop.state()),
            "rng": global_rng_state(),
        }

    def load(self, checkpoint: Checkpoint) -> None:
        state = decode(self.store.load_checkpoint(checkpoint, "state"), "training state")
        if state.get("format") != "navrl-train-1":
            raise NavrlError(f"checkpoint {checkpoint.id} is not a navrl training state")
        self.learner.load_state(state["learner"])
        self.loop = LoopState.from_state(to_arrays(state["loop"]))
        if self.loop.stage:  # the engine of the stage the checkpoint was in
            self._build_stage(self.loop.stage)
        self.obs = self.env.load_state(to_arrays(state["env"]))
        set_global_rng_state(state["rng"])
        self._saved_step = checkpoint.step

    def start_fresh(self) -> None:
        cfg = self.cfg.train
        start_from_source(self.store, self.cfg, self.learner)  # fine-tuning: another run's weights
        self.obs, _ = self.env.reset(seed=train_seed(cfg.seed))
        n = cfg.envs
        self.loop = LoopState(
            next_log=cfg.log_every,
            next_eval=cfg.eval_every,
            next_checkpoint=cfg.checkpoint_every,
            episode_return_N=np.zeros(n),
            episode_length_N=np.zeros(n, dtype=np.int64),
        )

    # -- the curriculum ------------------------------------------------------------------------

    def _task(self, stage: int):
        """The task settings of curriculum stage ``stage`` (the run's task without a curriculum)."""
        return self.cfg.stage_task(stage) if self.stages else self.cfg.task

    def _build_stage(self, stage: int) -> None:
        """The engine and the evaluator of stage ``stage`` in place of the current ones."""
        self.env.close()
        self.evaluator.close()
        self.env = make_vec_env(self._task(stage), self.cfg.train.envs)
        self.evaluator = Evaluator(self._task(stage))

    def _final_stage(self) -> bool:
        return self.loop.stage >= self.stages - 1

    def _enter_next_stage(self) -> None:
        """Promotion: the next stage's engine, its robots seeded apart from every earlier stage's."""
        loop = self.loop
        loop.stage += 1
        loop.stage_start, loop.stage_success, loop.promote = loop.step, [], False
        loop.recent_success = []  # the stopping rule pools the last stage's evaluations only
        self._build_stage(loop.stage)
        self.obs, _ = self.env.reset(seed=train_seed(self.cfg.train.seed) + loop.stage * MAX_ENVS)
        loop.episode_return_N[:] = 0.0
        loop.episode_length_N[:] = 0

    def _check_promotion(self) -> None:
        """Set ``promote`` once the stage's rule is met: its step budget spent, or its validation
        success pooled over its last ``window`` evaluations at ``until_success``."""
        loop = self.loop
        if not self.stages or self._final_stage() or loop.promote:
            return
        stage = self.cfg.train.curriculum[loop.stage]
        spent = stage.max_steps is not None and loop.step - loop.stage_start >= stage.max_steps
        recent = loop.stage_success[-stage.window :]
        passed = (
            stage.until_success is not None
            and len(recent) >= stage.window
            and sum(recent) / len(recent) >= stage.until_success - 1e-9
        )
        loop.promote = spent or passed

    # -- pieces of the loop ---------------------------------------------------------------

    def _collect(self) -> None:
        """One env step of every robot, recorded in the learner and the episode counters; the
        last step of a curriculum stage cuts every episode (a truncation: the targets still
        bootstrap) and moves to the next stage."""
        loop, learner = self.loop, self.learner
        action = learner.act(self.obs, explore=True)
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        done = terminated | truncated
        final_obs = np.where(done[:, None], info["final_obs"], next_obs) if done.any() else next_obs
        cut = loop.promote
        learner.observe(self.obs, action, reward, final_obs, terminated, truncated | cut)
        self.obs = next_obs
        loop.step += len(reward)
        loop.episode_return_N += reward
        loop.episode_length_N += 1
        # Episodes that ended are counted, on the stage's last step too; the ones the stage cuts are not.
        for i in np.flatnonzero(done):
            w = loop.window
            w.episodes += 1
            w.returns += float(loop.episode_return_N[i])
            w.lengths += float(loop.episode_length_N[i])
            outcome = info["final_info"]["outcome"][i]
            w.outcomes[outcome] += 1
            if "world" in info["final_info"]:  # a mix of worlds: which one this episode was in
                world = self.env.sim.worlds[int(info["final_info"]["world"][i])].name
                counts = w.world_outcomes.setdefault(world, dict.fromkeys(w.outcomes, 0))
                counts[outcome] += 1
            loop.episodes += 1
            loop.episode_return_N[i] = 0.0
            loop.episode_length_N[i] = 0
        loop.window.add_diagnostics(learner.update())
        if cut:
            self._enter_next_stage()

    def _log_window(self, started: tuple[float, int]) -> None:
        loop = self.loop
        rows = loop.window.rows()
        wall, step0 = started
        elapsed = time.perf_counter() - wall
        rows["time/sps"] = (loop.step - step0) / elapsed if elapsed > 0 else 0.0
        rows["time/wall_s"] = elapsed
        if self.stages:
            rows["curriculum/stage"] = float(loop.stage + 1)
        self._logger.log(loop.step, rows)
        loop.window = Window()

    def _evaluate(self, stop: StopFlag | None = None) -> EvalResult:
        cfg = self.cfg.train
        result = self.evaluator.run(
            greedy_policy(self.learner),
            episodes=cfg.eval_episodes,
            seed=validation_block_seed(cfg.seed, self.loop.evaluations, cfg.eval_episodes),
            stop=None if stop is None else stop.__bool__,
        )
        loop = self.loop
        loop.evaluations += 1
        loop.last_eval_step = loop.step
        loop.last_success = result.rates["success"]
        loop.recent_success = [*loop.recent_success, loop.last_success][-cfg.stop_window :]
        loop.stage_success = [*loop.stage_success, loop.last_success][-MAX_STAGE_WINDOW:]
        rows = {f"eval/{k}": float(v) for k, v in result.summary().items() if isinstance(v, float)}
        for world, part in result.per_world.items():  # a mix of worlds: each world's figures too
            rows |= {f"eval/{world}/{k}": float(v) for k, v in part.summary().items() if isinstance(v, float)}
        self._logger.log(loop.step, rows)
        self._logger.flush()
        self.store.add_evaluation(self.run.id, step=loop.step, episodes=result.episodes, **result.summary())
        score = (result.rates["success"], result.mean_return)
        if score > loop.best and self._final_stage():  # the best policy for the run's own task
            loop.best = score
            self.store.save_checkpoint(
                self.run.id,
                step=loop.step,
                kind="best",
                state=None,
                weights=policy_weights(self.learner),
                eval_metrics={"success_rate": score[0], "mean_return": score[1]},
            )
        return result

    def _checkpoint(self, kind: str = "periodic") -> None:
        self._logger.flush()
        self.store.save_checkpoint(
            self.run.id,
            step=self.loop.step,
            kind=kind,
            state=encode(self.state()),
            weights=policy_weights(self.learner),
            keep_periodic=self.cfg.train.keep_checkpoints,
        )
        self._saved_step = self.loop.step
        self.store.update_run(self.run.id, steps_done=self.loop.step)

    # -- the loop ---------------------------------------------------------------------------

    def train(self, stop: StopFlag | None = None) -> TrainResult:
        """Train to the run's planned steps, or until ``stop`` is set (then checkpoint and stop)."""
        cfg = self.cfg.train
        total = self.run.steps_planned
        loop = self.loop
        started, first_step = time.perf_counter(), loop.step
        window_start = (started, loop.step)
        last_progress = 0.0
        result: EvalResult | None = None
        stopped_early = False
        self.run = self.store.update_status(self.run.id, "running")
        if self.algorithm.plans:
            return self._plan(started, stop)
        last_beat = started
        try:
            while loop.step < total:
                if stop:
                    if self._saved_step != loop.step:  # not just saved (Ctrl-C during a checkpoint)
                        self._checkpoint()
                    self.store.update_status(self.run.id, "interrupted", steps_done=loop.step)
                    return TrainResult(
                        self.run.id, "interrupted", loop.step, None, time.perf_counter() - started
                    )
                self._collect()
                if loop.step >= loop.next_log:
                    self._log_window(window_start)
                    window_start = (time.perf_counter(), loop.step)
                    loop.next_log += cfg.log_every
                if loop.step >= loop.next_eval:
                    result = self._evaluate()
                    loop.next_eval += cfg.eval_every
                    if self.validated():
                        stopped_early = True
                        break
                self._check_promotion()  # after the evaluation it may rest on, before the checkpoint
                if loop.step >= loop.next_checkpoint:
                    loop.next_checkpoint += cfg.checkpoint_every  # before: the checkpoint holds it
                    self._checkpoint()
                now = time.perf_counter()
                if now - last_beat > LEASE_RENEW_S:
                    self.store.heartbeat(self.run.id)  # raises if another process took the run
                    last_beat = now
                if self.on_progress and now - last_progress > 0.25:
                    last_progress = now
                    self.on_progress(self._progress(total, (started, first_step)))
            if loop.window.episodes or loop.window.updates:
                self._log_window(window_start)
            if loop.last_eval_step != loop.step:
                result = self._evaluate()
            self._checkpoint("final")
            if stopped_early:  # the plan is met: the policy is validated
                self.store.update_run(self.run.id, steps_planned=loop.step)
            self.store.update_status(self.run.id, "finished", steps_done=loop.step)
        except Diverged as exc:
            self._logger.flush()
            raise self._diverged(exc) from None
        except BaseException:
            self._logger.flush()
            raise
        if self.on_progress:
            self.on_progress(self._progress(loop.step, (started, first_step)))
        wall_s = time.perf_counter() - started
        return TrainResult(self.run.id, "finished", loop.step, result, wall_s, stopped_early=stopped_early)

    def _plan(self, started: float, stop: StopFlag | None) -> TrainResult:
        """A planner's training: optimise, log the cost after every accepted iteration (as step =
        that iteration), store the plan as the final checkpoint, evaluate it on the validation
        episodes. A planner's run counts iterations as its steps. ``stop`` set before the plan
        is stored interrupts the run with nothing kept (`navrl resume` plans again)."""
        loop = self.loop
        try:
            result = self.learner.plan()
            if stop:
                raise EvaluationStopped
            planning_s = time.perf_counter() - started
            for iteration, cost in zip(result.cost_iterations, result.costs, strict=True):
                self._logger.log(iteration, {"plan/cost": cost})
            loop.step = result.iterations
            self._logger.log(
                loop.step,
                {
                    "plan/iterations": float(result.iterations),
                    "plan/converged": float(result.converged),
                    "time/wall_s": planning_s,  # the training time of a planner: its planning
                },
            )
            evaluation = self._evaluate(stop)
            self._checkpoint("final")
            self.store.update_run(self.run.id, steps_planned=loop.step)
            self.store.update_status(self.run.id, "finished", steps_done=loop.step)
        except EvaluationStopped:
            self._logger.flush()
            self.store.update_status(self.run.id, "interrupted", steps_done=0)
            return TrainResult(self.run.id, "interrupted", 0, None, time.perf_counter() - started)
        except BaseException:
            self._logger.flush()
            raise
        if self.on_progress:
            self.on_progress(Progress(loop.step, loop.step, 0, 0.0, loop.last_success))
        return TrainResult(self.run.id, "finished", loop.step, evaluation, time.perf_counter() - started)

    def _diverged(self, exc: Diverged) -> NavrlError:
        """Mark the run failed with a note saying why; the error to show."""
        step, run = self.loop.step, self.run
        note = f"diverged at step {step:,}: {exc}"
        latest = self.store.latest_checkpoint(run.id)
        self.store.update_run(run.id, notes=f"{run.notes}\n{note}" if run.notes else note)
        self.store.update_status(run.id, "failed")
        lr = algorithm(self.cfg.algo).step_size_keys
        kept = (
            "no checkpoint was saved"
            if latest is None
            else f"checkpoints up to step {latest.step:,} are kept"
        )
        return NavrlError(
            f"run {run.id} ({run.name}) stopped at step {step:,}: {exc} — the learner diverged "
            f"(a lower {lr} usually helps); the run is marked failed, {kept}"
        )

    def validated(self) -> bool:
        """The stopping rule: the validation success pooled over the last ``train.stop_window``
        periodic evaluations (all of the same size) reaches ``train.stop_at_success``."""
        cfg, recent = self.cfg.train, self.loop.recent_success
        if cfg.stop_at_success is None or len(recent) < cfg.stop_window or not self._final_stage():
            return False
        return sum(recent) / len(recent) >= cfg.stop_at_success - 1e-9

    def _progress(self, total: int, window_start: tuple[float, int]) -> Progress:
        wall, step0 = window_start
        elapsed = time.perf_counter() - wall
        sps = (self.loop.step - step0) / elapsed if elapsed > 0 else 0.0
        stage = f"{self.loop.stage + 1}/{self.stages}" if self.stages else None
        return Progress(self.loop.step, total, self.loop.episodes, sps, self.loop.last_success, stage)

    def close(self) -> None:
        self.env.close()
        self.evaluator.close()
