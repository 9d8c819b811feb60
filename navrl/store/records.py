"""What the store returns: frozen records (never ORM rows) and the references it accepts."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Literal

from navrl.store.lease import LEASE_TIMEOUT_S, _lease_alive, _now
from navrl.store.urls import display_url

RunStatus = Literal["created", "running", "interrupted", "finished", "failed"]
CheckpointKind = Literal["periodic", "best", "final"]
BlobPart = Literal["state", "weights"]
Outcome = Literal["success", "collision", "timeout"]


@dataclass(frozen=True)
class Run:
    """A training run as stored (``config`` and ``tags`` are copies; changing them stores nothing)."""

    id: int
    name: str
    algo: str
    world: str
    status: RunStatus
    config: dict[str, Any]
    seed: int
    steps_done: int
    steps_planned: int
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    navrl_version: str
    host: str
    """Host of the process that last owned the run."""
    pid: int | None
    """Process id of that owner; a `running` run whose owner is gone was killed."""
    tags: tuple[str, ...]
    notes: str
    heartbeat_at: datetime | None = None
    """When the owner of a `running` run last renewed its lease."""
    damaged: str | None = None
    """What of this run's row could not be read back (its config is then empty), else None."""

    def owner_alive(self, *, timeout_s: float = LEASE_TIMEOUT_S) -> bool:
        """Whether a live process holds this `running` run's lease (this process included)."""
        return self.status == "running" and _lease_alive(
            self.host, self.pid, self.heartbeat_at, _now(), timeout_s
        )

    def owner(self) -> str:
        """The owner in words: ``process 123 on host-a``."""
        return f"process {self.pid} on {self.host}"


@dataclass(frozen=True)
class BlobInfo:
    """Size and digest of one stored part of a checkpoint."""

    size_bytes: int
    sha256: str


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint's metadata; its bytes come from :meth:`Store.load_checkpoint`."""

    id: int
    run_id: int
    step: int
    kind: CheckpointKind
    created_at: datetime
    eval_metrics: dict[str, Any] | None
    state: BlobInfo | None
    """The full resumable training state; None once pruned."""
    weights: BlobInfo | None
    """A weights-only snapshot, kept when the state is pruned; None if none was saved."""

    @property
    def resumable(self) -> bool:
        """Whether training can continue from this checkpoint."""
        return self.state is not None

    @property
    def size_bytes(self) -> int:
        return sum(part.size_bytes for part in (self.state, self.weights) if part is not None)


@dataclass(frozen=True)
class MetricSeries:
    """One metric of a run over steps, in step order."""

    run_id: int
    key: str
    steps: tuple[int, ...]
    values: tuple[float, ...]
    wall_times: tuple[float, ...]
    """Seconds since the Unix epoch when each value was logged."""

    def __len__(self) -> int:
        return len(self.steps)


@dataclass(frozen=True)
class EpisodeResult:
    """One evaluation episode."""

    seed: int
    outcome: Outcome
    episode_return: float
    steps: int
    path_length_m: float
    """Distance the robot travelled (m)."""
    optimal_distance_m: float | None = None
    """Shortest start-to-goal distance (m) SPL is measured against; None when unknown."""


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of a run's policy: its protocol and results (episodes: :meth:`Store.episodes`)."""

    id: int
    run_id: int
    checkpoint_id: int | None
    step: int
    created_at: datetime
    world: str
    episodes: int
    eval_seed: int
    deterministic: bool
    success_rate: float
    collision_rate: float
    timeout_rate: float
    mean_return: float
    mean_steps: float
    mean_path_length_m: float
    spl: float
    navrl_version: str
    task_metrics: dict[str, float] = field(default_factory=dict)
    """Figures only the run's task has (name -> number): the swing-up's time to upright and
    mean |force|; empty for navigation."""
    conditions: dict[str, Any] | None = None
    """What it changed from the run's settings: ``{"name": "10% dropout", "settings":
    {"sim.lidar.dropout_prob": 0.1}}`` (`navrl eval --robustness`); None: the run's own."""


SchemaState = Literal["current", "behind", "ahead", "unknown", "empty", "missing"]


@dataclass(frozen=True)
class SchemaStatus:
    """Which schema revision a database holds, against the one this navrl needs."""

    url: str
    revision: str | None
    head: str
    state: SchemaState
    """current (matches), behind (needs `navrl db upgrade`), ahead (made by a newer navrl),
    unknown (a revision navrl never made), empty (no tables yet), missing (a SQLite file that
    does not exist yet)."""

    def describe(self) -> str:
        where = display_url(self.url)
        if self.state == "current":
            return f"{where}: schema {self.revision} (current)"
        if self.state == "behind":
            return (
                f"{where}: schema {self.revision}, this navrl needs {self.head}; "
                f"run `navrl db upgrade --store {where}`"
            )
        if self.state == "ahead":
            return (
                f"{where}: schema {self.revision} is newer than this navrl knows ({self.head}); "
                "upgrade navrl to use this store"
            )
        if self.state == "unknown":
            return (
                f"{where}: schema {self.revision} is not one navrl ever made (this navrl's is "
                f"{self.head}); its alembic_version table was changed by hand: repair it"
            )
        what = "no such file" if self.state == "missing" else "no navrl tables"
        return (
            f"{where}: {what} yet; it gets schema {self.head} on first use, "
            f"or now with `navrl db upgrade --store {where}`"
        )


RunRef = int | str | Run
CheckpointRef = int | Checkpoint


@dataclass(frozen=True)
class SweepTrial:
    """One trial of a sweep: a point of its space with one seed, and the run that trains it."""

    point: int
    seed: int
    settings: dict[str, Any]
    """The point's settings (dotted key -> value; ``variant`` names a labelled variant)."""
    run: Run | None
    """The trial's run; None once it was deleted (continuing the sweep makes it again)."""
    attempts: int
    error: str | None


@dataclass(frozen=True)
class Sweep:
    """A stored sweep and its trials, in (point, seed) order."""

    id: int
    name: str
    spec: dict[str, Any]
    created_at: datetime
    navrl_version: str
    trials: tuple[SweepTrial, ...] = field(default=())
