"""``nfarm peers`` on a moderate budget, between ``tiny`` (CI) and ``default`` (hours on 2 cores):
what docs/peers.md reports until a default run is measured.

    python benchmarks/peers_moderate.py --out results/peers-moderate --n 200

The budget is registered as ``moderate`` for this process only (the CLI offers tiny and
default); the run is ``nfarm peers``'s own (same files, same measurements, resumable).
"""

from __future__ import annotations

import argparse

from nfarm.peers import BUDGETS
from nfarm.peers.run import exit_status, run_peers
from nfarm.world.scenarios import EVALUATION_SEED

LABELS = 96_038  # what nfarm-dagger used at this budget (4 rounds, seed 2026), measured
MODERATE = {
    "expert": {},
    "nfarm-dagger": {"iterations": 4, "curve_scenarios": 100},
    "nfarm-dagger-crisp": {"iterations": 4, "curve_scenarios": 100},
    "ppo": {
        "env_steps": 150_000,
        "n_envs": 8,
        "n_steps": 256,
        "seeds": 2,
        "eval_every": 25_000,
        "curve_scenarios": 100,
    },
    "sac": {"env_steps": 20_000, "learning_starts": 1000, "seeds": 1, "eval_every": 5000, "curve_scenarios": 100},
    "imitation-bc": {
        "labels": [12_000, 24_000, 48_000, LABELS],
        "epochs": 10,
        "batch_size": 256,
        "curve_scenarios": 100,
    },
    "imitation-dagger": {"labels": LABELS, "rounds": 8, "epochs": 4, "batch_size": 256, "curve_scenarios": 100},
    "ompl-rrtconnect": dict(BUDGETS["default"]["ompl-rrtconnect"]),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--seed", type=int, default=EVALUATION_SEED)
    parser.add_argument("--only", default=None)
    args = parser.parse_args()
    BUDGETS["moderate"] = MODERATE
    from nfarm.peers.run import parse_only

    results = run_peers(args.out, "moderate", n=args.n, seed=args.seed, only=parse_only(args.only))
    raise SystemExit(exit_status(results))


if __name__ == "__main__":
    main()
