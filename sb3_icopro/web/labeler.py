"""A person as the labeler: queries are shown on a local web page, and training waits for the answers."""

from __future__ import annotations

import json
import logging
import os
import pathlib
import uuid
from collections.abc import Sequence
from typing import Any

from gymnasium import spaces

from sb3_icopro.labels.store import LabelStore
from sb3_icopro.labels.types import Correction, Labeler, Query, is_continuous
from sb3_icopro.web.access import SessionCodes
from sb3_icopro.web.app import MAX_BODY_BYTES, create_app, new_token
from sb3_icopro.web.batch import PendingBatch, remove_batch
from sb3_icopro.web.server import LOCALHOST, BackgroundServer, url_of
from sb3_icopro.web.state import LabelingInterrupted, LabelingState

logger = logging.getLogger(__name__)

RUN_FILE = "labeler.json"
RUN_FORMAT = "sb3_icopro.web.run/1"
PENDING_DIR = "pending"
DEFAULT_STORE = "labels.sqlite"
TOKEN_ENV = "SB3_ICOPRO_LABEL_TOKEN"


class WebLabeler(Labeler):
    """Shows each batch of queries on a local web page and returns the answers a person gives there.

    The server starts when the labeler is made and prints the page's URL (with a per-run token); :meth:`close`
    (or leaving a ``with`` block) stops it. :meth:`label` publishes the queries, writes them to
    ``<run_dir>/pending`` (frames as PNG, so ``python -m sb3_icopro.label_server <run_dir>`` can serve them too)
    and waits. Each answer is recorded in the label store (one query, one transaction) before the page is told
    it was accepted. After ``timeout`` seconds the queries still unanswered are skipped
    (``Correction(skipped=True)``, no label; counted in :attr:`n_timed_out`).

    To resume an interrupted run, replay the answers it stored and ask the person only the rest:
    ``RecordedLabeler(store, fallback=WebLabeler(label_store=store, ...))``, with the store opened under the
    interrupted run's ``run_id`` (see docs/web_labeling.md).

    :param run_dir: folder for the pending batch, ``labeler.json`` (run id, store path) and, by default, the
        label store
    :param label_store: the store answers are recorded in: a :class:`~sb3_icopro.labels.store.LabelStore`
        (its file and run id are used; pass the same object to the model as ``label_store``), a path, or
        ``None`` for ``<run_dir>/labels.sqlite``
    :param run_id: the run answers are recorded under; ``None`` takes the store's when ``label_store`` is a
        LabelStore, else a new random one. Reuse the run id of an interrupted run to resume it
    :param host: address to listen on. Keep the default (this machine only) and reach it from elsewhere
        through an SSH tunnel (``ssh -L 8765:127.0.0.1:8765 host``)
    :param port: port to listen on; 0 picks a free one (see :attr:`port`)
    :param token: the secret the page's URL carries; ``None`` takes ``$SB3_ICOPRO_LABEL_TOKEN`` when set, else
        makes a random one (keep it out of config files: rl-zoo3 prints and saves hyperparameters)
    :param timeout: seconds a batch waits for answers before the unanswered queries are skipped; ``None`` waits
        for ever
    :param n_actions: size of the discrete action space; ``None`` takes it from ``action_names``, ``action_space``
        or the queries (ICoPro tells them; give it when calling :meth:`label` with queries that do not say)
    :param action_space: the env's action space. Needed for a ``Box`` (continuous actions, one-dimensional and
        bounded): the page then shows a slider per dimension and step, within its bounds, and ``action_names`` name
        the dimensions; a ``Discrete`` one sets ``n_actions``
    :param action_names: the name of each action, as the page shows it; ``None`` takes the environment's (Atari's
        action meanings, highway-env's meta-actions, "push left" / "push right" for CartPole), else ``action k``
    :param max_labels: the label budget shown on the page (set it to the model's ``max_labels``); ``None``: none
    :param labeler_name: the name answers are recorded under
    :param poll_interval: seconds between checks of the store for answers given through another server
    :param print_url: print the URL (with the token) when the server starts
    :param max_body_bytes: larger request bodies are refused with 413
    """

    needs_frames = True

    def __init__(
        self,
        run_dir: str | pathlib.Path = "web_labeling",
        label_store: LabelStore | str | pathlib.Path | None = None,
        run_id: str | None = None,
        host: str = LOCALHOST,
        port: int = 8765,
        token: str | None = None,
        timeout: float | None = None,
        n_actions: int | None = None,
        action_names: Sequence[str] | None = None,
        max_labels: int | None = None,
        labeler_name: str = "WebLabeler",
        action_space: spaces.Space | None = None,
        poll_interval: float = 0.5,
        print_url: bool = True,
        max_body_bytes: int = MAX_BODY_BYTES,
    ) -> None:
        if timeout is not None and timeout < 0:
            raise ValueError(f"timeout must be None or >= 0 seconds, got {timeout}")
        if n_actions is not None and n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        self.box: spaces.Box | None = None
        if isinstance(action_space, spaces.Box):
            if len(action_space.shape) != 1 or not action_space.is_bounded():
                raise ValueError(f"The web page shows a bounded one-dimensional Box action space, not {action_space}")
            self.box, n_actions = action_space, int(action_space.shape[0])
        elif isinstance(action_space, spaces.Discrete):
            n_actions = int(action_space.n)
        elif action_space is not None:
            raise ValueError(f"The web page shows Discrete and Box action spaces, not {action_space}")
        if action_names is not None:
            if isinstance(action_names, str) or not all(isinstance(name, str) and name for name in action_names):
                raise ValueError(f"action_names must be a list of non-empty strings, got {action_names!r}")
            if n_actions is not None and len(action_names) != n_actions:
                raise ValueError(f"{len(action_names)} action_names for n_actions={n_actions}: give one name per action")
        self.run_dir = pathlib.Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if isinstance(label_store, LabelStore):
            if run_id is not None and run_id != label_store.run_id:
                raise ValueError(f"run_id={run_id!r} differs from the label store's run id {label_store.run_id!r}")
            store_path, run_id = label_store.path, label_store.run_id
        else:
            store_path = pathlib.Path(label_store) if label_store is not None else self.run_dir / DEFAULT_STORE
            run_id = run_id if run_id is not None else uuid.uuid4().hex
        self.run_id: str = run_id
        self.store_path = store_path.resolve()
        self.timeout = timeout
        self.n_actions = n_actions
        self.action_names = None if action_names is None else list(action_names)
        self._labeler_name = labeler_name
        self.poll_interval = poll_interval
        self.n_asked = 0
        self.n_answered = 0
        self._token = token or os.environ.get(TOKEN_ENV) or new_token()
        self._codes = SessionCodes(self._token)
        self._server: BackgroundServer | None = None
        # The page's own connection to the model's file and run (the model may record through another object).
        self._store = LabelStore(self.store_path, run_id=self.run_id)
        try:
            self.state = LabelingState(self._store, max_labels=max_labels, labeler_name=labeler_name)
            app = create_app(self.state, self._token, max_body_bytes, codes=self._codes, hosts=(host,))
            self._server = BackgroundServer(app, host, port).start()
        except BaseException:
            self._store.close()
            raise
        self._write_run_file(host)
        logger.info("WebLabeler: run %s, answers go to %s, page at %s", self.run_id, self.store_path, self.url_without_token)
        if print_url:
            print(f"WebLabeler: label the agent's segments at {self.url}", flush=True)

    # -------------------------------------------------------------------------------------------------- server
    @property
    def port(self) -> int:
        assert self._server is not None
        return self._server.port

    @property
    def host(self) -> str:
        assert self._server is not None
        return self._server.host

    @property
    def token(self) -> str:
        return self._token

    @property
    def url(self) -> str:
        """A new address of the page, with a single-use code that brings the token: give it only to the person
        labeling. Each address opens the page once (a reload of that tab needs none); ask again for another tab."""
        return url_of(self.host, self.port, self._codes.issue())

    @property
    def url_without_token(self) -> str:
        return url_of(self.host, self.port)

    @property
    def pending_dir(self) -> pathlib.Path:
        return self.run_dir / PENDING_DIR

    @property
    def n_timed_out(self) -> int:
        """Queries skipped because nobody answered them before the timeout."""
        return self.state.n_timed_out

    @property
    def name(self) -> str:
        return self._labeler_name

    def _write_run_file(self, host: str) -> None:
        info = {
            "format": RUN_FORMAT,
            "run_id": self.run_id,
            "label_store": str(self.store_path),
            "labeler_name": self._labeler_name,
            "max_labels": self.state.max_labels,
            "page": url_of(host, self.port),
            "pid": os.getpid(),
        }
        tmp = self.run_dir / f".{RUN_FILE}.{uuid.uuid4().hex[:8]}.tmp"
        tmp.write_text(json.dumps(info, indent=1))
        os.replace(tmp, self.run_dir / RUN_FILE)

    def close(self) -> None:
        """Stop the server; a :meth:`label` call still waiting raises :class:`LabelingInterrupted` (idempotent)."""
        self.state.close()
        if self._server is not None:
            self._server.stop()
            self._server = None
            self._store.close()

    def __enter__(self) -> WebLabeler:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        raise TypeError("A WebLabeler holds a running server and cannot be pickled: make a new one after loading")

    # ------------------------------------------------------------------------------------------------ labeling
    def _action_count(self, queries: Sequence[Query]) -> int:
        if self.box is None and any(is_continuous(query) for query in queries):
            raise ValueError("These queries hold action vectors (a Box action space): pass action_space=env.action_space")
        if self.n_actions is not None:
            return self.n_actions
        if self.action_names is not None:
            return len(self.action_names)
        from_query = getattr(queries[0], "n_actions", None)
        if from_query:
            return int(from_query)
        if queries[0].action_names:
            return len(queries[0].action_names)
        raise ValueError(
            "WebLabeler cannot tell how many actions there are: this environment has no action names; "
            "pass n_actions=<size of the action space>"
        )

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        """Show ``queries`` on the page and wait for the person's answers (or the timeout).

        :raises LabelingInterrupted: when the labeler is closed while waiting (answers given are stored)
        """
        if not queries:
            return []
        if self._server is None:
            raise LabelingInterrupted("The web labeler is closed")
        batch = PendingBatch.from_queries(
            queries,
            self.run_id,
            self._action_count(queries),
            self.timeout,
            action_names=self.action_names,
            action_space=self.box,
        )
        try:
            batch.save(self.pending_dir)
        except OSError as error:  # the page still works; only a standalone server or a restart could not serve it
            logger.warning("WebLabeler: could not write the pending batch to %s (%s)", self.pending_dir, error)
        timed_out_before = self.state.n_timed_out
        self.state.publish(batch)
        self.n_asked += len(queries)
        logger.info(
            "WebLabeler: %d segments of iteration %d wait for answers at %s",
            len(queries),
            batch.iteration,
            self.url_without_token,
        )
        self.state.wait_for_answers(self.timeout, self.poll_interval)
        answers = self.state.finish()
        remove_batch(self.pending_dir)
        self.n_answered += sum(not answers[query.segment_index].skipped for query in queries)
        timed_out = self.state.n_timed_out - timed_out_before
        if timed_out:
            logger.warning(
                "WebLabeler: %d of %d queries of iteration %d skipped (no answer within %s s; %d skipped in all)",
                timed_out,
                len(queries),
                batch.iteration,
                self.timeout,
                self.n_timed_out,
            )
        return [answers[query.segment_index] for query in queries]

    def training_ended(self) -> None:
        """``learn()`` has returned: the page says the run has finished (until a new batch comes)."""
        self.state.finish_run()

    def __repr__(self) -> str:
        where = self.url_without_token if self._server is not None else "closed"
        return f"WebLabeler(run_id={self.run_id!r}, store={str(self.store_path)!r}, page={where})"
