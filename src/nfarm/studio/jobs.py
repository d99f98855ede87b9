"""Training a controller from recorded sessions in a background thread, with progress to poll.

Recorded sessions (optionally merged with expert demonstrations under the
paper's protocol; in a variant of the task, on its random scenarios) train a preset
with ``nfarm.learning.train.train_preset``; the model is saved into the data folder and evaluated with
``nfarm.running.evaluate`` on seeded scenarios of the task.
"""

from __future__ import annotations

import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nfarm.control.fuzzy import preset
from nfarm.errors import NfarmError
from nfarm.learning.demos import Demonstrations
from nfarm.studio.session import NotFound
from nfarm.world.task import KELLY1996, Task


class Busy(NfarmError):
    """A training job is already running."""


@dataclass(frozen=True)
class TrainJobSettings:
    """What one training job does (validated by the web layer)."""

    preset: str
    epochs: int
    expert_samples: int
    """Expert demonstrations (the paper's protocol) merged with the sessions; 0 for none."""
    eval_scenarios: int
    """Random scenarios the trained model is evaluated on; 0 skips the evaluation."""
    seed: int
    model_path: Path


def merge(parts: list[Demonstrations]) -> Demonstrations:
    """One dataset from several, each keeping its runs apart (episode ids offset)."""
    offset, episodes = 0, []
    for part in parts:
        episodes.append(part.episode + offset)
        offset += int(part.episode.max()) + 1 if len(part) else 0
    return Demonstrations(
        np.concatenate([p.obs for p in parts]),
        np.concatenate([p.actions for p in parts]),
        np.concatenate(episodes),
        {"merged": [p.settings for p in parts]},
    )


class TrainJob:
    """One training run; ``status()`` is safe to call from any thread while it runs."""

    def __init__(self, job_id: str, settings: TrainJobSettings, sessions: list[Demonstrations], task: Task = KELLY1996):
        preset(settings.preset)  # an unknown preset fails here, before the thread starts
        self.id = job_id
        self.settings = settings
        self.sessions = sessions
        self.task = task
        self._lock = threading.Lock()
        self._status: dict[str, Any] = {"id": job_id, "state": "running", "phase": "starting", "done": 0, "total": 1}
        self.thread = threading.Thread(target=self._run, name=f"nfarm-train-{job_id}", daemon=True)

    def status(self) -> dict[str, Any]:
        with self._lock:
            return dict(self._status)

    def _update(self, **changes: Any) -> None:
        with self._lock:
            self._status.update(changes)

    def _run(self) -> None:
        start = time.perf_counter()
        try:
            result = self._train()
        except NfarmError as exc:
            self._update(state="failed", phase="failed", message=str(exc))
        except Exception as exc:  # a bug: report it on the page instead of dying silently
            traceback.print_exc()
            self._update(state="failed", phase="failed", message=f"{type(exc).__name__}: {exc}")
        else:
            self._update(state="done", phase="done", result=result, seconds=time.perf_counter() - start)

    def _train(self) -> dict[str, Any]:
        from nfarm.learning.demos import make_demos
        from nfarm.learning.train import TrainSettings, train_preset
        from nfarm.running.evaluate import evaluate, expert_verdicts
        from nfarm.world.scenarios import sample_scenarios

        s = self.settings
        parts = list(self.sessions)
        if s.expert_samples:
            self._update(phase=f"recording {s.expert_samples} expert samples", done=0, total=1)
            parts.append(make_demos(s.expert_samples, rng=np.random.default_rng(s.seed), task=self.task))
        demos = merge(parts)
        self._update(phase=f"training {s.preset} on {len(demos)} samples", done=0, total=s.epochs)
        model, report = train_preset(
            preset(s.preset),
            demos,
            TrainSettings(epochs=s.epochs, seed=s.seed),
            task=self.task,
            on_epoch=lambda epoch, rms: self._update(done=epoch, rms=rms),
        )
        model.save(s.model_path)
        result: dict[str, Any] = {
            "model": s.model_path.stem,
            "samples": len(demos),
            "final_rms": report.final_rms,
            "train_seconds": report.seconds,
        }
        if s.eval_scenarios:
            self._update(phase=f"evaluating on {s.eval_scenarios} scenarios (seed {s.seed})", done=0, total=1)
            scenarios = sample_scenarios(s.eval_scenarios, rng=np.random.default_rng(s.seed), task=self.task)
            solvable, _ = expert_verdicts(scenarios, task=self.task, workers=1)
            evaluation, _ = evaluate(model, scenarios, solvable, task=self.task)
            result["evaluation"] = evaluation.to_json()
            result["table"] = evaluation.table()
        return result


class JobBoard:
    """Training jobs by id; at most one runs at a time (training takes the machine's cores)."""

    def __init__(self) -> None:
        self._jobs: dict[str, TrainJob] = {}
        self._lock = threading.Lock()

    def start(self, job: TrainJob) -> TrainJob:
        with self._lock:
            if any(j.thread.is_alive() for j in self._jobs.values()):
                raise Busy("a training job is already running; wait for it to finish")
            self._jobs[job.id] = job
            job.thread.start()
            return job

    def get(self, job_id: str) -> TrainJob:
        with self._lock:
            if job_id not in self._jobs:
                raise NotFound(f"no training job {job_id!r}")
            return self._jobs[job_id]
