"""The Sphinx site (docs/) builds with warnings as errors, and every link and image of its HTML resolves."""

from __future__ import annotations

import html.parser
import pathlib
import subprocess
import sys
import urllib.parse

import pytest

pytestmark = pytest.mark.slow  # a Sphinx build: 15-20 s of CPU, a minute on a busy machine

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"


class _LinksAndIds(html.parser.HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if name in ("href", "src") and value:
                self.links.append(value)
            elif name == "id" and value:
                self.ids.add(value)


def broken_links(site: pathlib.Path) -> list[str]:
    """``page: link`` for each relative link of the site's pages whose file, or anchor in it, does not exist."""
    pages = {}
    for path in site.rglob("*.html"):
        parser = _LinksAndIds()
        parser.feed(path.read_text())
        pages[path.resolve()] = parser
    broken = []
    for path, parser in pages.items():
        for link in parser.links:
            parts = urllib.parse.urlsplit(link)
            if parts.scheme or parts.netloc:
                continue
            target = (path.parent / urllib.parse.unquote(parts.path)).resolve() if parts.path else path
            if not target.exists() or (parts.fragment and target in pages and parts.fragment not in pages[target].ids):
                broken.append(f"{path.relative_to(site.resolve())}: {link}")
    return broken


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    out = tmp_path_factory.mktemp("docs") / "html"
    command = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(DOCS), str(out)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, f"sphinx-build failed (warnings are errors):\n{result.stderr[-6000:]}"
    return out


def test_every_link_and_image_resolves(site):
    assert broken_links(site) == []


def test_markdown_pages_keep_their_images_and_links(site):
    results = (site / "results.html").read_text()
    assert 'src="_images/benchmark_cartpole-zero.png"' in results
    assert (site / "_images" / "benchmark_cartpole-zero.png").is_file()
    assert 'href="benchmarks.html"' in results  # ../benchmarks/README.md, included as a page
    assert (
        '<a class="reference internal" href="environments.html"><span class="std std-doc">environments.md'
        in (site / "zoo.html").read_text()
    )
    # The index is the README, whose links say docs/<page>.md.
    index = (site / "index.html").read_text()
    for page in ("icopro", "algorithms", "labelers", "web_labeling", "environments", "zoo", "results"):
        assert f'<a class="reference internal" href="{page}.html"><span class="std std-doc">docs/{page}.md' in index


def test_api_pages_come_from_the_docstrings(site):
    algorithms = (site / "api" / "algorithms.html").read_text()
    for name in ("icopro.icopro.ICoPro", "pvp.pvp.PVP", "rlif.rlif.RLIF", "dqfd.dqfd.DQfD"):
        assert f'id="sb3_icopro.{name}"' in algorithms
    assert "finetune_target_accuracy" in algorithms and "training accuracy" in algorithms
    assert 'id="sb3_icopro.labelers.oracle.OracleLabeler"' in (site / "api" / "labelers.html").read_text()
    assert 'id="sb3_icopro.labelers.store.LabelStore"' in (site / "api" / "label_store.html").read_text()
