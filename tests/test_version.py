"""``--version`` on every command line prints ``sb3-icopro <version>`` and exits 0."""

from __future__ import annotations

import importlib

import pytest

import sb3_icopro

COMMAND_LINES = [
    "sb3_icopro.train",
    "sb3_icopro.enjoy",
    "sb3_icopro.record_video",
    "sb3_icopro.label_server",
    "sb3_icopro.demo",
    "sb3_icopro.configs",
]


@pytest.mark.parametrize("module", COMMAND_LINES)
def test_version(module, capsys):
    main = importlib.import_module(module).main
    with pytest.raises(SystemExit) as exited:
        main(["--version"])
    assert exited.value.code in (0, None)
    assert capsys.readouterr().out == f"sb3-icopro {sb3_icopro.__version__}\n"


def test_version_is_the_packaged_one():
    assert sb3_icopro.__version__ == (importlib.resources.files("sb3_icopro") / "version.txt").read_text().strip()
