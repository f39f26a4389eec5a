"""One command-line switch runs every algorithm on the same task, labeler and label budget."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sb3_icopro import PVP, RLIF, DQfD, ICoPro
from sb3_icopro.zoo.experiment import CONFIG_DIR

ENV_ID = "sb3_icopro/CartPoleZeroProxy-v1"
RUN = "sb3_icopro-CartPoleZeroProxy-v1"
SHARED = ["steps_per_iteration:200", "queries_per_iteration:4", "propagation_recent_iterations:5", "max_labels:12"]


@pytest.mark.slow
@pytest.mark.parametrize("algo", [ICoPro, PVP, RLIF, DQfD, None])
def test_every_algorithm_from_the_same_command(tmp_path, algo):
    name = algo.__name__.lower() if algo is not None else "dqn"
    params = SHARED if algo is not None else ["learning_starts:100"]
    command = [sys.executable, "-m", "sb3_icopro.train", "--algo", name, "--env", ENV_ID]
    command += ["-conf", str(CONFIG_DIR / f"{name}.yml"), "-f", "logs", "-n", "800", "--seed", "0", "-params", *params]
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, (result.stdout + result.stderr)[-3000:]
    saved = tmp_path / "logs" / name / f"{RUN}_1" / f"{RUN}.zip"
    assert saved.exists()
    if algo is None:
        return
    model = algo.load(saved)
    assert type(model) is algo
    # The same budget for all: queries stop once 12 labels came from them (the last batch is kept whole).
    assert 12 <= model.n_queried_labels <= 12 + 4 * 10
    assert len(model.labeled_buffer) == model.n_queried_labels
    assert model.iteration == 4
