"""The zoo configs: found in a checkout, listed and copied by ``python -m sb3_icopro.configs``, a clear error when absent.

That a wheel carries them, and that an installed package reads them, is tested in tests/test_wheel.py.
"""

from __future__ import annotations

import argparse
import pathlib

import pytest

import sb3_icopro.configs
from sb3_icopro.configs import CONFIG_DIR, config_path, main
from sb3_icopro.zoo.algos import ALGOS
from sb3_icopro.zoo.experiment import ICoProExperimentManager

REPOSITORY_CONFIGS = pathlib.Path(__file__).resolve().parent.parent / "zoo_configs"


def test_a_checkout_reads_the_repository_configs():
    assert CONFIG_DIR == REPOSITORY_CONFIGS
    assert all(config_path(algo) == REPOSITORY_CONFIGS / f"{algo}.yml" for algo in ALGOS)


def test_list_names_each_file_and_its_env_ids(capsys):
    main(["list"])
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines] == [str(path) for path in sorted(REPOSITORY_CONFIGS.glob("*.yml"))]
    icopro = next(line for line in lines if line.startswith(str(REPOSITORY_CONFIGS / "icopro.yml")))
    assert "sb3_icopro/CartPoleZeroProxy-v1" in icopro and "PongNoFrameskip-v4" in icopro


def test_path_prints_the_folder(capsys):
    main(["path"])
    assert capsys.readouterr().out.strip() == str(REPOSITORY_CONFIGS)


def test_copy_writes_the_same_files_and_replaces_only_with_force(tmp_path, capsys):
    destination = tmp_path / "my_configs"
    main(["copy", str(destination)])
    sources = sorted(REPOSITORY_CONFIGS.glob("*.yml"))
    assert capsys.readouterr().out.split() == [str(destination / source.name) for source in sources]
    assert all((destination / source.name).read_bytes() == source.read_bytes() for source in sources)

    (destination / "icopro.yml").write_text("edited: true\n")
    with pytest.raises(SystemExit, match=r"already there: .*icopro.yml.*--force"):
        main(["copy", str(destination)])
    assert (destination / "icopro.yml").read_text() == "edited: true\n"
    main(["copy", str(destination), "--force"])
    assert (destination / "icopro.yml").read_bytes() == (REPOSITORY_CONFIGS / "icopro.yml").read_bytes()


def test_an_unknown_algorithm_names_those_with_a_config():
    names = "dqfd, dqn, icopro, icopro_sac, pvp, pvp_td3, rlif, sac"
    with pytest.raises(FileNotFoundError, match=rf"No zoo config for 'ppo'.*{names}.*-conf"):
        config_path("ppo")


def test_training_without_configs_says_so(tmp_path, monkeypatch):
    monkeypatch.setattr(sb3_icopro.configs, "CONFIG_DIR", tmp_path / "empty")
    env_id = "sb3_icopro/CartPoleZeroProxy-v1"
    with pytest.raises(FileNotFoundError, match=r"No zoo configs in .*empty.*installed without them.*-conf"):
        ICoProExperimentManager(argparse.Namespace(env=env_id, algo="icopro"), "icopro", env_id, str(tmp_path))
