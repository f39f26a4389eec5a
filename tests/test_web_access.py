"""Who may use the labeling page: a single-use code brings the token, Host names other than loopback ones are refused
(DNS rebinding), and no query string is ever logged, at any log level (issue 33, item 4)."""

from __future__ import annotations

import logging
import os
import pathlib
import subprocess
import sys
from collections.abc import Iterator

import httpx
import pytest
from test_web_api import Served, _pending_run

from sb3_icopro.web.access import CODE_HEADER, HideQueryStrings, SessionCodes, host_allowed
from sb3_icopro.web.app import TOKEN_HEADER, create_app
from sb3_icopro.web.server import BackgroundServer, url_of


@pytest.fixture
def served(tmp_path: pathlib.Path) -> Iterator[Served]:
    app = Served(tmp_path)
    yield app
    app.close()


def test_a_code_gives_the_token_once(served: Served) -> None:
    codes = SessionCodes(served.token)
    server = BackgroundServer(create_app(served.state, served.token, codes=codes), port=0).start()
    try:
        url = url_of("127.0.0.1", server.port, codes.issue())
        code = url.split("?code=")[1]
        assert served.token not in url
        with httpx.Client(base_url=f"http://127.0.0.1:{server.port}") as browser:
            assert browser.get("/", params={"code": code}).status_code == 200  # the page itself needs nothing
            first = browser.post("/api/session", headers={CODE_HEADER: code})
            assert first.status_code == 200 and first.json() == {"token": served.token}
            again = browser.post("/api/session", headers={CODE_HEADER: code})
            assert again.status_code == 403 and "used already" in again.json()["detail"]
            assert browser.post("/api/session", headers={CODE_HEADER: "made-up"}).status_code == 403
            assert browser.post("/api/session").status_code == 403
            assert browser.get("/api/state", headers={TOKEN_HEADER: code}).status_code == 403  # a code is no token
            other, third = codes.issue(), codes.issue()  # each tab its own code, each good once
            assert browser.post("/api/session", headers={CODE_HEADER: third}).json()["token"] == served.token
            assert browser.post("/api/session", headers={CODE_HEADER: other}).json()["token"] == served.token
    finally:
        server.stop()


@pytest.mark.parametrize("path", ["/", "/static/app.js", "/api/state", "/api/session"])
def test_requests_for_another_host_name_are_refused(served: Served, path: str) -> None:
    port = served.server.port
    for host in ("evil.example", f"evil.example:{port}", f"127.0.0.1.evil.example:{port}", "", "192.168.1.7"):
        reply = served.client.request("POST" if path == "/api/session" else "GET", path, headers={"Host": host})
        assert reply.status_code == 403, host
        assert "DNS rebinding" in reply.json()["detail"]
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", "localhost", f"[::1]:{port}"):
        reply = served.client.request("GET", path, headers={"Host": host})
        assert reply.status_code != 403, host


def test_host_names_accepted():
    assert host_allowed("127.0.0.1:8765") and host_allowed("LOCALHOST") and host_allowed("[::1]:80")
    assert not host_allowed(None) and not host_allowed("localhost.evil:80") and not host_allowed("10.0.0.2:80")
    assert host_allowed("10.0.0.2:80", extra=["10.0.0.2"])


def test_the_log_filter_hides_query_strings() -> None:
    record = logging.LogRecord(
        "uvicorn.asgi", 5, __file__, 1, "ASGI [1] Started scope=%s", ({"query_string": b"code=abc", "path": "/"},), None
    )
    assert HideQueryStrings().filter(record)
    assert "abc" not in record.getMessage() and "'path': '/'" in record.getMessage()
    record = logging.LogRecord("uvicorn", 20, __file__, 1, '"GET /?code=abc&x=1 HTTP/1.1" 200', None, None)
    HideQueryStrings().filter(record)
    assert record.getMessage() == '"GET /?… HTTP/1.1" 200'


def test_label_server_logs_no_query_string_even_at_trace_level(tmp_path: pathlib.Path) -> None:
    run_dir, _ = _pending_run(tmp_path)
    env = {**os.environ, "SB3_ICOPRO_LABEL_TOKEN": "cli-token-secret"}
    command = [sys.executable, "-m", "sb3_icopro.label_server", str(run_dir), "--port", "0", "--log-level", "trace"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    lines: list[str] = []
    try:
        assert process.stdout is not None
        for line in process.stdout:
            lines.append(line)
            if line.startswith("Label at "):
                break
        url = lines[-1].split()[-1]
        code = url.split("?code=")[1]
        base = url.split("/?")[0]
        with httpx.Client(base_url=base) as browser:
            assert browser.get("/", params={"code": code, "probe": "QUERYPROBE1"}).status_code == 200
            token = browser.post("/api/session", headers={CODE_HEADER: code}).json()["token"]
            assert token == "cli-token-secret"
            browser.get("/api/answers", params={"limit": 5, "probe": "QUERYPROBE2"}, headers={TOKEN_HEADER: token})
            browser.get("/api/state", params={"token": "QUERYPROBE3"})
    finally:
        process.terminate()
        output, _ = process.communicate(timeout=20)
    text = "".join(lines) + output
    assert "TRACE" in text or "ASGI" in text  # uvicorn did log at trace level
    assert "QUERYPROBE" not in text and "cli-token-secret" not in text
    assert text.count(code) == 1  # in the printed link only, never in a log line
    assert "Link used; for another tab: http://127.0.0.1:" in text  # the used link is dead: a new one for the next tab
