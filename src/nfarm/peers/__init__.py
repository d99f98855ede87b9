"""What users would pick instead, run through nfarm's own evaluation (``nfarm peers``).

Each peer is an adapter that trains or plans with another library and writes a TASK.md
trajectory file for the run's scenarios; :mod:`nfarm.peers.run` runs the adapters, each in a
process of its own (``python -m nfarm.peers.worker``, with the interpreter its library needs),
then judges every file with nfarm's rules (:func:`nfarm.running.check.check_runs`) and measures it as
``nfarm evaluate`` does (:class:`nfarm.running.evaluate.EvalResult`).

The budgets below are the whole of each peer's settings: ``tiny`` for CI and a first try,
``default`` for the honest comparison (docs/peers.md says why each number).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

LABELS_OF_FIT = 408_623 + 2150
"""Expert labels ``nfarm train-flagship`` used with its defaults (docs/flagship.md: 408,623 DAgger and
expert-run labels, plus the 2150 paper-protocol demonstrations)."""


@dataclass(frozen=True)
class Peer:
    name: str
    module: str
    """The adapter, ``nfarm.peers.<module>``, whose ``run(peer, settings, context)`` makes the files."""
    library: str | None
    """The module whose absence makes the peer 'missing' (None: nfarm alone)."""
    install: str
    """How to get the library, for the message when it is missing."""
    interpreter: str = "main"
    """'main': the Python running nfarm; 'imitation': the imitation environment's."""
    family: str = "nfarm"
    """Which figure its learning curve joins: 'rl' (env steps), 'labels' (expert labels) or none."""


IMITATION_SETUP = (
    "python3 -m venv .venv-imitation && .venv-imitation/bin/pip install -c constraints.txt -e . imitation==1.0.1"
)
PEERS: dict[str, Peer] = {
    p.name: p
    for p in (
        Peer("expert", "own", None, "", family="reference"),
        Peer("nfarm-dagger", "own", None, "", family="labels"),
        Peer("nfarm-dagger-crisp", "own", None, "", family="labels"),
        Peer("ppo", "rl", "stable_baselines3", "pip install 'nfarm[peers]'", family="rl"),
        Peer("sac", "rl", "stable_baselines3", "pip install 'nfarm[peers]'", family="rl"),
        Peer(
            "imitation-bc",
            "imitation_peers",
            "imitation",
            IMITATION_SETUP,
            interpreter="imitation",
            family="labels",
        ),
        Peer(
            "imitation-dagger",
            "imitation_peers",
            "imitation",
            IMITATION_SETUP,
            interpreter="imitation",
            family="labels",
        ),
        Peer("ompl-rrtconnect", "ompl_peer", "ompl", "pip install 'nfarm[peers]'", family="planner"),
    )
}

# Every budget names each peer's settings. Keys are read by the adapters; docs/peers.md explains them.
BUDGETS: dict[str, dict[str, dict[str, Any]]] = {
    "tiny": {
        "expert": {},
        "nfarm-dagger": {
            "initial_samples": 100,
            "iterations": 1,
            "scenarios_per_iteration": 2,
            "candidates_per_iteration": 4,
            "expert_scenarios": 2,
            "first_epochs": 3,
            "epochs": 2,
            "polish_epochs": 1,
            "member_epochs": 2,
            "hidden": 32,
            "members": 1,
            "curve_scenarios": 8,
        },
        "nfarm-dagger-crisp": {},  # nfarm-dagger's, set below
        "ppo": {"env_steps": 1024, "n_envs": 2, "n_steps": 256, "seeds": 1, "eval_every": 512, "curve_scenarios": 8},
        "sac": {"env_steps": 300, "learning_starts": 100, "seeds": 1, "eval_every": 150, "curve_scenarios": 8},
        "imitation-bc": {"labels": [300, 600], "epochs": 2, "batch_size": 64, "curve_scenarios": 8},
        "imitation-dagger": {"labels": 600, "rounds": 2, "epochs": 2, "batch_size": 64, "curve_scenarios": 8},
        "ompl-rrtconnect": {"planning_seconds": 0.05, "simplify_seconds": 0.02},
    },
    "default": {
        "expert": {},
        "nfarm-dagger": {"seeds": 3, "curve_scenarios": 200},  # nfarm train-flagship's defaults
        "nfarm-dagger-crisp": {"seeds": 3, "curve_scenarios": 200},
        "ppo": {
            "env_steps": 2_000_000,
            "n_envs": 8,
            "n_steps": 256,
            "seeds": 3,
            "eval_every": 100_000,
            "curve_scenarios": 200,
        },
        "sac": {
            "env_steps": 150_000,
            "learning_starts": 1000,
            "seeds": 3,
            "eval_every": 10_000,
            "curve_scenarios": 200,
        },
        "imitation-bc": {
            "labels": [25_000, 50_000, 100_000, 200_000, LABELS_OF_FIT],
            "epochs": 10,
            "batch_size": 256,
            "curve_scenarios": 200,
        },
        "imitation-dagger": {
            "labels": LABELS_OF_FIT,
            "rounds": 26,
            "epochs": 4,
            "batch_size": 256,
            "curve_scenarios": 200,
        },
        "ompl-rrtconnect": {"planning_seconds": 1.0, "simplify_seconds": 0.0},
    },
}

BUDGETS["tiny"]["nfarm-dagger-crisp"] = dict(BUDGETS["tiny"]["nfarm-dagger"])


def peer_names() -> tuple[str, ...]:
    return tuple(PEERS)
