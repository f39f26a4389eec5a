"""Serving the app with uvicorn, in a background thread (the web labeler) or in the foreground (label_server)."""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

import uvicorn

from sb3_icopro.web.access import hide_query_strings

LOCALHOST = "127.0.0.1"


def bind_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (``port=0``: a free port, read back from the socket).

    :raises OSError: naming the address, when it cannot be bound (e.g. the port is taken)
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(64)
    except OSError as error:
        sock.close()
        raise OSError(
            error.errno, f"Cannot listen on {host}:{port} ({error.strerror}); choose another port, or port=0 for a free one"
        ) from error
    sock.set_inheritable(True)
    return sock


def url_of(host: str, port: int, code: str | None = None) -> str:
    """The page's address (with a single-use code, :class:`~sb3_icopro.web.access.SessionCodes`, when given)."""
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/" + (f"?code={code}" if code else "")


def uvicorn_config(app: Any, log_level: str = "warning") -> uvicorn.Config:
    """uvicorn settings for the app: no access log, no lifespan, h11, no server header; no query string is logged at
    any level (:func:`~sb3_icopro.web.access.hide_query_strings`)."""
    config = uvicorn.Config(
        app,
        log_level=log_level,
        access_log=False,
        lifespan="off",
        loop="asyncio",
        http="h11",
        ws="none",
        server_header=False,
        timeout_graceful_shutdown=2,
    )
    hide_query_strings()  # after Config, which sets up uvicorn's logging
    return config


class BackgroundServer:
    """uvicorn serving ``app`` from a daemon thread until :meth:`stop`.

    :param app: the ASGI app
    :param host: the address to listen on
    :param port: the port (0: a free one; see :attr:`port`)
    :param log_level: uvicorn's log level
    """

    def __init__(self, app: Any, host: str = LOCALHOST, port: int = 0, log_level: str = "warning") -> None:
        self._socket = bind_socket(host, port)
        self.host = host
        self.port: int = self._socket.getsockname()[1]
        self._server = uvicorn.Server(uvicorn_config(app, log_level))
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._serve, name=f"label-server-{self.port}", daemon=True)

    def _serve(self) -> None:
        try:
            self._server.run(sockets=[self._socket])
        except BaseException as error:  # reported by start()
            self._error = error

    def start(self, timeout: float = 10.0) -> BackgroundServer:
        """Start serving; return once the server accepts connections."""
        self._thread.start()
        end = time.monotonic() + timeout
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > end:
                self.stop()
                raise RuntimeError(f"The labeling server did not start on {self.host}:{self.port}: {self._error!r}")
            time.sleep(0.01)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop serving and release the port (idempotent)."""
        self._server.should_exit = True
        if self._thread.is_alive():
            self._thread.join(timeout)
        self._socket.close()

    @property
    def running(self) -> bool:
        return self._thread.is_alive() and self._server.started
