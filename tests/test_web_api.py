"""The web labeling app's HTTP API: tokens, validation, idempotent and concurrent answers, timeouts, resuming."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import pathlib
import pickle
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sb3_icopro.labelers import Correction, LabelStore, Query, RecordedLabeler
from sb3_icopro.web import LabelingInterrupted, WebLabeler
from sb3_icopro.web.app import TOKEN_HEADER, create_app
from sb3_icopro.web.batch import PendingBatch
from sb3_icopro.web.server import BackgroundServer
from sb3_icopro.web.state import LabelingState

RUN_ID = "api-test"
N_ACTIONS = 3
LENGTH = 5


def make_query(segment_index: int, iteration: int = 1, seed: int = 0) -> Query:
    rng = np.random.default_rng(seed + segment_index)
    return Query(
        observations=rng.normal(size=(LENGTH, 4)).astype(np.float32),
        actions=rng.integers(0, N_ACTIONS, size=LENGTH),
        rewards=np.zeros(LENGTH, dtype=np.float32),
        infos=[{}] * LENGTH,
        iteration=iteration,
        segment_index=segment_index,
        buffer_positions=np.arange(LENGTH) + 10 * segment_index,
        frames=[rng.integers(0, 256, size=(12, 16, 3), dtype=np.uint8) for _ in range(LENGTH)],
        action_names=["NOOP", "LEFT", "RIGHT"],
    )


class Served:
    """A labeling state with one published batch, served on a free port of 127.0.0.1."""

    def __init__(self, tmp_path: pathlib.Path) -> None:
        self.store_path = tmp_path / "labels.sqlite"
        self.store = LabelStore(self.store_path, run_id=RUN_ID)
        self.state = LabelingState(self.store, max_labels=100)
        self.token = "test-token-" + "x" * 20
        self.queries = [make_query(0), make_query(4)]
        self.batch = PendingBatch.from_queries(self.queries, RUN_ID, N_ACTIONS)
        self.state.publish(self.batch)
        self.server = BackgroundServer(create_app(self.state, self.token), port=0).start()
        self.url = f"http://127.0.0.1:{self.server.port}"
        self.client = httpx.Client(base_url=self.url, headers={TOKEN_HEADER: self.token}, timeout=10)

    def post(self, body: Any, client: httpx.Client | None = None) -> httpx.Response:
        return (client or self.client).post("/api/answers", json=body)

    def stored(self) -> dict[int, Correction]:
        return {answer.segment_index: answer.correction for answer in self.state.answers()}

    def close(self) -> None:
        self.client.close()
        self.server.stop()
        self.store.close()


@pytest.fixture
def served(tmp_path: pathlib.Path) -> Iterator[Served]:
    app = Served(tmp_path)
    yield app
    app.close()


def answer(segment_index: int, kind: str = "all_good", actions: dict[str, Any] | None = None) -> dict[str, Any]:
    body: dict[str, Any] = {"iteration": 1, "segment_index": segment_index, "answer": kind}
    if actions is not None:
        body["actions"] = actions
    return body


# ------------------------------------------------------------------------------------------------------ tokens
@pytest.mark.parametrize(
    ("method", "path"),
    [("GET", "/api/state"), ("GET", "/api/answers"), ("POST", "/api/answers"), ("GET", "/api/frames/x/0/0.png")],
)
def test_api_requests_without_the_token_header_are_refused(served: Served, method: str, path: str) -> None:
    with httpx.Client(base_url=served.url) as anonymous:
        assert anonymous.request(method, path).status_code == 401
        assert anonymous.request(method, path, headers={TOKEN_HEADER: "wrong"}).status_code == 403
        assert anonymous.request(method, path, params={"token": served.token}).status_code == 401  # not from the URL
        anonymous.cookies.set("icopro_label", served.token)
        assert anonymous.request(method, path).status_code == 401  # nor from a cookie
    assert served.stored() == {}


def test_the_page_is_served_without_the_token_and_sets_no_cookie(served: Served) -> None:
    with httpx.Client(base_url=served.url) as browser:
        page = browser.get("/", params={"token": served.token})
        assert page.status_code == 200 and "ICoPro labeling" in page.text
        assert served.token not in page.text and "set-cookie" not in page.headers
        assert "script-src 'self'" in page.headers["content-security-policy"]
        assert browser.get("/").status_code == 200  # reloaded once the token is out of the address bar
        script = browser.get("/static/app.js")
        assert script.headers["content-type"].startswith("text/javascript") and "sessionStorage" in script.text
        assert browser.get("/static/../app.py").status_code == 404
        state = browser.get("/api/state", headers={TOKEN_HEADER: served.token})
        assert state.status_code == 200 and state.json()["batch"]["n_left"] == 2
        assert "set-cookie" not in state.headers and not browser.cookies


# ------------------------------------------------------------------------------------------------ queue, frames
def test_state_and_frames(served: Served) -> None:
    state = served.client.get("/api/state").json()
    batch = state["batch"]
    assert (state["labels_given"], state["budget_left"], batch["iteration"], batch["n_queries"]) == (0, 100, 1, 2)
    assert batch["action_names"] == ["NOOP", "LEFT", "RIGHT"]
    assert [q["segment_index"] for q in batch["queries"]] == [0, 4]
    assert batch["queries"][1]["actions"] == served.queries[1].actions.tolist()
    response = served.client.get(f"/api/frames/{batch['batch_id']}/4/3.png")
    assert response.status_code == 200 and response.headers["content-type"] == "image/png"
    decoded = cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    np.testing.assert_array_equal(decoded, served.queries[1].frames[3])  # type: ignore[index]
    assert served.client.get(f"/api/frames/{batch['batch_id']}/4/5.png").status_code == 404
    assert served.client.get(f"/api/frames/{'0' * 32}/4/3.png").status_code == 404
    assert served.client.get(f"/api/frames/{batch['batch_id']}/x/3.png").status_code == 422


def test_why_this_segment_is_in_the_state_the_answers_and_the_store(tmp_path: pathlib.Path) -> None:
    """The selector's name and score reach the page's JSON (queue and history), the label store and a batch on disk."""
    store = LabelStore(tmp_path / "labels.sqlite", run_id=RUN_ID)
    state = LabelingState(store)
    queries = [
        dataclasses.replace(make_query(0), selection_name="uncertainty", selection_score=-0.0312),
        dataclasses.replace(make_query(1), selection_name="uniform"),
        dataclasses.replace(make_query(2), selection_name="td_error", selection_score=float("-inf")),
        make_query(3),
    ]
    batch = PendingBatch.from_queries(queries, RUN_ID, N_ACTIONS)
    expected = [{"name": "uncertainty", "score": -0.0312}, {"name": "uniform", "score": None}]
    expected += [{"name": "td_error", "score": None}, None]  # JSON has no -inf
    batch.save(tmp_path / "pending")
    loaded = PendingBatch.load(tmp_path / "pending")
    assert [(q.selection_name, q.selection_score) for q in loaded.queries] == [
        (q.selection_name, q.selection_score) for q in queries
    ]
    state.publish(loaded)
    server = BackgroundServer(create_app(state, "tok"), port=0).start()
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{server.port}", headers={TOKEN_HEADER: "tok"}) as client:
            snapshot = client.get("/api/state").json()
            assert [q["selection"] for q in snapshot["batch"]["queries"]] == expected
            for segment in (0, 1):
                assert client.post("/api/answers", json=answer(segment)).status_code == 200
            history = client.get("/api/answers").json()["answers"]
            assert [a["selection"] for a in history] == expected[1::-1]
            assert "Why this segment" in client.get("/static/app.js").text
            assert 'id="segment-why"' in client.get("/").text
    finally:
        server.stop()
        store.close()
    with LabelStore(tmp_path / "labels.sqlite") as store:
        assert [(a.selection_name, a.selection_score) for a in store.answers(RUN_ID)] == [
            ("uncertainty", -0.0312),
            ("uniform", None),
        ]


# ------------------------------------------------------------------------------------------------------ answers
def test_valid_answers_are_stored_before_they_are_accepted(served: Served) -> None:
    response = served.post(answer(0))
    reply = response.json()
    assert response.status_code == 200
    assert {key: reply[key] for key in ("status", "iteration", "segment_index", "n_labels")} == {
        "status": "stored",
        "iteration": 1,
        "segment_index": 0,
        "n_labels": LENGTH,
    }
    # The reply carries the state with this answer in it, so the page's header never lags behind it.
    assert (reply["state"]["labels_given"], reply["state"]["batch"]["n_left"]) == (LENGTH, 1)
    assert served.stored() == {0: Correction()}  # on disk by the time the reply came
    response = served.post(answer(4, "corrected", {"1": 0, "3": 1}))
    assert response.status_code == 200 and response.json()["n_labels"] == 2
    assert served.stored() == {0: Correction(), 4: Correction({1: 0, 3: 1})}
    state = served.client.get("/api/state").json()
    assert (state["labels_given"], state["budget_left"], state["batch"]["n_left"]) == (LENGTH + 2, 100 - LENGTH - 2, 0)
    assert state["batch"]["queries"][1]["answer"] == {"answer": "corrected", "actions": {"1": 0, "3": 1}}
    with LabelStore(served.store_path, run_id=RUN_ID) as store:  # the labels hold the queried observations
        labels = list(store.labels(RUN_ID))
    np.testing.assert_array_equal(labels[-1].observation, served.queries[1].observations[3])  # type: ignore[index]
    assert [label.action for label in labels[-2:]] == [0, 1]
    history = served.client.get("/api/answers").json()["answers"]
    assert [(a["segment_index"], a["answer"], a["n_labels"]) for a in history] == [(4, "corrected", 2), (0, "all_good", 5)]


@pytest.mark.parametrize(
    ("body", "status", "message"),
    [
        (answer(4, "corrected", {"2": 3}), 422, "outside the action space"),
        (answer(4, "corrected", {"2": -1}), 422, "outside the action space"),
        (answer(4, "corrected", {"2": True}), 422, "not an integer"),
        (answer(4, "corrected", {"2": 1.5}), 422, "not an integer"),
        (answer(4, "corrected", {"5": 1}), 422, "outside the segment"),
        (answer(4, "corrected", {"-1": 1}), 422, "outside the segment"),
        (answer(4, "corrected", {"two": 1}), 422, "not an integer"),
        (answer(4, "corrected", {}), 422, "at least one"),
        (answer(4, "all_good", {"1": 1}), 422, "carries no corrective actions"),
        (answer(4, "maybe"), 422, "'answer' must be"),
        (answer(7), 404, "No pending query"),
        ({**answer(4), "iteration": 2}, 404, "No pending query"),
        ({**answer(4), "segment_index": "4"}, 422, "must be an integer"),
        ({**answer(4), "iteration": 2**63}, 422, "'iteration' must be an integer from 0 to 9223372036854775807"),
        ({**answer(4), "segment_index": -(2**70)}, 422, "'segment_index' must be an integer from 0"),
        ({**answer(4), "iteration": 10**200}, 422, "characters)"),
        ({**answer(4), "extra": 1}, 422, "Unknown fields"),
        ({**answer(4), "actions": [[1, 2]]}, 422, "must be an object"),
        ([answer(4)], 422, "must be a JSON object"),
    ],
)
def test_invalid_answers_get_clear_errors_and_store_nothing(served: Served, body: Any, status: int, message: str) -> None:
    response = served.post(body)
    assert response.status_code == status, response.text
    assert message in response.json()["detail"]
    assert served.stored() == {}
    assert served.client.get("/api/state").json()["batch"]["n_left"] == 2


def test_a_correction_to_the_agents_own_action_is_refused(served: Served) -> None:
    actions = served.queries[1].actions.tolist()
    own = {"1": actions[1], "3": (actions[3] + 1) % N_ACTIONS}  # step 1 "corrected" to what the agent did
    response = served.post(answer(4, "corrected", own))
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert "must differ from the agent's action" in detail and f"step 1: {['NOOP', 'LEFT', 'RIGHT'][actions[1]]}" in detail
    assert "step 3" not in detail
    assert served.stored() == {}
    assert served.post(answer(4, "corrected", {"3": own["3"]})).status_code == 200  # the real correction alone is fine
    assert served.stored() == {4: Correction({3: own["3"]})}


@contextlib.contextmanager
def server_errors() -> Iterator[list[logging.LogRecord]]:
    """The records uvicorn logs for a request the app failed on ("Exception in ASGI application", a traceback)."""
    records: list[logging.LogRecord] = []
    handler = logging.Handler(logging.ERROR)
    handler.emit = records.append  # type: ignore[method-assign]
    logger = logging.getLogger("uvicorn.error")
    logger.addHandler(handler)
    try:
        yield records
    finally:
        logger.removeHandler(handler)


@pytest.mark.parametrize(
    "content",
    [
        b"[" * 20_000 + b"]" * 20_000,
        b'{"iteration": 1, "segment_index": 4, "answer": "corrected", "actions": {"1": '
        + b"[" * 20_000
        + b"]" * 20_000
        + b"}}",
        b"{" + b'"a": {' * 6_000 + b"}" * 6_001,
    ],
)
def test_deeply_nested_bodies_are_refused_without_a_traceback(served: Served, content: bytes) -> None:
    assert len(content) >= 40_000
    with server_errors() as errors:
        response = served.client.post("/api/answers", content=content, headers={"Content-Type": "application/json"})
    assert response.status_code == 400, response.text
    assert "nested too deeply" in response.json()["detail"]
    assert errors == [] and served.stored() == {}


_SCALARS = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12)
_JSON = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=16,
)
_NUMBERS = (
    st.sampled_from([0, 1, 4, -1, 2**63 - 1, 2**63, -(2**63) - 1, 10**30])
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True)
    | _JSON
)
_ANSWERS = st.fixed_dictionaries(
    {
        "iteration": _NUMBERS,
        "segment_index": _NUMBERS,
        "answer": st.sampled_from(["all_good", "corrected", "skipped"]) | _JSON,
    },
    optional={
        "actions": st.dictionaries(st.integers(-3, 10**12).map(str) | st.text(max_size=6), _NUMBERS, max_size=4) | _JSON,
        "batch_id": st.text(max_size=40) | _JSON,
        "extra": _JSON,
    },
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=_ANSWERS | _JSON | st.binary(max_size=64).map(lambda raw: {"raw": raw}))
def test_arbitrary_json_and_numbers_never_get_a_5xx_nor_store_anything(served: Served, body: Any) -> None:
    # The batch stops taking answers, so even a valid answer stores nothing (409): every body must be refused.
    served.state.wait_for_answers(timeout=0)
    content = body["raw"] if isinstance(body, dict) and set(body) == {"raw"} else json.dumps(body).encode()
    with server_errors() as errors:
        response = served.client.post("/api/answers", content=content, headers={"Content-Type": "application/json"})
    assert 400 <= response.status_code < 500, (response.status_code, response.text)
    assert isinstance(response.json()["detail"], str)
    assert errors == []
    assert served.stored() == {}


@pytest.mark.parametrize(
    ("content", "content_type", "status"),
    [
        (b'{"iteration": 1, "segment_index": 4, "answer": "all_good"', "application/json", 400),
        (b"\xff\xfe not utf-8", "application/json", 400),
        (b'{"iteration": NaN, "segment_index": 4, "answer": "all_good"}', "application/json", 400),
        (json.dumps(answer(4)).encode(), "text/plain", 415),
        (json.dumps({**answer(4), "pad": "x" * 70_000}).encode(), "application/json", 413),
    ],
)
def test_malformed_and_oversized_bodies_are_refused(served: Served, content: bytes, content_type: str, status: int) -> None:
    response = served.client.post("/api/answers", content=content, headers={"Content-Type": content_type})
    assert response.status_code == status, response.text
    assert served.stored() == {}


def test_an_oversized_body_without_content_length_is_refused_as_it_arrives(served: Served) -> None:
    def chunks() -> Iterator[bytes]:
        yield b'{"iteration": 1, "segment_index": 4, "answer": "all_good", "pad": "'
        for _ in range(100):
            yield b"x" * 1024
        yield b'"}'

    response = served.client.post("/api/answers", content=chunks(), headers={"Content-Type": "application/json"})
    assert response.status_code == 413
    assert served.stored() == {}


def test_resubmitting_the_same_answer_is_idempotent_and_a_different_one_conflicts(served: Served) -> None:
    body = answer(4, "corrected", {"2": 0})
    assert served.post(body).json()["status"] == "stored"
    assert served.post(body).json()["status"] == "already_stored"
    conflict = served.post(answer(4))
    assert conflict.status_code == 409 and "already answered" in conflict.json()["detail"]
    assert served.stored() == {4: Correction({2: 0})}
    with LabelStore(served.store_path, run_id=RUN_ID) as store:
        assert store.n_answers(RUN_ID) == 1 and len(store) == 1


@pytest.mark.parametrize("same_answer", [False, True])
def test_concurrent_answers_to_one_query_store_exactly_one(served: Served, same_answer: bool) -> None:
    n_tabs = 6
    barrier = threading.Barrier(n_tabs)
    results: list[tuple[int, dict[str, Any]]] = []
    lock = threading.Lock()

    def tab(index: int) -> None:
        # Different answers are all distinct corrections: step index % 5, one of the two actions the agent did not take.
        step = index % LENGTH
        other = (int(served.queries[0].actions[step]) + 1 + index // LENGTH) % N_ACTIONS
        body = answer(0, "corrected", {"1": 2} if same_answer else {str(step): other})
        with httpx.Client(base_url=served.url, headers={TOKEN_HEADER: served.token}, timeout=10) as client:
            barrier.wait()
            response = served.post(body, client)
        with lock:
            results.append((response.status_code, {"body": body, **response.json()}))

    threads = [threading.Thread(target=tab, args=(index,)) for index in range(n_tabs)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=20)
    statuses = sorted(status for status, _ in results)
    stored = served.stored()
    assert len(stored) == 1
    if same_answer:
        assert statuses == [200] * n_tabs
        assert sorted(r["status"] for _, r in results) == ["already_stored"] * (n_tabs - 1) + ["stored"]
        assert stored == {0: Correction({1: 2})}
    else:
        assert statuses == [200] + [409] * (n_tabs - 1)
        winner = next(r for status, r in results if status == 200)
        assert stored == {0: Correction({int(k): v for k, v in winner["body"]["actions"].items()})}
    with LabelStore(served.store_path, run_id=RUN_ID) as store:
        assert store.n_answers(RUN_ID) == 1


# ------------------------------------------------------------------------------------------------- the labeler
def _label_in_thread(labeler: Any, queries: list[Query]) -> tuple[threading.Thread, dict[str, Any]]:
    out: dict[str, Any] = {}

    def run() -> None:
        try:
            out["answers"] = labeler.label(queries)
        except BaseException as error:
            out["error"] = error

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, out


def _client(web: WebLabeler) -> httpx.Client:
    return httpx.Client(base_url=web.url_without_token, headers={TOKEN_HEADER: web.token}, timeout=10)


def _wait_for_batch(client: httpx.Client, n_queries: int) -> dict[str, Any]:
    end = time.monotonic() + 10
    while time.monotonic() < end:
        batch = client.get("/api/state").json()["batch"]
        if batch is not None and batch["n_queries"] == n_queries:
            return batch
        time.sleep(0.02)
    raise AssertionError("the batch was not published")


def test_web_labeler_returns_the_answers_and_skips_what_times_out(tmp_path: pathlib.Path) -> None:
    queries = [make_query(1), make_query(2), make_query(6)]
    with WebLabeler(run_dir=tmp_path, run_id="t", port=0, timeout=1.5, poll_interval=0.05, print_url=False) as web:
        assert web.host == "127.0.0.1" and web.needs_frames
        thread, out = _label_in_thread(web, queries)
        with _client(web) as client:
            _wait_for_batch(client, 3)
            assert (web.pending_dir / "batch.json").is_file()
            assert client.post("/api/answers", json={**answer(1), "answer": "all_good"}).status_code == 200
            assert client.post("/api/answers", json=answer(6, "corrected", {"4": 0})).status_code == 200
            thread.join(timeout=10)
            assert out["answers"] == [Correction(), Correction(skipped=True), Correction({4: 0})]
            assert web.n_timed_out == 1
            late = client.post("/api/answers", json=answer(2))
            # Answered after its timeout: "timed out", not "already answered (skipped)"; a late skip is refused alike.
            assert late.status_code == 409 and "timed out before this answer came" in late.json()["detail"]
            late_skip = client.post("/api/answers", json={**answer(2), "answer": "skipped"})
            assert late_skip.status_code == 409 and "timed out" in late_skip.json()["detail"]
            assert client.get("/api/state").json()["batch"] is None
        assert not web.pending_dir.exists()
    with LabelStore(tmp_path / "labels.sqlite", run_id="t") as store:
        assert {a.segment_index: a.correction for a in store.answers("t")}[2] == Correction(skipped=True)


def test_a_run_interrupted_while_waiting_resumes_with_the_labels_given(tmp_path: pathlib.Path) -> None:
    queries = [make_query(0), make_query(3)]
    store_path = tmp_path / "labels.sqlite"
    first = WebLabeler(run_dir=tmp_path / "web", label_store=store_path, run_id="run-1", port=0, print_url=False)
    thread, out = _label_in_thread(first, queries)
    with _client(first) as client:
        _wait_for_batch(client, 2)
        assert client.post("/api/answers", json=answer(0, "corrected", {"1": 2})).status_code == 200
    first.close()  # the run stops while the person still has query 3 to answer
    thread.join(timeout=10)
    assert isinstance(out["error"], LabelingInterrupted)
    assert (tmp_path / "web" / "pending" / "batch.json").is_file()  # left for a standalone server or a restart

    # The restarted run asks the same queries: the stored answer is replayed, the person sees only the rest.
    # (The store is used in the thread that opened it, as SQLite requires: the person answers from another.)
    with LabelStore(store_path, run_id="run-1") as store:
        web = WebLabeler(run_dir=tmp_path / "web", label_store=store, port=0, poll_interval=0.05, print_url=False)
        seen: list[list[int]] = []

        def person() -> None:
            with _client(web) as client:
                seen.append([q["segment_index"] for q in _wait_for_batch(client, 1)["queries"]])
                assert client.post("/api/answers", json=answer(3)).status_code == 200

        with web:
            labeler = RecordedLabeler(store, fallback=web)
            assert labeler.needs_frames
            helper = threading.Thread(target=person, daemon=True)
            helper.start()
            answers = labeler.label(queries)
            helper.join(timeout=10)
        assert seen == [[3]]
        assert answers == [Correction({1: 2}), Correction()]
        assert (labeler.n_answered, labeler.n_unanswered) == (1, 1)
        assert {a.segment_index: a.correction for a in store.answers("run-1")} == {0: Correction({1: 2}), 3: Correction()}


def test_answers_given_through_another_server_reach_the_waiting_labeler(tmp_path: pathlib.Path) -> None:
    queries = [make_query(2)]
    with WebLabeler(run_dir=tmp_path, run_id="shared", port=0, poll_interval=0.05, print_url=False) as web:
        thread, out = _label_in_thread(web, queries)
        with _client(web) as client:
            _wait_for_batch(client, 1)
        with LabelStore(tmp_path / "labels.sqlite", run_id="shared") as other:  # e.g. a standalone label_server
            other.record(queries, [Correction({0: 1})], labeler_name="elsewhere")
        thread.join(timeout=10)
    assert out["answers"] == [Correction({0: 1})]


# ---------------------------------------------------------------------------------------------- the standalone
def _pending_run(tmp_path: pathlib.Path) -> tuple[pathlib.Path, list[Query]]:
    """A run dir left by a run interrupted with one of two queries answered."""
    queries = [make_query(0), make_query(3)]
    web = WebLabeler(run_dir=tmp_path / "web", run_id="run-s", port=0, max_labels=50, print_url=False)
    thread, _ = _label_in_thread(web, queries)
    with _client(web) as client:
        _wait_for_batch(client, 2)
        assert client.post("/api/answers", json=answer(0)).status_code == 200
    web.close()
    thread.join(timeout=10)
    return tmp_path / "web", queries


def test_label_server_serves_the_pending_batch_of_a_run_dir(tmp_path: pathlib.Path) -> None:
    from sb3_icopro import label_server

    run_dir, queries = _pending_run(tmp_path)
    store_path, run_id, max_labels = label_server.run_settings(label_server.parse_args([str(run_dir)]))
    assert (store_path, run_id, max_labels) == ((run_dir / "labels.sqlite").resolve(), "run-s", 50)
    store = LabelStore(store_path, run_id=run_id)
    state = LabelingState(store, max_labels=max_labels, pending_dir=run_dir / "pending")
    server = BackgroundServer(create_app(state, "tok"), port=0).start()
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{server.port}", headers={TOKEN_HEADER: "tok"}) as client:
            snapshot = client.get("/api/state").json()
            batch = snapshot["batch"]
            assert snapshot["mode"] == "standalone" and batch["n_left"] == 1 and batch["asker_running"]
            assert [q["answer"] for q in batch["queries"]] == [{"answer": "all_good", "actions": {}}, None]
            frame = client.get(f"/api/frames/{batch['batch_id']}/3/4.png")
            decoded = cv2.imdecode(np.frombuffer(frame.content, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
            np.testing.assert_array_equal(decoded, queries[1].frames[4])  # type: ignore[index]
            assert client.post("/api/answers", json=answer(3, "corrected", {"0": 1})).status_code == 200
            assert client.post("/api/answers", json=answer(0, "corrected", {"0": 2})).status_code == 409
    finally:
        server.stop()
        store.close()
    with LabelStore(store_path, run_id="run-s") as store:
        stored = {a.segment_index: a.correction for a in store.answers("run-s")}
        labels = [label for label in store.labels("run-s") if label.segment_index == 3]
    assert stored == {0: Correction(), 3: Correction({0: 1})}
    np.testing.assert_array_equal(labels[0].observation, queries[1].observations[0])  # type: ignore[index]


def test_label_server_command_line(tmp_path: pathlib.Path) -> None:
    run_dir, _ = _pending_run(tmp_path)
    env = {**os.environ, "SB3_ICOPRO_LABEL_TOKEN": "cli-token"}
    command = [sys.executable, "-m", "sb3_icopro.label_server", str(run_dir), "--port", "0", "--read-only"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        assert process.stdout is not None
        url = ""
        for line in process.stdout:
            if line.startswith("Label at "):
                url = line.split()[-1]
                break
        assert url.startswith("http://127.0.0.1:") and "/?code=" in url and "cli-token" not in url
        base = url.split("/?")[0]
        with httpx.Client(base_url=base, headers={TOKEN_HEADER: "cli-token"}) as client:
            assert client.get("/api/state").json()["batch"]["n_left"] == 1
            assert client.post("/api/answers", json=answer(3)).status_code == 403
            assert client.get("/api/state", headers={TOKEN_HEADER: "other"}).status_code == 403
    finally:
        process.terminate()
        process.wait(timeout=10)


# ---------------------------------------------------------------------------------------------- construction
def test_web_labeler_from_a_yaml_spec(tmp_path: pathlib.Path) -> None:
    specs = pytest.importorskip("sb3_icopro.zoo.specs")
    spec = {
        "class": "sb3_icopro.web.WebLabeler",
        "kwargs": {"run_dir": str(tmp_path), "port": 0, "timeout": 60, "n_actions": 2, "run_id": "yaml", "print_url": False},
    }
    web = specs.build_from_spec(spec)
    try:
        assert isinstance(web, WebLabeler) and web.run_id == "yaml" and web.timeout == 60
        run_file = json.loads((tmp_path / "labeler.json").read_text())
        assert run_file["run_id"] == "yaml" and "token" not in json.dumps(run_file)
        with pytest.raises(TypeError, match="cannot be pickled"):
            pickle.dumps(web)
    finally:
        web.close()


def test_web_labeler_errors_tell_what_to_change(tmp_path: pathlib.Path) -> None:
    query = make_query(0)
    nameless = Query(**{**query.__dict__, "action_names": None})
    with WebLabeler(run_dir=tmp_path, port=0, print_url=False) as web:
        with pytest.raises(ValueError, match="pass n_actions"):
            web.label([nameless])
        with pytest.raises(OSError, match="choose another port"):
            WebLabeler(run_dir=tmp_path / "other", port=web.port, print_url=False)
        with LabelStore(tmp_path / "s.sqlite", run_id="a") as store, pytest.raises(ValueError, match="differs"):
            WebLabeler(run_dir=tmp_path, label_store=store, run_id="b", port=0)
    with pytest.raises(LabelingInterrupted):
        web.label([query])


# ---------------------------------------------------------------------------------------------- action names
def test_action_names_given_to_the_labeler_or_the_server_are_shown(tmp_path: pathlib.Path) -> None:
    from sb3_icopro import label_server

    nameless = [Query(**{**make_query(0).__dict__, "action_names": None})]
    names = ["stay", "up", "down"]
    with WebLabeler(run_dir=tmp_path / "web", run_id="n", port=0, action_names=names, print_url=False) as web:
        thread, _ = _label_in_thread(web, nameless)  # the names tell the number of actions
        with _client(web) as client:
            assert _wait_for_batch(client, 1)["action_names"] == names
        web.close()
        thread.join(timeout=10)
    with pytest.raises(ValueError, match="one name per action"):
        WebLabeler(run_dir=tmp_path / "x", port=0, n_actions=2, action_names=names, print_url=False)
    with pytest.raises(ValueError, match="non-empty strings"):
        WebLabeler(run_dir=tmp_path / "x", port=0, action_names="stay up down", print_url=False)  # type: ignore[arg-type]

    args = label_server.parse_args([str(tmp_path / "web"), "--action-names", "hold, climb ,dive"])
    assert args.action_names == ["hold", "climb", "dive"]
    with pytest.raises(SystemExit):
        label_server.parse_args([str(tmp_path / "web"), "--action-names", "hold,,dive"])
    store = LabelStore(tmp_path / "web" / "labels.sqlite", run_id="n")
    try:
        state = LabelingState(store, pending_dir=tmp_path / "web" / "pending", action_names=args.action_names)
        snapshot = state.snapshot()["batch"]
        assert snapshot["action_names"] == ["hold", "climb", "dive"]
    finally:
        store.close()


def test_cartpole_actions_get_names_for_the_page_and_keep_their_log_keys() -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_icopro.common.recorder import action_names_of, display_action_names
    from sb3_icopro.envs.cartpole import make_cartpole_zero_proxy

    env = DummyVecEnv([make_cartpole_zero_proxy])
    assert display_action_names(env) == ["push left", "push right"]
    assert action_names_of(env) is None  # diagnostics keep their greedy_action_<i> keys
    env.close()


def test_the_state_says_when_training_has_finished(tmp_path: pathlib.Path) -> None:
    with WebLabeler(run_dir=tmp_path, run_id="f", port=0, poll_interval=0.05, print_url=False) as web, _client(web) as client:
        assert client.get("/api/state").json()["run_finished"] is False
        web.training_ended()
        assert client.get("/api/state").json()["run_finished"] is True
        thread, out = _label_in_thread(web, [make_query(5)])  # training again: a new batch
        _wait_for_batch(client, 1)
        assert client.get("/api/state").json()["run_finished"] is False
        assert client.post("/api/answers", json=answer(5)).status_code == 200
        thread.join(timeout=10)
    assert out["answers"] == [Correction()]
