"""Starting a run from another run's weights: fine-tuning, transfer learning.

``navrl train --init-from RUN[:CHECKPOINT]`` sets ``init.run`` and ``init.checkpoint``. When the
run is created, :func:`pin_source` checks the source against the new config — the same
algorithm and task, the same observation and action shapes, networks the weights fit (they
are loaded once into a learner of the new config), and for ``init.replay`` transitions made
by the same reward, discount and n-step — and pins it: ``init.run`` becomes the source's id,
``init.checkpoint_id`` and ``init.sha256`` name the exact bytes. Anything wrong is one
NavrlError and nothing is stored. When the run starts training, :func:`start_from_source`
puts those bytes (checked again) into the fresh learner. What the new run keeps its own:
optimizers, counters and generators; its exploration schedule (ε or noise) is entered where
``init.exploration`` says: where the source's stood at the checkpoint's step ('continue'), at
its start ('restart'), or where it comes down to a given ε or σ.
"""

from __future__ import annotations

import re
from dataclasses import replace
from typing import Any

from navrl.checkpoints import decode, make_learner, run_config
from navrl.config import RunConfig, flatten, to_dict
from navrl.errors import NavrlError
from navrl.learners.registry import algorithm

_REPLAY_KEYS = ("gamma", "replay.n_step")
"""The learner settings that made the stored transitions' rewards and discounts."""


def pin_source(store: Any, cfg: RunConfig) -> RunConfig:
    """``cfg`` with its ``init`` source checked and pinned (unchanged when it has none)."""
    init = cfg.init
    if init.run is None:
        if init.replay:
            raise NavrlError(
                "init.replay: starts with another run's replay, so it needs init.run (--init-from RUN)"
            )
        return cfg
    algo = algorithm(cfg.algo)
    if not hasattr(algo.learner, "start_from"):
        raise NavrlError(f"--init-from: {cfg.algo} has no learned weights to start from")
    try:
        source = store.get_run(init.run)
    except NavrlError as exc:
        run, _, which = init.run.rpartition(":")
        hint = (  # no run name holds a colon: what follows it was meant as the checkpoint
            f" (after ':' comes the checkpoint: best, last or a step number, not {which!r})" if run else ""
        )
        raise NavrlError(f"--init-from: {exc}{hint}") from None
    label = f"run {source.id} ({source.name})"
    source_cfg = run_config(source)
    if (source_cfg.env, source_cfg.algo) != (cfg.env, cfg.algo):
        raise NavrlError(
            f"--init-from: {label} is {source_cfg.algo} on {source_cfg.env}, this run {cfg.algo} on "
            f"{cfg.env}; a run starts only from weights of its own algorithm and task"
        )
    _check_shapes(source_cfg, cfg, label)
    _entry_step(cfg)  # a number it can enter the schedule at
    try:
        checkpoint = store.find_checkpoint(source.id, init.checkpoint)
    except NavrlError as exc:
        raise NavrlError(f"--init-from: {exc}") from None
    part = "state" if checkpoint.state is not None else "weights"
    if checkpoint.weights is None and checkpoint.state is None:
        raise NavrlError(
            f"--init-from: the checkpoint at step {checkpoint.step:,} of {label} holds no weights"
        )
    if init.replay:
        _check_replay(source_cfg, cfg, label, part, checkpoint.step)
    learner = _learner(cfg)
    _start(
        learner, _source_networks(store.load_checkpoint(checkpoint, part), part), replay=False, label=label
    )
    blob = checkpoint.state if part == "state" else checkpoint.weights
    pinned = replace(init, run=str(source.id), checkpoint_id=checkpoint.id, sha256=blob.sha256)
    return replace(cfg, init=pinned)


def start_from_source(store: Any, cfg: RunConfig, learner: Any) -> None:
    """Put the pinned source's weights (and replay, with ``init.replay``) into ``learner``."""
    init = cfg.init
    if init.run is None:
        return
    if init.checkpoint_id is None or init.sha256 is None:
        raise NavrlError("init.run is set but the source was never checked; create the run with --init-from")
    label = f"run {init.run}"
    try:
        checkpoint = store.get_checkpoint(init.checkpoint_id)
    except NavrlError:
        raise NavrlError(
            f"this run starts from checkpoint {init.checkpoint_id} of {label}, "
            "which is no longer in the store"
        ) from None
    parts = {"state": checkpoint.state, "weights": checkpoint.weights}
    part = next((p for p, blob in parts.items() if blob is not None and blob.sha256 == init.sha256), None)
    if part is None:
        raise NavrlError(
            f"checkpoint {checkpoint.id} of {label}, which this run starts from, no longer holds the "
            "weights it was created with (pruned or replaced)"
        )
    networks = _source_networks(store.load_checkpoint(checkpoint, part), part)
    if init.exploration == "continue":
        schedule_step = _schedule_step(networks, checkpoint.step)
    else:
        schedule_step = _entry_step(cfg)
    _start(learner, networks, replay=init.replay, label=label, schedule_step=schedule_step)


# -- the pieces ---------------------------------------------------------------------------------


def _shapes(cfg: RunConfig) -> dict[str, tuple[str, Any]]:
    """What the weights' shapes follow: (the settings that set it, its value) by name."""
    if cfg.env == "nav":
        from navrl.sim.robot import ObsLayout

        obs = (
            "sim.lidar.n_beams, sim.observation.last_command, sim.observation.history",
            ObsLayout.of(cfg.sim).size,
        )
        if cfg.action == "discrete":
            actions = ("sim.discrete_actions", len(cfg.sim.discrete_actions))
        else:
            actions = ("sim.action", "continuous (v, ω)")
    else:
        from navrl.sim.swingup import OBS_SIZE

        obs = ("", OBS_SIZE)
        if cfg.action == "discrete":
            actions = ("swingup.discrete_forces_n", len(cfg.swingup.discrete_forces_n))
        else:
            actions = ("swingup.action", "continuous force")
    return {"observation size": obs, "actions": actions}


def _check_shapes(source: RunConfig, cfg: RunConfig, label: str) -> None:
    theirs, ours = _shapes(source), _shapes(cfg)
    for what, (keys, value) in ours.items():
        if theirs[what][1] != value:
            raise NavrlError(
                f"--init-from: {label} has {what} {theirs[what][1]}, this run {value} (set by {keys}); "
                "fine-tuning keeps the observation and action shapes"
            )


_REWARD_KEYS = {
    "nav": ("sim.reward",),
    # the swing-up's reward: the pole tip's distance (its length), the track's end and its penalty
    "swingup": ("swingup.plant.pole_length_m", "swingup.track_limit_m", "swingup.off_track_reward"),
}
"""The settings a stored transition's reward was computed with, by env."""


def _check_replay(source: RunConfig, cfg: RunConfig, label: str, part: str, step: int) -> None:
    if part != "state":
        raise NavrlError(
            f"--init-replay: the checkpoint at step {step:,} of {label} holds only policy weights, "
            "no replay; start from its last checkpoint (--init-from RUN:last)"
        )
    if not getattr(algorithm(cfg.algo).settings(cfg).replay, "enabled", True):
        raise NavrlError(f"--init-replay: this run has no replay buffer ({cfg.algo}.replay.enabled=false)")
    keys = [f"{cfg.algo}.{key}" for key in _REPLAY_KEYS] + list(_REWARD_KEYS[cfg.env])
    # The source's newest transitions are its last stage's; this run learns from them first.
    first = replace(cfg, sim=cfg.stage_task(0))  # (the run's own sim without a curriculum)
    theirs, ours = flatten(to_dict(source.final())), flatten(to_dict(first))
    differ = sorted(k for k in ours if k.startswith(tuple(keys)) and theirs.get(k) != ours[k])
    if differ:
        raise NavrlError(
            f"--init-replay: {label}'s transitions were made with other {', '.join(differ)}; "
            "start without its replay, or with the same settings"
        )


def _learner(cfg: RunConfig) -> Any:
    from navrl.sim.tasks import spaces

    observation_space, action_space = spaces(cfg.task)
    return make_learner(cfg, observation_space, action_space)


def _source_networks(blob: bytes, part: str) -> dict[str, Any]:
    """The source learner's state (from a training state) or ``{"policy": ...}`` (weights only)."""
    data = decode(blob, "source checkpoint")
    if part == "state":
        return data["learner"]
    return {"policy": data["policy"]}


def _entry_step(cfg: RunConfig) -> int:
    """The env step at which the run enters its exploration schedule by ``init.exploration``
    'restart' (0) or a number; a NavrlError when the schedule never comes to that number."""
    value = cfg.init.exploration
    if isinstance(value, str):
        return 0
    algo = algorithm(cfg.algo)
    key = f"{cfg.algo}.{algo.exploration}"
    try:
        return getattr(algo.settings(cfg), algo.exploration).step_at(value)
    except ValueError as exc:
        raise NavrlError(f"init.exploration={value:g}: {key} cannot be entered there: {exc}") from None


def _schedule_step(networks: dict[str, Any], step: int) -> int:
    """Where the source's exploration schedule stood: its learner's step (plus the offset it
    was itself fine-tuned with), or for weights alone the checkpoint's ``step``."""
    counters = networks.get("counters")
    if counters is None:
        return step
    return int(counters["step"]) + int(counters.get("schedule_offset", 0))


_SIZE_MISMATCH = re.compile(
    r"size mismatch for (\S+): copying a param with shape torch\.Size\(\[([^\]]*)\]\) from checkpoint, "
    r"the shape in current model is torch\.Size\(\[([^\]]*)\]\)"
)


def _mismatch(exc: Exception) -> str:
    """What load_state_dict's error says, in a few words."""
    found = _SIZE_MISMATCH.search(str(exc))
    if found:
        name, theirs, ours = found.groups()
        return f"{name} is {theirs.replace(', ', '×')} there, {ours.replace(', ', '×')} here"
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    return lines[-1] if lines else type(exc).__name__


def _start(
    learner: Any, networks: dict[str, Any], *, replay: bool, label: str, schedule_step: int = 0
) -> None:
    try:
        learner.start_from(networks, replay=replay, schedule_step=schedule_step)
    except (RuntimeError, KeyError) as exc:  # load_state_dict: another architecture
        detail = _mismatch(exc)
        raise NavrlError(
            f"--init-from: the weights of {label} do not fit this run's networks ({detail}); "
            "keep the network settings (hidden_sizes, preset, dueling) of the source"
        ) from None
