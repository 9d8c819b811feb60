"""The evaluation protocol: a policy on fixed, seeded episodes, and the numbers it earns.

Episode k of an evaluation with eval seed ``s`` is the episode a fresh robot generator
seeded with ``s + k`` draws: its layout, start, goal and sensor noise. Three disjoint seed
ranges keep the episodes apart: training robot ``i`` of a run with seed ``r`` is seeded
``r · TRAIN_SEEDS_PER_RUN + i`` (below 10⁹); `navrl eval --seed e` uses ``10⁹ + e + k``
(the test episodes); the periodic evaluations during training, which pick the best
checkpoint, use ``2·10⁹ + r · 1000 + k`` (validation episodes), each the next block of them
(:func:`validation_block_seed`). Episodes run in parallel on
a VecNavEnv-style NavSim; which tile runs which episode is fixed by the schedule, so an
evaluation is reproducible bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np
from gymnasium.utils import seeding

from navrl.config import OUTCOMES, VALIDATION_SEEDS_PER_RUN, RandomizeConfig, SimConfig
from navrl.errors import NavrlError
from navrl.sim.env import NavSim
from navrl.sim.tasks import TaskConfig, action_space, make_sim
from navrl.sim.worlds import get_world
from navrl.store import EpisodeResult, StoreError

if TYPE_CHECKING:
    from navrl.checkpoints import Learner
    from navrl.config import RunConfig
    from navrl.store import Checkpoint, Run

EVAL_SEED_OFFSET = 1_000_000_000
"""Evaluation seeds (`navrl eval --seed s`: s + this) are offset by this from the user's --seed."""
VALIDATION_SEED_OFFSET = 2_000_000_000
"""Periodic evaluations during training use seeds from here (validation episodes), so the
checkpoint chosen as best was never picked on the episodes `navrl eval` reports."""
TRAIN_SEEDS_PER_RUN = 10_000
"""Training robot i of a run seeded r uses env seed r * TRAIN_SEEDS_PER_RUN + i."""
EVAL_PARALLEL_ROBOTS = 16
"""Robots that run evaluation episodes side by side."""
Z_95 = 1.959963984540054
"""The standard normal quantile for a two-sided 95% interval."""
TASK_METRICS = {
    "time_to_upright_s": "time to the first upright pole (s), over the episodes that got there",
    "mean_abs_force_n": "mean |force| on the cart over the episode (N)",
}
"""The figures of an episode that only some task has (the engine's ``info`` keys), described."""


class EvaluationStopped(Exception):
    """An evaluation given up when its ``stop`` asked (Ctrl-C while a planner's run validates)."""


class PolicyOutput(NamedTuple):
    """What a policy may return instead of bare actions: the actions and per-robot extras
    (name -> (N, K) array, e.g. ``q_values``) that an :class:`EpisodeObserver` sees."""

    actions: np.ndarray
    extras: dict[str, np.ndarray]


Policy = Callable[[np.ndarray], np.ndarray | PolicyOutput]
"""Maps observations (N, O) to env actions for N robots (or a PolicyOutput with extras)."""


class EpisodeObserver(Protocol):
    """Watches the episodes of :func:`evaluate_policy` as they run (to record or draw them).

    Calls are per robot of the NavSim that runs episode ``episode``: after its reset, after
    each step (its pose, scan and command are then the step's result), and when it ends.
    """

    def episode_started(self, episode: int, seed: int, sim: NavSim, robot: int) -> None: ...

    def stepped(
        self, episode: int, sim: NavSim, robot: int, action: Any, extras: dict[str, np.ndarray], reward: float
    ) -> None: ...

    def episode_ended(
        self, episode: int, outcome: str, episode_return: float, path_length_m: float
    ) -> None: ...


def eval_seed(seed: int) -> int:
    """The first env seed of an evaluation requested with ``--seed seed``."""
    return EVAL_SEED_OFFSET + seed


def validation_seed(seed: int) -> int:
    """The first env seed of the periodic evaluations of a run with ``seed``."""
    return VALIDATION_SEED_OFFSET + seed * VALIDATION_SEEDS_PER_RUN


def validation_block_seed(seed: int, evaluation: int, episodes: int) -> int:
    """The first env seed of periodic evaluation number ``evaluation`` (0, 1, ...) of ``episodes``
    episodes in a run with ``seed``: each evaluation drives the next block of the run's validation
    episodes, so evaluations in a row never share an episode (the blocks cycle once the run's
    VALIDATION_SEEDS_PER_RUN are used up)."""
    blocks = VALIDATION_SEEDS_PER_RUN // episodes
    return validation_seed(seed) + (evaluation % blocks) * episodes


def train_seed(seed: int) -> int:
    """The env seed of training robot 0 of a run with ``seed``."""
    return seed * TRAIN_SEEDS_PER_RUN


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial rate (exact coverage near 0 and 1, unlike ±1.96 SE)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # At 0 and n the bound is exactly 0 or 1; the formula leaves rounding residue there.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


@dataclass(frozen=True)
class EvalResult:
    """The episodes of one evaluation and their summary."""

    world: str
    eval_seed: int
    deterministic: bool
    episodes: list[EpisodeResult]
    episode_metrics: list[dict[str, float]] = field(default_factory=list)
    """Per episode, the figures only its task has (:data:`TASK_METRICS`); empty for navigation."""
    policy_metrics: dict[str, float] = field(default_factory=dict)
    """Figures of the policy itself over the evaluation (a planner's time per control step)."""
    per_world: dict[str, EvalResult] = field(default_factory=dict)
    """In a mix of worlds: each world's own evaluation (``episodes`` holds them all, pooled)."""
    rates: dict[str, float] = field(init=False)
    intervals: dict[str, tuple[float, float]] = field(init=False)

    def __post_init__(self) -> None:
        n = len(self.episodes)
        counts = {o: sum(e.outcome == o for e in self.episodes) for o in OUTCOMES}
        object.__setattr__(self, "rates", {o: counts[o] / n for o in OUTCOMES})
        object.__setattr__(self, "intervals", {o: wilson_interval(counts[o], n) for o in OUTCOMES})

    @property
    def task_metrics(self) -> dict[str, float]:
        """The mean of each task metric over the episodes that have it (NaN: none has)."""
        out: dict[str, float] = {}
        for name in TASK_METRICS:
            values = [m[name] for m in self.episode_metrics if name in m and math.isfinite(m[name])]
            if any(name in m for m in self.episode_metrics):
                out[name] = float(np.mean(values)) if values else math.nan
        return {**out, **self.policy_metrics}

    @property
    def mean_return(self) -> float:
        return float(np.mean([e.episode_return for e in self.episodes]))

    @property
    def mean_steps(self) -> float:
        return float(np.mean([e.steps for e in self.episodes]))

    @property
    def mean_path_length_m(self) -> float:
        return float(np.mean([e.path_length_m for e in self.episodes]))

    @property
    def spl(self) -> float:
        """Success weighted by path length: mean of S · l / max(p, l), l the straight-line
        start-goal distance (a lower bound of the shortest path, so SPL is understated where
        obstacles force detours)."""
        terms = [
            (e.outcome == "success") * e.optimal_distance_m / max(e.path_length_m, e.optimal_distance_m)
            for e in self.episodes
        ]
        return float(np.mean(terms))

    def summary(self) -> dict[str, Any]:
        """The figures the store keeps (keyword arguments of Store.add_evaluation)."""
        return {
            "world": self.world,
            "eval_seed": self.eval_seed,
            "deterministic": self.deterministic,
            "success_rate": self.rates["success"],
            "collision_rate": self.rates["collision"],
            "timeout_rate": self.rates["timeout"],
            "mean_return": self.mean_return,
            "mean_steps": self.mean_steps,
            "mean_path_length_m": self.mean_path_length_m,
            "spl": self.spl,
            **({"task_metrics": self.task_metrics} if self.task_metrics else {}),
        }

    def to_dict(self) -> dict[str, Any]:
        """Summary, 95% intervals and episode count as plain data (for --json; a task metric
        no episode reached is null)."""
        summary = self.summary()
        if "task_metrics" in summary:
            summary["task_metrics"] = {
                k: None if math.isnan(v) else v for k, v in summary["task_metrics"].items()
            }
        return {
            **summary,
            "episodes": len(self.episodes),
            "ci95": {f"{o}_rate": list(self.intervals[o]) for o in OUTCOMES},
            **({"per_world": {w: r.to_dict() for w, r in self.per_world.items()}} if self.per_world else {}),
        }


def evaluate_policy(
    policy: Policy,
    sim_config: TaskConfig,
    *,
    episodes: int,
    seed: int,
    deterministic: bool = True,
    parallel: int = EVAL_PARALLEL_ROBOTS,
    observer: EpisodeObserver | None = None,
) -> EvalResult:
    """Run ``episodes`` episodes seeded ``seed, seed + 1, …`` with ``policy`` (in a mix of
    worlds: that many in each world, pooled; each world's result in ``per_world``).

    ``seed`` is the env seed of episode 0 (see :func:`eval_seed`). ``deterministic`` only
    records how the caller built the policy. ``observer`` sees every episode as it runs,
    with the extras of a policy that returns a :class:`PolicyOutput`; it changes nothing
    the episodes do.
    """
    evaluator = Evaluator(sim_config, parallel=parallel)
    try:
        return evaluator.run(
            policy, episodes=episodes, seed=seed, deterministic=deterministic, observer=observer
        )
    finally:
        evaluator.close()


class _EpisodeBook:
    """Which numbered episode each robot of an evaluation runs, and what it has earned so far:
    robot i runs episode k with env seed ``seed + k``, and takes the next one when it ends."""

    def __init__(
        self,
        sim: NavSim,
        n: int,
        *,
        episodes: int,
        seed: int,
        observer: EpisodeObserver | None,
        on_start: Callable[[int], None] | None = None,
    ):
        self.sim, self.episodes, self.seed, self.observer = sim, episodes, seed, observer
        self.on_start = on_start
        self.metrics: dict[int, dict[str, float]] = {}
        self.running: list[int | None] = [None] * n  # the episode index each robot is running
        self.returns = np.zeros(n)
        self.straight = np.zeros(n)
        self.next_episode = 0

    def busy(self) -> bool:
        return any(k is not None for k in self.running)

    def start(self, i: int) -> None:
        """Give robot ``i`` the next episode, or nothing when all have been handed out."""
        if self.next_episode >= self.episodes:
            self.running[i] = None
            return
        k = self.next_episode
        self.running[i] = k
        sim = self.sim
        sim.rngs[i] = seeding.np_random(self.seed + k)[0]
        self.next_episode += 1
        sim.reset_robots([i])
        self.returns[i] = 0.0
        self.straight[i] = sim.dist[i]
        if self.on_start is not None:
            self.on_start(i)
        if self.observer is not None:
            self.observer.episode_started(k, self.seed + k, sim, i)

    def stepped(self, actions: np.ndarray, extras: dict[str, np.ndarray], reward: np.ndarray) -> None:
        self.returns += reward
        if self.observer is not None:
            for i, k in enumerate(self.running):
                if k is not None:
                    row = {name: value[i] for name, value in extras.items()}
                    self.observer.stepped(k, self.sim, i, actions[i], row, float(reward[i]))

    def finish(self, i: int, info: dict[str, Any]) -> tuple[int, EpisodeResult]:
        """The result of the episode robot ``i`` just ended."""
        k = self.running[i]
        assert k is not None
        result = EpisodeResult(
            seed=self.seed + k,
            outcome=info["outcome"][i],
            episode_return=float(self.returns[i]),
            steps=int(self.sim.steps[i]),
            path_length_m=float(info["path_length_m"][i]),
            optimal_distance_m=float(self.straight[i]),
        )
        metrics = {name: float(info[name][i]) for name in TASK_METRICS if name in info}
        if metrics:
            self.metrics[k] = metrics
        if self.observer is not None:
            self.observer.episode_ended(k, result.outcome, result.episode_return, result.path_length_m)
        return k, result


class Evaluator:
    """Runs evaluations of one sim config, keeping its NavSim from one evaluation to the next.

    Evaluations drive the nominal robot: the config's domain randomisation (``sim.randomize``)
    is a training aid and is left out (`navrl eval --robustness` measures imperfections).

    Building the tiles of a NavSim costs about 0.1 s, as much as a short evaluation; the
    training loop evaluates every few thousand steps. Nothing carries over between
    evaluations: every episode starts from a robot reset with its own seed, so a result is
    the same as on a fresh NavSim (tested).
    """

    def __init__(self, sim_config: TaskConfig, *, parallel: int = EVAL_PARALLEL_ROBOTS) -> None:
        if isinstance(sim_config, SimConfig) and sim_config.randomize.active:
            sim_config = dataclasses.replace(sim_config, randomize=RandomizeConfig())  # the nominal robot
        self.sim_config = sim_config
        self.parallel = parallel
        self._sim: NavSim | None = None
        mix = getattr(sim_config, "mix", ())
        self._parts = (
            [Evaluator(sim_config.single(name), parallel=parallel) for name, _ in mix] if len(mix) > 1 else []
        )
        """A mix of worlds is evaluated world by world, each on the episodes it would have alone."""

    def _sim_for(self, n: int) -> NavSim:
        if self._sim is None or self._sim.n != n:
            self.close()
            self._sim = make_sim(self.sim_config, n)
        return self._sim

    def close(self) -> None:
        for part in self._parts:
            part.close()
        if self._sim is not None:
            self._sim.close()
            self._sim = None

    def run(
        self,
        policy: Policy,
        *,
        episodes: int,
        seed: int,
        deterministic: bool = True,
        observer: EpisodeObserver | None = None,
        stop: Callable[[], object] | None = None,
    ) -> EvalResult:
        """What :func:`evaluate_policy` returns, on this evaluator's NavSim; raises
        :class:`EvaluationStopped` at the first step after ``stop()`` turns true."""
        if episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {episodes}")
        if self._parts:
            if observer is not None:
                raise ValueError(
                    "an observer watches the episodes of one world; evaluate a mix world by world"
                )
            parts = [
                p.run(policy, episodes=episodes, seed=seed, deterministic=deterministic, stop=stop)
                for p in self._parts
            ]
            return EvalResult(
                world=self.sim_config.world_label,
                eval_seed=seed,
                deterministic=deterministic,
                episodes=[e for part in parts for e in part.episodes],
                per_world={part.world: part for part in parts},
            )
        n = min(self.parallel, episodes)
        sim = self._sim_for(n)
        book = _EpisodeBook(
            sim,
            n,
            episodes=episodes,
            seed=seed,
            observer=observer,
            on_start=getattr(policy, "episode_started", None),
        )
        results: dict[int, EpisodeResult] = {}
        for i in range(n):
            book.start(i)
        obs = sim.observations()
        while book.busy():
            if stop is not None and stop():
                raise EvaluationStopped
            actions = policy(obs)
            extras: dict[str, np.ndarray] = {}
            if isinstance(actions, PolicyOutput):
                actions, extras = actions
            obs, reward, terminated, truncated, info = sim.step(actions)
            book.stepped(actions, extras, reward)
            ended = np.flatnonzero(terminated | truncated)
            for i in ended:
                if book.running[i] is not None:
                    k, result = book.finish(i, info)
                    results[k] = result
                book.start(i)
            if ended.size:  # the robots that started a new episode see anew
                obs = sim.observations()
        return EvalResult(
            world=sim.world.name,
            eval_seed=seed,
            deterministic=deterministic,
            episodes=[results[k] for k in range(episodes)],
            episode_metrics=[book.metrics[k] for k in range(episodes)] if book.metrics else [],
        )


@dataclass(frozen=True)
class CheckpointPolicy:
    """A stored checkpoint's policy, rebuilt: the run, the checkpoint, the config it is
    evaluated with (another world for transfer) and the learner holding the weights."""

    run: Run
    checkpoint: Checkpoint
    config: RunConfig
    learner: Learner
    stochastic: bool

    @property
    def extras(self) -> dict[str, str]:
        """The policy outputs :meth:`policy` adds with ``explain=True`` (name -> description)."""
        from navrl.learners.registry import algorithm

        return dict(algorithm(self.config.algo).explain)

    def policy(self, *, explain: bool = False) -> Policy:
        """The acting function; ``explain`` adds :attr:`extras` to each step (one more forward
        pass of the policy network; the actions are those of ``learner.act`` either way)."""
        learner, explore = self.learner, self.stochastic
        if not explain or not self.extras:  # a controller (iLQR, DWA) has no outputs to explain

            def policy(obs: np.ndarray) -> np.ndarray:
                return learner.act(obs, explore=explore)

            if hasattr(learner, "episode_started"):  # a planner: told when a robot starts an episode
                policy.episode_started = learner.episode_started  # type: ignore[attr-defined]
            return policy
        import torch

        name = next(iter(self.extras))
        net = learner.policy

        def explained(obs: np.ndarray) -> PolicyOutput:
            actions = learner.act(obs, explore=explore)
            with torch.inference_mode():
                x = torch.from_numpy(np.asarray(obs, dtype=np.float32)).to(learner.device)
                out = net(x).cpu().numpy().astype(np.float64)
            return PolicyOutput(actions, {name: out})

        return explained


def load_checkpoint_policy(
    store, run_ref: int | str, *, which: str = "best", world: str | None = None, stochastic: bool = False
) -> CheckpointPolicy:
    """Rebuild a stored checkpoint's policy. ``which`` is ``best``, ``last`` or a step;
    ``world`` evaluates in another world than the run's (transfer); ``stochastic`` keeps the
    exploration the run had at that step."""
    from navrl.checkpoints import load_policy, policy_checkpoint, run_config
    from navrl.config import apply_overrides
    from navrl.learners.registry import algorithm

    run, checkpoint = policy_checkpoint(store, run_ref, which)
    if stochastic and algorithm(run.algo).plans:  # it would be stored as a stochastic evaluation
        raise NavrlError(
            f"--stochastic: run {run.id} ({run.name}) is {run.algo}, which has no exploration to keep; "
            "leave out --stochastic"
        )
    cfg = run_config(run).final()  # a curriculum's last stage
    if world is not None:
        if cfg.env != "nav":
            raise NavrlError(
                f"--world: run {run.id} ({run.name}) is a {cfg.env} run; worlds are navigation's"
            )
        cfg = apply_overrides(cfg, {"sim.world": world, "sim.world_files": []})  # the world replaces a mix
    probe = make_sim(cfg.task, 1)
    try:
        learner = load_policy(store, checkpoint, cfg, probe.observation_space, action_space(probe))
    finally:
        probe.close()
    if stochastic:
        learner.step = checkpoint.step  # the exploration schedule as it was at that step
    return CheckpointPolicy(
        run=run, checkpoint=checkpoint, config=cfg, learner=learner, stochastic=stochastic
    )


def _recording(path, loaded: CheckpointPolicy, *, episodes: int, seed: int, protect):
    """The MCAP recording of an evaluation of ``loaded`` (opened: its path is checked now) and
    the observer that feeds it the episodes."""
    from navrl.recording import McapRecording, TraceCollector
    from navrl.recording.swingup import SwingUpRecording, SwingUpTraceCollector

    run, checkpoint = loaded.run, loaded.checkpoint
    metadata = {
        "run_id": run.id,
        "run_name": run.name,
        "algo": run.algo,
        "checkpoint_step": checkpoint.step,
        "checkpoint_kind": checkpoint.kind,
        "eval_seed": eval_seed(seed),
        "episodes": episodes,
        "deterministic": not loaded.stochastic,
    }
    cfg = loaded.config
    if cfg.env == "swingup":
        recording = SwingUpRecording(
            path, cfg.swingup, metadata=metadata, extras=loaded.extras, protect=protect
        )
        return recording, SwingUpTraceCollector(sink=recording.write_episode)
    nav = McapRecording(path, cfg.sim, metadata=metadata, extras=loaded.extras, protect=protect)
    return nav, TraceCollector(sink=nav.write_episode)


def evaluate_checkpoint(
    store,
    run_ref: int | str,
    *,
    which: str = "best",
    world: str | None = None,
    episodes: int = 200,
    seed: int = 0,
    stochastic: bool = False,
    record: str | Path | None = None,
):
    """Evaluate a stored checkpoint's policy and store the evaluation; returns (result, checkpoint).

    ``which`` is ``best``, ``last`` or a step. ``world`` evaluates in another world than the
    run's (transfer). ``stochastic`` keeps the exploration the run had at that step.
    ``record`` also writes the episodes to this MCAP file (:mod:`navrl.recording`): the path
    is checked before any episode runs (it must not be one of the store's files), and the file
    appears only once the evaluation is stored; a failure leaves neither. Recording changes no
    result.
    """
    from contextlib import nullcontext

    from navrl.store.urls import store_files

    loaded = load_checkpoint_policy(store, run_ref, which=which, world=world, stochastic=stochastic)
    run, checkpoint, cfg = loaded.run, loaded.checkpoint, loaded.config
    store.check_writable(run.id)  # before the episodes, not after them
    recording, observer = None, None
    if record is not None:
        _one_world(loaded, "record")
        recording, observer = _recording(
            record, loaded, episodes=episodes, seed=seed, protect=store_files(store.url)
        )
    with recording if recording is not None else nullcontext():
        result = evaluate_policy(
            loaded.policy(explain=recording is not None),
            cfg.task,
            episodes=episodes,
            seed=eval_seed(seed),
            deterministic=not stochastic,
            observer=observer,
        )
        if recording is not None:
            recording.finish()
        timing = getattr(loaded.learner, "policy_metrics", None)
        if timing is not None:
            result = dataclasses.replace(result, policy_metrics=timing())
        try:
            store_result(store, checkpoint, result)
        except StoreError as exc:  # a disk that filled during the episodes: show them anyway
            kept = "" if record is None else f", nor is the recording {record}"
            raise UnstoredEvaluation(
                f"this evaluation is not stored{kept}: {exc}", result, checkpoint
            ) from None
    return result, checkpoint


class UnstoredEvaluation(NavrlError):
    """The episodes ran but the store refused their evaluation (its disk filled up, the run
    was deleted meanwhile): the result (an EvalResult, or --robustness's conditions) comes
    with the error, to be shown before it."""

    def __init__(self, message: str, result: Any, checkpoint: Any):
        super().__init__(message)
        self.result, self.checkpoint = result, checkpoint


def store_result(store, checkpoint, result: EvalResult, conditions: dict[str, Any] | None = None) -> None:
    """Store an evaluation of ``checkpoint`` (in a mix: each world's, then the pooled one, which
    `runs list` then shows as the last); ``conditions``: what it changed from the run's settings."""
    for part in (*result.per_world.values(), result):
        store.add_evaluation(
            checkpoint.run_id,
            step=checkpoint.step,
            checkpoint=checkpoint.id,
            episodes=part.episodes,
            conditions=conditions,
            **part.summary(),
        )


def _one_world(loaded: CheckpointPolicy, what: str) -> None:
    """Refuse to draw or record the episodes of a mix of worlds: each picture has one map."""
    cfg = loaded.config
    if cfg.env == "nav" and len(cfg.sim.mix) > 1:
        from navrl.errors import NavrlError

        run = loaded.run
        raise NavrlError(
            f"run {run.id} ({run.name}) drives in a mix of worlds ({cfg.sim.world_label}); {what} one "
            "of them with --world W"
        )


def render_checkpoint(
    store,
    run_ref: int | str,
    output: str | Path,
    *,
    which: str = "best",
    world: str | None = None,
    episodes: int = 9,
    seed: int = 0,
) -> dict[str, Any]:
    """Draw the trajectories of the test episodes `navrl eval` would run (same seeds,
    deterministic policy) to a PNG; the evaluation is not stored. Returns what it drew.

    ``output`` is checked before any episode runs (it must not be one of the store's files);
    the PNG appears only when complete."""
    from navrl.errors import NavrlError
    from navrl.outputs import check_output
    from navrl.pictures import MAX_PANELS, counted, picture_summary, save_trajectories_png
    from navrl.recording import TraceCollector
    from navrl.store.urls import store_files

    loaded = load_checkpoint_policy(store, run_ref, which=which, world=world)
    _one_world(loaded, "draw")
    if loaded.config.env == "swingup":
        return _render_swingup(store, loaded, output, episodes=episodes, seed=seed)
    run, checkpoint, sim_config = loaded.run, loaded.checkpoint, loaded.config.sim
    arena = get_world(sim_config.world)
    if arena.n_random and episodes > MAX_PANELS:
        raise NavrlError(
            f"world '{arena.name}' changes its layout every episode, so each episode gets a panel: "
            f"draw at most {MAX_PANELS} (--episodes)"
        )
    protect = store_files(store.url)
    check_output(output, protect=protect)
    collector = TraceCollector()
    result = evaluate_policy(
        loaded.policy(), sim_config, episodes=episodes, seed=eval_seed(seed), observer=collector
    )
    title = (
        f"run {run.id} ({run.name}), checkpoint at {checkpoint.step:,} steps: "
        f"{counted(episodes, 'test episode')} in {arena.name}"
    )
    save_trajectories_png(
        arena,
        collector.traces,
        output,
        goal_radius_m=sim_config.task.goal_radius_m,
        title=title,
        protect=protect,
    )
    return picture_summary(
        Path(output),
        collector.traces,
        world=result.world,
        run_id=run.id,
        checkpoint_step=checkpoint.step,
        eval_seed=eval_seed(seed),
    )


def _render_swingup(store, loaded: CheckpointPolicy, output, *, episodes: int, seed: int) -> dict[str, Any]:
    """`navrl render` of a swing-up run: θ, x and force against time of its test episodes."""
    from navrl.outputs import check_output
    from navrl.pictures import counted, save_swingup_png, swingup_summary
    from navrl.recording.swingup import SwingUpTraceCollector
    from navrl.store.urls import store_files

    run, checkpoint, task = loaded.run, loaded.checkpoint, loaded.config.swingup
    protect = store_files(store.url)
    check_output(output, protect=protect)
    collector = SwingUpTraceCollector()
    evaluate_policy(loaded.policy(), task, episodes=episodes, seed=eval_seed(seed), observer=collector)
    title = (
        f"run {run.id} ({run.name}, {run.algo}), checkpoint at {checkpoint.step:,} steps: "
        f"{counted(episodes, 'test episode')} of the swing-up"
    )
    save_swingup_png(
        collector.traces,
        output,
        title=title,
        upright_deg=task.upright_deg,
        centre_m=task.centre_m,
        protect=protect,
    )
    return swingup_summary(
        Path(output),
        collector.traces,
        run_id=run.id,
        checkpoint_step=checkpoint.step,
        eval_seed=eval_seed(seed),
    )
