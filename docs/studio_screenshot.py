"""Take the README's screenshot of the studio: a person's partial run beside the expert's, in headless Chromium.

.venv/bin/python docs/studio_screenshot.py --out docs/studio.png
"""

from __future__ import annotations

import argparse
import socket
import tempfile
import threading
import time

import numpy as np
import uvicorn
from playwright.sync_api import sync_playwright

from nfarm.expert.planner import Expert
from nfarm.running.rollout import rollout
from nfarm.studio.app import create_app
from nfarm.world.scenarios import sample_scenarios

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run"]
ARGS += ["--disable-background-networking", "--disable-component-update", "--disable-sync"]


def person_keys(seed: int, moves: int = 40) -> str:
    """Keys a person might press: the expert's first moves on the page's scenario, one joint a key."""
    scenario = sample_scenarios(1, rng=np.random.default_rng(seed))
    thetas = rollout(Expert(), scenario).thetas[0]
    keys = ""
    for step in np.diff(thetas, axis=0)[: moves // 2]:
        keys += "".join(("qwe" if d > 0 else "asd")[j] for j, d in enumerate(step) if abs(d) > 0.025)
    return keys[:moves]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/studio.png")
    parser.add_argument("--chromium", default="/usr/bin/chromium")
    args = parser.parse_args()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    data = tempfile.mkdtemp(prefix="nfarm-studio-")
    server = uvicorn.Server(uvicorn.Config(create_app(data), host="127.0.0.1", port=port, log_level="warning"))
    threading.Thread(target=server.run, daemon=True).start()
    while not server.started:
        time.sleep(0.05)
    with sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            tempfile.mkdtemp(prefix="nfarm-profile-"),
            executable_path=args.chromium,
            headless=True,
            args=ARGS,
            viewport={"width": 1560, "height": 1010},
            bypass_csp=True,
        )
        page = context.new_page()
        page.set_default_timeout(120_000)
        page.goto(f"http://127.0.0.1:{port}/")
        page.wait_for_selector("body[data-ready='1']")
        page.click("h1")
        keys = person_keys(int(page.input_value("#seed")))
        for key in keys:
            page.keyboard.press(key)
        page.wait_for_function(f"current.steps === {len(keys)} || current.outcome !== null")
        page.select_option("#policy-choice", "expert")
        page.click("#run-policy")
        page.wait_for_function("document.getElementById('policy-outcome').dataset.outcome !== ''")
        page.screenshot(path=args.out)
        context.close()
    server.should_exit = True
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
