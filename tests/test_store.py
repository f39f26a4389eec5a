"""The label store: round trips, durability under SIGKILL, damage detection, replaying and reusing labels."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import pathlib
import select
import shutil
import signal
import sqlite3
import sys
import threading
import time

import numpy as np
import pytest
from conftest import SMALL_ICOPRO, ScriptedLabeler, cartpole_zero_proxy
from gymnasium import spaces

from sb3_icopro import ICoPro
from sb3_icopro.experts import CartPoleExpert
from sb3_icopro.labelers import (
    Correction,
    Labeler,
    LabelStore,
    LabelStoreConflictError,
    LabelStoreCorruptError,
    LabelStoreError,
    OracleLabeler,
    PartialLabeler,
    Query,
    RecordedLabeler,
    load_labels,
)
from sb3_icopro.labelers.store import SCHEMA_NAME, SCHEMA_VERSION
from sb3_icopro.labels.journal import journal_path

sys.path.insert(0, str(pathlib.Path(__file__).parent / "data"))
from record_selection_fixtures import STORE_ANSWERS, store_queries

DATA = pathlib.Path(__file__).parent / "data"

ANSWERS = [Correction({1: 0}), Correction(), Correction(skipped=True), Correction({0: 1, 3: 2})]


def make_query(iteration: int, segment: int, length: int = 6, shape: tuple[int, ...] = (3,), dtype=np.float32) -> Query:
    rng = np.random.default_rng(1000 * iteration + segment)
    return Query(
        observations=(rng.normal(size=(length, *shape)) * 50).astype(dtype),
        actions=rng.integers(0, 3, length),
        rewards=np.zeros(length),
        infos=[{}] * length,
        iteration=iteration,
        segment_index=segment,
        buffer_positions=np.arange(length),
        env_index=segment % 2,
    )


def fill(store: LabelStore, iterations: int = 3) -> list[tuple[Query, Correction]]:
    recorded = []
    for iteration in range(1, iterations + 1):
        batch = [make_query(iteration, segment) for segment in range(len(ANSWERS))]
        store.record(batch, ANSWERS, labeler_name="scripted")
        recorded += list(zip(batch, ANSWERS, strict=True))
    return recorded


def test_round_trip_of_answers_and_labels(tmp_path):
    path = tmp_path / "labels.sqlite"
    with LabelStore(path, run_id="run-a") as store:
        recorded = fill(store)
    store = LabelStore(path, run_id="run-b")
    assert store.runs() == ["run-a"] and store.n_answers("run-a") == 12 and store.n_answers("run-b") == 0
    # Per iteration: 1 correction + 6 "all good" + 0 skipped + 2 corrections.
    assert len(store) == 3 * 9
    for query, correction in recorded:
        answer = store.answer("run-a", query.iteration, query.segment_index)
        assert answer is not None and answer.correction == correction and answer.labeler_name == "scripted"
        np.testing.assert_array_equal(answer.agent_actions, query.actions)
        assert answer.env_index == query.env_index
    assert store.answer("run-a", 9, 0) is None and store.answer("run-b", 1, 0) is None
    labels = list(store.labels())
    expected = []
    for query, correction in recorded:
        steps = [] if correction.skipped else range(len(query)) if correction.all_good else sorted(correction.actions)
        for step in steps:
            action = correction.actions.get(step, int(query.actions[step]))
            expected.append(
                (query.iteration, query.segment_index, step, int(query.actions[step]), action, correction.all_good)
            )
    assert [(lb.iteration, lb.segment_index, lb.step, lb.agent_action, lb.action, lb.all_good) for lb in labels] == expected
    for label in labels:
        query = make_query(label.iteration, label.segment_index)
        np.testing.assert_array_equal(label.observation, query.observations[label.step])
        assert label.observation.dtype == np.float32 and label.run_id == "run-a"
    assert [a.iteration for a in store.answers("run-a")] == [1] * 4 + [2] * 4 + [3] * 4
    # The view a person can read with the sqlite3 shell.
    rows = sqlite3.connect(path).execute("SELECT COUNT(*), MIN(labeler_name) FROM label_rows").fetchone()
    assert rows == (27, "scripted")


def test_dict_and_image_observations(tmp_path):
    n = 4
    query = Query(
        observations={"image": np.arange(n * 6, dtype=np.uint8).reshape(n, 2, 3), "vector": np.ones((n, 2))},
        actions=np.zeros(n, dtype=np.int64),
        rewards=np.zeros(n),
        infos=[{}] * n,
        iteration=1,
        segment_index=0,
        buffer_positions=np.arange(n),
    )
    store = LabelStore(tmp_path / "s.sqlite")
    store.record([query], [Correction({2: 1})], "x")
    (label,) = store.labels()
    assert isinstance(label.observation, dict)
    np.testing.assert_array_equal(label.observation["image"], query.observations["image"][2])
    assert label.observation["image"].dtype == np.uint8 and label.observation["vector"].dtype == np.float64
    with pytest.raises(TypeError, match="no pickle"):
        bad = Query(np.array([[{}]], dtype=object), np.zeros(1, int), np.zeros(1), [{}], 2, 0, np.arange(1))
        store.record([bad], [Correction({0: 1})], "x")
    assert store.n_answers() == 1  # the failed batch left nothing


def test_recording_again_is_idempotent_and_a_different_answer_conflicts(tmp_path):
    store = LabelStore(tmp_path / "s.sqlite", run_id="r")
    batch = [make_query(1, 0), make_query(1, 1)]
    store.record(batch, [Correction({0: 1}), Correction()], "x")
    store.record(batch, [Correction({0: 1}), Correction()], "x")
    assert store.n_answers() == 2 and len(store) == 7
    with pytest.raises(LabelStoreConflictError, match="iteration 1, segment 1"):
        store.record([make_query(1, 2), batch[1]], [Correction(), Correction({0: 2})], "x")
    assert store.n_answers() == 2 and store.answer("r", 1, 2) is None  # all or nothing
    assert store.interrupted_writes() == []


# ------------------------------------------------------------------------------------------------------- damage
def test_truncated_damaged_and_foreign_files_are_reported_and_left_alone(tmp_path):
    path = tmp_path / "labels.sqlite"
    with LabelStore(path, run_id="r") as store:
        fill(store, iterations=20)
    data = path.read_bytes()
    cuts = [0, 50, 4096, len(data) // 2, len(data) - 4096, len(data) - 1]
    for cut in cuts:
        damaged = tmp_path / f"cut{cut}.sqlite"
        damaged.write_bytes(data[:cut])
        with pytest.raises(LabelStoreCorruptError, match=str(damaged)):
            LabelStore(damaged)
        assert damaged.read_bytes() == data[:cut]
    (tmp_path / "notes.sqlite").write_text("not a database at all, just some text of more than a hundred bytes " * 3)
    with pytest.raises(LabelStoreCorruptError, match="not an SQLite database"):
        LabelStore(tmp_path / "notes.sqlite")
    other = tmp_path / "other.sqlite"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.commit()
    with pytest.raises(LabelStoreCorruptError, match="missing tables"):
        LabelStore(other)
    newer = tmp_path / "newer.sqlite"
    newer.write_bytes(data)
    connection = sqlite3.connect(newer)
    connection.execute("UPDATE schema SET version = 99 WHERE name = ?", (SCHEMA_NAME,))
    connection.commit()
    connection.close()
    with pytest.raises(LabelStoreError, match="schema version 99"):
        LabelStore(newer)


def test_a_store_written_before_query_selection_is_migrated_and_reads_back_the_same(tmp_path):
    """tests/data/label_store_v1.sqlite was written at 7875b37 (schema version 1, no selection columns)."""
    path = tmp_path / "v1.sqlite"
    shutil.copyfile(DATA / "label_store_v1.sqlite", path)

    def schema(path):
        connection = sqlite3.connect(path)
        version = connection.execute("SELECT version FROM schema").fetchone()[0]
        columns = [row[1] for row in connection.execute("PRAGMA table_info(answers)")]
        connection.close()
        return version, columns

    version, columns = schema(path)
    assert version == 1 and "selection_name" not in columns
    with LabelStore(path, run_id="v1-run") as store:
        answers = list(store.answers("v1-run"))
        assert [answer.correction for answer in answers] == STORE_ANSWERS
        assert all(answer.selection_name is None and answer.selection_score is None for answer in answers)
        labels = list(store.labels())
        assert len(labels) == 1 + 5 and [label.action for label in labels][:1] == [1]
        for query, answer in zip(store_queries(), answers, strict=True):
            np.testing.assert_array_equal(answer.agent_actions, query.actions)
        # New answers in the migrated store carry why their segment was chosen.
        query = dataclasses.replace(make_query(2, 0), selection_name="uncertainty", selection_score=-0.25)
        store.record([query], [Correction({1: 0})], labeler_name="scripted")
    version, columns = schema(path)
    assert version == SCHEMA_VERSION == 3 and columns[-3:] == ["selection_name", "selection_score", "action_shape"]
    with LabelStore(path) as store:  # opened again: nothing to migrate, old and new answers read back
        assert [answer.selection_name for answer in store.answers()] == [None, None, None, "uncertainty"]
        assert store.answer("v1-run", 2, 0).selection_score == -0.25
        assert len(store) == 7


def test_a_store_of_schema_version_2_is_migrated_and_reads_back_the_same(tmp_path):
    """tests/data/label_store_v2.sqlite was written at 83f7e5e (schema version 2, no action_shape column)."""
    path = tmp_path / "v2.sqlite"
    shutil.copyfile(DATA / "label_store_v2.sqlite", path)
    with LabelStore(path, run_id="v2-run") as store:
        answers = list(store.answers("v2-run"))
        assert [answer.correction for answer in answers] == STORE_ANSWERS
        selections = [(a.selection_name, a.selection_score) for a in answers]
        assert selections == [("uncertainty", 0.5), ("uniform", None), (None, None)]
        for query, answer in zip(store_queries(), answers, strict=True):
            np.testing.assert_array_equal(answer.agent_actions, query.actions)
            assert answer.agent_actions.dtype == np.int64
        labels = list(store.labels())
        assert [label.action for label in labels] == [1, *store_queries()[1].actions.tolist()]
        # The migrated store takes action vectors too.
        store.record([vector_query(2, 0)], [Correction({1: np.array([0.5, -1.0])})], labeler_name="scripted")
    connection = sqlite3.connect(path)
    assert connection.execute("SELECT version FROM schema").fetchone()[0] == SCHEMA_VERSION == 3
    view = [row[1] for row in connection.execute("PRAGMA table_info(label_rows)")]
    connection.close()
    assert view[-1] == "action_shape"
    with LabelStore(path) as store:
        assert len(store) == 7 and store.n_answers() == 4
        np.testing.assert_array_equal(store.answer("v2-run", 2, 0).correction.actions[1], [0.5, -1.0])


def vector_query(iteration: int, segment: int, length: int = 5) -> Query:
    """A query of a Box action space: (T, 2) float32 action vectors."""
    rng = np.random.default_rng(100 * iteration + segment)
    return Query(
        observations=rng.normal(size=(length, 3)).astype(np.float32),
        actions=rng.uniform(-1, 1, (length, 2)).astype(np.float32),
        rewards=np.zeros(length),
        infos=[{}] * length,
        iteration=iteration,
        segment_index=segment,
        buffer_positions=np.arange(length),
    )


VECTOR_ANSWERS = [
    Correction({3: np.array([1.9, -0.25], dtype=np.float32)}),
    Correction(),
    Correction(skipped=True),
    Correction({0: np.array([0.1, 1.0]), 4: np.array([-2.0, 1 / 3])}),  # float64, not representable in float32
]


def test_action_vectors_round_trip_exactly_without_pickle(tmp_path):
    path = tmp_path / "labels.sqlite"
    batch = [vector_query(1, segment) for segment in range(len(VECTOR_ANSWERS))]
    with LabelStore(path, run_id="r") as store:
        store.record(batch, VECTOR_ANSWERS, labeler_name="scripted")
        store.record(batch, VECTOR_ANSWERS, labeler_name="scripted")  # the same answers again: stored once
        changed = Correction({3: np.array([1.9, -0.5], dtype=np.float32)})
        with pytest.raises(LabelStoreConflictError):
            store.record([batch[0]], [changed], labeler_name="scripted")
    with LabelStore(path) as store:
        answers = list(store.answers())
        assert [answer.correction for answer in answers] == VECTOR_ANSWERS
        for query, answer, given in zip(batch, answers, VECTOR_ANSWERS, strict=True):
            np.testing.assert_array_equal(answer.agent_actions, query.actions)
            assert answer.agent_actions.shape == (5, 2) and answer.agent_actions.dtype == np.float64
            for step, action in given.actions.items():  # every bit kept, float32 and float64 alike
                assert answer.correction.actions[step].tobytes() == np.asarray(action, dtype=np.float64).tobytes()
        labels = list(store.labels())
        assert len(store) == len(labels) == 1 + 5 + 0 + 2
        expected = [(0, 3), *[(1, step) for step in range(5)], (3, 0), (3, 4)]
        assert [(label.segment_index, label.step) for label in labels] == expected
        for label in labels:
            query, given = batch[label.segment_index], VECTOR_ANSWERS[label.segment_index]
            np.testing.assert_array_equal(label.agent_action, query.actions[label.step])
            np.testing.assert_array_equal(label.action, given.actions.get(label.step, query.actions[label.step]))
            np.testing.assert_array_equal(label.observation, query.observations[label.step])
            assert label.all_good == given.all_good and np.shape(label.action) == (2,)
    rows = sqlite3.connect(path).execute("SELECT DISTINCT action_shape FROM label_rows").fetchall()
    assert rows == [("[2]",)]


def test_recorded_action_vectors_replay_for_the_same_agent_actions_only(tmp_path):
    batch = [vector_query(1, segment) for segment in range(len(VECTOR_ANSWERS))]
    with LabelStore(tmp_path / "labels.sqlite", run_id="r") as store:
        store.record(batch, VECTOR_ANSWERS, labeler_name="scripted")
        replayed = RecordedLabeler(store).label(batch)
        assert replayed == VECTOR_ANSWERS
        moved = dataclasses.replace(batch[0], actions=batch[0].actions + np.float32(0.5))
        assert RecordedLabeler(store).label([moved]) == [Correction(skipped=True)]


def test_damaged_action_vectors_are_reported_and_salvage_keeps_the_intact_ones(tmp_path):
    path = tmp_path / "labels.sqlite"
    batch = [vector_query(1, segment) for segment in range(len(VECTOR_ANSWERS))]
    with LabelStore(path, run_id="r") as store:
        store.record(batch, VECTOR_ANSWERS, labeler_name="scripted")
        store.record([make_query(2, 0)], [Correction({1: 0})], labeler_name="scripted")  # a discrete one beside them
    connection = sqlite3.connect(path)
    connection.execute("UPDATE answers SET action_shape = '[1, 2]' WHERE segment_index = 3 AND iteration = 1")
    connection.commit()
    connection.close()
    with pytest.raises(LabelStoreCorruptError, match=r"answer 4 \(run 'r', iteration 1, segment 3\).* checksum.*salvage"):
        LabelStore(path)
    whole = LabelStore.salvage(path, tmp_path / "whole.sqlite")
    assert (whole.answers, whole.dropped, whole.held) == (5, 0, 5)  # the journal holds answer 4 intact
    journal_path(path).unlink()
    report = LabelStore.salvage(path, tmp_path / "salvaged.sqlite")
    assert (report.answers, report.dropped, report.lost_queries) == (4, 1, (("r", 1, 3),))
    with LabelStore(tmp_path / "salvaged.sqlite") as salvaged:
        answers = list(salvaged.answers())
        assert [answer.correction for answer in answers] == [*VECTOR_ANSWERS[:3], Correction({1: 0})]
        np.testing.assert_array_equal(answers[0].agent_actions, batch[0].actions)
        assert len(salvaged) == 1 + 5 + 1


def test_selection_is_stored_with_each_answer_and_survives_salvage(tmp_path):
    path = tmp_path / "labels.sqlite"
    selections = [("uncertainty", -0.03125), ("uniform", None), ("td_error", 2.0), ("novelty", -0.0), (None, None)]
    batch = [
        dataclasses.replace(make_query(1, segment), selection_name=name, selection_score=score)
        for segment, (name, score) in enumerate(selections)
    ]
    answers = [Correction({0: 1}), Correction(), Correction(skipped=True), Correction({2: 0}), Correction()]
    with LabelStore(path, run_id="r") as store:
        store.record(batch, answers, labeler_name="scripted")
        stored = [(answer.selection_name, answer.selection_score) for answer in store.answers()]
    assert stored == [("uncertainty", -0.03125), ("uniform", None), ("td_error", 2.0), ("novelty", 0.0), (None, None)]
    connection = sqlite3.connect(path)
    connection.execute("UPDATE answers SET selection_score = 0.5 WHERE segment_index = 0")
    connection.commit()
    connection.close()
    with pytest.raises(LabelStoreCorruptError, match=r"answer 1 .* fails its checksum"):
        LabelStore(path)
    journal_path(path).unlink()
    report = LabelStore.salvage(path, tmp_path / "salvaged.sqlite")
    assert (report.answers, report.dropped) == (4, 1)
    with LabelStore(tmp_path / "salvaged.sqlite") as salvaged:
        assert [(answer.selection_name, answer.selection_score) for answer in salvaged.answers()] == stored[1:]


def test_damage_inside_rows_is_found_never_returned(tmp_path):
    path = tmp_path / "labels.sqlite"
    with LabelStore(path, run_id="r") as store:
        fill(store, iterations=5)
    reference = LabelStore(path)
    expected = [(lb.step, lb.action, lb.observation.tobytes(), lb.created_at) for lb in reference.labels()]
    reference.close()
    data = path.read_bytes()
    rng = np.random.default_rng(0)
    outcomes = {"detected": 0, "harmless": 0}
    for _ in range(60):
        flipped = bytearray(data)
        flipped[int(rng.integers(len(data)))] ^= 1 << int(rng.integers(8))
        damaged = tmp_path / "flipped.sqlite"
        damaged.write_bytes(bytes(flipped))
        shutil.copyfile(journal_path(path), journal_path(damaged))
        try:
            with LabelStore(damaged) as store:
                got = [(lb.step, lb.action, lb.observation.tobytes(), lb.created_at) for lb in store.labels()]
                list(store.answers())
        except LabelStoreCorruptError as error:
            assert str(damaged) in str(error)
            outcomes["detected"] += 1
            continue
        assert got == expected  # a flip that is not detected changed nothing that is read
        outcomes["harmless"] += 1
    assert outcomes["detected"] >= 5


def test_salvage_copies_what_is_intact(tmp_path):
    path = tmp_path / "labels.sqlite"
    with LabelStore(path, run_id="r") as store:
        fill(store, iterations=3)
    connection = sqlite3.connect(path)
    (victim,) = connection.execute("SELECT label_id FROM observations ORDER BY label_id LIMIT 1 OFFSET 3").fetchone()
    connection.execute("UPDATE observations SET data = zeroblob(length(data)) WHERE label_id = ?", (victim,))
    connection.commit()
    connection.close()
    with pytest.raises(LabelStoreCorruptError, match=f"answer 2 .*an observation of label {victim} fails its checksum"):
        LabelStore(path)
    assert LabelStore.salvage(path, tmp_path / "whole.sqlite").answers == 12  # from the journal
    journal_path(path).unlink()
    report = LabelStore.salvage(path, tmp_path / "salvaged.sqlite")
    assert (report.answers, report.dropped, report.pages_missing) == (11, 1, 0)
    assert report.lost_queries == (("r", 1, 1),)  # the answer with the zeroed observation
    salvaged = LabelStore(tmp_path / "salvaged.sqlite")
    assert salvaged.runs() == ["r"] and len(salvaged) == 27 - 6  # the lost answer was an "all good" segment of 6


def _pages_of_rows(connection: sqlite3.Connection, table: str) -> dict[int, set[int]]:
    """rowid -> the pages holding the row (its leaf page and overflow pages), from SQLite's own dbstat table.

    dbstat lists a table's pages by their path in the b-tree: leaves in rowid order with their cell counts, and
    each overflow page under the cell it continues.
    """
    stat = connection.execute("SELECT path, pageno, pagetype, ncell FROM dbstat WHERE name=? ORDER BY path", (table,))
    leaves, overflow = [], {}
    for path, page, kind, n_cells in stat:
        if kind == "leaf":
            leaves.append((path, page, n_cells))
        elif kind == "overflow":
            leaf, cell = path.rsplit("/", 1)
            overflow.setdefault((leaf + "/", int(cell.split("+")[0], 16)), set()).add(page)
    rowids = iter(row[0] for row in connection.execute(f"SELECT rowid FROM {table} ORDER BY rowid"))
    return {next(rowids): {page, *overflow.get((path, cell), ())} for path, page, n in leaves for cell in range(n)}


def _last_page_of_answers(path) -> dict[tuple[int, int], int]:
    """(iteration, segment) -> the last page any row of the answer lies on (its row, labels, observations)."""
    connection = sqlite3.connect(path)
    pages = {table: _pages_of_rows(connection, table) for table in ("answers", "labels", "observations")}
    last = {}
    for answer_id, iteration, segment in connection.execute("SELECT id, iteration, segment_index FROM answers"):
        rows = [pages["answers"][answer_id]]
        for (label_id,) in connection.execute("SELECT id FROM labels WHERE answer_id=?", (answer_id,)):
            rows.append(pages["labels"][label_id])
            observations = connection.execute("SELECT rowid FROM observations WHERE label_id=?", (label_id,))
            rows += [pages["observations"][rowid] for (rowid,) in observations]
        last[(iteration, segment)] = max(max(row) for row in rows)
    assert connection.execute("PRAGMA freelist_count").fetchone()[0] == 0
    connection.close()
    return last


def test_salvage_recovers_every_answer_lying_in_the_whole_pages_of_a_truncated_store(tmp_path):
    path = tmp_path / "labels.sqlite"
    with LabelStore(path, run_id="r") as store:
        for iteration in range(1, 16):
            batch = [make_query(iteration, segment, length=20, shape=(100,)) for segment in range(len(ANSWERS))]
            store.record(batch, ANSWERS, labeler_name="scripted")
        original = {(a.iteration, a.segment_index): a.correction for a in store.answers()}
        observations = {(lb.iteration, lb.segment_index, lb.step): lb.observation.tobytes() for lb in store.labels()}
    assert len(original) == 60
    last_page = _last_page_of_answers(path)
    data = path.read_bytes()
    page = 4096
    cuts = {"1 byte": len(data) - 1, "1 page": len(data) - page, "10 pages": len(data) - 10 * page, "half": len(data) // 2}
    cuts.update({f"byte {cut}": cut for cut in np.random.default_rng(0).integers(10 * page, len(data), 3).tolist()})
    figures = {}
    for name, cut in cuts.items():
        damaged, salvaged = tmp_path / f"cut{cut}.sqlite", tmp_path / f"salvaged{cut}.sqlite"
        damaged.write_bytes(data[:cut])
        with pytest.raises(LabelStoreCorruptError):
            LabelStore(damaged)
        report = LabelStore.salvage(damaged, salvaged)
        assert damaged.read_bytes() == data[:cut]  # only read
        intact = {key for key, last in last_page.items() if last <= cut // page}
        with LabelStore(salvaged) as store:
            got = {(a.iteration, a.segment_index): a.correction for a in store.answers("r")}
            got_observations = {(lb.iteration, lb.segment_index, lb.step): lb.observation.tobytes() for lb in store.labels()}
        assert set(got) == intact, name
        assert got == {key: original[key] for key in intact}
        assert got_observations == {key: value for key, value in observations.items() if key[:2] in intact}
        assert (report.answers, report.dropped, report.pages) == (len(intact), 60 - len(intact), cut // page)
        assert report.lost_queries == tuple(sorted(("r", *key) for key in set(original) - intact))
        figures[name] = report.answers
    print(f"salvage of 60 answers in {len(data) // page} pages, answers recovered per cut: {figures}")
    (tmp_path / "header.sqlite").write_bytes(data[:4000])
    with pytest.raises(LabelStoreCorruptError, match="nothing to salvage"):
        LabelStore.salvage(tmp_path / "header.sqlite", tmp_path / "nothing.sqlite")
    assert figures["1 byte"] >= 55 and figures["10 pages"] > 0


def test_salvage_of_a_copy_taken_mid_write_holds_only_committed_answers(tmp_path):
    path = tmp_path / "labels.sqlite"
    store = LabelStore(path, run_id="r")
    fill(store, iterations=2)
    # A write in progress whose pages spill into the file before it commits: the journal holds what they were.
    store._connection.execute("PRAGMA cache_size=2")
    store._connection.execute("BEGIN IMMEDIATE")
    for segment in range(20):
        store._insert_answer(make_query(9, segment, shape=(300,)), Correction(), "uncommitted", time.time())
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in ("labels.sqlite", "labels.sqlite-journal"):
        (copy / name).write_bytes((tmp_path / name).read_bytes())
    store._connection.execute("ROLLBACK")
    store.close()
    report = LabelStore.salvage(copy / "labels.sqlite", tmp_path / "salvaged.sqlite")
    with LabelStore(tmp_path / "salvaged.sqlite") as salvaged:
        assert {a.iteration for a in salvaged.answers()} == {1, 2}
    assert report.answers == 8 and (copy / "labels.sqlite-journal").exists()
    # Without its journal the copy does hold rows of the uncommitted write: the journal was needed.
    (copy / "labels.sqlite-journal").unlink()
    assert LabelStore.salvage(copy / "labels.sqlite", tmp_path / "unsafe.sqlite").answers > 8


# ----------------------------------------------------------------------------------------------------- SIGKILL
_BIG = (8, 84, 84)  # about 56 kB per label, so that a batch takes long enough to be killed half-written
_BIG_BASE = np.random.default_rng(0).integers(0, 256, (10, *_BIG), dtype=np.uint8)


def big_query(iteration: int, segment: int) -> Query:
    """A query of 10 large states, cheap to make (the child should spend its time writing, not generating)."""
    return Query(
        observations=_BIG_BASE + np.uint8((3 * iteration + segment) % 256),
        actions=np.arange(10) % 3,
        rewards=np.zeros(10),
        infos=[{}] * 10,
        iteration=iteration,
        segment_index=segment,
        buffer_positions=np.arange(10),
    )


def _writer(path: str, start: int, write_fd: int) -> None:
    """Child process: record batch after batch; after each commit, acknowledge its iteration on the pipe."""
    try:
        store = LabelStore(path, run_id="killed", verify=False)
        iteration = start
        while True:
            batch = [big_query(iteration, segment) for segment in range(3)]
            store.record(batch, [Correction(), Correction({4: 1}), Correction()], "writer")
            os.write(write_fd, f"{iteration}\n".encode())
            iteration += 1
    finally:
        os._exit(1)


def test_sigkill_mid_write_loses_no_acknowledged_label_and_reports_the_torn_write(tmp_path, caplog):
    path = tmp_path / "labels.sqlite"
    LabelStore(path).close()
    rng = np.random.default_rng(0)
    acknowledged: list[int] = []
    last_acknowledged: dict[int, int] = {}  # writer pid -> the last iteration it acknowledged
    torn: list[tuple[int, tuple[tuple[int, int], ...]]] = []  # (pid, queries) of the kills that landed mid-write
    for _ in range(25):
        read_fd, write_fd = os.pipe()
        start = acknowledged[-1] + 1 if acknowledged else 1
        pid = os.fork()
        if pid == 0:
            os.close(read_fd)
            _writer(str(path), start, write_fd)
        os.close(write_fd)
        # Let it acknowledge at least one batch, then kill it at a random moment.
        buffer = b""
        while b"\n" not in buffer:
            ready, _, _ = select.select([read_fd], [], [], 30)
            assert ready, "the writer acknowledged nothing in 30 s"
            buffer += os.read(read_fd, 4096)
        time.sleep(float(rng.uniform(0, 0.02)))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        while chunk := os.read(read_fd, 4096):
            buffer += chunk
        os.close(read_fd)
        acknowledged += [int(line) for line in buffer.decode().split()]
        last_acknowledged[pid] = acknowledged[-1]
        with LabelStore(path, verify=False) as store:
            # The next writer starts with the batch this one was killed in: the notes of earlier kills are gone.
            notes = store.interrupted_writes()
        assert [write.pid for write in notes] in ([], [pid])
        torn += [(write.pid, write.query_keys) for write in notes]
    caplog.clear()
    with caplog.at_level(logging.WARNING), LabelStore(path) as store:
        answers = list(store.answers("killed"))
        keys = [(answer.iteration, answer.segment_index) for answer in answers]
        assert len(keys) == len(set(keys)), "an answer was stored twice"
        iterations = {iteration for iteration, _ in keys}
        assert set(acknowledged) <= iterations, "an acknowledged answer was lost"
        # Whole batches only: each stored iteration has its 3 answers and their 10 + 1 + 10 labels.
        assert all(keys.count((iteration, segment)) == 1 for iteration in iterations for segment in range(3))
        labels = list(store.labels("killed"))
        assert len(labels) == 21 * len(iterations)
        for label in labels[:: max(1, len(labels) // 50)]:
            expected = big_query(label.iteration, label.segment_index)
            np.testing.assert_array_equal(label.observation, expected.observations[label.step])
        interrupted = store.interrupted_writes()
    assert torn, "no kill landed mid-write: the test did not test what it should"
    for torn_pid, query_keys in torn:
        # The batch a writer was killed in is the one after the last it acknowledged.
        assert query_keys == tuple((last_acknowledged[torn_pid] + 1, segment) for segment in range(3))
    # Only the last kill's note can be left: every earlier torn batch was stored by the writer after it.
    last_pid = list(last_acknowledged)[-1]
    assert [(write.pid, write.query_keys) for write in interrupted] == [t for t in torn if t[0] == last_pid]
    assert len(store_notes(path)) == len(interrupted)


def store_notes(path) -> list[tuple]:
    """The rows of the store's pending_writes table, read with sqlite3."""
    connection = sqlite3.connect(path)
    try:
        return connection.execute("SELECT * FROM pending_writes").fetchall()
    finally:
        connection.close()


def _note_of_a_dead_writer(path, run_id: str, keys: list[list[int]]) -> None:
    """The note a writer killed mid-batch leaves: our pid, with another start time (a process since gone)."""
    connection = sqlite3.connect(path)
    connection.execute(
        "INSERT INTO pending_writes (run_id, pid, pid_start, started_at, query_keys) VALUES (?, ?, 'gone', ?, ?)",
        (run_id, os.getpid(), time.time(), json.dumps(keys)),
    )
    connection.commit()
    connection.close()


def test_interrupted_write_notes_warn_once_clear_when_stored_and_can_be_discarded(tmp_path, caplog):
    path = tmp_path / "labels.sqlite"
    LabelStore(path, run_id="r").close()
    _note_of_a_dead_writer(path, "r", [[1, 0], [1, 1]])
    _note_of_a_dead_writer(path, "r", [[2, 0]])
    with caplog.at_level(logging.WARNING):
        for _ in range(3):
            LabelStore(path, run_id="r").close()
    warnings = [record.getMessage() for record in caplog.records if "interrupted" in record.getMessage()]
    assert len(warnings) == 1 and "2 label write(s)" in warnings[0] and "3 queries" in warnings[0]
    with LabelStore(path, run_id="r") as store:
        assert [write.query_keys for write in store.interrupted_writes()] == [((1, 0), (1, 1)), ((2, 0),)]
        store.record([make_query(1, 0)], [Correction()], "x")  # half of the first note's queries: it stays
        assert len(store.interrupted_writes()) == 2
        store.record([make_query(1, 1)], [Correction({0: 1})], "x")  # the rest: the note is deleted
        assert [write.query_keys for write in store.interrupted_writes()] == [((2, 0),)]
        assert len(store_notes(path)) == 1
        assert store.discard_interrupted_writes() == 1
        assert store.interrupted_writes() == [] and store_notes(path) == []
        assert store.n_answers() == 2  # discarding touches no answer
    caplog.clear()
    _note_of_a_dead_writer(path, "r", [[3, 0]])
    with caplog.at_level(logging.WARNING), LabelStore(path, run_id="r") as store:
        (note,) = store.interrupted_writes()
        assert store.discard_interrupted_writes([note]) == 1 and store.discard_interrupted_writes([note]) == 0
    assert sum("1 label write(s)" in record.getMessage() for record in caplog.records) == 1  # a new note is new news


# ---------------------------------------------------------------------------------------------------- replaying
def test_recorded_labeler_answers_matching_queries_only(tmp_path, caplog):
    store = LabelStore(tmp_path / "s.sqlite", run_id="r")
    fill(store, iterations=1)
    replay = RecordedLabeler(store)
    assert replay.run_id == "r"
    changed = make_query(1, 0)
    changed = Query(**{**changed.__dict__, "actions": (changed.actions + 1) % 3})
    asked = [make_query(1, 0), make_query(1, 1), make_query(1, 2), make_query(1, 3), changed, make_query(2, 0)]
    with caplog.at_level(logging.INFO):
        answers = replay.label(asked)
    assert answers == [*ANSWERS, Correction(skipped=True), Correction(skipped=True)]
    assert (replay.n_answered, replay.n_unanswered, replay.n_mismatched) == (4, 2, 1)
    assert any("2 of 6 queries have no recorded answer" in record.getMessage() for record in caplog.records)
    fallback = ScriptedLabeler(lambda q: Correction({0: 2}))
    with_fallback = RecordedLabeler(store, run_id="r", fallback=fallback).label(asked)
    assert with_fallback[4:] == [Correction({0: 2})] * 2 and with_fallback[:4] == ANSWERS
    assert [q.key for q in fallback.seen] == [(1, 0), (2, 0)]


def test_recorded_labeler_needs_to_know_which_run(tmp_path):
    path = tmp_path / "s.sqlite"
    with pytest.raises(ValueError, match="no recorded answers"):
        RecordedLabeler(LabelStore(path))
    fill(LabelStore(path, run_id="one"), iterations=1)
    fill(LabelStore(path, run_id="two"), iterations=1)
    with pytest.raises(ValueError, match="2 runs"):
        RecordedLabeler(LabelStore(path))
    assert RecordedLabeler(LabelStore(path, run_id="two")).run_id == "two"


def icopro(labeler: Labeler, store: LabelStore | None = None) -> ICoPro:
    return ICoPro("MlpPolicy", cartpole_zero_proxy(), labeler=labeler, label_store=store, seed=3, **SMALL_ICOPRO)


LABELED_FIELDS = ("observations", "actions", "agent_actions", "is_correction", "iteration", "segment", "step")


def buffer_arrays(model: ICoPro) -> dict[str, np.ndarray]:
    size = len(model.labeled_buffer)
    return {name: getattr(model.labeled_buffer, name)[:size].copy() for name in (*LABELED_FIELDS, "env_position")}


@pytest.mark.parametrize("answer_prob", [1.0, 0.7])
def test_replaying_a_recorded_run_gives_the_same_labeled_buffer(tmp_path, answer_prob):
    path = tmp_path / "labels.sqlite"
    oracle: Labeler = OracleLabeler(CartPoleExpert(), corrections_per_segment=2)
    if answer_prob < 1:  # some queries skipped, so that skipped answers are replayed too
        oracle = PartialLabeler(oracle, answer_prob=answer_prob, seed=0)
    original = icopro(oracle, LabelStore(path, run_id="original"))
    original.learn(800)
    replay_labeler = RecordedLabeler(LabelStore(path), run_id="original")
    replayed = icopro(replay_labeler, LabelStore(path, run_id="replayed"))
    replayed.learn(800)
    assert replay_labeler.n_unanswered == 0 and replay_labeler.n_answered == 4 * 4
    first, second = buffer_arrays(original), buffer_arrays(replayed)
    assert len(first["actions"]) > 10 and first["is_correction"].any()
    for name in first:
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)
    np.testing.assert_array_equal(original.q_net.state_dict()["q_net.0.weight"], replayed.q_net.state_dict()["q_net.0.weight"])
    store = LabelStore(path)
    assert store.runs() == ["original", "replayed"] and store.n_answers("replayed") == store.n_answers("original") == 16


def test_load_labels_pretrains_another_model(tmp_path):
    path = tmp_path / "labels.sqlite"
    source = icopro(OracleLabeler(CartPoleExpert()), LabelStore(path, run_id="source"))
    source.learn(400)
    target = icopro(ScriptedLabeler(lambda q: Correction()))
    assert load_labels(LabelStore(path), target) == len(source.labeled_buffer) > 0
    first, second = buffer_arrays(source), buffer_arrays(target)
    for name in LABELED_FIELDS:
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)
    assert (second["env_position"] == -1).all() and target.n_queried_labels == 0
    # Labels of another observation space are refused.
    other = ICoPro("MlpPolicy", "MountainCar-v0", **{**SMALL_ICOPRO, "queries_per_iteration": 0})
    assert isinstance(other.observation_space, spaces.Box)
    with pytest.raises(ValueError, match="shape"):
        load_labels(LabelStore(path), other)


def test_store_can_be_used_from_another_thread(tmp_path):
    """learn() in a background thread must be able to record into a store opened in the main thread."""
    store = LabelStore(tmp_path / "threads.sqlite", run_id="t")
    errors = []

    def write(segment):
        try:
            query = Query(
                observations=np.zeros((2, 3), np.float32),
                actions=np.array([0, 1]),
                rewards=np.zeros(2),
                infos=[{}, {}],
                iteration=1,
                segment_index=segment,
                buffer_positions=np.array([0, 1]),
            )
            store.record([query], [Correction({1: 0})], labeler_name="thread")
        except Exception as error:  # collected and asserted below
            errors.append(error)

    threads = [threading.Thread(target=write, args=(segment,)) for segment in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors == []
    assert store.n_answers("t") == 8


def test_the_old_import_paths_name_the_labels_data_layer(tmp_path):
    """``sb3_icopro.labelers.store``, ``.salvage`` and ``.pages`` re-export what moved to ``sb3_icopro.labels`` (and
    ``load_labels``, which moved beside the labeled buffer); the old ``salvage_store(source, destination)`` works."""
    import sb3_icopro.labelers.pages as old_pages
    import sb3_icopro.labelers.salvage as old_salvage
    import sb3_icopro.labelers.store as old_store
    from sb3_icopro.common import labeled_buffer
    from sb3_icopro.labels import pages, rows, salvage, store, types, writers

    assert old_store.LabelStore is store.LabelStore is LabelStore and old_store.load_labels is labeled_buffer.load_labels
    assert old_store.LabelStoreCorruptError is store.LabelStoreCorruptError is LabelStoreCorruptError
    assert (old_store.StoredAnswer, old_store.StoredLabel) == (types.StoredAnswer, types.StoredLabel)
    assert old_store.InterruptedWrite is writers.InterruptedWrite and old_store.decode_answer is rows.decode_answer
    assert old_pages.SQLitePages is pages.SQLitePages and old_salvage.SalvageReport is salvage.SalvageReport
    path = tmp_path / "labels.sqlite"
    with LabelStore(path, run_id="r") as written:
        fill(written, iterations=1)
    report = old_salvage.salvage_store(path, tmp_path / "salvaged.sqlite")
    assert (report.answers, report.labels, report.dropped) == (len(ANSWERS), 9, 0)


def test_the_row_forms_salvage_recognises_are_read_from_the_schema():
    from sb3_icopro.labels.rows import SCHEMA_VERSION, row_forms

    forms = row_forms()
    none = (type(None),)
    answers_v1 = (none, (str,), (int,), (int,), (int,), (bytes,), (str,), (str,), (str,), (float,), (int,))
    assert forms["answers"] == (
        answers_v1,
        (*answers_v1, (str, type(None)), (float, type(None))),
        (*answers_v1, (str, type(None)), (float, type(None)), (str, type(None))),
    )
    assert len(forms["answers"]) == SCHEMA_VERSION
    assert forms["labels"] == ((none, *[(int,)] * 6), (none, (int,), (int,), (bytes,), (bytes,), (int,), (int,)))
    assert forms["observations"] == (((int,), (str,), (str,), (str,), (bytes,), (int,)),)


def test_steps_and_actions_given_as_numpy_integers_are_stored_as_integers(tmp_path):
    query = make_query(1, 0)
    with LabelStore(tmp_path / "labels.sqlite", run_id="r") as store:
        store.record([query], [Correction({np.int64(4): np.int64(2), np.int32(1): 0})], labeler_name="numpy")
        labels = list(store.labels())
        assert [(label.step, label.action) for label in labels] == [(1, 0), (4, 2)]
        assert all(type(label.step) is int and type(label.action) is int for label in labels)
        assert store.answer("r", 1, 0).correction == Correction({1: 0, 4: 2})
