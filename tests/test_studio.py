"""The studio's web API (FastAPI TestClient): task rules, recording, scenarios, runs, training, guards."""

import json
import os
import re
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="the studio extra (fastapi, uvicorn) is not installed")
from fastapi.testclient import TestClient  # noqa: E402

from nfarm.apps.cli import main  # noqa: E402
from nfarm.control.controllers import Greedy  # noqa: E402
from nfarm.learning.demos import Demonstrations, paper_scenarios  # noqa: E402
from nfarm.running.rollout import rollout  # noqa: E402
from nfarm.studio.app import create_app  # noqa: E402
from nfarm.world.scenarios import Scenarios, sample_scenarios  # noqa: E402
from nfarm.world.task import CLUTTER, KELLY1996, MOVING, RUNNING  # noqa: E402

BASE = "http://127.0.0.1:8765"
# From the stretched-out start theta = 0, four +0.05 steps of theta1 reach this goal.
REACH = {"theta0": [0.0, 0.0, 0.0], "obstacle": [-1.5, 1.0], "goal": [2.4 * np.cos(0.2), 2.4 * np.sin(0.2)]}
# ... and the fourth step of theta1 puts link 1 into this obstacle (1.5 m out at 0.3 rad).
HIT = {"theta0": [0.0, 0.0, 0.0], "obstacle": [1.5 * np.cos(0.3), 1.5 * np.sin(0.3)], "goal": [0.0, 1.8]}


# Clutter: theta1 + 0.05 from the stretched-out start puts link 3 into the second obstacle, while the
# first stays the nearest before the move and clear after it.
CLUTTER_HIT = {"theta0": [0.0, 0.0, 0.0], "obstacles": [[1.0, -0.25], [2.0, 0.29]], "goal": [-1.0, 1.0]}
CLUTTER_REACH = {"theta0": [0.0, 0.0, 0.0], "obstacles": [[-1.5, 1.0], [-0.5, 2.0], [0.5, 2.1]], "goal": REACH["goal"]}
# Moving: the obstacle drifts down onto the still arm, 1 mm clear at step 0 and 1 mm inside at step 1.
DRIFT = {
    "theta0": [0.0, 0.0, 0.0],
    "obstacle": [2.0, 0.201],
    "goal": [0.0, 1.8],
    "obstacle_velocity": [0.0, -0.002],
    "goal_velocity": [0.001, 0.0],
}


@pytest.fixture
def data(tmp_path):
    return tmp_path / "data"


@pytest.fixture
def client(data):
    with TestClient(create_app(data), base_url=BASE, raise_server_exceptions=False) as c:
        yield c


def open_session(client, scenario=None):
    state = client.post("/api/session", json={}).json()
    headers = {"X-Nfarm-Session": state["session"]}
    if scenario is not None:
        r = client.post("/api/scenario/json", json={"text": json.dumps(scenario)}, headers=headers)
        assert r.status_code == 200, r.text
    return headers


def step(client, headers, dtheta, times=1):
    for _ in range(times):
        r = client.post("/api/step", json={"dtheta": list(dtheta)}, headers=headers)
    return r


def finished(client, job):
    """The training job's status once it has stopped running (or after 30 s)."""
    for _ in range(300):
        status = client.get(f"/api/train/{job}").json()
        if status["state"] != "running":
            break
        time.sleep(0.1)
    return status


def test_moves_are_judged_by_the_task(client):
    h = open_session(client, REACH)
    states = [step(client, h, [0.05, 0, 0]).json() for _ in range(4)]
    assert [s["outcome"] for s in states] == [None, None, None, "success"]
    assert states[-1]["theta"] == pytest.approx([0.2, 0, 0], abs=1e-12)
    assert states[-1]["steps"] == 4
    theta = np.array(states[1]["theta"])
    assert np.array(states[1]["arm"]) == pytest.approx(KELLY1996.fkine_all(theta))
    assert states[1]["goal_distance"] == pytest.approx(np.linalg.norm(KELLY1996.fkine(theta) - REACH["goal"]))
    r = step(client, h, [0.05, 0, 0])
    assert r.status_code == 409 and "ended (success)" in r.json()["error"]

    h = open_session(client, HIT)
    outcomes = [step(client, h, [0.05, 0, 0]).json()["outcome"] for _ in range(4)]
    assert outcomes == [None, None, None, "collision"]

    h = open_session(client, REACH)  # theta1 may not go below 0
    assert step(client, h, [-0.01, 0, 0]).json()["outcome"] == "joint_limit"


def test_steps_are_bounded_and_runs_time_out(client):
    h = open_session(client, REACH)
    r = step(client, h, [0.0500001, 0, 0])
    assert r.status_code == 422 and "dtheta.0" in r.json()["error"]
    for k in range(KELLY1996.max_steps):
        state = step(client, h, [0, 0, 0.05 if k % 2 == 0 else -0.05]).json()
    assert state["steps"] == 400 and state["outcome"] == "timeout"
    assert state["recorded"]["outcomes"]["timeout"] == 1


def test_a_run_stopped_early_is_recorded_as_a_timeout(client):
    h = open_session(client, REACH)
    step(client, h, [0.05, 0, 0], times=2)
    state = client.post("/api/reset", json={}, headers=h).json()
    assert state["steps"] == 0 and state["theta"] == [0, 0, 0]
    assert state["recorded"]["runs"] == 1 and state["recorded"]["outcomes"]["timeout"] == 1


def test_saved_session_is_a_dataset_nfarm_train_reads(client, data, tmp_path):
    h = open_session(client, REACH)
    step(client, h, [0.05, 0, 0], times=4)
    saved = client.post("/api/save", json={"name": "first try"}, headers=h).json()
    assert saved == {"file": "first-try.npz", "samples": 4, "runs": 1}
    demos = Demonstrations.load(data / "first-try.npz")
    thetas = np.array([[0.05 * k, 0, 0] for k in range(4)])
    assert demos.obs == pytest.approx(KELLY1996.observe(thetas, REACH["obstacle"], REACH["goal"]))
    assert demos.actions == pytest.approx(np.tile([0.05, 0, 0], (4, 1)))
    assert demos.settings["protocol"] == "human"
    listed = client.get("/api/sessions").json()
    assert listed == [{"name": "first-try", "file": "first-try.npz", "samples": 4, "runs": 1, "protocol": "human"}]
    again = client.post("/api/save", json={"name": "first try"}, headers=h)
    assert again.status_code == 409
    out = tmp_path / "model.npz"
    argv = ["train", "--preset", "fnn2", "--data", str(data / "first-try.npz"), "--out", str(out), "--epochs", "5"]
    assert main([*argv, "--quiet"]) == 0 and out.exists()


def test_nothing_to_save_is_a_clear_4xx(client):
    h = open_session(client, HIT)
    step(client, h, [0.05, 0, 0], times=4)  # a collision: no successful run
    r = client.post("/api/save", json={"name": "x"}, headers=h)
    assert r.status_code == 400 and "no successful run" in r.json()["error"]
    assert client.post("/api/save", json={"name": "x", "successful_only": False}, headers=h).json()["samples"] == 4


def test_two_sessions_do_not_mix(client):
    a, b = open_session(client, REACH), open_session(client, HIT)
    assert a != b
    step(client, a, [0.05, 0, 0], times=2)
    step(client, b, [0, 0.05, 0])
    state_a, state_b = (client.get("/api/state", headers=h).json() for h in (a, b))
    assert state_a["theta"] == pytest.approx([0.1, 0, 0]) and state_b["theta"] == pytest.approx([0, 0.05, 0])
    assert state_a["scenario"]["obstacle"] == REACH["obstacle"]
    assert client.get("/api/state", headers={"X-Nfarm-Session": "forged"}).status_code == 404
    assert client.get("/api/state").status_code == 404


def test_scenarios_random_typed_file_and_paper(client):
    h = open_session(client)
    state = client.post("/api/scenario/random", json={"seed": 7}, headers=h).json()
    expected = sample_scenarios(1, rng=np.random.default_rng(7))
    assert state["scenario"]["theta0"] == expected.theta0[0].tolist() and "seed 7" in state["scenario"]["source"]
    file = {"task": "kelly1996", "scenarios": [{"id": 3, **HIT}, {"id": 4, **REACH}]}
    state = client.post("/api/scenario/json", json={"text": json.dumps(file), "index": 1}, headers=h).json()
    assert state["scenario"]["goal"] == REACH["goal"]
    bad = client.post("/api/scenario/json", json={"text": json.dumps({**REACH, "theta0": [0, 9, 0]})}, headers=h)
    assert bad.status_code == 400 and "outside the joint limits" in bad.json()["error"]
    inside = client.post("/api/scenario/json", json={"text": json.dumps({**REACH, "obstacle": [1.0, 0.0]})}, headers=h)
    assert inside.status_code == 400 and "touches the obstacle" in inside.json()["error"]
    protocol = paper_scenarios(1, rng=np.random.default_rng(5))
    for index in (0, 1, len(protocol)):
        state = client.post("/api/scenario/paper", json={"seed": 5, "index": index}, headers=h).json()
        k = index % len(protocol)
        assert state["paper"] == {"seed": 5, "index": k, "total": len(protocol)}
        assert state["scenario"]["theta0"] == protocol.theta0[k].tolist()
        assert state["scenario"]["theta0"] in ([0, 0, 0], [np.pi, 0, 0])


def test_policy_run_matches_the_library_rollout(client):
    h = open_session(client, HIT)
    run = client.post("/api/run", json={"policy": "greedy"}, headers=h).json()
    scenario = Scenarios(
        np.zeros(1, int), np.array([HIT["theta0"]]), np.array([HIT["obstacle"]]), np.array([HIT["goal"]])
    )
    expected = rollout(Greedy(), scenario)
    assert run["thetas"] == expected.thetas[0].tolist() and run["steps"] == len(expected.thetas[0]) - 1
    assert run["outcome"] == ["success", "collision", "joint_limit", "timeout"][expected.outcome[0]]
    assert np.array(run["arms"]).shape == (run["steps"] + 1, 4, 2)
    assert client.post("/api/run", json={"policy": "nonesuch"}, headers=h).status_code == 404


def test_a_rule_base_run_returns_the_rules_fired_at_each_decision(client, data):
    from nfarm.control.controllers import PotentialField
    from nfarm.rules.distill import DistillSettings, distill
    from nfarm.rules.fll import save_fll

    rules, _ = distill(PotentialField(), DistillSettings(rounds=0, scenarios=10, max_rules=16))
    (data / "models").mkdir(parents=True)
    save_fll(data / "models" / "field.fll", rules)
    (data / "models" / "broken.fll").write_text("Engine: x\n")
    listed = {m["name"]: m for m in client.get("/api/models").json()["models"]}
    assert listed["field.fll"] == {"name": "field.fll", "kind": "rule base", "rules": len(rules)}
    assert "error" in listed["broken.fll"]
    h = open_session(client, HIT)
    run = client.post("/api/run", json={"policy": "field.fll", "top_rules": 3}, headers=h).json()
    scenario = Scenarios(
        np.zeros(1, int), np.array([HIT["theta0"]]), np.array([HIT["obstacle"]]), np.array([HIT["goal"]])
    )
    thetas = rollout(rules, scenario).thetas[0]
    assert run["thetas"] == thetas.tolist() and len(run["fired"]) == run["steps"] == len(thetas) - 1
    for step in (0, run["steps"] - 1):
        obs = KELLY1996.observe(thetas[step], HIT["obstacle"], HIT["goal"])
        strength = rules.firing(obs[None])[0]
        top = sorted(np.flatnonzero(strength > 0), key=lambda r: -strength[r])[:3]
        assert top
        assert [x["rule"] for x in run["fired"][step]] == top
        assert [x["strength"] for x in run["fired"][step]] == pytest.approx(strength[top])
        assert all(run["rule_texts"][str(r)] == rules.rule_text(r) for r in top)
    assert "fired" not in client.post("/api/run", json={"policy": "greedy"}, headers=h).json()
    assert client.post("/api/run", json={"policy": "nonesuch.fll"}, headers=h).status_code == 404
    assert client.post("/api/run", json={"policy": "broken.fll"}, headers=h).status_code == 400


def test_training_from_sessions_in_the_background(client, data):
    h = open_session(client, REACH)
    step(client, h, [0.05, 0, 0], times=4)
    client.post("/api/save", json={"name": "s1"}, headers=h)
    r = client.post("/api/train", json={"sessions": ["s1"], "epochs": 15, "eval_scenarios": 0, "name": "m1"})
    assert r.status_code == 202
    status = finished(client, r.json()["id"])
    assert status["state"] == "done", status
    assert status["done"] == status["total"] == 15 and status["result"]["samples"] == 4
    assert (data / "models" / "m1.npz").is_file()
    assert client.get("/api/models").json()["models"] == [{"name": "m1", "preset": "fnn3", "samples": 4}]
    assert client.post("/api/run", json={"policy": "m1"}, headers=h).status_code == 200
    assert client.post("/api/train", json={"sessions": []}).status_code == 400
    assert client.post("/api/train", json={"sessions": ["s1"], "preset": "fnn9"}).status_code == 400
    assert client.get("/api/train/nope").status_code == 404


GARBAGE = [
    b"",
    b"garbage",
    b"{",
    b"null",
    b"[]",
    b'"text"',
    b"12",
    b'{"unexpected": 1}',
    b'{"dtheta": [NaN, 0, 0], "seed": NaN}',
    b'{"seed": 1e400, "index": -1, "policy": 3, "name": "", "text": 5, "dtheta": "abc"}',
    b'{"seed": 99999999999999999999999999, "sessions": [1, 2], "epochs": 0}',
    b"[" * 5000 + b"]" * 5000,
    b"\xff\xfe\x00garbage",
    json.dumps({"name": "\x00" * 300, "text": "{" * 10000}).encode(),
]


def test_garbage_to_every_post_endpoint_gets_a_4xx_and_the_server_keeps_serving(client):
    h = open_session(client, REACH)
    paths = [p for p, item in client.get("/openapi.json").json()["paths"].items() if "post" in item]
    assert len(paths) >= 9
    for path in paths:
        for body in GARBAGE:
            for headers in (h, {**h, "Content-Type": "application/json"}, {}):
                r = client.post(path, content=body, headers=headers)
                assert 400 <= r.status_code < 500, (path, body[:40], r.status_code, r.text)
                assert "error" in r.json()
        big = client.post(path, content=b"x" * (3 * 1024 * 1024), headers=h)
        assert big.status_code == 413
    assert client.get("/").status_code == 200
    assert step(client, h, [0.05, 0, 0]).status_code == 200


def test_foreign_origins_and_hosts_are_refused(client):
    h = open_session(client, REACH)
    for origin in ("http://evil.example", "null", "http://127.0.0.1:9999", "https://127.0.0.1:8765"):
        r = client.post("/api/step", json={"dtheta": [0.05, 0, 0]}, headers={**h, "Origin": origin})
        assert r.status_code == 403, origin
    assert client.get("/api/state", headers=h).json()["steps"] == 0
    ok = client.post("/api/step", json={"dtheta": [0.05, 0, 0]}, headers={**h, "Origin": BASE})
    assert ok.status_code == 200
    assert client.get("/", headers={"Host": "attacker.example"}).status_code == 400  # DNS rebinding
    page = client.get("/")
    assert "frame-ancestors 'none'" in page.headers["content-security-policy"]
    assert page.headers["x-frame-options"] == "DENY"


def test_file_names_never_leave_the_data_folder(client, data, tmp_path):
    h = open_session(client, REACH)
    step(client, h, [0.05, 0, 0], times=4)
    for name in ("../escape", "../../etc/passwd", "/tmp/abs", "a/../../b", "..", "%2e%2e%2fx", "..\\win", "x.npz"):
        r = client.post("/api/save", json={"name": name, "overwrite": True}, headers=h)
        assert r.status_code in (200, 400), (name, r.text)
        if r.status_code == 200:
            assert (data / r.json()["file"]).is_file() and "/" not in r.json()["file"]
    assert sorted(p.name for p in tmp_path.rglob("*.npz") if data not in p.parents) == []
    assert client.post("/api/train", json={"sessions": ["../data/escape"]}).status_code == 404
    assert client.post("/api/run", json={"policy": "../../escape"}, headers=h).status_code == 404


def test_openapi_describes_the_api(client):
    spec = client.get("/openapi.json").json()
    assert spec["info"]["title"] == "nfarm studio"
    assert {"/api/step", "/api/save", "/api/run", "/api/train", "/api/scenario/paper"} <= set(spec["paths"])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _request(url: str, data: bytes | None = None) -> tuple[int, bytes]:
    request = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def _listening_addresses(port: int) -> set[str]:
    """Local addresses of the sockets listening on ``port``, from /proc/net/tcp (hex, little-endian)."""
    addresses = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, hex_port = local.split(":")
        if int(hex_port, 16) == port and state == "0A":
            addresses.add(socket.inet_ntoa(bytes.fromhex(address)[::-1]))
    return addresses


def test_cli_serves_on_loopback_only(tmp_path):
    port = _free_port()
    argv = [sys.executable, "-m", "nfarm.apps.cli", "studio", "--port", str(port), "--no-browser", "--quiet"]
    server = subprocess.Popen(
        [*argv, "--data", str(tmp_path / "d")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        line = server.stdout.readline()
        url = re.search(r"http://\S+/", line).group(0)
        assert url == f"http://127.0.0.1:{port}/"
        for _ in range(100):
            try:
                status, body = _request(url)
                break
            except OSError:
                time.sleep(0.1)
        assert status == 200 and b"nfarm studio" in body
        if os.path.exists("/proc/net/tcp"):
            assert _listening_addresses(port) == {"127.0.0.1"}
        status, body = _request(url + "openapi.json")
        assert status == 200 and "/api/step" in json.loads(body)["paths"]
        for path in ("api/session", "api/step", "api/train", "api/save"):
            status, body = _request(url + path, b"\x00garbage{")
            assert 400 <= status < 500 and "error" in json.loads(body)
        assert _request(url)[0] == 200
        assert server.poll() is None
    finally:
        server.terminate()
        server.wait(timeout=10)


def test_cli_refuses_a_busy_port(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        code = main(["studio", "--port", str(s.getsockname()[1]), "--no-browser", "--data", str(tmp_path)])
    assert code == 2 and "cannot listen" in capsys.readouterr().err


def variant_client(data, task):
    return TestClient(create_app(data, task=task), base_url=BASE, raise_server_exceptions=False)


def test_the_default_task_sends_no_variant_fields(client):
    state = client.post("/api/session", json={}).json()
    assert "world" not in state and "variant" not in state["task"]
    assert set(state["scenario"]) == {"theta0", "obstacle", "goal", "source"}


def test_a_clutter_session_lists_every_obstacle_and_collides_with_any(data):
    with variant_client(data, CLUTTER) as client:
        state = client.post("/api/session", json={"seed": 3}).json()
        drawn = sample_scenarios(1, rng=np.random.default_rng(3), task=CLUTTER)
        count = int(drawn.obstacle_count[0])
        assert state["task"]["variant"] == {"obstacle_counts": [2, 3], "max_speed": 0.0}
        assert (
            state["scenario"]["obstacles"] == drawn.obstacles[0, :count].tolist()
            and "obstacle" not in state["scenario"]
        )
        assert state["world"]["obstacles"] == drawn.obstacles[0, :count].tolist()
        gap = CLUTTER.clearance_among(drawn.theta0[0], drawn.obstacles[0]) - CLUTTER.obstacle_radius
        assert state["obstacle_gap"] == pytest.approx(gap)

        h = open_session(client, CLUTTER_HIT)
        state = client.get("/api/state", headers=h).json()
        assert state["world"]["obstacles"] == CLUTTER_HIT["obstacles"]  # two, though the task pads to three
        first, second = np.array(CLUTTER_HIT["obstacles"])
        assert CLUTTER.nearest_obstacle(np.zeros(3), np.array([first, second])) == pytest.approx(first)
        state = step(client, h, [0.05, 0, 0]).json()
        assert state["outcome"] == "collision" and state["obstacle_gap"] < 0
        assert CLUTTER.judge(np.array([0.05, 0, 0]), first, CLUTTER_HIT["goal"]) == RUNNING  # not the first one
        inside = client.post(
            "/api/scenario/json", json={"text": json.dumps({**CLUTTER_HIT, "theta0": [0.1, 0, 0]})}, headers=h
        )
        assert inside.status_code == 400 and "touches an obstacle" in inside.json()["error"]
        one = client.post("/api/scenario/json", json={"text": json.dumps(REACH)}, headers=h)
        assert one.status_code == 400 and "'obstacle' is a field of task 'kelly1996'" in one.json()["error"]
        paper = client.post("/api/scenario/paper", json={"seed": 0}, headers=h)
        assert paper.status_code == 400 and "one still obstacle" in paper.json()["error"]


def test_a_moving_session_moves_the_world_with_the_step_and_judges_at_t_plus_1(data):
    with variant_client(data, MOVING) as client:
        state = client.post("/api/session", json={"seed": 1}).json()
        h = {"X-Nfarm-Session": state["session"]}
        drawn = sample_scenarios(1, rng=np.random.default_rng(1), task=MOVING)
        assert state["scenario"]["obstacle_velocity"] == drawn.obstacle_velocity[0].tolist()
        for t in (1, 2, 3):
            state = step(client, h, [0.01, 0, 0]).json()
            obstacles, goal = drawn.world(t, 0)
            assert state["steps"] == t and np.array(state["world"]["obstacles"]) == pytest.approx(obstacles)
            assert state["world"]["goal"] == pytest.approx(goal)
            theta = np.array(state["theta"])
            assert state["goal_distance"] == pytest.approx(np.linalg.norm(MOVING.fkine(theta) - goal))
            assert state["obstacle_gap"] == pytest.approx(MOVING.clearance_among(theta, obstacles) - 0.2)
        run = client.post("/api/run", json={"policy": "greedy"}, headers=h).json()
        expected = rollout(Greedy(MOVING), drawn, task=MOVING)
        assert run["thetas"] == expected.thetas[0].tolist()
        frames = len(run["thetas"])
        obstacles, goals = drawn.world(np.arange(frames), 0)
        assert np.array(run["world"]["obstacles"]) == pytest.approx(obstacles)
        assert np.array(run["world"]["goals"]) == pytest.approx(goals)

        h = open_session(client, DRIFT)
        state = step(client, h, [0, 0, 0]).json()  # the arm stays; the obstacle reaches it at step 1
        assert state["outcome"] == "collision"
        assert np.array(state["world"]["obstacles"]) == pytest.approx(np.array([[2.0, 0.199]]))
        assert state["world"]["goal"] == pytest.approx([0.001, 1.8])


def test_a_variant_recording_names_its_world_and_trains_only_there(data):
    with variant_client(data, CLUTTER) as client:
        h = open_session(client, CLUTTER_REACH)
        step(client, h, [0.05, 0, 0], times=4)
        assert client.post("/api/save", json={"name": "clutter"}, headers=h).json()["samples"] == 4
        demos = Demonstrations.load(data / "clutter.npz")
        assert demos.settings["task"] == "kelly1996-clutter"
        thetas = np.array([[0.05 * k, 0, 0] for k in range(4)])
        nearest = CLUTTER.nearest_obstacle(thetas, np.array([CLUTTER_REACH["obstacles"]] * 4))
        assert demos.obs == pytest.approx(CLUTTER.observe(thetas, nearest, CLUTTER_REACH["goal"]))
        r = client.post("/api/train", json={"sessions": ["clutter"], "epochs": 5, "eval_scenarios": 0, "name": "mc"})
        assert r.status_code == 202, r.text
        status = finished(client, r.json()["id"])
        assert status["state"] == "done", status
    from nfarm.control.neurofuzzy import NeuroFuzzyController

    assert NeuroFuzzyController.load(data / "models" / "mc.npz", CLUTTER).task is CLUTTER
    with TestClient(create_app(data), base_url=BASE, raise_server_exceptions=False) as client:
        listed = client.get("/api/sessions").json()
        assert listed == [{"name": "clutter", "file": "clutter.npz", "error": "recorded in kelly1996-clutter"}]
        r = client.post("/api/train", json={"sessions": ["clutter"]})
        assert r.status_code == 400
        assert r.json()["error"] == (
            "clutter.npz was recorded in kelly1996-clutter, not kelly1996: train on it in nfarm studio --task"
            " kelly1996-clutter"
        )


def test_cli_studio_takes_a_task(monkeypatch, tmp_path):
    import nfarm.studio

    served = {}
    monkeypatch.setattr(nfarm.studio, "serve", lambda data, **kwargs: served.update(kwargs))
    assert main(["studio", "--task", "kelly1996-moving", "--no-browser", "--data", str(tmp_path)]) == 0
    assert served["task"] is MOVING
    assert main(["studio", "--no-browser", "--data", str(tmp_path)]) == 0 and served["task"] is KELLY1996
