"""What every command line of the package shares: ``--version``, and the arguments of the wrapped rl-zoo3 scripts."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from sb3_icopro import __version__

VERSION_FLAG = "--version"


def version_text() -> str:
    """What ``--version`` prints: ``sb3-icopro <version>``."""
    return f"sb3-icopro {__version__}"


def add_version_flag(parser: argparse.ArgumentParser) -> None:
    """Give an argparse parser ``--version`` (prints :func:`version_text` and exits 0)."""
    parser.add_argument(VERSION_FLAG, action="version", version=version_text())


def zoo_script_argv(argv: Sequence[str] | None) -> list[str]:
    """``sys.argv`` for a wrapped rl-zoo3 script (``train``, ``enjoy``, ``record_video``), from ``argv``
    (default: the command line).

    rl-zoo3 builds its parsers inside its scripts, so ``--version`` is answered here, before they run: it prints
    :func:`version_text` and exits 0.
    """
    arguments = list(sys.argv) if argv is None else [sys.argv[0], *argv]
    if VERSION_FLAG in arguments[1:]:
        print(version_text())
        sys.exit(0)
    return arguments
