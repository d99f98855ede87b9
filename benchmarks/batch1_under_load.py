"""The flagship's decision at batch 1, shared out between the cores and on one core, beside busy processes.

    python benchmarks/batch1_under_load.py --model results/models/flagship.npz --busy 0,1,2

For each count of busy processes (each a loop that never sleeps, started before and stopped after the
measurement), ``act_with_memory`` of one observation, timed as ``nfarm bench`` times it (its ``Timer``), first with
numba's threads (the committee's rule bases shared out between the cores), then after
``numba.set_num_threads(1)`` (one core). The shared-out call waits for every core at each pass.
"""

from __future__ import annotations

import argparse
import multiprocessing
import time

import numba
import numpy as np

import nfarm
from nfarm.experiments.bench import BenchSettings, Timer, _observations


def busy() -> None:
    while True:
        pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="results/models/flagship.npz")
    parser.add_argument("--busy", default="0,1,2", help="counts of busy processes, comma-separated")
    args = parser.parse_args()
    model = nfarm.load_policy(args.model).with_(sensor_filter=False)
    obs, memory = _observations(1, np.random.default_rng(0)), model.start_runs(1)
    threads, timer = numba.get_num_threads(), Timer(BenchSettings())
    for count in (int(c) for c in args.busy.split(",")):
        loops = [multiprocessing.get_context("spawn").Process(target=busy, daemon=True) for _ in range(count)]
        for loop in loops:
            loop.start()
        time.sleep(0.5)
        numba.set_num_threads(threads)
        shared = 1e6 * timer(lambda: model.act_with_memory(obs, memory))
        numba.set_num_threads(1)
        alone = 1e6 * timer(lambda: model.act_with_memory(obs, memory))
        for loop in loops:
            loop.terminate()
            loop.join()
        print(f"{count} busy: shared out over {threads} cores {shared:.0f} us, one core {alone:.0f} us")


if __name__ == "__main__":
    main()
