"""An independent, scalar, pure-Python reading of TASK.md's rules, and policy contract checks.

Written apart from ``nfarm.world.task`` on purpose: tests judge nfarm's runs with it, in the default
task and in its variants ("Worlds beyond the paper": several obstacles, a moving world).
"""

from __future__ import annotations

import math

L = (1.0, 0.8, 0.6)
LIMITS = ((0.0, math.pi), (-5 * math.pi / 6, 5 * math.pi / 6), (-5 * math.pi / 6, 5 * math.pi / 6))
R_OBSTACLE = 0.2
GOAL_TOL = 0.05
MAX_STEP = 0.05
MAX_STEPS = 400
TASKS = ("kelly1996", "kelly1996-clutter", "kelly1996-moving")
SCENARIO_KEYS = {
    "kelly1996": {"id", "theta0", "obstacle", "goal"},
    "kelly1996-clutter": {"id", "theta0", "obstacles", "goal"},
    "kelly1996-moving": {"id", "theta0", "obstacle", "goal", "obstacle_velocity", "goal_velocity"},
}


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


def world_at(scenario, t):
    """(obstacle centres, goal) of a scenario entry at step t: o + t v_o and g + t v_g where it moves."""
    obstacles = scenario["obstacles"] if "obstacles" in scenario else [scenario["obstacle"]]
    goal = scenario["goal"]
    if "obstacle_velocity" in scenario:
        vo, vg = scenario["obstacle_velocity"], scenario["goal_velocity"]
        obstacles = [[o[0] + t * vo[0], o[1] + t * vo[1]] for o in obstacles]
        goal = [goal[0] + t * vg[0], goal[1] + t * vg[1]]
    return obstacles, goal


def outcome_of(theta, obstacle, goal):
    return outcome_among(theta, [obstacle], goal)


def outcome_among(theta, obstacles, goal):
    """TASK.md's verdict on a configuration; touching any of the obstacles is a collision."""
    if any(not (lo <= t <= hi) for t, (lo, hi) in zip(theta, LIMITS, strict=True)):
        return "joint_limit"
    pts = joints(theta)
    for o in obstacles:
        if min(point_segment(o, pts[i], pts[i + 1]) for i in range(3)) < R_OBSTACLE:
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
        obstacles, goal = world_at(scenario, k)
        verdict = outcome_among(thetas[k], obstacles, goal)
        if verdict is not None:
            assert k == len(thetas) - 1, f"run goes on after {verdict} at step {k}"
            assert run["outcome"] == verdict, f"labelled {run['outcome']}, rules say {verdict}"
            return
    assert run["outcome"] == "timeout", f"labelled {run['outcome']}, rules say timeout"


def check_scenario(task, scenario):
    """Raise AssertionError unless ``scenario`` is an entry of ``task``'s scenario file (TASK.md)."""
    assert set(scenario) == SCENARIO_KEYS[task], f"scenario keys {sorted(scenario)} in {task}"
    if task == "kelly1996-clutter":
        centres = scenario["obstacles"]
        assert len(centres) in (2, 3), f"{len(centres)} obstacles"
        for i in range(len(centres)):
            for j in range(i):
                gap = math.hypot(centres[i][0] - centres[j][0], centres[i][1] - centres[j][1])
                assert gap >= 0.5, f"obstacles {j} and {i} {gap} apart"
    for key in ("obstacle_velocity", "goal_velocity"):
        if key in scenario:
            v = scenario[key]
            numbers = all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
            assert len(v) == 2 and numbers, f"{key} {v!r}"


def judge_file(scenarios_json, trajectories_json, task="kelly1996"):
    assert task in TASKS
    assert scenarios_json["task"] == task and trajectories_json["task"] == task
    keys = set(trajectories_json)
    assert keys in ({"task", "policy", "runs"}, {"task", "policy", "noise", "runs"}), f"top-level keys {keys}"
    if "noise" in trajectories_json:  # TASK.md, "Sensor noise": "noise": [sigma_theta, sigma_p]
        noise = trajectories_json["noise"]
        assert isinstance(noise, list) and len(noise) == 2, f"noise {noise!r}"
        assert all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in noise), f"noise {noise!r}"
    assert len(trajectories_json["runs"]) == len(scenarios_json["scenarios"])
    for scenario, run in zip(scenarios_json["scenarios"], trajectories_json["runs"], strict=True):
        check_scenario(task, scenario)
        judge_run(scenario, run)
