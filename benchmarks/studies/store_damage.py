"""Does a label store give back every answer before a cut, and find every flipped byte? (issue 33)

    .venv/bin/python benchmarks/studies/store_damage.py --answers 60 1000 \
        --out benchmarks/studies/results/store_damage.json

For each store size: ``--answers`` answers (batches of 4: a correction, "all good", a skip, two corrections; 20
steps of 100 float32 each, the store of the issue's measurements) are recorded, timing :meth:`LabelStore.record`
per answer with the answer journal and without it (its append and lock made no-ops: the store as it was before).
Then, at every 4 KiB boundary (every ``--stride``-th one):

- ``journal_cut``: the database is lost and the journal cut there. Every answer whose record lies wholly before the
  cut must come back byte for byte (rows, observations, times, labelers), and copied + dropped = answers held.
- ``database_cut``: the database cut there, its journal intact: every answer must come back.
- ``database_cut_alone``: the database cut there without a journal (the layout before the journal): what SQLite's
  page placement lets salvage find.

``flipped_byte``: one bit flipped at a random byte of the cell of each row (every row of the 60-answer store; a
sample of ``--flip-rows`` rows per table of larger ones): the store must refuse to open, naming the answer.
``zeroed_header``: the first 100 bytes zeroed, no journal: salvage reads the pages all the same.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import shutil
import sqlite3
import statistics
import tempfile
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from sb3_icopro.benchmark.reports import commit_hash
from sb3_icopro.labelers import Correction, LabelStore, LabelStoreCorruptError, Query
from sb3_icopro.labels.journal import Journal, journal_path, scan
from sb3_icopro.labels.pages import SQLitePages

PAGE = 4096
ANSWERS = [Correction({1: 0}), Correction(), Correction(skipped=True), Correction({0: 1, 3: 2})]


def make_query(iteration: int, segment: int) -> Query:
    rng = np.random.default_rng(1000 * iteration + segment)
    return Query(
        observations=(rng.normal(size=(20, 100)) * 50).astype(np.float32),
        actions=rng.integers(0, 3, 20),
        rewards=np.zeros(20),
        infos=[{}] * 20,
        iteration=iteration,
        segment_index=segment,
        buffer_positions=np.arange(20),
        env_index=segment % 2,
    )


@contextlib.contextmanager
def without_journal() -> Iterator[None]:
    """The store as it was before the journal: appending and locking do nothing."""
    append, locked = Journal.append, Journal.locked
    Journal.append = lambda self, *args, **kwargs: None  # type: ignore[method-assign]
    Journal.locked = contextlib.nullcontext  # type: ignore[method-assign,assignment]
    try:
        yield
    finally:
        Journal.append, Journal.locked = append, locked  # type: ignore[method-assign]


def write(path: pathlib.Path, n_answers: int) -> float:
    """Record ``n_answers`` answers; return the seconds per answer."""
    spent = 0.0
    with LabelStore(path, run_id="r") as store:
        for start in range(0, n_answers, len(ANSWERS)):
            n = min(len(ANSWERS), n_answers - start)
            batch = [make_query(start // len(ANSWERS) + 1, segment) for segment in range(n)]
            began = time.perf_counter()
            store.record(batch, ANSWERS[:n], labeler_name=f"person {start % 3}")
            spent += time.perf_counter() - began
    return spent / n_answers


def contents(path: pathlib.Path) -> dict[tuple[Any, ...], tuple]:
    """Every stored byte of each answer, by query: its ``answers`` row and its labels' rows and observations' rows,
    all but the ids (and the label and observation checksums, which cover the ids)."""
    if not path.exists():  # a salvage that found nothing to copy makes no store
        return {}
    connection = sqlite3.connect(path)
    try:
        found: dict[tuple[Any, ...], list[Any]] = {}
        for row in connection.execute(f"SELECT {_ANSWER} FROM answers ORDER BY id"):
            found[row[:3]] = [row[3:]]
        for row in connection.execute(
            f"SELECT {_KEY}, labels.step, agent_action, action, all_good, observations.key, dtype, shape, data "
            "FROM answers JOIN labels ON labels.answer_id = answers.id JOIN observations ON label_id = labels.id "
            "ORDER BY labels.id, observations.key"
        ):
            found[row[:3]].append(row[3:])
    finally:
        connection.close()
    return {key: tuple(value) for key, value in found.items()}


_KEY = "run_id, iteration, segment_index"
_ANSWER = (
    f"{_KEY}, env_index, agent_actions, status, corrections, labeler_name, created_at, checksum, selection_name, "
    "selection_score, action_shape"
)


def salvaged(folder: pathlib.Path, database: bytes | None, journal: bytes | None) -> tuple[Any, dict]:
    for old in folder.iterdir():
        old.unlink()
    source = folder / "cut.sqlite"
    if database is not None:
        source.write_bytes(database)
    if journal is not None:
        journal_path(source).write_bytes(journal)
    try:
        report = LabelStore.salvage(source, folder / "salvaged.sqlite")
    except LabelStoreCorruptError:  # nothing to salvage
        return None, {}
    return report, contents(folder / "salvaged.sqlite")


def sweeps(path: pathlib.Path, folder: pathlib.Path, n_answers: int, stride: int = 1) -> dict[str, Any]:
    original = contents(path)
    data, journal = path.read_bytes(), journal_path(path).read_bytes()
    found = scan(journal_path(path))
    ends = [offset for offset, _ in found.records[1:]] + [found.end]
    keys = [rows.key for _, rows in found.records]
    journal_cut = {"cuts": 0, "exact": 0, "accounted": 0, "recovered": []}
    for cut in range(PAGE, len(journal) + PAGE, stride * PAGE):
        before = {key for key, end in zip(keys, ends, strict=True) if end <= cut}
        report, got = salvaged(folder, None, journal[:cut])
        journal_cut["cuts"] += 1
        journal_cut["exact"] += got == {key: original[key] for key in before}
        journal_cut["accounted"] += report is not None and report.answers + report.dropped == report.held == n_answers
        journal_cut["recovered"].append(len(got))
    database_cut = {"cuts": 0, "all_recovered": 0, "accounted": 0}
    alone: list[int] = []
    for cut in range(0, len(data), stride * PAGE):
        report, got = salvaged(folder, data[:cut], journal)
        database_cut["cuts"] += 1
        database_cut["all_recovered"] += got == original
        database_cut["accounted"] += report.answers + report.dropped == report.held == n_answers
        report, got = salvaged(folder, data[:cut], None)
        alone.append(len(got) if got == {key: original[key] for key in got} else -1)
    zeroed = bytearray(data)
    zeroed[:100] = bytes(100)
    report, got = salvaged(folder, bytes(zeroed), None)
    return {
        "database_bytes": len(data),
        "journal_bytes": len(journal),
        "journal_cut": {**journal_cut, "recovered": summary(journal_cut.pop("recovered"))},
        "database_cut": database_cut,
        "database_cut_alone": {"cuts": len(alone), "recovered": summary(alone), "half": alone[len(alone) // 2]},
        "zeroed_header": {"recovered": len(got), "exact": got == original, "report": str(report)},
    }


def summary(values: list[int]) -> dict[str, float]:
    return {"min": min(values), "median": statistics.median(values), "max": max(values)}


def flips(path: pathlib.Path, folder: pathlib.Path, per_table: int | None, seed: int = 0) -> dict[str, Any]:
    data = path.read_bytes()
    with SQLitePages(path) as pages:
        rows = [row for row in pages.rows() if row.page > 1]
    tables: dict[str, list] = {"answers": [], "labels": [], "observations": []}
    for row in rows:
        table = {14: "answers", 7: "labels", 6: "observations"}.get(len(row.values))
        if table is not None and (table != "observations" or isinstance(row.values[4], bytes)):
            tables[table].append(row)
    rng = np.random.default_rng(seed)
    original = contents(path)
    result: dict[str, Any] = {}
    for table, found in tables.items():
        chosen = found if per_table is None or len(found) <= per_table else rng.choice(found, per_table, replace=False)
        detected = named = harmless = 0
        for row in chosen:
            flipped = bytearray(data)
            flipped[(row.page - 1) * PAGE + int(rng.integers(row.cell, row.cell_end))] ^= 1 << int(rng.integers(8))
            for old in folder.iterdir():
                old.unlink()
            damaged = folder / "flipped.sqlite"
            damaged.write_bytes(bytes(flipped))
            shutil.copyfile(journal_path(path), journal_path(damaged))
            try:
                LabelStore(damaged).close()
            except LabelStoreCorruptError as error:
                detected += 1
                named += "answer " in str(error)
                continue
            # Not found: it must have changed nothing that is read (e.g. the record's placeholder of the INTEGER
            # PRIMARY KEY, which SQLite never reads: the cell's rowid holds the id).
            harmless += contents(damaged) == original
        result[table] = {
            "rows": len(found),
            "trials": len(chosen),
            "detected": detected,
            "named_an_answer": named,
            "not_detected_and_nothing_read_changed": harmless,
            "not_detected_and_something_changed": len(chosen) - detected - harmless,
        }
    return result


def measure(n_answers: int, flip_rows: int | None, stride: int = 1) -> dict[str, Any]:
    # Writes are timed on the default temporary folder's disk (fsync costs there), the sweeps run in memory.
    with (
        tempfile.TemporaryDirectory(prefix="store-write-") as disk,
        tempfile.TemporaryDirectory(prefix="store-damage-", dir=_fast_folder()) as name,
    ):
        with without_journal():
            before = write(pathlib.Path(disk) / "before.sqlite", n_answers)
        after = write(pathlib.Path(disk) / "labels.sqlite", n_answers)
        began = time.perf_counter()
        LabelStore(pathlib.Path(disk) / "labels.sqlite").close()
        opening = time.perf_counter() - began
        folder = pathlib.Path(name)
        path, work = folder / "labels.sqlite", folder / "work"
        work.mkdir()
        for source in (pathlib.Path(disk) / "labels.sqlite", journal_path(pathlib.Path(disk) / "labels.sqlite")):
            shutil.copyfile(source, folder / source.name)
        result = {
            "answers": n_answers,
            "stride_pages": stride,
            "record_seconds_per_answer": {"without_journal": before, "with_journal": after},
            "open_seconds": opening,
            **sweeps(path, work, n_answers, stride),
            "flipped_byte": flips(path, work, None if n_answers <= 60 else flip_rows),
        }
    return result


def _fast_folder() -> str | None:
    """``/dev/shm`` where there is one (the sweeps write thousands of small stores), else the default."""
    return "/dev/shm" if pathlib.Path("/dev/shm").is_dir() else None


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--answers", type=int, nargs="+", default=[60, 1000])
    parser.add_argument("--flip-rows", type=int, default=200, help="rows per table flipped in the larger stores")
    parser.add_argument("--stride", type=int, default=1, help="cut at every STRIDE-th 4 KiB boundary (1: every one)")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)
    results = {"commit": commit_hash(), "stores": [measure(n, args.flip_rows, args.stride) for n in args.answers]}
    text = json.dumps(results, indent=2)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)
    return results


if __name__ == "__main__":
    main()
