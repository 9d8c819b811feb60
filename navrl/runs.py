"""The run service: what creating, training and resuming a run means, whoever asks.

The CLI and Python callers use the same functions: :func:`open_store` (only a command that
makes runs brings a new SQLite file into being), :func:`create_run` (a config from defaults,
a file, options and ``--set``, checked against the world, the machine and the mirror before
the run is stored), :func:`start_training` (the guards and the lease: a Trainer positioned
where the run continues) and :func:`train` (the loop, and the `failed` status when it
raises).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from contextlib import suppress
from pathlib import Path
from typing import TYPE_CHECKING, Any

from navrl.errors import NavrlError
from navrl.store import Run, RunOwnedError, Store, StoreFullError, resolve_store_url
from navrl.store.lease import owned_elsewhere
from navrl.store.urls import is_sqlite, sqlite_path, store_files
from navrl.store.values import MAX_INT

if TYPE_CHECKING:  # the training modules import torch: only the functions that train load them
    from navrl.stopping import StopFlag
    from navrl.train import Trainer, TrainResult


def open_store(url: str | None, *, create: bool = False) -> Store:
    """The store; only the commands that make runs (``create``) bring a new SQLite file into being,
    so that a mistyped path or a command run in the wrong folder leaves no empty store behind.
    An in-memory database is refused: what a command stores there would vanish with it."""
    resolved = resolve_store_url(url)
    path = sqlite_path(resolved)
    if is_sqlite(resolved) and path is None:
        raise NavrlError(
            f"store {resolved} is an in-memory database: everything this command stores would vanish "
            "when it ends; give a file (--store runs.db) or a server URL"
        )
    if not create and path is not None and not path.exists():
        raise NavrlError(
            f"no store at {path}: `navrl train` creates one (or name another: --store, $NAVRL_STORE)"
        )
    made = create and path is not None and not path.exists()
    try:
        # An empty SQLite file is made a store only by a command that makes stores; a database
        # on a server gets its schema on first use.
        return Store.open(resolved, create=create or path is None)
    except StoreFullError:
        if made:
            _remove_unmade(resolved)
        raise


def _remove_unmade(url: str) -> None:
    """Remove what a store creation that the disk had no room for left: a file too small to
    hold a schema, and its companions. (Only then: after any other failure a file this small
    may be another process's store in the making, its schema still in its log.)"""
    files = store_files(url)
    with suppress(OSError):
        if files[0].stat().st_size <= _UNMADE_BYTES:
            for file in files:
                file.unlink(missing_ok=True)


_UNMADE_BYTES = 8192
"""A new store's file holds its schema in about 86 KB; a creation that failed leaves at most
a page or two."""


def create_run(store: Store, *, name: str | None = None, **settings: Any) -> Run:
    """Store a new run (status `created`) of :func:`new_run_config` ``(**settings)``."""
    return store_new_run(store, new_run_config(**settings), name=name)


def new_run_config(
    *,
    algo: str | None = None,
    world: str | None = None,
    steps: int | None = None,
    seed: int | None = None,
    config_file: str | Path | None = None,
    overrides: Iterable[str] | None = None,
    envs: int | None = None,
    env: str | None = None,
    init_from: str | None = None,
    init_replay: bool | None = None,
):
    """The config of a new run: defaults < ``config_file`` < the named options <
    ``overrides`` (``key=value``). A world that is unknown or too small for the task, a
    learner larger than this machine's memory, or a mirror the sensor or the action table
    cannot have fails here, before any store is opened (a source of weights, ``init.run``, is
    checked when the run is stored: :func:`store_new_run`)."""
    options = {
        key: value
        for key, value in (
            ("algo", algo),
            ("env", env),
            ("sim.world", world),
            ("train.steps", steps),
            ("train.seed", seed),
            ("train.envs", envs),
            *init_options(init_from),
            ("init.replay", init_replay),
        )
        if value is not None
    }
    cfg = checked_config(None, options=options, config_file=config_file, overrides=overrides or [])
    from navrl.config import PLANNING_ALGORITHMS

    if cfg.algo in PLANNING_ALGORITHMS:  # options it would silently ignore
        for option, value, what in (("--steps", steps, "steps"), ("--envs", envs, "training robots")):
            if value is not None:
                raise NavrlError(f"{option}: {cfg.algo} plans rather than trains, so it has no {what} to set")
    return cfg


def store_new_run(store: Store, cfg, *, name: str | None = None) -> Run:
    """Store a new run (status `created`) of config ``cfg`` (:func:`new_run_config`), its
    source of weights checked and pinned first; a source that does not fit stores nothing."""
    return store.create_run(**run_columns(_pinned(store, cfg)), name=name)


def starts_from_a_source(cfg) -> bool:
    """Whether a run of ``cfg`` starts from another run's weights or replay (``init.run``)."""
    return cfg.init.run is not None or cfg.init.replay


def _pinned(store: Store, cfg):
    """``cfg`` with its source of weights checked and pinned (:func:`navrl.finetune.pin_source`)."""
    if not starts_from_a_source(cfg):
        return cfg
    from navrl.finetune import pin_source  # torch: only for a run that starts from another's weights

    return pin_source(store, cfg)


def checked_config(
    store: Store | None,
    *,
    options: dict[str, Any],
    config_file: str | Path | None = None,
    overrides: Iterable[str] = (),
):
    """The config of a run to create (defaults < ``config_file`` < ``options``, dotted keys <
    ``overrides``), checked as :func:`create_run` checks it (its source of weights only with
    a ``store``); nothing is stored."""
    from navrl.config import build_run_config

    cfg = build_run_config(
        file=None if config_file is None else str(config_file), options=options, overrides=overrides
    )
    if cfg.env == "nav":
        cfg = _checked_nav(cfg)
    else:
        from navrl.checkpoints import check_memory
        from navrl.sim.swingup import OBS_SIZE

        check_memory(cfg, OBS_SIZE, len(cfg.swingup.discrete_forces_n) if cfg.action == "discrete" else 1)
        from navrl.learners.registry import algorithm

        algorithm(cfg.algo).check(cfg, OBS_SIZE)
    return cfg if store is None else _pinned(store, cfg)


def run_columns(cfg) -> dict[str, Any]:
    """The :meth:`Store.create_run` arguments of a run of config ``cfg`` (all but its name)."""
    from navrl.config import to_dict

    return {
        "algo": cfg.algo,
        "world": cfg.world,
        "config": to_dict(cfg),
        "seed": cfg.train.seed,
        "steps_planned": cfg.train.steps,
    }


def init_options(init_from: str | None) -> list[tuple[str, str]]:
    """``RUN[:CHECKPOINT]`` (``--init-from``) as the settings init.run and init.checkpoint; a
    colon belongs to the run's name unless best, last or a step number follows it."""
    if init_from is None:
        return []
    run, sep, which = init_from.rpartition(":")
    if sep and run and (which in ("best", "last", "latest") or which.isdigit()):
        return [("init.run", run), ("init.checkpoint", which)]
    return [("init.run", init_from)]


def _checked_nav(cfg):
    """A navigation config checked against its worlds, the machine and the mirror, stage by
    stage with a curriculum (a world file's path made absolute, for commands run elsewhere)."""
    from dataclasses import replace

    from navrl.checkpoints import check_memory
    from navrl.config import apply_overrides
    from navrl.learners.registry import algorithm
    from navrl.sim.robot import ObsLayout, mirror_symmetry

    if cfg.train.curriculum and algorithm(cfg.algo).plans:
        raise NavrlError(
            f"train.curriculum: {cfg.algo} does not learn from episodes; a curriculum is for a learner "
            "(dqn, td3)"
        )
    cfg = apply_overrides(cfg, _checked_sim(cfg.sim, cfg.train.mirror)) if not cfg.train.curriculum else cfg
    obs_size = ObsLayout.of(cfg.sim).size
    check_memory(cfg, obs_size)
    algorithm(cfg.algo).check(cfg, obs_size)
    stages = []
    for k, stage in enumerate(cfg.train.curriculum):
        where = f"train.curriculum[{k}]"
        try:
            sim = cfg.stage_task(k)
            fixes = _checked_sim(sim, cfg.train.mirror)
        except NavrlError as exc:
            raise NavrlError(f"{where}: {exc}") from None
        if (
            ObsLayout.of(sim).size != obs_size
            or sim.action != cfg.sim.action
            or (sim.action == "discrete" and len(sim.discrete_actions) != len(cfg.sim.discrete_actions))
        ):
            raise NavrlError(
                f"{where}: changes the observation or action shapes (sim.lidar.n_beams, "
                "sim.observation.last_command, sim.observation.history, sim.discrete_actions); one "
                "network learns every stage"
            )
        if cfg.train.mirror and mirror_symmetry(sim) != mirror_symmetry(cfg.sim):
            raise NavrlError(
                f"{where}: changes the task's mirror image (the order of sim.discrete_actions, or the "
                "lidar's beams: sim.lidar.fov_rad, n_beams); train.mirror learns every stage through "
                "the run's own"
            )
        kept = [item for item in stage.settings if item.partition("=")[0].strip() not in fixes]
        made = [
            f"{key}={value if isinstance(value, str) else json.dumps(value)}" for key, value in fixes.items()
        ]
        stages.append(replace(stage, settings=(*kept, *made)))
    if stages:
        cfg = replace(cfg, train=replace(cfg.train, curriculum=tuple(stages)))
    return cfg


def _checked_sim(sim, mirror: bool) -> dict[str, Any]:
    """Check one navigation task (its worlds exist and fit the task; its mirror, when the run
    learns from mirror images); the settings that make its world files' paths absolute."""
    from navrl.config import file_sha256
    from navrl.sim.robot import mirror_symmetry
    from navrl.sim.task import check_room, check_task_fits
    from navrl.sim.worlds import WORLDS, get_world

    mix = sim.mix
    named: dict[str, str] = {}
    for name, _ in mix:
        world = get_world(name)
        if world.name in named:  # its evaluations and metrics (eval/NAME/...) would be one world's
            raise NavrlError(
                f"sim.worlds: {named[world.name]} and {name} are both named {world.name!r}; give each "
                "world of a mix a name of its own (name = ... in its file)"
            )
        named[world.name] = name
        check_task_fits(sim, world)
        check_room(sim, world)
    if mirror:
        mirror_symmetry(sim)
    resolved = [(name if name in WORLDS else str(Path(name).resolve()), weight) for name, weight in mix]
    fixes: dict[str, Any] = {}
    if resolved != list(mix):
        if sim.worlds:
            fixes["sim.worlds"] = [list(pair) for pair in resolved]
        else:
            fixes["sim.world"] = ",".join(name for name, _ in resolved)
    files = [[name, file_sha256(name)] for name, _ in resolved if name not in WORLDS]
    if files or sim.world_files:
        fixes["sim.world_files"] = files
    return fixes


def start_training(store: Store, run: Run, *, resume: bool, steps: int | None = None) -> Trainer:
    """A Trainer positioned where ``run`` should continue, holding the run's lease.

    ``steps`` extends the plan (``navrl resume --steps``). The run is claimed first (its
    status becomes `running` in the transaction that checks no live process owns it); if
    the checkpoint cannot be loaded the claim is given back and nothing else was changed —
    the plan, the metrics and the checkpoints stay as they were.
    """
    from navrl.config import PLANNING_ALGORITHMS

    planned = run.steps_planned if steps is None else steps
    owned = owned_elsewhere(run, "resume" if resume else "train")
    if owned is not None:  # checked again, atomically, when the run is claimed below
        raise RunOwnedError(owned)
    plans = run.algo in PLANNING_ALGORITHMS
    if plans and (steps is not None or run.status == "finished"):
        done = "has finished" if run.status == "finished" else f"is {run.status}"
        again = f"`navrl resume {run.id}` plans it again" if run.status != "finished" else "it is done"
        raise NavrlError(
            f"run {run.id} ({run.name}) {done}: {run.algo} plans once rather than training for steps, "
            f"so there is nothing to train further ({again}; `navrl eval {run.id}` measures it)"
        )
    if steps is not None and steps > MAX_INT:
        raise NavrlError(f"--steps: {steps:.3g} is too large (at most {MAX_INT:,})")
    if steps is not None and steps <= run.steps_done:
        raise NavrlError(f"run {run.id} ({run.name}) has done {run.steps_done:,} steps; --steps must be more")
    if not resume and run.status != "created":
        more = " --steps N` to train it further" if run.status == "finished" else "`"
        raise NavrlError(
            f"run {run.id} ({run.name}) has already trained ({run.status}); use `navrl resume {run.id}{more}"
        )
    if resume and run.status == "created":
        raise NavrlError(f"run {run.id} ({run.name}) has not started; train it with `navrl train {run.id}`")
    if run.status == "finished" and run.steps_done >= planned:
        raise NavrlError(
            f"run {run.id} ({run.name}) finished at {run.steps_done:,} steps; to train it further: "
            f"`navrl resume {run.id} --steps N` with N more than {run.steps_done:,}"
        )
    from navrl.checkpoints import run_config  # torch: only once the run may train
    from navrl.train import Trainer

    run_config(run)  # a damaged or unreadable stored config fails here, before the run is claimed

    previous = run.status
    run = store.update_status(run.id, "running")  # the lease; refused while another process owns it
    trainer = None
    try:
        # A planner's run keeps nothing half-planned: an interrupted one plans again from scratch.
        checkpoint = None if plans else store.latest_checkpoint(run.id)
        trainer = Trainer(store, run)
        if checkpoint is None:
            trainer.start_fresh()
        else:
            trainer.load(checkpoint)
        if steps is not None:
            run = store.replan_run(run.id, steps)
        # Forget what was recorded after the checkpoint (a crash may have flushed metrics past it).
        # A user's `navrl eval` of a checkpoint past it stays (the steps replayed remake it).
        from navrl.evaluate import VALIDATION_SEED_OFFSET

        restart = (-1 if plans else 0) if checkpoint is None else checkpoint.step  # -1: a plan's step 0 too
        trainer.run = store.rewind(run.id, restart, trainer_seeds_from=VALIDATION_SEED_OFFSET)
    except BaseException:  # an error, or a KeyboardInterrupt before any signal handler is in place
        if trainer is not None:
            trainer.close()
        # Give the run back as it was (a killed owner's run is what it is: interrupted).
        store.update_status(run.id, "interrupted" if previous == "running" else previous)
        raise
    return trainer


def _stopped_by_a_full_disk(trainer: Trainer, exc: StoreFullError) -> NavrlError:
    """A full disk is no fault of the run: mark it `interrupted` with a note (where the disk
    leaves room for that) and say how it goes on."""
    run, step, store = trainer.run, trainer.loop.step, trainer.store
    note = f"stopped at step {step:,}: the store's disk was full"
    with suppress(NavrlError):
        store.update_run(run.id, notes=f"{run.notes}\n{note}" if run.notes else note)
    latest, known = None, False
    with suppress(NavrlError):
        latest, known = store.latest_checkpoint(run.id), True
    # steps_done where resume goes on (the disk may have filled just after a save), when known.
    at = {"steps_done": 0 if latest is None else latest.step} if known else {}
    with suppress(NavrlError):
        store.update_status(run.id, "interrupted", **at)
    kept = (
        f"its last checkpoint is at step {latest.step:,}"
        if latest is not None
        else ("no checkpoint was saved" if known else "its checkpoints could not be read")
    )
    return NavrlError(
        f"{exc}. Run {run.id} ({run.name}) stopped at step {step:,}; {kept}: once there is room, "
        f"`navrl resume {run.id}` continues from it"
    )


def train(trainer: Trainer, stop: StopFlag | None = None) -> TrainResult:
    """Run ``trainer`` to its planned steps (or until ``stop``); closes it. Any error marks the
    run `failed` — unless another process took the run over, which is then not ours to mark."""
    try:
        return trainer.train(stop)
    except StoreFullError as exc:
        raise _stopped_by_a_full_disk(trainer, exc) from None
    except BaseException as exc:
        if not isinstance(exc, RunOwnedError):
            with suppress(NavrlError):  # already marked (a diverged run), or the store is unwritable
                trainer.store.update_status(trainer.run.id, "failed")
        raise
    finally:
        trainer.close()
