"""An independent, scalar, pure-Python reading of TASK.md's rules, and policy contract checks.

Written apart from ``nfarm.task`` on purpose: tests judge nfarm's runs with it.
"""

from __future__ import annotations

import math

L = (1.0, 0.8, 0.6)
LIMITS = ((0.0, math.pi), (-5 * math.pi / 6, 5 * math.pi / 6), (-5 * math.pi / 6, 5 * math.pi / 6))
R_OBSTACLE = 0.2
GOAL_TOL = 0.05
MAX_STEP = 0.05
MAX_STEPS = 400


def joints(theta):
    x = y = a = 0.0
    points = [(0.0, 0.0)]
    for length, t in zip(L, theta, strict=True):
        a += t
        x += length * math.cos(a)
        y += length * math.sin(a)
        points.append((x, y))
    return points


def point_segment(p, a, b):
    dx, dy = b[0] - a[0], b[1] - a[1]
    t = ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)
    t = max(0.0, min(1.0, t))
    return math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy)


def outcome_of(theta, obstacle, goal):
    if any(not (lo <= t <= hi) for t, (lo, hi) in zip(theta, LIMITS, strict=True)):
        return "joint_limit"
    pts = joints(theta)
    if min(point_segment(obstacle, pts[i], pts[i + 1]) for i in range(3)) < R_OBSTACLE:
        return "collision"
    if math.hypot(pts[3][0] - goal[0], pts[3][1] - goal[1]) <= GOAL_TOL:
        return "success"
    return None


def judge_run(scenario, run):
    """Raise AssertionError unless ``run`` (TASK.md dicts) is a legal, correctly labelled run."""
    thetas = run["thetas"]
    assert run["id"] == scenario["id"]
    assert thetas[0] == scenario["theta0"], "run must start at theta0"
    assert len(thetas) - 1 <= MAX_STEPS
    for k in range(1, len(thetas)):
        for a, b in zip(thetas[k - 1], thetas[k], strict=True):
            assert abs(b - a) <= MAX_STEP, f"step {k} too large: {abs(b - a)!r}"
        verdict = outcome_of(thetas[k], scenario["obstacle"], scenario["goal"])
        if verdict is not None:
            assert k == len(thetas) - 1, f"run goes on after {verdict} at step {k}"
            assert run["outcome"] == verdict, f"labelled {run['outcome']}, rules say {verdict}"
            return
    assert run["outcome"] == "timeout", f"labelled {run['outcome']}, rules say timeout"


def judge_file(scenarios_json, trajectories_json):
    assert trajectories_json["task"] == "kelly1996"
    keys = set(trajectories_json)
    assert keys in ({"task", "policy", "runs"}, {"task", "policy", "noise", "runs"}), f"top-level keys {keys}"
    if "noise" in trajectories_json:  # TASK.md, "Sensor noise": "noise": [sigma_theta, sigma_p]
        noise = trajectories_json["noise"]
        assert isinstance(noise, list) and len(noise) == 2, f"noise {noise!r}"
        assert all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in noise), f"noise {noise!r}"
    assert len(trajectories_json["runs"]) == len(scenarios_json["scenarios"])
    for scenario, run in zip(scenarios_json["scenarios"], trajectories_json["runs"], strict=True):
        judge_run(scenario, run)
