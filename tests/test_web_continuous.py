"""The labeling page with a Box action space: action vectors in the API, server-side validation, sliders in a browser."""

from __future__ import annotations

import os
import pathlib
import re
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from gymnasium import spaces
from test_web_api import _client, _label_in_thread, _wait_for_batch
from test_web_browser import CHROMIUM, _watched_page

from sb3_icopro.labelers import Correction, LabelStore, Query
from sb3_icopro.web import WebLabeler
from sb3_icopro.web.app import TOKEN_HEADER, create_app
from sb3_icopro.web.batch import PendingBatch
from sb3_icopro.web.server import BackgroundServer
from sb3_icopro.web.state import LabelingState

RUN_ID = "box-test"
LENGTH = 4
BOX = spaces.Box(low=np.array([-1.0, -0.5]), high=np.array([1.0, 0.5]), dtype=np.float32)
NAMES = ["throttle", "steering"]


def box_query(segment_index: int, frames: bool = False) -> Query:
    rng = np.random.default_rng(segment_index)
    return Query(
        observations=rng.normal(size=(LENGTH, 3)).astype(np.float32),
        actions=np.stack([rng.uniform(BOX.low, BOX.high) for _ in range(LENGTH)]).astype(np.float32),
        rewards=np.zeros(LENGTH, dtype=np.float32),
        infos=[{}] * LENGTH,
        iteration=1,
        segment_index=segment_index,
        buffer_positions=np.arange(LENGTH) + 10 * segment_index,
        frames=[rng.integers(0, 256, size=(24, 32, 3), dtype=np.uint8) for _ in range(LENGTH)] if frames else None,
    )


class BoxServed:
    """A labeling state with a batch of action-vector queries, served on a free port."""

    def __init__(self, tmp_path: pathlib.Path, from_disk: bool = False) -> None:
        self.store = LabelStore(tmp_path / "labels.sqlite", run_id=RUN_ID)
        self.state = LabelingState(self.store)
        self.queries = [box_query(0), box_query(3)]
        self.batch = PendingBatch.from_queries(self.queries, RUN_ID, 0, action_names=NAMES, action_space=BOX)
        if from_disk:  # as a standalone server (or a restarted run) reads it
            self.batch.save(tmp_path / "pending")
            self.batch = PendingBatch.load(tmp_path / "pending")
        self.state.publish(self.batch)
        self.server = BackgroundServer(create_app(self.state, "tok"), port=0).start()
        self.client = httpx.Client(base_url=f"http://127.0.0.1:{self.server.port}", headers={TOKEN_HEADER: "tok"})

    def post(self, segment_index: int, kind: str, actions: dict[str, Any] | None = None) -> httpx.Response:
        body: dict[str, Any] = {"iteration": 1, "segment_index": segment_index, "answer": kind}
        if actions is not None:
            body["actions"] = actions
        return self.client.post("/api/answers", json=body)

    def stored(self) -> dict[int, Correction]:
        return {answer.segment_index: answer.correction for answer in self.state.answers()}

    def close(self) -> None:
        self.client.close()
        self.server.stop()
        self.store.close()


@pytest.fixture(params=[False, True], ids=["in-memory", "from-disk"])
def served(tmp_path: pathlib.Path, request: Any) -> Iterator[BoxServed]:
    app = BoxServed(tmp_path, from_disk=request.param)
    yield app
    app.close()


def test_the_state_shows_the_box_and_the_agents_action_vectors(served: BoxServed) -> None:
    batch = served.client.get("/api/state").json()["batch"]
    assert batch["action_space"] == {"kind": "box", "low": [-1.0, -0.5], "high": [1.0, 0.5]}
    assert batch["action_names"] == NAMES and batch["n_actions"] == 2
    for shown, query in zip(batch["queries"], served.queries, strict=True):
        np.testing.assert_array_equal(np.array(shown["actions"], dtype=np.float32), query.actions)  # exact


def test_a_corrective_vector_is_validated_then_stored_exactly(served: BoxServed) -> None:
    agent = served.queries[1].actions
    response = served.post(3, "corrected", {"2": [0.25, float(agent[2][1])]})  # throttle moved, steering kept
    assert response.status_code == 200 and response.json()["n_labels"] == 1
    (stored,) = served.stored().values()
    assert list(stored.actions) == [2]
    np.testing.assert_array_equal(stored.actions[2], [0.25, agent[2][1]])
    state = served.client.get("/api/state").json()["batch"]["queries"][1]
    assert state["answer"] == {"answer": "corrected", "actions": {"2": [0.25, float(agent[2][1])]}}
    history = served.client.get("/api/answers").json()["answers"]
    assert history[0]["actions"] == {"2": [0.25, float(agent[2][1])]}
    assert served.post(3, "corrected", {"2": [0.25, float(agent[2][1])]}).json()["status"] == "already_stored"
    assert served.post(3, "corrected", {"2": [0.5, 0.0]}).status_code == 409
    assert served.post(0, "all_good").status_code == 200
    with LabelStore(served.store.path) as store:
        labels = list(store.labels(RUN_ID))
        assert len(labels) == 1 + LENGTH
        np.testing.assert_array_equal(labels[0].action, [0.25, agent[2][1]])
        np.testing.assert_array_equal(labels[0].agent_action, agent[2])


@pytest.mark.parametrize(
    ("actions", "message"),
    [
        ('{"1": [1.5, 0.0]}', r"step 1: action element 0 = 1.5 is outside the action space's bounds \[-1, 1\]"),
        ('{"1": [0.0, -0.75]}', r"step 1: action element 1 = -0.75 is outside .* \[-0.5, 0.5\]"),
        ('{"1": [0.0]}', r"step 1: action of shape \(1,\), the action space's is \(2,\)"),
        ('{"1": [0.0, 0.0, 0.0]}', r"action of shape \(3,\)"),
        ('{"1": [1e400, 0.0]}', r"step 1: action element 0 is inf, not a finite number"),
        ('{"1": [NaN, 0.0]}', r"not valid JSON: NaN is not a number"),
        ('{"1": [true, 0.0]}', r"Step 1: an action vector must be a list of numbers"),
        ('{"1": ["0.5", 0.0]}', r"must be a list of numbers"),
        ('{"1": [[0.0, 0.0]]}', r"must be a list of numbers"),
        ('{"1": 1}', r"step 1: action of shape \(\), the action space's is \(2,\)"),
        ('{"7": [0.0, 0.0]}', r"step 7 is outside the segment \(length 4\)"),
    ],
)
def test_a_bad_vector_is_refused_with_what_is_wrong_and_nothing_is_stored(
    served: BoxServed, actions: str, message: str
) -> None:
    body = f'{{"iteration": 1, "segment_index": 0, "answer": "corrected", "actions": {actions}}}'
    response = served.client.post("/api/answers", content=body, headers={"content-type": "application/json"})
    assert response.status_code in (400, 422), response.text
    assert re.search(message, response.json()["detail"]), response.json()
    assert served.stored() == {}


def test_a_vector_equal_to_the_agents_is_not_a_correction(served: BoxServed) -> None:
    agent = served.queries[0].actions[1].astype(float).tolist()
    response = served.post(0, "corrected", {"1": agent})
    assert response.status_code == 422
    assert "must differ from the agent's action" in response.json()["detail"] and "throttle" in response.json()["detail"]
    assert served.stored() == {}


def test_web_labeler_with_a_box_returns_action_vectors(tmp_path: pathlib.Path) -> None:
    with pytest.raises(ValueError, match="bounded one-dimensional Box"):
        WebLabeler(run_dir=tmp_path / "x", port=0, action_space=spaces.Box(-np.inf, np.inf, (2,)), print_url=False)
    with (
        WebLabeler(run_dir=tmp_path, run_id="w", port=0, print_url=False) as web,
        pytest.raises(ValueError, match="action_space"),
    ):
        web.label([box_query(0)])
    with (
        WebLabeler(run_dir=tmp_path / "w", run_id="w", port=0, action_space=BOX, poll_interval=0.05, print_url=False) as web,
        _client(web) as client,
    ):
        thread, out = _label_in_thread(web, [box_query(1)])
        batch = _wait_for_batch(client, 1)
        assert batch["action_space"]["kind"] == "box" and batch["action_names"] == ["action 0", "action 1"]
        body = {"iteration": 1, "segment_index": 1, "answer": "corrected", "actions": {"0": [-1.0, 0.5]}}
        assert client.post("/api/answers", json=body).status_code == 200
        thread.join(timeout=10)
    assert out["answers"] == [Correction({0: np.array([-1.0, 0.5])})]


@pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"no Chromium at {CHROMIUM} for the browser test")
def test_a_person_corrects_a_continuous_action_with_a_slider(tmp_path: pathlib.Path) -> None:
    sync_api = pytest.importorskip("playwright.sync_api")
    from test_web_browser import CHROMIUM_ARGS

    query = box_query(2, frames=True)
    agent = query.actions
    errors: list[str] = []
    with (
        WebLabeler(
            run_dir=tmp_path, run_id="s", port=0, action_space=BOX, action_names=NAMES, poll_interval=0.05, print_url=False
        ) as web,
        sync_api.sync_playwright() as playwright,
    ):
        thread, out = _label_in_thread(web, [query])
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = _watched_page(browser.new_context(viewport={"width": 1024, "height": 700}), errors)
            page.goto(web.url)
            page.wait_for_selector("#filmstrip .card .sliders input")
            sliders = page.locator("#filmstrip .card").nth(1).locator("input[type=range]")
            assert sliders.count() == 2
            assert [sliders.nth(k).get_attribute(name) for k in range(2) for name in ("min", "max")] == [
                "-1",
                "1",
                "-0.5",
                "0.5",
            ]
            assert page.locator("#filmstrip select").count() == 0  # no action drop-downs for a Box
            # Move step 1's throttle to its top: steering keeps the agent's value, exactly.
            sliders.nth(0).focus()
            page.keyboard.press("End")
            page.wait_for_selector("#answer-summary >> text=1 correction: step 1 → throttle 1")
            assert page.locator("#filmstrip .card").nth(1).get_attribute("class").count("corrected") == 1
            page.keyboard.press("Tab")  # off the slider: the page's keys are its own again
            page.locator("#btn-submit").click()
            page.wait_for_selector("#message.ok >> text=Stored: segment 2")
            thread.join(timeout=10)
        finally:
            browser.close()
    assert errors == []
    (answer,) = out["answers"]
    assert list(answer.actions) == [1]
    np.testing.assert_array_equal(answer.actions[1], [1.0, agent[1][1]])
