"""The labeling page's web app (FastAPI): the page, its frames, and the answers it sends.

Security: every API request (``/api/...``) carries the run's token in an ``X-Label-Token`` header; no token gives
401, a wrong one 403. The page itself (``/`` and ``/static/...``: the same files for every run, no data) is served
without one. The printed URL carries no token but a single-use code (``/?code=...``, :mod:`sb3_icopro.web.access`):
the page removes it from the address bar, exchanges it once for the token (``POST /api/session``), keeps the token
in the tab's ``sessionStorage`` (which belongs to this origin, port included) and sends it as the header, frames
included. A used code is dead, so history, the saved session and logs hold nothing usable. No cookie is set:
cookies are shared by every port of a host, so another server on 127.0.0.1 would receive one. A request whose
``Host`` is not a loopback name (DNS rebinding) is refused with 403. Request bodies over ``max_body_bytes`` are
refused (413) before they are read whole. Bodies are parsed as JSON and checked field by field; nothing from the
client is evaluated or unpickled.
"""

from __future__ import annotations

import json
import re
import secrets
from collections.abc import Iterable
from importlib import resources
from typing import Any

import numpy as np

try:
    from fastapi import FastAPI, HTTPException, Request
    from fastapi.responses import HTMLResponse, JSONResponse, Response
    from starlette.concurrency import run_in_threadpool
except ImportError as error:  # pragma: no cover - depends on the install
    raise ImportError("The web labeler needs FastAPI and uvicorn: pip install 'sb3-icopro[web]'") from error

from sb3_icopro.labels.types import Correction
from sb3_icopro.web.access import CODE_HEADER, SessionCodes, host_allowed
from sb3_icopro.web.batch import action_json
from sb3_icopro.web.state import LabelingState, SubmitError, selection_json

TOKEN_HEADER = "X-Label-Token"
MAX_BODY_BYTES = 64 * 1024
MAX_INDEX = 2**63 - 1  # SQLite's largest integer: iterations and segment indices are stored as such
_STATIC = {"app.js": "text/javascript; charset=utf-8", "style.css": "text/css; charset=utf-8"}
_ANSWER_KEYS = {"batch_id", "iteration", "segment_index", "answer", "actions"}
_DECIMAL = re.compile(r"-?(0|[1-9][0-9]{0,8})")
_SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob:; "
    "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
}


def new_token() -> str:
    """A random per-run token (URL-safe)."""
    return secrets.token_urlsafe(24)


def _static_text(name: str) -> str:
    return resources.files("sb3_icopro.web").joinpath("static", name).read_text(encoding="utf-8")


def parse_answer(body: bytes) -> tuple[str | None, int, int, Correction]:
    """The (batch id, iteration, segment index, correction) of an answer's JSON body.

    The body is ``{"iteration": int, "segment_index": int, "answer": "all_good" | "corrected" | "skipped",
    "actions": {"<step>": action, ...}, "batch_id": str (optional)}``; ``actions`` only with ``"corrected"``. An
    action is an integer, or a list of numbers for a Box action space (read as a float64 array; its shape and
    bounds are checked with the query, by :func:`~sb3_icopro.labelers.validate_corrections`).

    :raises SubmitError: 400 for malformed JSON, 422 for well-formed JSON that is not such an answer
    """
    try:
        payload = json.loads(body.decode("utf-8"), parse_constant=_refuse_constant)
    except RecursionError as error:
        raise SubmitError(400, "The body is nested too deeply to be an answer (an answer nests two levels)") from error
    except (UnicodeDecodeError, ValueError) as error:
        raise SubmitError(400, f"The body is not valid JSON: {error}") from error
    if not isinstance(payload, dict):
        raise SubmitError(422, "The answer must be a JSON object")
    unknown = set(payload) - _ANSWER_KEYS
    if unknown:
        raise SubmitError(422, f"Unknown fields {sorted(unknown)}; an answer has {sorted(_ANSWER_KEYS)}")
    for key in ("iteration", "segment_index"):
        value = payload.get(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise SubmitError(422, f"'{key}' must be an integer, got {_shown(value)}")
        if not 0 <= value <= MAX_INDEX:
            raise SubmitError(422, f"'{key}' must be an integer from 0 to {MAX_INDEX}, got {_shown(value)}")
    batch_id = payload.get("batch_id")
    if batch_id is not None and not isinstance(batch_id, str):
        raise SubmitError(422, f"'batch_id' must be a string, got {batch_id!r}")
    kind = payload.get("answer")
    actions = payload.get("actions", {})
    if not isinstance(actions, dict):
        raise SubmitError(422, "'actions' must be an object mapping step indices to actions, e.g. {\"3\": 1}")
    if kind == "corrected":
        if not actions:
            raise SubmitError(422, "A 'corrected' answer needs at least one corrective action (or answer 'all_good')")
        # Keys that are not decimal integers are passed on as they are, so validation names them.
        steps = {int(step) if _DECIMAL.fullmatch(step) else step: _action(step, action) for step, action in actions.items()}
        correction = Correction(steps)  # type: ignore[arg-type]
    elif kind in ("all_good", "skipped"):
        if actions:
            raise SubmitError(422, f"An '{kind}' answer carries no corrective actions")
        correction = Correction(skipped=kind == "skipped")
    else:
        raise SubmitError(422, f"'answer' must be 'all_good', 'corrected' or 'skipped', got {kind!r}")
    return batch_id, payload["iteration"], payload["segment_index"], correction


def _action(step: str, action: Any) -> Any:
    """An answer's action: a list of numbers becomes a float64 array; anything else is left for validation to judge."""
    if not isinstance(action, list):
        return action
    if not all(isinstance(value, int | float) and not isinstance(value, bool) for value in action):
        raise SubmitError(422, f"Step {step}: an action vector must be a list of numbers, got {_shown(action)}")
    return np.asarray(action, dtype=np.float64)


def _shown(value: Any, limit: int = 40) -> str:
    """``repr(value)``, cut to ``limit`` characters (a client may send a number of 4000 digits)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}… ({len(text)} characters)"


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number")


def create_app(
    state: LabelingState,
    token: str,
    max_body_bytes: int = MAX_BODY_BYTES,
    codes: SessionCodes | None = None,
    hosts: Iterable[str] = (),
) -> FastAPI:
    """The app serving ``state``.

    :param state: the pending batch and the label store
    :param token: the secret every request must carry
    :param max_body_bytes: larger request bodies are refused with 413
    :param codes: the single-use codes the page exchanges for ``token`` (default: new ones; see ``app.state.codes``)
    :param hosts: ``Host`` names accepted beside the loopback ones (the address a server listens on, when it is not
        a loopback one)
    """
    if not token:
        raise ValueError("The web app needs a non-empty token")
    app = FastAPI(title="sb3-icopro labeling", docs_url=None, redoc_url=None, openapi_url=None)
    app.state.codes = codes = codes if codes is not None else SessionCodes(token)
    extra_hosts = tuple(hosts)

    @app.middleware("http")
    async def guard(request: Request, call_next: Any) -> Response:
        given = request.headers.get(TOKEN_HEADER)
        if not host_allowed(request.headers.get("host"), extra_hosts):
            response: Response = JSONResponse(
                {
                    "detail": "The Host header does not name this machine (127.0.0.1 or localhost): refused, as a page "
                    "of another site would send it (DNS rebinding). Open the URL the run printed"
                },
                status_code=403,
            )
        elif not request.url.path.startswith("/api/") or request.url.path == "/api/session":
            response = await call_next(request)  # the page's files (the same for every run), the code's exchange
        elif not given:
            response = JSONResponse(
                {"detail": f"No {TOKEN_HEADER} header: open the URL the run printed, it brings the token (…/?code=...)"},
                status_code=401,
            )
        elif not secrets.compare_digest(given.encode(), token.encode()):
            response = JSONResponse({"detail": "Wrong token"}, status_code=403)
        elif not _length_ok(request.headers.get("content-length"), max_body_bytes):
            response = JSONResponse({"detail": f"Request body over {max_body_bytes} bytes"}, status_code=413)
        else:
            response = await call_next(request)
        for name, value in _SECURITY_HEADERS.items():
            response.headers.setdefault(name, value)
        response.headers.setdefault("Cache-Control", "no-store")
        return response

    @app.post("/api/session")
    def session(request: Request) -> JSONResponse:
        code = request.headers.get(CODE_HEADER, "")
        found = codes.redeem(code) if code else None
        if found is None:
            detail = (
                "This link was used already (each link opens the page once) or is not this server's. Reload the tab "
                "that opened it, or use the newest link the run printed"
            )
            return JSONResponse({"detail": detail}, status_code=403)
        return JSONResponse({"token": found})

    @app.get("/", response_class=HTMLResponse)
    def index() -> HTMLResponse:
        return HTMLResponse(_static_text("index.html"))

    @app.get("/favicon.ico")
    def favicon() -> Response:
        return Response(status_code=204)

    @app.get("/static/{name}")
    def static(name: str) -> Response:
        if name not in _STATIC:
            raise HTTPException(404, f"No static file {name!r}")
        return Response(_static_text(name), media_type=_STATIC[name])

    @app.get("/api/state")
    def get_state() -> dict[str, Any]:
        return state.snapshot()

    @app.get("/api/frames/{batch_id}/{segment_index}/{step}.png")
    def frame(batch_id: str, segment_index: int, step: int) -> Response:
        data = state.frame_png(batch_id, segment_index, step)
        if data is None:
            raise HTTPException(404, f"No frame {step} of segment {segment_index} in batch {batch_id}")
        return Response(data, media_type="image/png", headers={"Cache-Control": "private, max-age=86400, immutable"})

    @app.get("/api/answers")
    def answers(limit: int = 100) -> dict[str, Any]:
        stored = state.answers(limit=max(1, min(limit, 1000)))
        return {
            "run_id": state.run_id,
            "answers": [
                {
                    "iteration": answer.iteration,
                    "segment_index": answer.segment_index,
                    "answer": answer.correction.status,
                    "actions": {str(step): action_json(action) for step, action in sorted(answer.correction.actions.items())},
                    "n_labels": answer.correction.n_labels(len(answer.agent_actions)),
                    "labeler_name": answer.labeler_name,
                    "created_at": answer.created_at,
                    "selection": selection_json(answer.selection_name, answer.selection_score),
                }
                for answer in reversed(stored)
            ],
        }

    @app.post("/api/answers")
    async def submit(request: Request) -> JSONResponse:
        content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if content_type != "application/json":
            raise HTTPException(415, "Send the answer as application/json")
        body = bytearray()
        async for chunk in request.stream():  # a body without Content-Length is counted as it arrives
            body += chunk
            if len(body) > max_body_bytes:
                raise HTTPException(413, f"Request body over {max_body_bytes} bytes")
        try:
            batch_id, iteration, segment_index, correction = parse_answer(bytes(body))
            result = await run_in_threadpool(state.submit, iteration, segment_index, correction, batch_id)
        except SubmitError as error:
            return JSONResponse({"detail": error.message}, status_code=error.status)
        snapshot = await run_in_threadpool(state.snapshot)  # so the page's header shows this answer at once
        return JSONResponse(
            {
                "status": result.status,
                "iteration": result.iteration,
                "segment_index": result.segment_index,
                "n_labels": result.n_labels,
                "state": snapshot,
            }
        )

    return app


def _length_ok(header: str | None, limit: int) -> bool:
    if header is None:
        return True
    return header.isdigit() and int(header) <= limit
