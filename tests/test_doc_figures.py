"""Figures the docs give that change with the code, the threads or the machine are stated as ranges with the machine
they were measured on (issue 32, item 11); the runs that check them do not assert exact counts."""

from __future__ import annotations

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent


def text_between(text: str, start: str, end: str) -> str:
    """The text from ``start`` to the end of the line that holds the next ``end``."""
    begin = text.index(start)
    return text[begin : text.index("\n", text.index(end, begin))]


def test_readme_use_output_is_a_range_that_holds_the_output_it_quotes():
    text = (ROOT / "README.md").read_text()
    use = text[text.index("\n## Use\n") : text.index("\n## Train and evaluate")]
    paragraph = use[use.rindex("```") :]
    ranges = re.search(r"(\d+) to (\d+) labels, (\d+) to (\d+) corrections", paragraph)
    assert ranges is not None, f"the Use output's counts are not given as ranges: {paragraph}"
    low_labels, high_labels, low_corrections, high_corrections = map(int, ranges.groups())
    quoted = re.findall(r"(\d+) labels \((\d+) corrections\)", paragraph)
    assert quoted and "AMD EPYC" in paragraph and "2-core" in paragraph
    for labels, corrections in quoted:
        assert low_labels <= int(labels) <= high_labels and low_corrections <= int(corrections) <= high_corrections


def test_demo_results_give_the_machine_threads_and_load_with_the_time():
    row = text_between((ROOT / "docs" / "icopro.md").read_text(), "`python -m sb3_icopro.demo`", "| ICoPro |")
    assert "AMD EPYC" in row and "one thread" in row and "busy" in row, row
    assert re.search(r"\d+ s\b", row) and not re.search(r"[^\d.]9 s\b", row), "the demo's time is the measured one"
