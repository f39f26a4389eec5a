"""The package's ids in SubprocVecEnv workers started by spawn or forkserver (issue 32, item 3)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sb3_icopro.envs import importable_id

# Run from ``python -c``, so that the parent's __main__ imports nothing the workers could re-import.
CODE = """
import numpy as np
from stable_baselines3.common.vec_env import SubprocVecEnv
from sb3_icopro.envs import make_vec_env

env = make_vec_env("sb3_icopro/CartPoleZeroProxy-v1", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv,
                   vec_env_kwargs={{"start_method": "{start_method}"}})
env.reset()
_, rewards, _, _ = env.step(np.zeros(2, dtype=np.int64))
env.close()
print("rewards", rewards.tolist())
"""


def test_importable_id_prefixes_only_the_package_ids():
    assert importable_id("sb3_icopro/CartPoleZeroProxy-v1") == "sb3_icopro.envs:sb3_icopro/CartPoleZeroProxy-v1"
    assert importable_id("CartPole-v1") == "CartPole-v1"


@pytest.mark.slow
@pytest.mark.parametrize("start_method", ["spawn", "forkserver"])
def test_make_vec_env_builds_the_package_ids_in_fresh_workers(start_method):
    code = CODE.format(start_method=start_method)
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "rewards [0.0, 0.0]" in result.stdout  # the zero proxy, seen through both workers
