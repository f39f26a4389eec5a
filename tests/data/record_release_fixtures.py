"""Records ``release_0_1/``: models and a label store saved by sb3-icopro 0.1.0 before issue 27 reshaped the core.

Run once, at the commit that added this file, from the repository root::

    .venv/bin/python tests/data/record_release_fixtures.py tests/data/release_0_1

It saves each algorithm of the package after a short run (with its labels), the label store that ICoPro's run wrote,
and ``expected.npz``: each model's outputs on fixed observations and its label counts. tests/test_release_compat.py
checks that the current code loads every file, predicts the same and trains on.
"""

from __future__ import annotations

import pathlib
import sys

import gymnasium as gym
import numpy as np
import torch as th

from sb3_icopro import PVP, PVPTD3, RLIF, DQfD, ICoPro, ICoProSAC, OracleLabeler
from sb3_icopro.envs import ProxyRewardWrapper, zero_reward
from sb3_icopro.experts import CartPoleExpert, PendulumExpert
from sb3_icopro.labelers import LabelStore

DISCRETE = dict(
    steps_per_iteration=200,
    segment_length=10,
    queries_per_iteration=4,
    propagation_recent_iterations=5,
    n_steps=3,
    batch_size=32,
    buffer_size=2000,
    learning_starts=0,
    policy_kwargs={"net_arch": [32, 32]},
)
CONTINUOUS = dict(
    steps_per_iteration=200,
    segment_length=10,
    queries_per_iteration=4,
    propagation_recent_iterations=5,
    batch_size=32,
    buffer_size=2000,
    learning_starts=0,
    policy_kwargs={"net_arch": [32, 32]},
)
CARTPOLE_OBS = np.random.default_rng(1).uniform(-0.2, 0.2, (16, 4)).astype(np.float32)
PENDULUM_OBS = np.random.default_rng(2).uniform(-1.0, 1.0, (16, 3)).astype(np.float32)


def cartpole() -> gym.Env:
    return ProxyRewardWrapper(gym.make("CartPole-v1"), zero_reward)


def pendulum() -> gym.Env:
    return ProxyRewardWrapper(gym.make("Pendulum-v1"), zero_reward)


def outputs(model) -> np.ndarray:
    """Q-values (DQN family) or deterministic actions (actor-critic family) on the fixed observations."""
    if isinstance(model, ICoProSAC | PVPTD3):
        return model.predict(PENDULUM_OBS, deterministic=True)[0]
    with th.no_grad():
        return model.q_net(th.as_tensor(CARTPOLE_OBS)).numpy()


def main(folder: pathlib.Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    expected: dict[str, np.ndarray] = {}
    store_path = folder / "labels.sqlite"
    store_path.unlink(missing_ok=True)
    with LabelStore(store_path, run_id="icopro-release-0.1") as store:
        runs = [
            ("icopro", ICoPro, cartpole, dict(DISCRETE, finetune_max_epochs=20, label_store=store)),
            ("pvp", PVP, cartpole, DISCRETE),
            ("rlif", RLIF, cartpole, dict(DISCRETE, n_steps=1)),
            ("dqfd", DQfD, cartpole, DISCRETE),
            ("icopro_sac", ICoProSAC, pendulum, dict(CONTINUOUS, finetune_max_epochs=20)),
            ("pvp_td3", PVPTD3, pendulum, CONTINUOUS),
        ]
        for name, cls, make_env, kwargs in runs:
            expert = PendulumExpert() if make_env is pendulum else CartPoleExpert()
            labeler = OracleLabeler(expert, corrections_per_segment=1)
            kwargs = dict(kwargs, policy_kwargs=dict(kwargs["policy_kwargs"]))  # SB3 adds keys to the dict it is given
            model = cls("MlpPolicy", make_env(), labeler=labeler, seed=0, **kwargs)
            model.learn(400)
            model.save(folder / f"{name}.zip")
            expected[f"{name}_outputs"] = outputs(model)
            expected[f"{name}_n_labels"] = np.array(len(model.labeled_buffer))
            expected[f"{name}_n_corrections"] = np.array(model.labeled_buffer.n_corrections)
            expected[f"{name}_label_actions"] = model.labeled_buffer.actions[: len(model.labeled_buffer)]
            print(f"{name}: {len(model.labeled_buffer)} labels")
        expected["store_n_labels"] = np.array(len(store))
        expected["store_n_answers"] = np.array(store.n_answers())
    np.savez(folder / "expected.npz", **expected)
    print(f"wrote {folder}")


if __name__ == "__main__":
    main(pathlib.Path(sys.argv[1]))
