"""A user's install: the wheel built from this checkout, in a fresh virtual environment, runs the README's train,
enjoy and record_video commands.

The fresh environment sees torch and the other dependencies of the environment running the tests through a ``.pth``
file, so nothing is downloaded. Paths that a ``.pth`` file adds are not scanned for ``.pth`` files themselves, so the
editable install of the checkout is not seen there; the test checks that ``sb3_icopro`` is imported from the wheel.
"""

from __future__ import annotations

import os
import pathlib
import shlex
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile

import pytest
from test_readme import readme_block

import sb3_icopro

ROOT = pathlib.Path(__file__).resolve().parent.parent
NOT_SOURCES = shutil.ignore_patterns(
    ".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", ".hypothesis", "logs", "runs", "_build"
)
RUN = "sb3_icopro-CartPoleZeroProxy-v1"


def run(command: list[str], cwd: pathlib.Path | None = None) -> str:
    environment = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP")}
    environment["PYTHONNOUSERSITE"] = "1"
    result = subprocess.run(command, cwd=cwd, env=environment, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{shlex.join(command)} failed:\n{(result.stdout + result.stderr)[-4000:]}"
    return result.stdout


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    """The wheel ``python -m build`` makes from a copy of the checkout (through the sdist, as pip would)."""
    root = tmp_path_factory.mktemp("build")
    shutil.copytree(ROOT, root / "source", ignore=NOT_SOURCES)
    run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(root / "dist"), str(root / "source")])
    (built,) = (root / "dist").glob("*.whl")
    return built


@pytest.fixture(scope="module")
def fresh_python(wheel: pathlib.Path, tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    """The interpreter of a new virtual environment holding the wheel, and seeing this environment's packages."""
    root = tmp_path_factory.mktemp("venv")
    venv.create(root, with_pip=False, symlinks=os.name != "nt")
    python = root / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    site_packages = pathlib.Path(run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).strip())
    ours = sorted({sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]})
    (site_packages / "test-environment.pth").write_text("".join(f"{path}\n" for path in ours))
    # --ignore-installed: the checkout's editable install is visible through the .pth file; install beside it.
    install = ["-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index", "--ignore-installed"]
    run([sys.executable, *install, str(wheel)])
    return python


def readme_command(prefix: str) -> list[str]:
    """The README's command line (in its rl-zoo3 section) that starts with ``prefix``."""
    lines = readme_block("Train and evaluate with rl-zoo3", "bash").splitlines()
    (line,) = [line for line in lines if line.startswith(prefix)]
    return shlex.split(line)


def test_the_wheel_holds_the_repository_configs(wheel):
    with zipfile.ZipFile(wheel) as archive:
        names = archive.namelist()
        packaged = {name.rsplit("/", 1)[1]: archive.read(name) for name in names if name.startswith("sb3_icopro/zoo_configs/")}
    assert packaged == {path.name: path.read_bytes() for path in (ROOT / "zoo_configs").glob("*.yml")}
    assert "sb3_icopro/web/static/index.html" in names and "sb3_icopro/py.typed" in names
    assert any(name.endswith(".dist-info/licenses/LICENSE") for name in names)


@pytest.mark.slow
def test_the_readme_commands_run_from_the_installed_wheel(fresh_python, tmp_path):
    environment = fresh_python.parent.parent
    where = run([str(fresh_python), "-c", "import sb3_icopro.configs as c; print(c.__file__); print(c.CONFIG_DIR)"], tmp_path)
    module, configs = map(pathlib.Path, where.split())
    assert module.is_relative_to(environment) and configs.is_relative_to(environment), where
    assert configs.name == "zoo_configs" and configs.parent == module.parent

    python = [str(fresh_python)]
    train = readme_command(".venv/bin/python -m sb3_icopro.train --algo icopro --env sb3_icopro/CartPoleZeroProxy-v1")
    trained = run([*python, *train[1:], "-n", "600"], cwd=tmp_path)  # from an empty folder, without -conf
    assert f"Loading hyperparameters from: {configs / 'icopro.yml'}" in trained
    assert (tmp_path / "logs" / "icopro" / f"{RUN}_1" / f"{RUN}.zip").is_file()

    enjoy = readme_command(".venv/bin/python -m sb3_icopro.enjoy --algo icopro")
    assert "mean true return" in run([*python, *enjoy[1:], "-n", "300"], cwd=tmp_path)

    record_video = readme_command(".venv/bin/python -m sb3_icopro.record_video --algo icopro")
    run([*python, *record_video[1:], "-n", "30", "-o", "videos"], cwd=tmp_path)
    assert len(list((tmp_path / "videos").glob("*.mp4"))) == 1
    assert run([*python, "-m", "sb3_icopro.train", "--version"]) == f"sb3-icopro {sb3_icopro.__version__}\n"
