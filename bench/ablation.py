"""The textbook DQN ablation in the boxes world, then `navrl compare` on it.

    python bench/ablation.py --store /tmp/ablation.db --seeds 1 2 3 4 5 --steps 100000

Variants (every other setting is navrl's default: 3-step returns, soft target τ = 0.005,
ε 1 → 0.05 over 40k steps, Adam 5e-4, batch 128):

    dqn             replay + target network, plain Q head, max-target (Mnih et al. 2015)
    no-replay       dqn learning from each new transition only (dqn.replay.enabled=false)
    no-target       dqn bootstrapping from the online network (dqn.target_update=none)
    double-dueling  dqn with double Q-learning and a dueling head (navrl's default DQN)

Each run is a real `navrl train` process (``--parallel`` at a time), evaluated by
`navrl eval --episodes N` on the test episodes; the script ends with the compare command and
its output. Runs already in the store under the same name are skipped, so a killed script
continues where it stopped.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

PLAIN = ["--set", "dqn.double=false", "--set", "dqn.dueling=false"]
VARIANTS: dict[str, list[str]] = {
    "dqn": PLAIN,
    "no-replay": [*PLAIN, "--set", "dqn.replay.enabled=false"],
    "no-target": [*PLAIN, "--set", "dqn.target_update=none"],
    "double-dueling": [],
}


def navrl(*args: str, json_out: bool = True) -> dict | str:
    command = [sys.executable, "-m", "navrl.cli", *args] + (["--json"] if json_out else [])
    out = subprocess.run(command, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"navrl {' '.join(args)} failed: {out.stderr.strip()}")
    return json.loads(out.stdout) if json_out else out.stdout


def existing(store: str) -> dict[str, dict]:
    try:
        return {r["name"]: r for r in navrl("runs", "list", "--store", store)}
    except SystemExit:
        return {}


def one(variant: str, seed: int, args: argparse.Namespace, done: dict[str, dict]) -> str | None:
    """Train (or finish) and evaluate one run; its name, or None when a command failed."""
    name = f"ablation-{variant}-s{seed}"
    try:
        train_and_eval(name, variant, seed, args, done)
    except SystemExit as failed:
        print(f"  {name}: {failed}", flush=True)
        return None
    return name


def train_and_eval(
    name: str, variant: str, seed: int, args: argparse.Namespace, done: dict[str, dict]
) -> None:
    if name not in done:
        train = ["train", "--algo", "dqn", "--world", args.world, "--steps", str(args.steps)]
        train += ["--seed", str(seed), "--name", name, "--store", args.store, *VARIANTS[variant]]
        print("$ navrl " + " ".join(train), flush=True)
        start = time.perf_counter()
        navrl(*train)
        print(f"  {name}: trained in {(time.perf_counter() - start) / 60:.1f} min", flush=True)
    elif done[name]["status"] != "finished":
        print(f"$ navrl resume {name}", flush=True)
        navrl("resume", name, "--store", args.store)
    ev = navrl("eval", name, "--episodes", str(args.episodes), "--store", args.store)
    print(f"  {name}: test success {ev['success_rate']:.1%}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--store", required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--world", default="boxes")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = parser.parse_args()

    done = existing(args.store)
    jobs = [(v, s) for s in args.seeds for v in args.variants]
    with ThreadPoolExecutor(args.parallel) as pool:
        names = list(pool.map(lambda job: one(*job, args, done), jobs))
    if None in names:
        raise SystemExit("some runs failed (see above); run the script again to retry them")
    compare = ["compare", *names, "--store", args.store]  # groups: same config but the seed
    print("\n$ navrl " + " ".join(compare), flush=True)
    print(navrl(*compare, json_out=False))
    print(navrl(*compare, "--markdown", json_out=False))


if __name__ == "__main__":
    main()
