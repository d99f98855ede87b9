"""Timings of the studio's API, in process (FastAPI's TestClient): a move, the expert's run, a training job.

    .venv/bin/python benchmarks/studio_timing.py

Records five expert runs as a person's session by replaying the expert's moves through
``/api/step``, saves it, and trains a controller with the page's defaults.
"""

from __future__ import annotations

import json
import tempfile
import time

import numpy as np
from fastapi.testclient import TestClient

from nfarm.expert.planner import Expert
from nfarm.running.rollout import rollout
from nfarm.studio.app import create_app
from nfarm.world.scenarios import sample_scenarios

FREE = {"theta0": [0.5, 0.3, -0.2], "obstacle": [-1.5, 1.0], "goal": [-0.5, 0.6]}


def main() -> None:
    client = TestClient(create_app(tempfile.mkdtemp()), base_url="http://127.0.0.1:8765")
    h = {"X-Nfarm-Session": client.post("/api/session", json={}).json()["session"]}
    client.post("/api/scenario/json", json={"text": json.dumps(FREE)}, headers=h)
    start = time.perf_counter()
    for k in range(200):
        client.post("/api/step", json={"dtheta": [0, 0, 0.05 if k % 2 == 0 else -0.05]}, headers=h)
    print(f"move round trip: {(time.perf_counter() - start) / 200 * 1000:.2f} ms (mean of 200)")
    client.post("/api/reset", json={}, headers=h)  # recorded as a timeout, not saved below
    expert = Expert()
    scenarios = sample_scenarios(6, rng=np.random.default_rng(11))
    rollout(expert, scenarios[0])  # compiles the planner's kernels
    for k in range(1, 6):
        world = {key: getattr(scenarios, key)[k].tolist() for key in ("theta0", "obstacle", "goal")}
        client.post("/api/scenario/json", json={"text": json.dumps(world)}, headers=h)
        for dtheta in np.diff(rollout(expert, scenarios[k]).thetas[0], axis=0):
            state = client.post("/api/step", json={"dtheta": np.clip(dtheta, -0.05, 0.05).tolist()}, headers=h).json()
        print(f"replayed run {k}: {state['outcome']} in {state['steps']} steps")
    start = time.perf_counter()
    run = client.post("/api/run", json={"policy": "expert"}, headers=h).json()
    print(f"expert run on the page: {time.perf_counter() - start:.2f} s ({run['outcome']} in {run['steps']} steps)")
    print("saved", client.post("/api/save", json={"name": "replayed"}, headers=h).json())
    start = time.perf_counter()
    job = client.post("/api/train", json={"sessions": ["replayed"]}).json()
    while (status := client.get(f"/api/train/{job['id']}").json())["state"] == "running":
        time.sleep(0.5)
    result = status["result"]
    print(f"default training job: {time.perf_counter() - start:.1f} s, training {result['train_seconds']:.1f} s")
    print(result["table"])


if __name__ == "__main__":
    main()
