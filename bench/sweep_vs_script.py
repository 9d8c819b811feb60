"""The README's DQN ablation (4 variants × 5 seeds, each trained then tested on 200 episodes)
two ways on this machine, one after the other: as one `navrl sweep` command, and as the
hand-written script that starts `navrl train` and `navrl eval` processes two at a time
(bench/ablation.py). Prints each one's wall time, their ratio, and whether the two produced
the same runs (each seed's test success, run by run).

    python bench/sweep_vs_script.py --dir /tmp/sweep-bench                  # the README's figures
    python bench/sweep_vs_script.py --dir /tmp/sb --steps 5000 --seeds 1 2  # a quick look

Each side gets a store of its own in --dir (sweep.db, script.db); a side whose store exists
is not run again, so an interrupted bench continues with the side it had not finished.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: The ablation's variants as `navrl sweep --variant` points (bench/ablation.py's VARIANTS).
VARIANTS = [
    "dqn: dqn.double=false dqn.dueling=false",
    "no-replay: dqn.double=false dqn.dueling=false dqn.replay.enabled=false",
    "no-target: dqn.double=false dqn.dueling=false dqn.target_update=none",
    "double-dueling:",
]


def timed(command: list[str], log: Path) -> float:
    """Run ``command`` with its output in ``log``; its wall time in seconds (it must succeed)."""
    print("$ " + " ".join(command), flush=True)
    start = time.perf_counter()
    with log.open("w") as out:
        done = subprocess.run(command, stdout=out, stderr=subprocess.STDOUT, check=False)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"failed ({done.returncode}); see {log}")
    print(f"  {wall / 60:.1f} min", flush=True)
    return wall


def test_success(store: Path) -> dict[str, float]:
    """Each run's test success rate (its last `navrl eval` evaluation), by run name."""
    listed = subprocess.run(
        [sys.executable, "-m", "navrl", "compare", "--store", str(store), "--eval", "test", "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    return {run["name"]: run["score"] for run in json.loads(listed.stdout)["runs"]}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--dir", required=True, type=Path)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    args.dir.mkdir(parents=True, exist_ok=True)
    seeds = ",".join(map(str, args.seeds))
    sweep = [sys.executable, "-m", "navrl", "sweep", "ablation", "--seeds", seeds, "--steps", str(args.steps)]
    sweep += ["--world", "boxes", "--test-episodes", str(args.episodes), "--workers", str(args.workers)]
    sweep += [item for variant in VARIANTS for item in ("--variant", variant)]
    sweep += ["--store", str(args.dir / "sweep.db")]
    script = [sys.executable, str(HERE / "ablation.py"), "--store", str(args.dir / "script.db")]
    script += ["--seeds", *map(str, args.seeds), "--steps", str(args.steps), "--episodes", str(args.episodes)]
    script += ["--parallel", str(args.workers)]
    walls = {}
    for side, command in (("sweep", sweep), ("script", script)):
        timing = args.dir / f"{side}.wall_s"
        if timing.exists():
            walls[side] = float(timing.read_text())
            print(f"{side}: done before, {walls[side] / 60:.1f} min", flush=True)
            continue
        store = args.dir / f"{side}.db"
        if store.exists():
            os.remove(store)  # an interrupted side is timed again from the start
        walls[side] = timed(command, args.dir / f"{side}.log")
        timing.write_text(f"{walls[side]:.3f}")
    by_sweep, by_script = test_success(args.dir / "sweep.db"), test_success(args.dir / "script.db")
    same = sum(by_sweep.get(name) == score for name, score in by_script.items())
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print(f"{len(args.seeds) * len(VARIANTS)} runs of {args.steps:,} steps, {args.workers} at a time")
    print(f"navrl sweep:          {walls['sweep'] / 60:.1f} min")
    print(f"hand-written script:  {walls['script'] / 60:.1f} min")
    print(f"sweep / script:       {walls['sweep'] / walls['script']:.2f}×")
    print(f"runs with the same test success on both sides: {same} of {len(by_script)}")


if __name__ == "__main__":
    main()
