"""In a real Chromium: the token leaves no trace in a persistent browser profile, and the page states a labeler meets
(issue 33, items 4 and 5). Driven as tests/test_web_browser.py drives it (Debian's Chromium, no download)."""

from __future__ import annotations

import contextlib
import dataclasses
import pathlib
import sqlite3
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from test_web_api import make_query
from test_web_browser import CHROMIUM, CHROMIUM_ARGS, SMALL

from sb3_icopro.labelers import LabelStore
from sb3_icopro.web.access import CODE_HEADER
from sb3_icopro.web.app import create_app
from sb3_icopro.web.batch import PendingBatch
from sb3_icopro.web.server import BackgroundServer, url_of
from sb3_icopro.web.state import LabelingState

pytestmark = pytest.mark.skipif(not pathlib.Path(CHROMIUM).exists(), reason=f"no Chromium at {CHROMIUM}")
TOKEN = "page-states-token-" + "q" * 16
WAITING = "Every segment of this batch is answered: waiting for the agent's next batch"


@pytest.fixture
def chromium() -> Iterator[Any]:
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


@contextlib.contextmanager
def serving(tmp_path: pathlib.Path, queries: list, timeout: float | None = 600.0) -> Iterator[tuple[Any, BackgroundServer]]:
    """A published batch of ``queries`` (nobody waiting on it, as under label_server), served on a free port."""
    store = LabelStore(tmp_path / "labels.sqlite", run_id="states")
    state = LabelingState(store)
    state.publish(PendingBatch.from_queries(queries, "states", 3, timeout=timeout))
    app = create_app(state, TOKEN)
    server = BackgroundServer(app, port=0).start()
    try:
        yield app, server
    finally:
        server.stop()
        store.close()


def test_a_labeling_session_leaves_no_usable_token_in_the_browser_profile(tmp_path: pathlib.Path) -> None:
    sync_api = pytest.importorskip("playwright.sync_api")
    profile = tmp_path / "profile"
    with serving(tmp_path, [make_query(0), make_query(4)]) as (app, server), sync_api.sync_playwright() as playwright:
        url = url_of("127.0.0.1", server.port, app.state.codes.issue())
        code = url.split("?code=")[1]
        context = playwright.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, args=CHROMIUM_ARGS, viewport=SMALL
        )
        page = context.pages[0] if context.pages else context.new_page()
        page.goto(url)
        page.wait_for_selector("#filmstrip .card img")
        assert "code=" not in page.url
        page.keyboard.press("n")
        page.keyboard.press("Enter")
        page.wait_for_selector("#message.ok >> text=Stored: segment 0")
        page.reload()  # the tab keeps its token: a reload needs no code
        page.wait_for_selector("#segment-title >> text=Segment 4")
        again = context.new_page()
        again.goto(url)  # the same link in another tab, as history or a restored session would open it: dead
        again.wait_for_selector("#banner.error >> text=used already")
        context.close()  # writes History and the session to the profile
        with httpx.Client(base_url=f"http://127.0.0.1:{server.port}") as client:
            assert client.post("/api/session", headers={CODE_HEADER: code}).status_code == 403
    history = profile / "Default" / "History"
    assert history.is_file()
    connection = sqlite3.connect(f"file:{history}?mode=ro", uri=True)
    urls = [row[0] for row in connection.execute("SELECT url FROM urls")]
    connection.close()
    assert any(f":{server.port}/" in visited for visited in urls)  # the visit is there: we looked in the right place
    assert any(code in visited for visited in urls)  # the link is in the history: with its dead code
    # The token, as UTF-8 or as the UTF-16 that Chromium's storage uses: in neither History nor the saved session.
    # (Chromium keeps the tab's sessionStorage, and so the token, under "Session Storage"; docs/web_labeling.md.)
    encodings = (TOKEN.encode(), TOKEN.encode("utf-16-le"))
    found = [p for p in profile.rglob("*") if p.is_file() and any(e in p.read_bytes() for e in encodings)]
    assert not any("Sessions" in path.parts or path.name.startswith(("History", "Current", "Last")) for path in found)
    assert not any(path.name in ("Preferences", "Cookies", "Visited Links") for path in found), found


def test_a_tab_without_a_token_shows_only_the_refusal(tmp_path: pathlib.Path, chromium: Any) -> None:
    with serving(tmp_path, [make_query(0)]) as (_, server):
        page = chromium.new_page(viewport=SMALL)
        asked: list[str] = []
        page.on("request", lambda request: asked.append(request.url) if "/api/" in request.url else None)
        page.goto(url_of("127.0.0.1", server.port))
        page.wait_for_selector("#banner.error >> text=this tab has no token")
        for hidden in ("main", "#history", "#queue", "#segment", "#idle"):
            assert not page.locator(hidden).is_visible(), hidden
        assert page.text_content("#connection") == "refused"
        assert asked == []  # nothing to ask without a token


def test_after_the_last_answer_the_page_waits_for_the_next_batch(tmp_path: pathlib.Path, chromium: Any) -> None:
    with serving(tmp_path, [make_query(0)], timeout=600.0) as (app, server):
        page = chromium.new_page(viewport=SMALL)
        page.goto(url_of("127.0.0.1", server.port, app.state.codes.issue()))
        page.wait_for_selector("#filmstrip .card img")
        assert "min" in page.text_content("#stat-time")  # counting down
        page.keyboard.press("n")
        page.keyboard.press("Enter")
        page.wait_for_selector(f"#message.ok >> text={WAITING}")
        assert page.text_content("#stat-time") == "all answered"
        page.wait_for_timeout(2000)  # polls come and go: the countdown stays stopped, the line stays
        assert page.text_content("#stat-time") == "all answered" and WAITING in page.text_content("#message")
        # The server goes: the "Stored" line does not stay under the banner that says nothing can be stored.
        server.stop()
        page.wait_for_selector("#banner.error >> text=The labeling server is not reachable", timeout=10_000)
        assert "Stored" not in (page.text_content("#message") or "") and WAITING not in page.text_content("#message")


def test_the_filmstrip_shows_whole_action_names_at_1024_px(tmp_path: pathlib.Path, chromium: Any) -> None:
    names = ["do nothing at all", "accelerate hard left", "brake and steer right"]
    query = dataclasses.replace(make_query(0), action_names=names)
    with serving(tmp_path, [query]) as (app, server):
        page = chromium.new_page(viewport=SMALL)
        page.goto(url_of("127.0.0.1", server.port, app.state.codes.issue()))
        page.wait_for_selector("#filmstrip .card img")
        cut = page.evaluate(
            """() => {
              const cut = [];
              const canvas = document.createElement("canvas").getContext("2d");
              for (const card of document.querySelectorAll("#filmstrip .card")) {
                const agent = card.querySelector(".agent");
                const agentCut = agent.scrollWidth > agent.clientWidth || agent.scrollHeight > agent.clientHeight;
                if (agentCut) cut.push(agent.textContent);
                const select = card.querySelector("select");
                canvas.font = getComputedStyle(select).font;
                // The chosen option's text, beside the arrow of the drop-down (about 20 px).
                const text = select.options[select.selectedIndex].text;
                if (canvas.measureText(text).width > select.clientWidth - 20) cut.push(text);
                const fix = card.querySelector(".fix");
                if (fix.scrollWidth > fix.clientWidth) cut.push(fix.textContent);
              }
              const strip = document.getElementById("filmstrip");
              if (strip.scrollWidth > strip.clientWidth) cut.push("the filmstrip scrolls");
              return cut;
            }"""
        )
        assert cut == []
        other = (int(query.actions[0]) + 1) % 3
        page.keyboard.press(str(other))  # a correction on the first frame: named in full under its drop-down
        fix = page.locator("#filmstrip .card .fix").first
        assert fix.text_content() == f"→ {names[other]}" and fix.is_visible()
        box = fix.bounding_box()
        card = page.locator("#filmstrip .card").first.bounding_box()
        assert box["x"] >= card["x"] and box["x"] + box["width"] <= card["x"] + card["width"]
