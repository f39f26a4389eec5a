"""Who may use the labeling page: single-use codes that bring the token, loopback Host names, logs without queries.

The printed URL carries no token: it carries a single-use code (``/?code=...``) that the page exchanges, at its
first load, for the run's token (``POST /api/session`` with the code in an ``X-Label-Code`` header). The code is
dead once used, so the browser's history, its saved session and any log that saw the URL hold nothing usable.

A request whose ``Host`` header is not a loopback name or address (or the address the server was told to listen
on) is refused: a web page of another site whose name was made to resolve to 127.0.0.1 (DNS rebinding) sends its
own name. The query strings of requests are never logged, at any uvicorn log level (``trace`` logs each request's
ASGI scope, query string included): :func:`hide_query_strings` filters uvicorn's loggers.
"""

from __future__ import annotations

import logging
import re
import secrets
import threading
from collections.abc import Callable, Iterable

CODE_HEADER = "X-Label-Code"
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1", "[::1]"})
UVICORN_LOGGERS = ("uvicorn", "uvicorn.error", "uvicorn.access", "uvicorn.asgi")


class SessionCodes:
    """The single-use codes that each give the run's token once.

    :param token: the run's token
    :param on_redeem: called (with no argument) after a code was used, e.g. to print a link for another tab
    """

    def __init__(self, token: str, on_redeem: Callable[[], None] | None = None) -> None:
        self._token = token
        self._live: list[str] = []
        self._lock = threading.Lock()
        self._on_redeem = on_redeem

    def issue(self) -> str:
        """A new code, good for one exchange."""
        code = secrets.token_urlsafe(18)
        with self._lock:
            self._live.append(code)
        return code

    def redeem(self, code: str) -> str | None:
        """The token for a live ``code`` (which dies), else ``None``."""
        with self._lock:
            # compare_digest against every live code: how long this takes says nothing of which one matched.
            found = [live for live in self._live if secrets.compare_digest(live.encode(), code.encode())]
            for live in found:
                self._live.remove(live)
        if not found:
            return None
        if self._on_redeem is not None:
            self._on_redeem()
        return self._token


def host_allowed(host_header: str | None, extra: Iterable[str] = ()) -> bool:
    """Whether a ``Host`` header names this machine's loopback interface (port aside), or one of ``extra``."""
    if not host_header:
        return False
    name = host_header.strip().lower()
    if name.startswith("["):  # [::1]:8765
        name = name[: name.find("]") + 1] if "]" in name else name
    elif name.count(":") == 1:
        name = name.split(":")[0]
    return name in LOOPBACK_HOSTS or name in {host.lower() for host in extra} or f"[{name}]" in LOOPBACK_HOSTS


_QUERY = re.compile(r"(\?|'query_string': b')[^\s'\"]+")


class HideQueryStrings(logging.Filter):
    """Replace every query string in a log record (a URL's ``?...``, an ASGI scope's ``query_string``) with ``…``."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        hidden = _QUERY.sub(lambda match: f"{match.group(1)}…", message)
        if hidden != message:
            record.msg, record.args = hidden, None
        return True


_FILTER = HideQueryStrings()


def hide_query_strings(loggers: Iterable[str] = UVICORN_LOGGERS) -> None:
    """Put :class:`HideQueryStrings` on uvicorn's loggers (once; idempotent)."""
    for name in loggers:
        logger = logging.getLogger(name)
        if _FILTER not in logger.filters:
            logger.addFilter(_FILTER)
