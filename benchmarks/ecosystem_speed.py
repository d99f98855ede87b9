"""Speed of the ecosystem paths: an exported controller in ONNX Runtime against ``act``, and
the environment stepped alone, natively vectorised, and through Gymnasium's SyncVectorEnv.

    python benchmarks/ecosystem_speed.py --model results/models/flagship.npz

The ONNX file is exported next to the model first (``nfarm export``'s own code).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import onnxruntime as ort

import nfarm
from nfarm.control.export import check_onnx, export_onnx, random_observations


def per_call(f, reps: int) -> float:
    f()
    start = time.perf_counter()
    for _ in range(reps):
        f()
    return (time.perf_counter() - start) / reps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="model file (.npz)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    model = nfarm.load_policy(args.model)
    onnx_path = Path(args.model).with_suffix(".onnx")
    start = time.perf_counter()
    export_onnx(model, onnx_path)
    print(f"export: {time.perf_counter() - start:.1f} s, {onnx_path.stat().st_size / 1e6:.2f} MB")
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(str(onnx_path), options, providers=["CPUExecutionProvider"])
    obs = random_observations(10_000, rng=np.random.default_rng(args.seed))
    worst = check_onnx(model, onnx_path, len(obs), seed=args.seed)
    print(f"max |ONNX Runtime - act| over {len(obs)} random observations: {worst:.1e} rad")
    for n, reps in ((1, 300), (1000, 5)):
        x, memory = obs[:n], model.start_runs(n)  # escape's memory, for a model with it
        feeds = {"obs": x, "memory": memory} if "escape" in model.heuristics else {"obs": x}
        runtime = per_call(lambda feeds=feeds: session.run(None, feeds), reps)
        numpy = per_call(lambda x=x, memory=memory: model.act_with_memory(x, memory), reps)
        print(
            f"batch {n}: ONNX Runtime (1 thread) {1e6 * runtime:.0f} us a call ({n / runtime:.0f} decisions/s), "
            f"act {1e6 * numpy:.0f} us ({n / numpy:.0f}/s)"
        )

    rng = np.random.default_rng(args.seed)
    env = gym.make(nfarm.ENV_ID)
    env.reset(seed=args.seed)
    single = per_call(lambda: _step_or_reset(env, rng), 2000)
    print(f"env: {1 / single:.0f} steps/s (one env)")
    for mode in ("vector_entry_point", "sync"):
        vec = gym.make_vec(nfarm.ENV_ID, num_envs=64, vectorization_mode=mode)
        vec.reset(seed=args.seed)
        seconds = per_call(lambda vec=vec: vec.step(rng.uniform(-0.05, 0.05, (64, 3))), 100)
        print(f"env, 64 at once ({mode}): {64 / seconds:.0f} steps/s")


def _step_or_reset(env, rng) -> None:
    _, _, terminated, truncated, _ = env.step(rng.uniform(-0.05, 0.05, 3))
    if terminated or truncated:
        env.reset()


if __name__ == "__main__":
    main()
