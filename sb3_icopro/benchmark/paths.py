"""Where the benchmark reads and writes in the checkout: the oracles, the results and the runs' logs."""

from __future__ import annotations

import pathlib

REPOSITORY = pathlib.Path(__file__).resolve().parents[2]
"""The checkout the package sits in."""
RESULTS = REPOSITORY / "benchmarks" / "results"
"""Where results go by default (the runner's ``<mode>.csv``)."""
ORACLES = REPOSITORY / "benchmarks" / "oracles"
"""The trained oracles of the ``oracle`` labeler (how they were trained: ``benchmarks/oracles/README.md``)."""


def log_folder(csv_path: pathlib.Path) -> pathlib.Path:
    """Where the runs of the results CSV ``csv_path`` write their SB3 logs: ``logs/<csv stem>/`` beside it."""
    return csv_path.parent / "logs" / csv_path.stem
