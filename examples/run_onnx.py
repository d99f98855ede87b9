"""Run an exported controller with ONNX Runtime and NumPy alone (no PyTorch, no nfarm).

    nfarm export flagship.npz --onnx flagship.onnx
    python examples/run_onnx.py flagship.onnx

The graph takes TASK.md's seven inputs, obs (n, 7) float64, and returns the
command dtheta (n, 3) [rad], heuristics included. A model with the ``escape``
heuristic (the flagship) also takes each run's memory (n, 3) and returns the next
one, which goes back in at the next step. The arm's kinematics below (TASK.md)
close the loop on one scenario.
"""

import sys

import numpy as np
import onnxruntime as ort

LINKS = np.array([1.0, 0.8, 0.6])  # [m]


def end_effector(theta: np.ndarray) -> np.ndarray:
    angles = np.cumsum(theta)
    return np.array([np.sum(LINKS * np.cos(angles)), np.sum(LINKS * np.sin(angles))])


session = ort.InferenceSession(sys.argv[1], providers=["CPUExecutionProvider"])
remembers = "memory" in [i.name for i in session.get_inputs()]
memory = np.array([[np.inf, 0.0, 0.0]])  # a run that has not started: closest distance, decisions since, driver
theta = np.array([0.0, 0.0, 0.0])  # stretched along +x
obstacle, goal = np.array([1.2, 1.2]), np.array([-0.8, 1.6])
for step in range(1, 401):
    e = end_effector(theta)
    obs = np.concatenate([theta, obstacle - e, goal - e])[None]
    if remembers:
        dtheta, memory = session.run(["dtheta", "next_memory"], {"obs": obs, "memory": memory})
    else:
        (dtheta,) = session.run(["dtheta"], {"obs": obs})
    theta = theta + dtheta[0]
    if np.linalg.norm(end_effector(theta) - goal) <= 0.05:
        print(f"reached the goal in {step} steps; theta = {np.round(theta, 3).tolist()}")
        break
else:
    print("did not reach the goal in 400 steps")
