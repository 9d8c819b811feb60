"""How a navigation policy holds up on a robot that is not the simulated one: `navrl eval RUN
--robustness` runs the test episodes under each standard perturbation of the sensor and the
drive and stores every result with the run (an evaluation whose ``conditions`` name it).

Each perturbation changes the run's own settings (the nominal robot: domain randomisation
off, as in every evaluation) and nothing else; the episodes — layouts, starts, goals — are
the test episodes of `navrl eval`, so a drop in success is the perturbation's alone (the
noise draws of a perturbed sensor or drive differ, as they must).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from navrl.config import SimConfig, apply_overrides
from navrl.errors import NavrlError
from navrl.evaluate import (
    EvalResult,
    UnstoredEvaluation,
    eval_seed,
    evaluate_policy,
    load_checkpoint_policy,
    store_result,
)
from navrl.store import StoreError


@dataclass(frozen=True)
class Perturbation:
    """A named change of the nominal robot's settings (dotted keys of the run config)."""

    name: str
    description: str
    settings: Callable[[SimConfig], dict[str, Any]]


STANDARD: tuple[Perturbation, ...] = (
    Perturbation(
        "noise ×3",
        "lidar range noise three times the run's (at least 3 cm)",
        lambda sim: {"sim.lidar.noise_std_m": max(3 * sim.lidar.noise_std_m, 0.03)},
    ),
    Perturbation(
        "10% dropout",
        "one beam in ten returns nothing",
        lambda sim: {"sim.lidar.dropout_prob": max(sim.lidar.dropout_prob, 0.1)},
    ),
    Perturbation(
        "latency 2 periods",
        "commands take effect two control periods later than the run's",
        lambda sim: {"sim.robot.latency_steps": sim.robot.latency_steps + 2},
    ),
    Perturbation(
        "range bias +5 cm",
        "every hit reads 5 cm too far",
        lambda sim: {"sim.lidar.range_bias_m": sim.lidar.range_bias_m + 0.05},
    ),
    Perturbation(
        "actuation noise 10%",
        "the applied v and ω are off by 10% (1 s.d.), every step",
        lambda sim: {"sim.robot.actuation_noise": max(sim.robot.actuation_noise, 0.1)},
    ),
    Perturbation(
        "wheel slip 20%",
        "a fifth of the commanded motion is lost",
        lambda sim: {"sim.robot.slip": max(sim.robot.slip, 0.2)},
    ),
)
"""The standard perturbations, in the order the table lists them (after the nominal row)."""


@dataclass(frozen=True)
class Condition:
    """One row of a robustness table: the perturbation (None: nominal) and its evaluation."""

    name: str
    settings: dict[str, Any]
    result: EvalResult

    def to_dict(self, nominal: EvalResult) -> dict[str, Any]:
        drop = nominal.rates["success"] - self.result.rates["success"]
        return {"name": self.name, "settings": self.settings, "success_drop": drop, **self.result.to_dict()}


def evaluate_robustness(
    store,
    run_ref: int | str,
    *,
    which: str = "best",
    world: str | None = None,
    episodes: int = 200,
    seed: int = 0,
):
    """The checkpoint on the test episodes, nominal and under each standard perturbation, all
    stored (the nominal one as `navrl eval` stores it); returns (conditions, checkpoint)."""
    loaded = load_checkpoint_policy(store, run_ref, which=which, world=world)
    run, checkpoint, cfg = loaded.run, loaded.checkpoint, loaded.config
    if cfg.env != "nav":
        raise NavrlError(
            f"--robustness: run {run.id} ({run.name}) is a {cfg.env} run; the perturbations are the "
            "navigation robot's sensor and drive"
        )
    store.check_writable(run.id)  # before the episodes, not after them
    perturbed = [(p.name, p.settings(cfg.sim)) for p in STANDARD]
    for name, settings in perturbed:  # every one possible for this run, before any episode
        try:
            apply_overrides(cfg, settings)
        except NavrlError as exc:
            raise NavrlError(
                f"--robustness: '{name}' cannot be applied to run {run.id} ({run.name}): {exc}"
            ) from None
    rows = [Condition("nominal", {}, evaluate_under(loaded, {}, episodes=episodes, seed=seed))]
    for name, settings in perturbed:
        rows.append(Condition(name, settings, evaluate_under(loaded, settings, episodes=episodes, seed=seed)))
    try:
        for row in [*rows[1:], rows[0]]:  # the nominal one last: `runs list` shows the last evaluation
            conditions = None if row.name == "nominal" else {"name": row.name, "settings": row.settings}
            store_result(store, checkpoint, row.result, conditions)
    except StoreError as exc:  # the run deleted meanwhile, a disk that filled: show the table anyway
        raise UnstoredEvaluation(f"this evaluation is not stored: {exc}", rows, checkpoint) from None
    return rows, checkpoint


def evaluate_under(loaded, settings: dict[str, Any], *, episodes: int, seed: int) -> EvalResult:
    """A loaded checkpoint's policy (:func:`navrl.evaluate.load_checkpoint_policy`) on the test
    episodes of ``seed`` with ``settings`` (dotted keys) changed from the run's; not stored."""
    sim = apply_overrides(loaded.config, settings).sim if settings else loaded.config.sim
    return evaluate_policy(loaded.policy(), sim, episodes=episodes, seed=eval_seed(seed))
