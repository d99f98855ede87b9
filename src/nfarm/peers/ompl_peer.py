"""OMPL's RRT-Connect (PyPI ``ompl``) in nfarm's joint space, with OMPL's path simplification.

For each scenario: the state space is the box of the joint limits; a state is valid when the
arm is within its limits and touches no obstacle (``Task.within_limits``, ``Task.touches``:
nfarm's own geometry); the goal is a set of configurations whose end-effector lies on the goal
point (inverse kinematics over the last link's angle, both elbows, the valid ones kept:
OMPL's ``GoalStates``). The simplified path is cut into steps of at most 0.05 rad per joint
and replayed through nfarm's rollout, which judges it by TASK.md's rules; a scenario without a
path within the time limit stays put (a timeout).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from nfarm.peers.common import Context, ReplayPolicy, cut_path
from nfarm.running.rollout import rollout
from nfarm.world.task import Task

GOAL_ANGLES = 180  # last-link angles tried for the goal configurations (two elbows each)
CHECK_RESOLUTION = 0.01  # [rad] motions are checked at states this far apart (OMPL's resolution)


def goal_configurations(task: Task, obstacle: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Valid configurations (m, 3) whose end-effector is on ``goal``: the last link at each of
    ``GOAL_ANGLES`` angles, the wrist reached with the elbow either way."""
    l1, l2, l3 = task.link_lengths
    phi = np.linspace(0.0, 2 * np.pi, GOAL_ANGLES, endpoint=False)
    wrist = goal[None, :] - l3 * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    r2 = np.sum(wrist * wrist, axis=1)
    c2 = (r2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    ok = np.abs(c2) <= 1
    out = []
    for sign in (1.0, -1.0):
        t2 = sign * np.arccos(np.clip(c2, -1, 1))
        t1 = np.arctan2(wrist[:, 1], wrist[:, 0]) - np.arctan2(l2 * np.sin(t2), l1 + l2 * np.cos(t2))
        t1 = np.mod(t1, 2 * np.pi)
        t3 = np.mod(phi - t1 - t2 + np.pi, 2 * np.pi) - np.pi
        out.append(np.stack([t1, t2, t3], axis=1)[ok])
    q = np.concatenate(out)
    keep = task.within_limits(q) & ~task.touches(q, obstacle) & task.at_goal(q, goal)
    return q[keep]


def plan(task: Task, theta0: np.ndarray, obstacle: np.ndarray, goal: np.ndarray, settings: dict[str, Any]):
    """One scenario: (vertices of the simplified path or None, planning seconds, solved)."""
    from ompl import base as ob
    from ompl import geometric as og

    start_clock = time.perf_counter()
    space = ob.RealVectorStateSpace(3)
    bounds = ob.RealVectorBounds(3)
    for i, (low, high) in enumerate(task.qlim):
        bounds.setLow(i, float(low))
        bounds.setHigh(i, float(high))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)

    def valid(state: Any) -> bool:
        q = np.array([state[0], state[1], state[2]])
        return bool(task.within_limits(q)) and not bool(task.touches(q, obstacle))

    setup.setStateValidityChecker(valid)
    info = setup.getSpaceInformation()
    info.setStateValidityCheckingResolution(CHECK_RESOLUTION / space.getMaximumExtent())
    start = space.allocState()
    for i in range(3):
        start[i] = float(theta0[i])
    targets = goal_configurations(task, obstacle, goal)
    if not len(targets):
        return None, time.perf_counter() - start_clock, False
    goal_states = ob.GoalStates(info)
    kept = []  # the states must outlive the goal that refers to them
    for q in targets:
        state = space.allocState()
        for i in range(3):
            state[i] = float(q[i])
        goal_states.addState(state)
        kept.append(state)
    setup.setStartState(start)
    setup.setGoal(goal_states)
    setup.setPlanner(og.RRTConnect(info))
    solved = setup.solve(float(settings["planning_seconds"]))
    if not (solved and setup.haveExactSolutionPath()):
        return None, time.perf_counter() - start_clock, False
    setup.simplifySolution(float(settings["simplify_seconds"]))
    path = setup.getSolutionPath()
    vertices = np.array([[path.getState(k)[i] for i in range(3)] for k in range(path.getStateCount())])
    return vertices, time.perf_counter() - start_clock, True


def run(peer: str, settings: dict[str, Any], context: Context) -> dict[str, Any]:
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_ERROR)
    ou.RNG.setSeed(int(context.seed) + 1)  # OMPL refuses seed 0
    task, s = context.task, context.scenarios
    paths, seconds, solved = [], [], []
    for k in range(len(s)):
        vertices, took, ok = plan(task, s.theta0[k], s.obstacle[k], s.goal[k], settings)
        paths.append(s.theta0[k][None] if vertices is None else cut_path(vertices, task.max_step))
        if vertices is not None:
            paths[-1][0] = s.theta0[k]  # exactly theta(0), as TASK.md's runs start
        seconds.append(took)
        solved.append(ok)
        if (k + 1) % 100 == 0:
            context.say(f"planned {k + 1} of {len(s)} scenarios")
    runs = rollout(ReplayPolicy(peer, paths), s, task=task)
    t = np.array(seconds)
    return {
        "files": [context.save(runs)],
        "used": {"planning_seconds_total": float(t.sum())},
        "planning_seconds": {
            "mean": float(t.mean()),
            "median": float(np.median(t)),
            "p90": float(np.percentile(t, 90)),
            "max": float(t.max()),
        },
        "paths_found": int(np.sum(solved)),
        "path_steps_over_limit": int(sum(len(p) - 1 > task.max_steps for p in paths)),
        "note": "RRT-Connect (OMPL defaults: range from the space's extent), GoalStates from inverse kinematics, "
        "SimpleSetup.simplifySolution; motions checked every 0.01 rad",
    }
