"""The Sphinx site (docs/) builds with warnings as errors, every link and image of its HTML resolves, and the results
pages show the benchmark's commands in their current form."""

from __future__ import annotations

import html.parser
import pathlib
import re
import subprocess
import sys
import urllib.parse

import pytest

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"
RESULTS_PAGES = [DOCS / "results.md", *sorted((DOCS / "results").glob("*.md"))]
# Where the benchmark's scripts and files were before they moved (the matrix runner and its tools into the package,
# the studies and their result files into benchmarks/studies/, the logs into benchmarks/results/logs/).
OLD_FORMS = re.compile(
    r"benchmarks/(run|plot|labels_to_target|cells|tasks)\.py|`(run|plot|labels_to_target|cells)\.py"
    r"|benchmarks/(bc_ceiling|label_fit|finetune_fit|proxy_greedy)\.py"
    r"|benchmarks/results/(bc_|label_fit_|finetune_fit_|proxy_greedy)|_logs/"
)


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


@pytest.fixture(scope="module")  # a Sphinx build: 15-20 s of CPU, a minute on a busy machine
def site(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    out = tmp_path_factory.mktemp("docs") / "html"
    command = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(DOCS), str(out)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, f"sphinx-build failed (warnings are errors):\n{result.stderr[-6000:]}"
    return out


@pytest.mark.slow
def test_every_link_and_image_resolves(site):
    assert broken_links(site) == []


@pytest.mark.slow
def test_markdown_pages_keep_their_images_and_links(site):
    results = (site / "results.html").read_text()
    assert 'href="benchmarks.html"' in results  # ../benchmarks/README.md, included as a page
    for page in RESULTS_PAGES[1:]:  # the summary links each task page
        assert f'href="results/{page.stem}.html"' in results, page.name
    assert 'src="../_images/benchmark_cartpole-zero.png"' in (site / "results" / "cartpole.html").read_text()
    assert (site / "_images" / "benchmark_cartpole-zero.png").is_file()
    assert 'href="../benchmarks.html"' in (site / "results" / "method.html").read_text()  # one folder deeper
    assert (
        '<a class="reference internal" href="environments.html"><span class="std std-doc">environments.md'
        in (site / "zoo.html").read_text()
    )
    # The index is the README, whose links say docs/<page>.md.
    index = (site / "index.html").read_text()
    for page in ("icopro", "algorithms", "labelers", "web_labeling", "environments", "zoo", "results"):
        assert f'<a class="reference internal" href="{page}.html"><span class="std std-doc">docs/{page}.md' in index


@pytest.mark.slow
def test_api_pages_come_from_the_docstrings(site):
    algorithms = (site / "api" / "algorithms.html").read_text()
    for name in ("icopro.icopro.ICoPro", "pvp.pvp.PVP", "rlif.rlif.RLIF", "dqfd.dqfd.DQfD"):
        assert f'id="sb3_icopro.{name}"' in algorithms
    assert "finetune_target_accuracy" in algorithms and "training accuracy" in algorithms
    assert 'id="sb3_icopro.labelers.oracle.OracleLabeler"' in (site / "api" / "labelers.html").read_text()
    assert 'id="sb3_icopro.labelers.store.LabelStore"' in (site / "api" / "label_store.html").read_text()


def test_results_pages_show_the_commands_as_they_are_now():
    """The matrix runner and its tools run as ``python -m sb3_icopro.benchmark...``, the studies from
    ``benchmarks/studies/``; no results page names a script, result file or log folder where it used to be."""
    assert len(RESULTS_PAGES) >= 7
    for page in RESULTS_PAGES:
        old = [match.group(0) for match in OLD_FORMS.finditer(page.read_text())]
        assert old == [], f"{page.name}: {old}"
    summary = (DOCS / "results.md").read_text()
    assert "python -m sb3_icopro.benchmark --mode full" in summary and "python -m sb3_icopro.train" in summary


def test_every_import_the_docs_show_works():
    """Each ``import sb3_icopro...`` / ``from sb3_icopro... import ...`` line of the README and the docs runs (a moved
    name stays importable where the docs show it), in one fresh interpreter."""
    pattern = re.compile(r"^\s*(from sb3_icopro[\w.]* import [\w, ]+|import sb3_icopro[\w.]*)\s*(#.*)?$", re.MULTILINE)
    pages = [DOCS.parent / "README.md", *sorted(DOCS.rglob("*.md"))]
    imports = sorted({match.group(1).strip() for page in pages for match in pattern.finditer(page.read_text())})
    assert len(imports) >= 10
    subprocess.run([sys.executable, "-c", "\n".join(imports)], check=True, timeout=300)
