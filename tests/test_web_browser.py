"""A person labels in a real browser (headless Chromium driven by Playwright): a short ICoPro run by keyboard, the
page's layout, where its token goes, and what it shows when the run or the server is gone."""

from __future__ import annotations

import contextlib
import http.server
import os
import pathlib
import threading
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import httpx
import pytest
from test_web_api import make_query

from sb3_icopro import ICoPro
from sb3_icopro.envs import ProxyRewardWrapper, zero_reward
from sb3_icopro.labelers import Correction, LabelStore
from sb3_icopro.web import LabelingInterrupted, WebLabeler
from sb3_icopro.web.app import TOKEN_HEADER, create_app
from sb3_icopro.web.batch import PendingBatch
from sb3_icopro.web.server import BackgroundServer, url_of
from sb3_icopro.web.state import LabelingState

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
# Set to a folder (e.g. docs/images) to keep the screenshots the test takes, at 1024x700 and 1600x1000.
SCREENSHOT_ENV = "SB3_ICOPRO_SCREENSHOTS"
SMALL, LARGE = {"width": 1024, "height": 700}, {"width": 1600, "height": 1000}

pytestmark = pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"no Chromium at {CHROMIUM} for the browser test")


@pytest.fixture
def chromium() -> Iterator[Any]:
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


def _watched_page(context: Any, errors: list[str]) -> Any:
    """A page whose script errors, console errors and 4xx/5xx replies are collected in ``errors``."""
    page = context.new_page()
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.on("console", lambda message: errors.append(message.text) if message.type == "error" else None)
    page.on("response", lambda reply: errors.append(f"{reply.status} {reply.url}") if reply.status >= 400 else None)
    return page


class _Recorder(http.server.BaseHTTPRequestHandler):
    """Another local server, on another port: it records the headers of every request it gets."""

    seen: list[dict[str, str]] = []

    def do_GET(self) -> None:
        self.seen.append(dict(self.headers))
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.end_headers()
        self.wfile.write(b"<p>another server</p>")

    def log_message(self, *args: Any) -> None:
        pass


@contextlib.contextmanager
def other_local_server() -> Iterator[tuple[str, list[dict[str, str]]]]:
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Recorder)
    _Recorder.seen = []
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", _Recorder.seen
    finally:
        server.shutdown()
        server.server_close()


def _submit_fully_visible(page: Any, viewport: dict[str, int]) -> bool:
    box = page.locator("#btn-submit").bounding_box()
    scrolled = page.evaluate("window.scrollY")
    return box is not None and scrolled == 0 and box["y"] >= 0 and box["y"] + box["height"] <= viewport["height"] - 4


def _filmstrip_whole(page: Any) -> bool:
    """Every card of the filmstrip is in it, none cut off (a 5-step segment fits a 1024 px wide window)."""
    return page.evaluate(
        """() => { const strip = document.getElementById("filmstrip"), box = strip.getBoundingClientRect();
        return strip.scrollWidth <= strip.clientWidth &&
          [...strip.children].every((card) => card.getBoundingClientRect().right <= box.right); }"""
    )


def _width(page: Any, selector: str) -> float:
    return page.locator(selector).bounding_box()["width"]


def test_a_person_labels_a_run_by_keyboard(tmp_path: pathlib.Path, chromium: Any) -> None:
    store_path = tmp_path / "labels.sqlite"
    env = ProxyRewardWrapper(gym.make("CartPole-v1", render_mode="rgb_array"), zero_reward)
    # No n_actions, no action_names: CartPole's "push left" / "push right" come with the queries.
    web = WebLabeler(run_dir=tmp_path / "web", label_store=store_path, run_id="browser", port=0, print_url=False)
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
    shots = pathlib.Path(os.environ.get(SCREENSHOT_ENV) or tmp_path)
    with web, other_local_server() as (other_url, other_seen):
        thread.start()
        context = chromium.new_context(viewport=SMALL)
        page = _watched_page(context, page_errors)
        page.goto(web.url)
        try:
            page.wait_for_selector("#filmstrip .card img", timeout=30_000)
        except Exception as error:
            raise AssertionError(f"no segment shown: training {outcome}, page errors {page_errors}") from error
        api = httpx.Client(base_url=web.url_without_token, headers={TOKEN_HEADER: web.token})
        queries = api.get("/api/state").json()["batch"]["queries"]
        assert len(queries) == 2
        first, second = queries
        _wait_for_frames(page, first["length"])

        # The code: out of the address bar; the token in no cookie, and never sent to another server on 127.0.0.1.
        assert "code=" not in page.url and "token=" not in page.url
        assert context.cookies() == []
        page.reload()
        page.wait_for_selector(f"#segment-title >> text=Segment {first['segment_index']}")  # works without it
        other = context.new_page()
        other.goto(other_url)
        other.goto(other_url + "/?again")
        other.close()
        assert len(other_seen) >= 2 and all(web.token not in str(headers) for headers in other_seen)  # pages, favicon
        assert not any("cookie" in (name.lower() for name in headers) for headers in other_seen)

        # CartPole's actions by name; the agent's own action is [keep], never offered as a correction.
        names = ["push left", "push right"]
        assert page.locator("#filmstrip .card .agent").first.text_content() == f"agent: {names[first['actions'][0]]}"
        options = page.locator("#filmstrip .card select").first.locator("option").all_text_contents()
        other = 1 - first["actions"][0]
        assert options == ["[keep]", f"{other}: {names[other]}"]  # the agent's action is named on the line above

        # Layout at 1024x700: Submit in view; the help opens over the page without squeezing the segment.
        assert _submit_fully_visible(page, SMALL)
        assert _filmstrip_whole(page)
        segment_width, filmstrip_width = _width(page, "#segment"), _width(page, "#filmstrip")
        page.keyboard.press("?")
        assert page.locator("#help").is_visible()
        assert (_width(page, "#segment"), _width(page, "#filmstrip")) == (segment_width, filmstrip_width)
        assert _filmstrip_whole(page)
        help_box = page.locator("#help").bounding_box()
        assert help_box["x"] >= 0 and help_box["x"] + help_box["width"] <= SMALL["width"]
        page.keyboard.press("Escape")
        assert not page.locator("#help").is_visible()
        page.screenshot(path=str(shots / "web_labeler_1024x700.png"))

        # First segment: "No, all good", by keyboard. The header shows the answer with the reply, while the
        # page's polls of /api/state are held back.
        held: list[Any] = []
        page.route("**/api/state", held.append)
        page.keyboard.press("n")
        page.keyboard.press("Enter")
        page.wait_for_selector(f"#message.ok >> text=Stored: segment {first['segment_index']}")
        assert page.text_content("#stat-labels") == f"{first['length']} (1 answer)"
        assert page.text_content("#stat-left") == "1 of 2"
        for route in held:  # before unroute, which would let them through itself (a slow machine holds some)
            route.continue_()
        page.unroute("**/api/state")

        # Second segment: frame 2. The agent's own action changes nothing; the other one corrects.
        page.wait_for_selector(f"#segment-title >> text=Segment {second['segment_index']}")
        _wait_for_frames(page, second["length"])
        page.keyboard.press("ArrowRight")
        page.keyboard.press("ArrowRight")
        page.keyboard.press(str(second["actions"][2]))
        page.wait_for_selector("#message >> text=so the step keeps it")
        assert page.locator("#filmstrip .card.corrected").count() == 0
        assert page.is_disabled("#btn-submit")
        corrected = 1 - second["actions"][2]
        page.keyboard.press(str(corrected))
        assert page.locator("#filmstrip .card.corrected").count() == 1
        assert "corrected" in (page.locator("#filmstrip .card").nth(2).get_attribute("class") or "")
        assert page.text_content("#answer-summary") == f"1 correction: step 2 → {names[corrected]}."
        page.wait_for_selector("#history-rows tr")
        page.set_viewport_size(LARGE)
        assert _submit_fully_visible(page, LARGE)
        page.screenshot(path=str(shots / "web_labeler_1600x1000.png"))
        page.keyboard.press("Enter")
        page.wait_for_selector(f"#message.ok >> text=Stored: segment {second['segment_index']}")
        thread.join(timeout=60)
        assert not thread.is_alive(), "training did not finish after the answers"

        # learn() has returned: the page says the run has finished, and still does once the server is gone.
        page.wait_for_selector("#banner.finished >> text=Run finished: training is over")
        assert page.text_content("#idle-text").startswith("Run finished")
    page.wait_for_selector("#banner.finished >> text=its labeling server has stopped", timeout=10_000)
    page_errors = [error for error in page_errors if "Failed to load resource" not in error]  # the server is gone
    context.close()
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


def test_when_the_server_is_gone_the_page_says_so_and_takes_no_answer(tmp_path: pathlib.Path, chromium: Any) -> None:
    web = WebLabeler(run_dir=tmp_path, run_id="gone", port=0, print_url=False)
    outcome: list[BaseException] = []

    def label() -> None:
        try:
            web.label([make_query(0), make_query(1)])
        except LabelingInterrupted as error:
            outcome.append(error)

    thread = threading.Thread(target=label)
    thread.start()
    page = chromium.new_page(viewport=SMALL)
    page.goto(web.url)
    page.wait_for_selector("#filmstrip .card img")
    page.keyboard.press("n")
    assert page.is_enabled("#btn-submit")
    web.close()  # the run stops: its server with it
    thread.join(timeout=10)
    assert outcome, "label() should have been interrupted"
    page.wait_for_selector("#banner.error >> text=The labeling server is not reachable", timeout=10_000)
    for button in ("#btn-submit", "#btn-yes", "#btn-no", "#btn-skip"):
        assert page.is_disabled(button), button
    assert all(select.is_disabled() for select in page.locator("#filmstrip select").all())
    page.keyboard.press("Enter")  # nothing is sent, nothing is claimed
    assert "Stored" not in (page.text_content("#message") or "")
    assert page.text_content("#connection") == "not connected"


def test_a_standalone_server_for_a_run_that_is_not_running_says_so(tmp_path: pathlib.Path, chromium: Any) -> None:
    pid = os.fork()
    if pid == 0:
        os._exit(0)
    os.waitpid(pid, 0)  # a process that asked, and is gone
    batch = PendingBatch.from_queries([make_query(0), make_query(3)], "killed", 3, timeout=1.0)
    batch.pid = pid
    batch.save(tmp_path / "pending")
    store = LabelStore(tmp_path / "labels.sqlite", run_id="killed")
    state = LabelingState(store, pending_dir=tmp_path / "pending")
    app = create_app(state, "tok")
    server = BackgroundServer(app, port=0).start()
    try:
        page = chromium.new_page(viewport=SMALL)
        page.goto(url_of("127.0.0.1", server.port, app.state.codes.issue()))
        page.wait_for_selector("#filmstrip .card img")
        # Shown above the segment, not in a hidden panel; and no "0 s left" for a deadline that has passed.
        page.wait_for_selector(f"#banner.warning >> text=The run that asked for these segments (pid {pid}) is not running")
        assert page.text_content("#stat-time") == "run not running"
        assert _submit_fully_visible(page, SMALL)  # with the banner too
        assert page.is_disabled("#btn-submit")  # nothing chosen yet
        page.keyboard.press("n")
        assert page.is_enabled("#btn-submit")  # answers are still stored
        page.keyboard.press("Enter")
        page.wait_for_selector("#message.ok >> text=Stored: segment 0")
    finally:
        server.stop()
        store.close()
    with LabelStore(tmp_path / "labels.sqlite", run_id="killed") as store:
        assert [answer.correction for answer in store.answers("killed")] == [Correction()]


def _wait_for_frames(page: Any, length: int) -> None:
    page.wait_for_function(
        "n => [...document.querySelectorAll('#filmstrip .card img')].filter(i => i.complete && i.naturalWidth).length === n",
        arg=length,
        timeout=15_000,
    )
