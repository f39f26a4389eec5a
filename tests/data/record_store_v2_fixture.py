"""Records ``label_store_v2.sqlite``: a label store of schema version 2, before action vectors (issue 15) changed it.

Run once, at commit 83f7e5e (the last commit before action vectors), from a copy of that commit's tree::

    git archive 83f7e5e sb3_icopro tests | tar -x -C /tmp/old
    cd /tmp/old && PYTHONPATH=/tmp/old:/tmp/old/tests/data python tests/data/record_store_v2_fixture.py tests/data

tests/test_store.py checks that the store still opens, is migrated to version 3, and reads back the same answers.
"""

from __future__ import annotations

import dataclasses
import pathlib
import sys

from record_selection_fixtures import STORE_ANSWERS, store_queries

from sb3_icopro.labelers import LabelStore

SELECTIONS = [("uncertainty", 0.5), ("uniform", None), (None, None)]


def main(folder: pathlib.Path) -> None:
    path = folder / "label_store_v2.sqlite"
    path.unlink(missing_ok=True)
    queries = [
        dataclasses.replace(query, selection_name=name, selection_score=score)
        for query, (name, score) in zip(store_queries(), SELECTIONS, strict=True)
    ]
    with LabelStore(path, run_id="v2-run") as store:
        store.record(queries, STORE_ANSWERS, labeler_name="scripted")
    print(f"store {path}")


if __name__ == "__main__":
    main(pathlib.Path(sys.argv[1]))
