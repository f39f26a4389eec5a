"""The path past one machine: the benchmark's Ray runner (``--ray-address``) on a one-machine Ray instance.

Distributed tuning (several rl-zoo3 workers on one Optuna study) is tested in ``tests/test_cli_optimize.py``.
"""

import csv
import pathlib
import re

import pytest
import ray

from sb3_icopro.benchmark.run import main

SETUP_SCRIPT = pathlib.Path(__file__).resolve().parent.parent / "scripts" / "setup.sh"
# The columns that do not depend on the machine's speed; true_return is compared on its own (each run is seeded).
STABLE_FIELDS = ("task", "algo", "labeler", "budget", "seed", "env_steps", "labels_used", "corrections")
SMOKE = ("--mode", "smoke", "--algos", "icopro", "dqn", "--jobs", "2")


def rows_of(path: pathlib.Path) -> dict[tuple[str, ...], dict[str, str]]:
    with open(path, newline="") as file:
        return {tuple(row[field] for field in STABLE_FIELDS): row for row in csv.DictReader(file)}


def test_setup_script_installs_the_cluster_extra():
    """CI installs with scripts/setup.sh: the Ray test below runs there only if the ``cluster`` extra is in it."""
    install = re.search(r'pip_install -c \S+ -e "\.\[([a-z,]+)\]"', SETUP_SCRIPT.read_text())
    assert install is not None, "setup.sh no longer installs the package with its extras"
    assert "cluster" in install.group(1).split(",")


@pytest.mark.slow
def test_ray_runs_the_same_rows_as_the_process_pool_and_resumes(tmp_path, capsys):
    pool_csv, ray_csv = tmp_path / "pool.csv", tmp_path / "ray.csv"
    main([*SMOKE, "--out", str(pool_csv)])
    main([*SMOKE, "--out", str(ray_csv), "--ray-address", "local"])
    assert not ray.is_initialized(), "the local Ray instance is shut down once the runs are done"
    pool, on_ray = rows_of(pool_csv), rows_of(ray_csv)
    assert set(on_ray) == set(pool) and len(pool) == 4  # two runs, two evaluations each
    for key, row in on_ray.items():
        assert float(row["true_return"]) == pytest.approx(float(pool[key]["true_return"]), abs=1e-3), key
    assert any(int(row["labels_used"]) > 0 for row in pool.values())

    # A second call finds both runs finished, starts no Ray instance and leaves the results as they were.
    before = ray_csv.read_text()
    capsys.readouterr()
    main([*SMOKE, "--out", str(ray_csv), "--ray-address", "local"])
    assert "0 to run" in capsys.readouterr().out
    assert ray_csv.read_text() == before
