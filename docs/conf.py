"""Sphinx configuration of the sb3-icopro docs: ``python -m sphinx -W --keep-going -b html docs docs/_build/html``.

The pages are the Markdown files of this folder (through MyST) and the API reference of ``api/``, written from the
docstrings by autodoc. ``tests/test_docs.py`` builds them with warnings as errors.
"""

from __future__ import annotations

import pathlib
import sys
from typing import Any

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # document the checkout's package, wherever the build is started

import sb3_icopro  # noqa: E402

project = "sb3-icopro"
author = "sb3-icopro developers"
copyright = "sb3-icopro developers"
version = release = sb3_icopro.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.viewcode",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build"]

# MyST: `## Heading` gets an anchor as on GitHub, so links like [text](zoo.md#commands) resolve.
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]

autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_default_options = {"members": True, "show-inheritance": True}
# Source links point at the module an object is documented in: type aliases such as ``Row = tuple[Any, ...]`` claim
# the module of the type they alias (builtins), which has no source page.
viewcode_follow_imported_members = False

# Pages that link to Markdown files outside docs/ (right on GitHub) link to the docs page that includes that file.
# The pages under results/ are one folder deeper.
PAGES_OF_OUTSIDE_FILES = {"../benchmarks/README.md": "benchmarks.md", "../../benchmarks/README.md": "../benchmarks.md"}


def link_pages_of_outside_files(app: object, docname: str, source: list[str]) -> None:
    for outside, page in PAGES_OF_OUTSIDE_FILES.items():
        source[0] = source[0].replace(f"]({outside})", f"]({page})")


def setup(app: Any) -> None:
    app.connect("source-read", link_pages_of_outside_files)


html_theme = "sphinx_rtd_theme"
html_title = f"sb3-icopro {release}"
html_static_path: list[str] = []
