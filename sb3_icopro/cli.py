"""What every command line of the package shares: ``--version``, and the arguments of the wrapped rl-zoo3 scripts."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from sb3_icopro import __version__

VERSION_FLAG = "--version"
NUM_THREADS_FLAG = "--num-threads"
DEFAULT_NUM_THREADS = 1
"""torch's intra-op threads when the command line sets none: the package's networks are small, so one thread is
faster than torch's default of one a core, most of all when other jobs share the cores (measured in README.md)."""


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


def flag_given(arguments: Sequence[str], flag: str) -> bool:
    """Whether ``arguments`` (without the program name) set ``flag``, also as ``flag=value`` or as one of the
    abbreviations argparse accepts (``--num-th 2``)."""
    names = (argument.split("=", 1)[0] for argument in arguments if argument.startswith("--"))
    return any(len(name) > 2 and flag.startswith(name) and name[:4] == flag[:4] for name in names)


def with_default_threads(arguments: list[str]) -> list[str]:
    """``sys.argv`` for a wrapped rl-zoo3 script, with ``--num-threads`` :data:`DEFAULT_NUM_THREADS` added when it
    sets none (``--num-threads -1`` keeps torch's default)."""
    if flag_given(arguments[1:], NUM_THREADS_FLAG):
        return arguments
    return [*arguments, NUM_THREADS_FLAG, str(DEFAULT_NUM_THREADS)]
