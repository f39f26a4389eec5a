"""Build hook: the wheel carries the top-level ``zoo_configs/`` as ``sb3_icopro/zoo_configs/``.

``zoo_configs/`` stays the one source of the configs in the repository; this copies it into the build when a wheel
(or a non-editable install) is made, so ``sb3_icopro.configs`` finds the same files in an installed package. An
editable install reads the checkout's folder directly. Everything else is declared in ``setup.cfg``.
"""

from __future__ import annotations

import pathlib

from setuptools import setup
from setuptools.command.build_py import build_py

SOURCE = pathlib.Path(__file__).resolve().parent / "zoo_configs"
PACKAGED = ("sb3_icopro", "zoo_configs")


class BuildPyWithZooConfigs(build_py):
    """setuptools' ``build_py``, then ``zoo_configs/*.yml`` copied to ``<build_lib>/sb3_icopro/zoo_configs/``."""

    def _config_targets(self) -> list[tuple[pathlib.Path, pathlib.Path]]:
        sources = sorted(SOURCE.glob("*.yml"))
        if not sources:
            raise FileNotFoundError(f"No {SOURCE}/*.yml to package: build from a checkout or an sdist that has zoo_configs/")
        target = pathlib.Path(self.build_lib, *PACKAGED)
        return [(source, target / source.name) for source in sources]

    def run(self) -> None:
        super().run()
        if self.editable_mode:
            return
        for source, target in self._config_targets():
            self.mkpath(str(target.parent))
            self.copy_file(str(source), str(target))

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = super().get_outputs(include_bytecode)
        if self.editable_mode:
            return outputs
        return [*outputs, *(str(target) for _, target in self._config_targets())]


setup(cmdclass={"build_py": BuildPyWithZooConfigs})
