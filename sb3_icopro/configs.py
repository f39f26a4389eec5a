"""The rl-zoo3 hyperparameter files (``<algo>.yml``) that ``python -m sb3_icopro.train`` reads by default.

The repository's top-level ``zoo_configs/`` folder is their only source; building the wheel copies it into the
package as ``sb3_icopro/zoo_configs/`` (``setup.py``), so an installed package and a checkout read the same files.
List them, or copy them somewhere to edit and pass with ``-conf``::

    python -m sb3_icopro.configs list
    python -m sb3_icopro.configs copy my_configs
    python -m sb3_icopro.train --algo icopro --env sb3_icopro/CartPoleZeroProxy-v1 -conf my_configs/icopro.yml

``python -m sb3_icopro.configs path`` prints the folder they are read from.
"""

from __future__ import annotations

import argparse
import pathlib
import shutil
import sys
from collections.abc import Sequence

import yaml

from sb3_icopro.cli import add_version_flag

PACKAGED_DIR = pathlib.Path(__file__).resolve().parent / "zoo_configs"
"""Where an installed wheel holds the configs."""

CHECKOUT_DIR = pathlib.Path(__file__).resolve().parent.parent / "zoo_configs"
"""The repository's ``zoo_configs/``, next to the package in a source checkout (and in an editable install)."""

CONFIG_DIR = PACKAGED_DIR if PACKAGED_DIR.is_dir() else CHECKOUT_DIR
"""The folder the configs are read from: the packaged copy when there is one, else the checkout's."""


def config_files(directory: pathlib.Path | None = None) -> list[pathlib.Path]:
    """The ``*.yml`` files of ``directory`` (default :data:`CONFIG_DIR`), sorted by name.

    :raises FileNotFoundError: when there are none (a package built without them)
    """
    directory = CONFIG_DIR if directory is None else directory
    files = sorted(directory.glob("*.yml"))
    if not files:
        raise FileNotFoundError(
            f"No zoo configs in {directory}: sb3-icopro was installed without them. Reinstall it from a wheel or a "
            "checkout (pip install sb3-icopro), or pass your own file with -conf"
        )
    return files


def config_path(algo: str) -> pathlib.Path:
    """The config file of ``algo`` (e.g. ``"icopro"`` gives ``.../icopro.yml``).

    :raises FileNotFoundError: naming the algorithms that have one
    """
    path = CONFIG_DIR / f"{algo}.yml"
    if not path.is_file():
        names = ", ".join(file.stem for file in config_files())
        raise FileNotFoundError(f"No zoo config for {algo!r} in {CONFIG_DIR} (there are: {names}); pass one with -conf")
    return path


def env_ids(path: pathlib.Path) -> list[str]:
    """The entries (env ids) of a config file, in file order."""
    return list(yaml.safe_load(path.read_text()) or {})


def copy_configs(destination: pathlib.Path, overwrite: bool = False) -> list[pathlib.Path]:
    """Copy every config into ``destination`` (created if absent) and return the new files.

    :param destination: the folder to copy into
    :param overwrite: replace files of the same name; otherwise nothing is copied when one exists
    :raises FileExistsError: naming the files that would be replaced
    """
    sources = config_files()
    targets = [destination / source.name for source in sources]
    existing = [str(target) for target in targets if target.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"already there: {', '.join(existing)}; remove them or pass --force to replace them")
    destination.mkdir(parents=True, exist_ok=True)
    for source, target in zip(sources, targets, strict=True):
        shutil.copyfile(source, target)
    return targets


def main(argv: Sequence[str] | None = None) -> None:
    """``list``, ``path`` or ``copy DIR`` the configs."""
    parser = argparse.ArgumentParser(prog="python -m sb3_icopro.configs", description=__doc__.split("\n\n")[0])
    add_version_flag(parser)
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("list", help="each config file and the env ids it has entries for")
    commands.add_parser("path", help="the folder the configs are read from")
    copy = commands.add_parser("copy", help="copy the configs into a folder, to edit them and pass them with -conf")
    copy.add_argument("destination", type=pathlib.Path, help="folder to copy into (created if absent)")
    copy.add_argument("--force", action="store_true", help="replace files of the same name")
    args = parser.parse_args(argv)
    try:
        if args.command == "path":
            print(CONFIG_DIR)
        elif args.command == "list":
            for path in config_files():
                print(f"{path}: {', '.join(env_ids(path))}")
        else:
            for target in copy_configs(args.destination, overwrite=args.force):
                print(target)
    except (FileNotFoundError, FileExistsError) as error:
        sys.exit(f"error: {error}")


if __name__ == "__main__":
    main()
