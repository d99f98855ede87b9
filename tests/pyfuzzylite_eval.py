"""Evaluate an FLL engine with pyfuzzylite: ``python pyfuzzylite_eval.py ENGINE.fll OBS.npy OUT.npy``.

Run by tests/test_rules_interchange.py in an environment of its own (pyfuzzylite pins NumPy below 2,
nfarm uses NumPy 2), so it imports nothing of nfarm: OBS.npy holds the observations (n, n_inputs) in
the engine's input order, OUT.npy gets the outputs (n, n_outputs) in the engine's output order.
"""

import sys

import fuzzylite as fl
import numpy as np


def main(engine_path: str, obs_path: str, out_path: str) -> None:
    engine = fl.FllImporter().from_file(engine_path)
    obs = np.load(obs_path, allow_pickle=False)
    for k, variable in enumerate(engine.input_variables):
        variable.value = obs[:, k]
    engine.process()
    out = np.stack([np.broadcast_to(v.value, len(obs)) for v in engine.output_variables], axis=1)
    np.save(out_path, np.asarray(out, dtype=np.float64), allow_pickle=False)
    print(f"pyfuzzylite {fl.__version__}: {len(obs)} observations, {out.shape[1]} outputs")


if __name__ == "__main__":
    main(*sys.argv[1:4])
