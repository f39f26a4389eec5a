"""Answers replayed from a label store, so a run can be repeated or resumed without asking the person again."""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from sb3_icopro.labels.store import LabelStore
from sb3_icopro.labels.types import Correction, InvalidCorrectionError, Labeler, Query

logger = logging.getLogger(__name__)


class RecordedLabeler(Labeler):
    """Answers each query with the answer a recorded run gave to the same query.

    A query matches a stored answer when its (iteration, segment index) is the same and the agent took the same
    actions over the segment (same length, same actions). With the same seed and settings a run asks the same
    queries again, so it gets the same labels. A query without a matching answer is counted (``n_unanswered``,
    logged) and passed to ``fallback`` when there is one, else answered ``Correction(skipped=True)`` (no label).

    :param store: the store holding the recorded run
    :param run_id: the recorded run to replay; ``None`` takes ``store.run_id`` when that run holds answers, else
        the store's only run
    :param fallback: the labeler that answers the queries the recording does not (e.g. the person, to resume a run)
    """

    def __init__(self, store: LabelStore, run_id: str | None = None, fallback: Labeler | None = None) -> None:
        self.store = store
        self.run_id = run_id if run_id is not None else self._default_run(store)
        self.fallback = fallback
        self.n_answered = 0
        self.n_unanswered = 0
        self.n_mismatched = 0

    @staticmethod
    def _default_run(store: LabelStore) -> str:
        runs = store.runs()
        if store.run_id in runs:
            return store.run_id
        if len(runs) == 1:
            return runs[0]
        raise ValueError(
            f"{store.path} holds {len(runs)} runs {runs}: pass run_id=... to say which to replay"
            if runs
            else f"{store.path} holds no recorded answers to replay"
        )

    @property
    def needs_frames(self) -> bool:  # type: ignore[override]
        return self.fallback is not None and self.fallback.needs_frames

    def training_ended(self) -> None:
        if self.fallback is not None:
            self.fallback.training_ended()

    @property
    def name(self) -> str:
        fallback = f", fallback={self.fallback.name}" if self.fallback is not None else ""
        return f"RecordedLabeler({self.run_id}{fallback})"

    def recorded_answer(self, query: Query) -> Correction | None:
        """The recorded answer to ``query``, or ``None`` when there is none or the agent acted differently."""
        stored = self.store.answer(self.run_id, query.iteration, query.segment_index)
        if stored is None:
            return None
        if len(stored.agent_actions) != len(query) or not np.array_equal(stored.agent_actions, query.actions):
            self.n_mismatched += 1
            return None
        return stored.correction

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        answers = [self.recorded_answer(query) for query in queries]
        missing = [index for index, answer in enumerate(answers) if answer is None]
        self.n_answered += len(queries) - len(missing)
        self.n_unanswered += len(missing)
        if missing:
            what = f"asking {self.fallback.name}" if self.fallback is not None else "skipping them"
            logger.info(
                "%s: %d of %d queries have no recorded answer (%d unanswered in all); %s",
                self.name,
                len(missing),
                len(queries),
                self.n_unanswered,
                what,
            )
        if missing and self.fallback is not None:
            fallback_answers = self.fallback.label([queries[index] for index in missing])
            if len(fallback_answers) != len(missing):
                raise InvalidCorrectionError(
                    f"{self.fallback.name} returned {len(fallback_answers)} answers to {len(missing)} queries"
                )
            for index, answer in zip(missing, fallback_answers, strict=True):
                answers[index] = answer
        return [answer if answer is not None else Correction(skipped=True) for answer in answers]
