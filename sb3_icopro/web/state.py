"""What the labeling page shows and changes: the pending batch, the answers given to it, the label store.

Every answer is recorded in the label store before it counts as given: :meth:`LabelingState.submit` returns only
once :meth:`~sb3_icopro.labels.store.LabelStore.record` has. One lock orders submissions, so two browser tabs
answering the same query store one answer; the store itself refuses a different answer given elsewhere (another
process serving the same run). The page's requests, on many threads, share one store (its connection serves any
thread).
"""

from __future__ import annotations

import logging
import math
import os
import pathlib
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_icopro.labels.store import LabelStore, LabelStoreConflictError, LabelStoreError
from sb3_icopro.labels.types import Correction, InvalidCorrectionError, Query, StoredAnswer, validate_corrections
from sb3_icopro.labels.writers import process_alive
from sb3_icopro.web.batch import BatchFormatError, PendingBatch, action_json, action_names_for

logger = logging.getLogger(__name__)


class LabelingInterrupted(RuntimeError):
    """The web labeler was closed while a batch was waiting for answers (answers already given are stored)."""


class SubmitError(Exception):
    """An answer the page sent is refused.

    :param status: the HTTP status to reply with
    :param message: what is wrong, for the person
    """

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


@dataclass(frozen=True)
class SubmitResult:
    """An accepted answer: ``stored`` (new) or ``already_stored`` (the same answer again)."""

    status: str
    iteration: int
    segment_index: int
    n_labels: int


class LabelingState:
    """The pending batch and its answers, shared by the page's requests and the labeler waiting on them.

    :param store: where answers are recorded, under its run id
    :param max_labels: the label budget shown on the page (``None``: no budget)
    :param labeler_name: the name answers are recorded under
    :param pending_dir: a standalone server reads the pending batch from this folder (re-read when it changes)
    :param read_only: refuse every answer (a server that only shows a run)
    :param action_names: the names to show for the actions of batches read from ``pending_dir`` (instead of the
        names the batch was written with)
    """

    def __init__(
        self,
        store: LabelStore,
        max_labels: int | None = None,
        labeler_name: str = "WebLabeler",
        pending_dir: str | pathlib.Path | None = None,
        read_only: bool = False,
        action_names: Sequence[str] | None = None,
    ) -> None:
        self.store = store
        self.action_names = None if action_names is None else list(action_names)
        self.max_labels = max_labels
        self.labeler_name = labeler_name
        self.pending_dir = None if pending_dir is None else pathlib.Path(pending_dir)
        self.read_only = read_only
        self.n_timed_out = 0
        self._timed_out: set[tuple[int, int]] = set()  # (iteration, segment) skipped because the wait timed out
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._batch: PendingBatch | None = None
        self._answers: dict[int, Correction] = {}
        self._batch_open = False
        self._closed = False
        self._run_finished = False
        self._label_count: tuple[int, int] = (-1, 0)  # (answers counted, labels in them)

    @property
    def run_id(self) -> str:
        return self.store.run_id

    def answers(self, limit: int | None = None) -> list[StoredAnswer]:
        """The run's stored answers, oldest first (only the last ``limit`` when given)."""
        answers = list(self.store.answers(self.run_id))
        return answers[-limit:] if limit else answers

    def _counts(self) -> tuple[int, int]:
        """(answers, labels) stored for the run; labels are recounted only when the number of answers changed."""
        n_answers = self.store.n_answers(self.run_id)
        if n_answers != self._label_count[0]:
            n_labels = sum(answer.correction.n_labels(len(answer.agent_actions)) for answer in self.answers())
            self._label_count = (n_answers, n_labels)
        return self._label_count

    @property
    def mode(self) -> str:
        """``"live"`` (a labeler publishes batches) or ``"standalone"`` (batches are read from disk)."""
        return "standalone" if self.pending_dir is not None else "live"

    # ---------------------------------------------------------------------------------------- the labeler's side
    def publish(self, batch: PendingBatch) -> None:
        """Make ``batch`` the one the page shows; answers the store already holds for it count as given."""
        with self._lock:
            if self._closed:
                raise LabelingInterrupted("The web labeler is closed")
            self._batch, self._answers, self._batch_open = batch, {}, True
            self._run_finished = False
            self._refresh_locked()
            self._changed.notify_all()

    def wait_for_answers(self, timeout: float | None, poll_interval: float = 0.5) -> dict[int, Correction]:
        """Block until every query of the batch is answered, or ``timeout`` seconds pass, or :meth:`close`.

        Answers recorded in the store by another process serving the same run (a standalone server) are picked
        up every ``poll_interval`` seconds.

        :return: segment index -> answer, for the queries answered (all of them unless the timeout passed)
        :raises LabelingInterrupted: when the state is closed meanwhile
        """
        end = None if timeout is None else time.monotonic() + timeout
        with self._lock:
            batch = self._batch
            if batch is None:
                raise RuntimeError("No batch is published")
            while True:
                if self._closed:
                    raise LabelingInterrupted(
                        f"The web labeler was closed with {len(batch.queries) - len(self._answers)} of "
                        f"{len(batch.queries)} queries of iteration {batch.iteration} unanswered; the answers given "
                        "are in the label store"
                    )
                if len(self._answers) == len(batch.queries):
                    return dict(self._answers)
                now = time.monotonic()
                if end is not None and now >= end:
                    self._batch_open = False  # answers arriving from now on are refused
                    return dict(self._answers)
                self._changed.wait(poll_interval if end is None else min(poll_interval, end - now))
                self._refresh_locked()

    def finish(self) -> dict[int, Correction]:
        """Record the queries left unanswered as skipped, take the batch off the page, and return every answer.

        :return: segment index -> answer, for every query of the batch (``Correction(skipped=True)`` for those
            nobody answered)
        """
        with self._lock:
            batch = self._batch
            if batch is None:
                raise RuntimeError("No batch is published")
            self._batch_open = False
            for attempt in range(2):
                self._refresh_locked()
                unanswered = [query for query in batch.queries if query.segment_index not in self._answers]
                if not unanswered:
                    break
                try:
                    skips = [Correction(skipped=True)] * len(unanswered)
                    self.store.record(unanswered, skips, labeler_name=self.labeler_name)
                except LabelStoreConflictError:
                    if attempt == 1:
                        raise
                    continue  # answered elsewhere meanwhile: pick those answers up and skip the rest
                self.n_timed_out += len(unanswered)
                self._timed_out.update(query.key for query in unanswered)
                self._answers.update({query.segment_index: Correction(skipped=True) for query in unanswered})
                break
            answers = dict(self._answers)
            self._batch, self._answers = None, {}
            self._changed.notify_all()
            return answers

    def finish_run(self) -> None:
        """Training has ended (``learn()`` returned): the page says so until a new batch is published."""
        with self._lock:
            self._run_finished = True
            self._changed.notify_all()

    def close(self) -> None:
        """Wake a waiting labeler with :class:`LabelingInterrupted`; refuse further answers."""
        with self._lock:
            self._closed = True
            self._batch_open = False
            self._changed.notify_all()

    def _refresh_locked(self) -> None:
        """Count as given the answers the store holds for unanswered queries of the batch."""
        batch = self._batch
        if batch is None:
            return
        for query in batch.queries:
            if query.segment_index in self._answers:
                continue
            stored = self.store.answer(self.run_id, query.iteration, query.segment_index)
            if stored is not None and np.array_equal(stored.agent_actions, query.actions):
                self._answers[query.segment_index] = stored.correction

    # ------------------------------------------------------------------------------------------ the page's side
    def _sync_pending_dir_locked(self) -> None:
        """Standalone: serve the batch on disk, re-reading it when its id changes."""
        if self.pending_dir is None:
            return
        batch_id = PendingBatch.read_id(self.pending_dir)
        if batch_id == (self._batch.batch_id if self._batch is not None else None):
            return
        batch = None
        if batch_id is not None:
            try:
                batch = PendingBatch.load(self.pending_dir)
            except BatchFormatError as error:
                logger.warning("Not serving %s: %s", self.pending_dir, error)
        if batch is not None and self.action_names is not None:
            batch.action_names = action_names_for(batch.queries[0], batch.n_actions, self.action_names)
        if batch is not None and batch.run_id != self.run_id:
            logger.warning("Not serving %s: its batch belongs to run %s, not %s", self.pending_dir, batch.run_id, self.run_id)
            batch = None
        self._batch, self._answers, self._batch_open = batch, {}, batch is not None
        self._refresh_locked()

    def snapshot(self) -> dict[str, Any]:
        """What the page's queue view shows, as JSON-ready values."""
        with self._lock:
            self._sync_pending_dir_locked()
            if self.pending_dir is not None:
                self._refresh_locked()
            n_answers, n_labels = self._counts()
            batch = self._batch
            state: dict[str, Any] = {
                "mode": self.mode,
                "run_id": self.run_id,
                "labeler_name": self.labeler_name,
                "read_only": self.read_only,
                "answers_given": n_answers,
                "labels_given": n_labels,
                "max_labels": self.max_labels,
                "budget_left": None if self.max_labels is None else max(self.max_labels - n_labels, 0),
                "timed_out": self.n_timed_out,
                "run_finished": self._run_finished,
                "batch": None,
            }
            if batch is None:
                return state
            queries = []
            for query in batch.queries:
                answer = self._answers.get(query.segment_index)
                queries.append(
                    {
                        "iteration": int(query.iteration),
                        "segment_index": int(query.segment_index),
                        "env_index": int(query.env_index),
                        "length": len(query),
                        "actions": [action_json(action) for action in query.actions],
                        "rewards": [round(float(reward), 4) for reward in query.rewards],
                        "has_frames": batch.has_frames(query),
                        "selection": selection_json(query.selection_name, query.selection_score),
                        "answer": None if answer is None else _answer_json(answer),
                    }
                )
            state["batch"] = {
                "batch_id": batch.batch_id,
                "iteration": batch.iteration,
                "n_queries": len(batch.queries),
                "n_left": len(batch.queries) - len(self._answers),
                "open": self._batch_open and not self.read_only,
                "seconds_left": None if batch.deadline is None else max(batch.deadline - time.time(), 0.0),
                "asker_pid": batch.pid,
                "asker_running": batch.pid == os.getpid() or process_alive(batch.pid),
                "n_actions": batch.n_actions,
                "action_names": batch.action_names,
                "action_space": batch.action_space_json(),
                "queries": queries,
            }
            return state

    def frame_png(self, batch_id: str, segment_index: int, step: int) -> bytes | None:
        """The PNG of a frame of the pending batch ``batch_id``, or ``None``."""
        with self._lock:
            batch = self._batch
            if batch is None or batch.batch_id != batch_id:
                return None
            return batch.frame_png(segment_index, step)

    def submit(self, iteration: int, segment_index: int, correction: Correction, batch_id: str | None = None) -> SubmitResult:
        """Validate an answer to a query of the pending batch and record it; the same answer again is accepted.

        :raises SubmitError: 404 unknown query, 422 invalid answer, 409 a different answer is already stored or
            the batch no longer takes answers, 403 read-only, 503 the store could not record it
        """
        with self._lock:
            if self.read_only:
                raise SubmitError(403, "This server only shows the run: it takes no answers (started with --read-only)")
            self._sync_pending_dir_locked()
            batch = self._batch
            query = batch.query(iteration, segment_index) if batch is not None else None
            if batch is None or query is None or (batch_id is not None and batch.batch_id != batch_id):
                return self._submit_to_finished_batch(iteration, segment_index, correction)
            try:
                validate_corrections([query], [correction], batch.action_space)
            except InvalidCorrectionError as error:
                raise SubmitError(422, str(error)) from error
            unchanged = sorted(
                step for step, action in correction.actions.items() if np.array_equal(action, query.actions[step])
            )
            if unchanged:
                names = ", ".join(f"step {step}: {batch.action_name(query.actions[step])}" for step in unchanged)
                raise SubmitError(
                    422,
                    f"A correction must differ from the agent's action; the agent already took it ({names}). "
                    "Leave those steps out, or answer 'all_good' if nothing needs correcting: not stored",
                )
            given = self._answers.get(segment_index)
            if given is not None:
                return self._same_or_conflict(query, given, correction)
            if not self._batch_open:
                raise SubmitError(409, f"Iteration {iteration} no longer takes answers (the wait timed out): not stored")
            try:
                self.store.record([query], [correction], labeler_name=self.labeler_name)
            except LabelStoreConflictError as error:
                self._refresh_locked()
                raise SubmitError(409, f"A different answer to this segment is already stored ({error})") from error
            except LabelStoreError as error:
                raise SubmitError(503, f"The label store could not record the answer, nothing was stored: {error}") from error
            self._answers[segment_index] = correction
            self._changed.notify_all()
            return SubmitResult("stored", iteration, segment_index, correction.n_labels(len(query)))

    def _refuse_timed_out(self, iteration: int, segment_index: int) -> None:
        """A late answer to a query this server skipped when its wait timed out: say so, not 'already answered'."""
        if (iteration, segment_index) in self._timed_out:
            raise SubmitError(
                409,
                f"Segment {segment_index} of iteration {iteration} timed out before this answer came: the run went on "
                "without it (recorded as skipped). Not stored",
            )

    def _same_or_conflict(self, query: Query, given: Correction, correction: Correction) -> SubmitResult:
        self._refuse_timed_out(query.iteration, query.segment_index)
        if given == correction:
            return SubmitResult("already_stored", query.iteration, query.segment_index, correction.n_labels(len(query)))
        raise SubmitError(
            409,
            f"Segment {query.segment_index} of iteration {query.iteration} was already answered "
            f"({_describe(given)}); a different answer cannot replace it",
        )

    def _submit_to_finished_batch(self, iteration: int, segment_index: int, correction: Correction) -> SubmitResult:
        """A query not in the pending batch: a resubmission of a stored answer is fine, anything else is not."""
        stored = self.store.answer(self.run_id, iteration, segment_index)
        if stored is None:
            raise SubmitError(404, f"No pending query (iteration {iteration}, segment {segment_index})")
        self._refuse_timed_out(iteration, segment_index)
        if stored.correction == correction:
            return SubmitResult("already_stored", iteration, segment_index, correction.n_labels(len(stored.agent_actions)))
        raise SubmitError(
            409,
            f"Segment {segment_index} of iteration {iteration} was already answered ({_describe(stored.correction)}); "
            "a different answer cannot replace it",
        )


def selection_json(name: str | None, score: float | None) -> dict[str, Any] | None:
    """Why a segment was queried, for the page: ``{"name": ..., "score": ...}``, ``None`` when unknown."""
    if name is None and score is None:
        return None
    return {"name": name, "score": None if score is None or not math.isfinite(score) else float(score)}


def _answer_json(correction: Correction) -> dict[str, Any]:
    return {
        "answer": correction.status,
        "actions": {str(int(step)): action_json(action) for step, action in sorted(correction.actions.items())},
    }


def _describe(correction: Correction) -> str:
    if correction.skipped:
        return "skipped"
    if correction.all_good:
        return "all good"
    return f"{len(correction.actions)} correction(s)"
