"""Damage, not only crashes: a store cut at any 4 KiB boundary gives back every answer before the cut, a flipped byte
in any row is found on opening, salvage accounts for every answer (issue 33, items 1-3).

The full sweeps (a 1,000-answer store, every row of every table) are benchmarks/studies/store_damage.py; these are
smaller ones of the same kind.
"""

from __future__ import annotations

import pathlib
import re
import shutil
import sqlite3

import numpy as np
import pytest

from sb3_icopro.labelers import Correction, LabelStore, LabelStoreCorruptError, Query
from sb3_icopro.labels.journal import HEADER_SIZE, journal_path, scan
from sb3_icopro.labels.pages import SQLitePages

PAGE = 4096
ANSWERS = [Correction({1: 0}), Correction(), Correction(skipped=True), Correction({0: 1, 3: 2})]
RELEASE_STORE = pathlib.Path(__file__).parent / "data" / "release_0_1" / "labels.sqlite"
STUDY = pathlib.Path(__file__).parent.parent / "benchmarks" / "studies" / "store_damage.py"


def make_query(iteration: int, segment: int, length: int = 8, shape: tuple[int, ...] = (40,)) -> Query:
    rng = np.random.default_rng(1000 * iteration + segment)
    return Query(
        observations=rng.normal(size=(length, *shape)).astype(np.float32),
        actions=rng.integers(0, 3, length),
        rewards=np.zeros(length),
        infos=[{}] * length,
        iteration=iteration,
        segment_index=segment,
        buffer_positions=np.arange(length),
        env_index=segment % 2,
        selection_name="uniform" if segment % 2 else None,
        selection_score=0.25 * segment if segment % 2 else None,
    )


def make_store(path: pathlib.Path, n_answers: int) -> None:
    with LabelStore(path, run_id="r") as store:
        for start in range(0, n_answers, len(ANSWERS)):
            n = min(len(ANSWERS), n_answers - start)
            iteration = start // len(ANSWERS) + 1
            store.record([make_query(iteration, s) for s in range(n)], ANSWERS[:n], labeler_name=f"person {start % 3}")


def contents(path: pathlib.Path) -> dict[tuple[str, int, int], tuple]:
    """Everything a store holds of each answer, as bytes and values: what 'byte-identical' compares."""
    with LabelStore(path) as store:
        answers = {
            (a.run_id, a.iteration, a.segment_index): [
                a.env_index,
                a.agent_actions.tobytes(),
                a.correction,
                a.labeler_name,
                a.created_at,
                a.selection_name,
                a.selection_score,
            ]
            for a in store.answers()
        }
        for label in store.labels():
            answers[(label.run_id, label.iteration, label.segment_index)].append(
                (label.step, label.agent_action, label.action, label.all_good, label.observation.tobytes())
            )
    return {key: tuple(value) for key, value in answers.items()}


@pytest.fixture(scope="module")
def store_of_24(tmp_path_factory) -> tuple[pathlib.Path, dict]:
    path = tmp_path_factory.mktemp("store") / "labels.sqlite"
    make_store(path, 24)
    return path, contents(path)


def _salvage(tmp: pathlib.Path, database: bytes | None, journal: bytes | None, name: str):
    source = tmp / f"{name}.sqlite"
    if database is not None:
        source.write_bytes(database)
    if journal is not None:
        journal_path(source).write_bytes(journal)
    report = LabelStore.salvage(source, tmp / f"{name}-salvaged.sqlite")
    return report, contents(tmp / f"{name}-salvaged.sqlite")


def test_a_journal_cut_at_every_4_kib_boundary_gives_back_every_answer_before_the_cut(store_of_24, tmp_path):
    path, original = store_of_24
    journal = journal_path(path).read_bytes()
    found = scan(journal_path(path))
    ends = [offset for offset, _ in found.records[1:]] + [found.end]
    keys_in_order = [rows.key for _, rows in found.records]
    assert len(keys_in_order) == 24 and found.held == 24
    for cut in range(PAGE, len(journal) + PAGE, PAGE):
        before = {key for key, end in zip(keys_in_order, ends, strict=True) if end <= cut}
        # The database is lost altogether: the journal's prefix is all there is.
        report, got = _salvage(tmp_path, None, journal[:cut], f"cut{cut}")
        assert set(got) == before, cut
        assert got == {key: original[key] for key in before}  # byte for byte, times and labelers included
        assert (report.answers, report.held, report.answers + report.dropped) == (len(before), 24, 24)
        assert report.unnamed == report.dropped  # the lost answers' queries went with the pages
    assert cut >= len(journal) and set(got) == set(original)


def test_a_database_cut_at_every_4_kib_boundary_loses_nothing_beside_its_journal(store_of_24, tmp_path):
    path, original = store_of_24
    data, journal = path.read_bytes(), journal_path(path).read_bytes()
    for cut in range(0, len(data), PAGE):
        report, got = _salvage(tmp_path, data[:cut], journal, f"db{cut}")
        assert got == original and (report.answers, report.dropped, report.held) == (24, 0, 24), cut


def test_a_zeroed_header_is_not_the_end_of_the_pages(store_of_24, tmp_path):
    path, original = store_of_24
    data = bytearray(path.read_bytes())
    data[:100] = bytes(100)
    (tmp_path / "zeroed.sqlite").write_bytes(bytes(data))
    with pytest.raises(LabelStoreCorruptError, match="not an SQLite database"):
        LabelStore(tmp_path / "zeroed.sqlite")
    # Without the journal: the pages are read with SQLite's default page size.
    report, got = _salvage(tmp_path, bytes(data), None, "zeroed-alone")
    assert got == original and (report.answers, report.dropped) == (24, 0)
    data[: 2 * PAGE] = bytes(2 * PAGE)  # the first pages too
    report, got = _salvage(tmp_path, bytes(data), None, "first-pages")
    assert report.answers + report.dropped == report.held == 24
    assert {key: original[key] for key in got} == got and len(got) >= 12


def _rows_by_table(path: pathlib.Path) -> dict[str, list]:
    with SQLitePages(path) as pages:
        rows = list(pages.rows())
    tables = {"answers": [], "labels": [], "observations": []}
    for row in rows:
        n = len(row.values)
        table = {14: "answers", 7: "labels", 6: "observations"}.get(n)
        if table == "observations" and not isinstance(row.values[4], bytes):
            continue
        if table is not None and row.page > 1:
            tables[table].append(row)
    return tables


def test_a_flipped_byte_in_any_row_is_found_on_opening_naming_the_answer(store_of_24, tmp_path):
    path, original = store_of_24
    data = path.read_bytes()
    rng = np.random.default_rng(0)
    tried = harmless = 0
    for table, rows in _rows_by_table(path).items():
        assert rows, table
        for row in rows[:: max(1, len(rows) // 12)]:
            start = (row.page - 1) * PAGE
            position = start + int(rng.integers(row.cell, row.cell_end))
            flipped = bytearray(data)
            flipped[position] ^= 1 << int(rng.integers(8))
            damaged = tmp_path / "flipped.sqlite"
            damaged.write_bytes(bytes(flipped))
            shutil.copyfile(journal_path(path), journal_path(damaged))
            tried += 1
            try:
                LabelStore(damaged).close()
            except LabelStoreCorruptError as error:
                message = str(error)
                assert message.startswith(str(damaged)) and "see LabelStore.salvage" in message
                assert re.search(r"answer \d+ \(run 'r', iteration \d+, segment \d+\)", message), (table, message)
            else:  # only a byte that SQLite never reads (the NULL placeholder of a label's INTEGER PRIMARY KEY)
                assert table == "labels" and contents(damaged) == original, (table, position)
                harmless += 1
                continue
            report = LabelStore.salvage(damaged, tmp_path / f"salvaged{tried}.sqlite")
            assert (report.answers, report.dropped) == (24, 0)  # the journal holds the damaged answer intact
    assert tried >= 30 and harmless <= 2


def test_the_journal_is_caught_up_repaired_and_checked_on_opening(tmp_path, caplog):
    path = tmp_path / "labels.sqlite"
    make_store(path, 8)
    journal = journal_path(path)
    whole = journal.read_bytes()
    found = scan(journal)
    # A writer killed between its commit and its journal append: the journal lacks the last batch, torn.
    journal.write_bytes(whole[: found.records[4][0] + 30])
    LabelStore(path).close()
    assert journal.read_bytes() == whole
    # A store written before the journal (release 0.1) is journaled on its first opening.
    old = tmp_path / "old.sqlite"
    shutil.copyfile(RELEASE_STORE, old)
    with LabelStore(old) as store:
        n = store.n_answers()
    assert n > 0 and scan(journal_path(old)).held == n == len(scan(journal_path(old)).records)
    # A flipped byte inside the journal, a database that lacks answers its journal holds: damage, named.
    damaged = bytearray(whole)
    damaged[found.records[2][0] + 40] ^= 0x10
    journal.write_bytes(bytes(damaged))
    with pytest.raises(LabelStoreCorruptError, match=f"journal is damaged at byte {found.records[2][0]}.*salvage"):
        LabelStore(path)
    journal.write_bytes(whole)
    connection = sqlite3.connect(path)
    connection.execute("DELETE FROM observations")
    connection.execute("DELETE FROM labels")
    connection.execute("DELETE FROM answers WHERE id > 6")
    connection.commit()
    connection.close()
    with pytest.raises(LabelStoreCorruptError, match=r"lacks answer 7 \(run 'r', iteration 2, segment 2\)"):
        LabelStore(path, verify=False)
    report = LabelStore.salvage(path, tmp_path / "salvaged.sqlite")
    assert (report.answers, report.dropped, report.held) == (8, 0, 8)
    assert journal.read_bytes() == whole and len(whole) > HEADER_SIZE  # opening a damaged store wrote nothing


def test_the_damage_study_measures_a_small_store(tmp_path):
    """benchmarks/studies/store_damage.py, on 8 answers: every figure the issue asks for is perfect there too."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("store_damage", STUDY)
    assert spec is not None and spec.loader is not None
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    (result,) = study.main(["--answers", "8", "--out", str(tmp_path / "out.json")])["stores"]
    cuts = result["journal_cut"]
    assert cuts["cuts"] == cuts["exact"] == cuts["accounted"] > 1
    assert result["database_cut"]["cuts"] == result["database_cut"]["all_recovered"] == result["database_cut"]["accounted"]
    assert result["zeroed_header"]["exact"]
    for table in result["flipped_byte"].values():
        assert table["not_detected_and_something_changed"] == 0 and table["detected"] == table["named_an_answer"]
