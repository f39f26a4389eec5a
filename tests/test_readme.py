"""The README's "Use" snippet runs as written and reports what it reached (its commands: tests/test_wheel.py)."""

from __future__ import annotations

import pathlib
import re
import subprocess
import sys

import pytest

README = pathlib.Path(__file__).resolve().parent.parent / "README.md"


def readme_block(section: str, language: str) -> str:
    """The first fenced ``language`` block under the README's ``## section`` heading."""
    text = README.read_text()
    heading = text.index(f"\n## {section}\n")
    match = re.compile(rf"^```{language}\n(.*?)^```$", re.DOTALL | re.MULTILINE).search(text, heading)
    assert match is not None, f"README.md has no {language} block under '## {section}'"
    return match.group(1)


@pytest.mark.slow
def test_use_snippet_learns_from_labels_and_says_so(tmp_path):
    (tmp_path / "use.py").write_text(readme_block("Use", "python"))
    result = subprocess.run([sys.executable, "use.py"], cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    printed = re.search(r"True return (\d+\.\d), (\d+) labels \((\d+) corrections\)", result.stdout)
    assert printed is not None, result.stdout[-2000:]
    true_return, n_labels, n_corrections = float(printed[1]), int(printed[2]), int(printed[3])
    # The proxy is 0 everywhere, so only the labels can teach: a random CartPole policy scores about 20.
    assert true_return > 100
    assert 0 < n_corrections <= n_labels
    assert (tmp_path / "icopro_cartpole.zip").is_file()
