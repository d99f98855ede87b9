"""The studio end to end in a real headless Chromium, driven by Playwright: keys, outcomes, save, train, runs.

Skips when /usr/bin/chromium is missing, unless NFARM_REQUIRE_BROWSER=1 (CI sets it), where that fails.
"""

import json
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="the studio extra (fastapi, uvicorn) is not installed")
sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed")

from nfarm.apps.cli import main  # noqa: E402
from nfarm.learning.demos import Demonstrations  # noqa: E402
from nfarm.studio.app import create_app  # noqa: E402
from nfarm.world.task import CLUTTER, MOVING  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
REACH = {"theta0": [0.0, 0.0, 0.0], "obstacle": [-1.5, 1.0], "goal": [2.4 * np.cos(0.2), 2.4 * np.sin(0.2)]}
HIT = {"theta0": [0.0, 0.0, 0.0], "obstacle": [1.5 * np.cos(0.3), 1.5 * np.sin(0.3)], "goal": [0.0, 1.8]}
# Far from everything: a few moves end nothing.
FREE = {"theta0": [0.5, 0.3, -0.2], "obstacle": [-1.5, 1.0], "goal": [-0.5, 0.6]}
TIMEOUT_MS = 20_000

if not Path(CHROMIUM).exists():
    if os.environ.get("NFARM_REQUIRE_BROWSER") == "1":
        pytest.fail(f"NFARM_REQUIRE_BROWSER=1 but {CHROMIUM} is missing (apt-get install chromium)", pytrace=False)
    pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium)", allow_module_level=True)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return tmp_path_factory.mktemp("studio")


@pytest.fixture(scope="module")
def url(data):
    yield from served(create_app(data))


@pytest.fixture(scope="module")
def variant_urls(data):
    """A studio in each variant of the task, by name."""
    clutter, moving = (
        served(create_app(data / "clutter", task=CLUTTER)),
        served(create_app(data / "moving", task=MOVING)),
    )
    yield {CLUTTER.name: next(clutter), MOVING.name: next(moving)}
    for server in (clutter, moving):
        next(server, None)


def served(app):
    """Serve ``app`` on a free loopback port in a thread: yields its URL, then stops it."""
    import uvicorn

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    for _ in range(200):
        if server.started:
            break
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}/"
    server.should_exit = True
    thread.join(timeout=10)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    with sync_api.sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("profile")),
            executable_path=CHROMIUM,
            headless=True,
            args=ARGS,
            viewport={"width": 1500, "height": 1000},
            bypass_csp=True,  # wait_for_function evaluates strings, which the page's own CSP forbids
        )
        yield context
        context.close()


@pytest.fixture
def page(browser, url):
    page = open_page(browser, url)
    yield page
    page.close()


def use_scenario(page, scenario):
    page.fill("#scenario-text", json.dumps(scenario))
    page.click("#typed")
    page.wait_for_function("expected => current.scenario.goal[0] === expected", arg=scenario["goal"][0])


def press(page, keys):
    steps = page.evaluate("current.steps")
    for key in keys:
        page.keyboard.press(key)
    page.wait_for_function(f"current.steps === {steps + len(keys)} || current.outcome !== null")


def test_key_presses_move_the_arm_by_the_expected_angles(page):
    use_scenario(page, FREE)
    page.click("h1")  # focus leaves the text area, so keys drive the arm
    press(page, ["q", "q", "q", "w", "w", "d"])
    assert page.evaluate("current.theta") == pytest.approx([0.65, 0.4, -0.25], abs=1e-12)
    assert [page.text_content(f"#theta{i}") for i in (1, 2, 3)] == ["0.6500", "0.4000", "-0.2500"]
    press(page, ["a", "s", "e"])
    assert page.evaluate("current.theta") == pytest.approx([0.6, 0.35, -0.2], abs=1e-12)
    page.select_option("#step-size", "0.01")
    page.click("button[data-joint='2'][data-sign='1']")  # the on-screen buttons step the same way
    page.wait_for_function("current.steps === 10")
    assert page.evaluate("current.theta") == pytest.approx([0.6, 0.35, -0.19], abs=1e-12)
    assert page.evaluate("current.outcome") is None
    assert page.text_content("#steps") == "10 / 400"


def test_a_run_to_the_goal_shows_success_and_saves_a_dataset_nfarm_train_reads(page, data, tmp_path):
    use_scenario(page, REACH)
    page.click("h1")
    press(page, ["q"] * 4)
    assert page.get_attribute("#outcome", "data-outcome") == "success"
    assert page.text_content("#outcome") == "success"
    page.keyboard.press("q")  # a move after the end is refused, and says so
    page.wait_for_function("document.getElementById('message').textContent.includes('ended')")
    page.fill("#save-name", "e2e run")
    page.click("#save")
    page.wait_for_function("document.getElementById('message').textContent.startsWith('saved')")
    assert "e2e-run.npz: 4 samples, 1 runs (human)" in page.text_content("#sessions")
    path = data / "e2e-run.npz"
    assert len(Demonstrations.load(path)) == 4
    model = tmp_path / "m.npz"
    assert (
        main(["train", "--preset", "fnn2", "--data", str(path), "--out", str(model), "--epochs", "10", "--quiet"]) == 0
    )
    assert model.exists()


def test_a_collision_shows_collision(page):
    use_scenario(page, HIT)
    page.click("h1")
    press(page, ["q"] * 4)
    assert page.get_attribute("#outcome", "data-outcome") == "collision"
    assert page.evaluate("current.recorded.outcomes.collision") == 1


def test_a_controller_run_plays_beside_the_person(page):
    use_scenario(page, HIT)
    page.select_option("#policy-choice", "greedy")
    page.click("#run-policy")
    page.wait_for_function("document.getElementById('policy-outcome').textContent.startsWith('step')")
    page.wait_for_function("document.getElementById('policy-outcome').dataset.outcome !== ''")
    outcome = page.get_attribute("#policy-outcome", "data-outcome")
    steps = page.evaluate("lastRun.steps")
    assert outcome in ("success", "collision", "joint_limit", "timeout") and steps > 0
    assert page.text_content("#policy-outcome") == f"{outcome.replace('_', ' ')} in {steps} steps"
    orange = page.evaluate(
        """() => {
        const d = document.getElementById('policy').getContext('2d').getImageData(0, 0, 560, 448).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4) if (d[i] > 150 && d[i + 1] > 60 && d[i + 1] < 110 && d[i + 2] < 40) n++;
        return n;
    }"""
    )
    assert orange > 20  # the controller's trail is drawn


def test_a_rule_base_run_shows_its_firing_rules_as_it_steps(browser, url, data):
    from nfarm.control.controllers import PotentialField
    from nfarm.rules.distill import DistillSettings, distill
    from nfarm.rules.fll import save_fll

    rules, _ = distill(PotentialField(), DistillSettings(rounds=0, scenarios=10, max_rules=16))
    (data / "models").mkdir(parents=True, exist_ok=True)
    save_fll(data / "models" / "e2e-rules.fll", rules)
    page = browser.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(url)  # the page lists the models folder when it loads
    page.wait_for_selector("body[data-ready='1']")
    use_scenario(page, HIT)
    assert page.is_hidden("#rules-view")
    page.select_option("#policy-choice", "e2e-rules.fll")
    page.click("#run-policy")
    page.wait_for_function("document.getElementById('policy-outcome').dataset.outcome !== ''")
    assert page.is_visible("#rules-view")
    items = page.locator("#fired-rules li")
    assert 1 <= items.count() <= 5
    first = items.first.text_content()
    assert " IF " in first and " THEN " in first and first[:2] in ("0.", "1.")
    steps = page.evaluate("lastRun.steps")
    assert page.text_content("#rules-step") == f"(decision at step {steps - 1}, the last)"
    page.select_option("#policy-choice", "greedy")  # a run without rules hides the panel
    page.click("#run-policy")
    page.wait_for_function("document.getElementById('rules-view').hidden")
    page.close()


def test_training_from_the_page_shows_the_evaluation_and_its_model_runs(page, data):
    if not (data / "e2e-run.npz").exists():
        pytest.skip("needs the session saved by the success test")
    page.check("#sessions input[value='e2e-run']")
    page.fill("#epochs", "40")
    page.fill("#eval-scenarios", "2")
    page.fill("#model-name", "e2e-model")
    page.click("#train")
    page.wait_for_selector("#train-result[data-state='done']", timeout=180_000)
    result = page.text_content("#train-result")
    assert "model e2e-model: 4 samples" in result and "policy fnn3: 2 scenarios" in result
    assert (data / "models" / "e2e-model.npz").is_file()
    assert page.input_value("#policy-choice") == "e2e-model"
    page.click("#run-policy")
    page.wait_for_function("document.getElementById('policy-outcome').dataset.outcome !== ''")
    assert page.text_content("#policy-name") == "e2e-model"


def test_two_tabs_have_their_own_sessions(browser, url):
    first, second = browser.new_page(), browser.new_page()
    for p in (first, second):
        p.goto(url)
        p.wait_for_selector("body[data-ready='1']")
    assert first.evaluate("session") != second.evaluate("session")
    first.click("h1")
    press(first, ["q"])
    assert first.evaluate("current.steps") == 1 and second.evaluate("current.steps") == 0
    second.reload()
    second.wait_for_selector("body[data-ready='1']")
    assert second.evaluate("current.steps") == 0
    first.close()
    second.close()


def open_page(browser, url):
    page = browser.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(url)
    page.wait_for_selector("body[data-ready='1']")
    return page


def colours_at(page, canvas, points):
    """The RGB of ``canvas``'s pixels at the world points [m]."""
    script = """([id, points]) => {
        const canvas = document.getElementById(id);
        const t = toCanvas(canvas);
        const g = canvas.getContext('2d');
        return points.map(([x, y]) => Array.from(g.getImageData(Math.round(t.x(x)), Math.round(t.y(y)), 1, 1).data));
    }"""
    return [rgba[:3] for rgba in page.evaluate(script, [canvas, points])]


def is_obstacle(rgb):
    r, g, b = rgb
    return r > 180 and g < 130 and b < 120  # the obstacle's fill, not the faint red of its path


def test_a_clutter_world_draws_every_obstacle(browser, variant_urls):
    page = open_page(browser, variant_urls[CLUTTER.name])
    assert page.text_content("#world-name") == "kelly1996-clutter" and page.is_disabled("#paper")
    assert "obstacles" in json.loads(page.input_value("#scenario-text"))  # the variant's entry, to edit
    three = {"theta0": [0.0, 0.0, 0.0], "obstacles": [[-1.5, 1.0], [-0.5, 2.0], [0.6, 1.9]], "goal": REACH["goal"]}
    use_scenario(page, three)
    for canvas in ("person", "policy"):
        assert page.get_attribute(f"#{canvas}", "data-obstacles") == "3"
        assert all(map(is_obstacle, colours_at(page, canvas, three["obstacles"])))
    page.close()


def test_a_moving_world_draws_the_obstacle_where_it_stands(browser, variant_urls):
    page = open_page(browser, variant_urls[MOVING.name])
    fast = {**FREE, "obstacle_velocity": [0.1, 0.0], "goal_velocity": [0.0, 0.0]}  # 10 cm a step, to see it
    use_scenario(page, fast)
    page.click("h1")
    press(page, ["q", "q", "q"])
    start, now = fast["obstacle"], [fast["obstacle"][0] + 0.3, fast["obstacle"][1]]
    assert page.evaluate("current.world.obstacles") == [pytest.approx(now)]
    then, there = colours_at(page, "person", [start, now])
    assert is_obstacle(there) and not is_obstacle(then) and then != [255, 255, 255]  # its path from step 0, faint
    page.close()
