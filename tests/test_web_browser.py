"""A person labels a short ICoPro run in a real browser (headless Chromium driven by Playwright), by keyboard."""

from __future__ import annotations

import os
import pathlib
import threading
from typing import Any

import gymnasium as gym
import httpx
import pytest

from sb3_icopro import ICoPro
from sb3_icopro.envs import ProxyRewardWrapper, zero_reward
from sb3_icopro.labelers import Correction, LabelStore
from sb3_icopro.web import WebLabeler
from sb3_icopro.web.app import TOKEN_HEADER

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
# Set to a path (e.g. docs/images/web_labeler.png) to keep the screenshot the test takes.
SCREENSHOT_ENV = "SB3_ICOPRO_SCREENSHOT"

pytestmark = pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"no Chromium at {CHROMIUM} for the browser test")


def test_a_person_labels_a_run_by_keyboard(tmp_path: pathlib.Path) -> None:
    sync_api = pytest.importorskip("playwright.sync_api")
    store_path = tmp_path / "labels.sqlite"
    env = ProxyRewardWrapper(gym.make("CartPole-v1", render_mode="rgb_array"), zero_reward)
    web = WebLabeler(run_dir=tmp_path / "web", label_store=store_path, run_id="browser", port=0, n_actions=2, print_url=False)
    model = ICoPro(
        "MlpPolicy",
        env,
        labeler=web,
        steps_per_iteration=100,
        segment_length=5,
        queries_per_iteration=2,
        finetune_max_epochs=5,
        n_steps=3,
        batch_size=32,
        buffer_size=1000,
        seed=0,
    )
    outcome: dict[str, Any] = {}

    def train() -> None:
        try:
            # Opened in the training thread: SQLite connections stay in the thread that made them.
            model.label_store = LabelStore(store_path, run_id="browser")
            model.learn(total_timesteps=100)
            outcome["done"] = True
        except BaseException as error:  # reported by the test
            outcome["error"] = error

    thread = threading.Thread(target=train, daemon=True)
    page_errors: list[str] = []
    with web, sync_api.sync_playwright() as playwright:
        thread.start()
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("pageerror", lambda error: page_errors.append(str(error)))
            page.on("console", lambda message: page_errors.append(message.text) if message.type == "error" else None)
            page.on(
                "response",
                lambda response: page_errors.append(f"{response.status} {response.url}") if response.status >= 400 else None,
            )
            page.goto(web.url)
            try:
                page.wait_for_selector("#filmstrip .card img", timeout=30_000)
            except sync_api.Error as error:
                raise AssertionError(f"no segment shown: training {outcome}, page errors {page_errors}") from error
            assert "token=" not in page.url  # taken out of the address bar once the cookie is set
            api = httpx.Client(base_url=web.url_without_token, headers={TOKEN_HEADER: web.token})
            queries = api.get("/api/state").json()["batch"]["queries"]
            assert len(queries) == 2
            first, second = queries

            # First segment: "No, all good", by keyboard.
            page.keyboard.press("n")
            page.keyboard.press("Enter")
            page.wait_for_selector(f"#message.ok >> text=Stored: segment {first['segment_index']}")

            # Second segment: go to frame 2 and give the other action there.
            page.wait_for_selector(f"#segment-title >> text=Segment {second['segment_index']}")
            _wait_for_frames(page, second["length"])
            page.keyboard.press("ArrowRight")
            page.keyboard.press("ArrowRight")
            corrected = 1 - second["actions"][2]
            page.keyboard.press(str(corrected))
            assert page.locator("#filmstrip .card.corrected").count() == 1
            assert "corrected" in (page.locator("#filmstrip .card").nth(2).get_attribute("class") or "")
            page.wait_for_selector(f"#stat-labels >> text={first['length']} (1 answer)")
            page.wait_for_selector("#history-rows tr")
            screenshot = page.screenshot(full_page=True)
            (tmp_path / "web_labeler.png").write_bytes(screenshot)
            if os.environ.get(SCREENSHOT_ENV):
                pathlib.Path(os.environ[SCREENSHOT_ENV]).write_bytes(screenshot)
            page.keyboard.press("Enter")
            page.wait_for_selector(f"#message.ok >> text=Stored: segment {second['segment_index']}")
            thread.join(timeout=60)
        finally:
            browser.close()
    assert not thread.is_alive(), "training did not finish after the answers"
    assert "error" not in outcome, outcome.get("error")
    assert page_errors == []

    # The run received exactly these labels: the whole first segment with the agent's actions, one correction.
    labels = model.labeled_buffer
    n = len(labels)
    assert n == first["length"] + 1
    assert labels.segment[:n].tolist() == [first["segment_index"]] * first["length"] + [second["segment_index"]]
    assert labels.actions[:n].tolist() == [*first["actions"], corrected]
    assert labels.is_correction[:n].tolist() == [0] * first["length"] + [1]
    assert labels.step[:n].tolist() == [*range(first["length"]), 2]
    with LabelStore(store_path, run_id="browser") as store:
        answers = {answer.segment_index: answer.correction for answer in store.answers("browser")}
        assert store.runs() == ["browser"]
    assert answers == {first["segment_index"]: Correction(), second["segment_index"]: Correction({2: corrected})}
    assert not web.pending_dir.exists()


def _wait_for_frames(page: Any, length: int) -> None:
    page.wait_for_function(
        "n => [...document.querySelectorAll('#filmstrip .card img')].filter(i => i.complete && i.naturalWidth).length === n",
        arg=length,
        timeout=15_000,
    )
