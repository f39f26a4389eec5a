"""Records the fixtures that pin today's behaviour before query selection (issue 14) changed the code around it.

Run once, at commit 7875b37 (the last commit before ``query_selection``), from a copy of that commit's tree::

    git archive 7875b37 sb3_icopro tests | tar -x -C /tmp/old
    cd /tmp/old && PYTHONPATH=/tmp/old python tests/data/record_selection_fixtures.py tests/data

It writes, into the folder given:

- ``uniform_selection_cartpole.npz``: the (iteration, segment index, env index) of every query of a short ICoPro
  run on CartPole with a zero proxy, and the final parameters of its Q-network, with the torch version that made
  them (tests/test_query_selection.py checks that ``query_selection="uniform"`` gives the same);
- ``label_store_v1.sqlite``: a label store written by that code, schema version 1 (tests/test_store.py checks that
  it still opens, is migrated, and reads back the same answers).

Re-running it at a later commit would record that commit's behaviour, which is not what the fixtures are for.
"""

from __future__ import annotations

import pathlib
import sys

import gymnasium as gym
import numpy as np
import torch as th

from sb3_icopro import ICoPro
from sb3_icopro.envs import ProxyRewardWrapper, zero_reward
from sb3_icopro.labelers import Correction, Labeler, LabelStore, Query

SMALL_ICOPRO = dict(
    steps_per_iteration=200,
    segment_length=10,
    segment_cut="whole",  # whole 10-step segments only, as when the tests and fixtures built on it were written
    queries_per_iteration=4,
    propagation_recent_iterations=5,
    n_steps=3,
    batch_size=32,
    buffer_size=2000,
    finetune_max_epochs=50,
    learning_starts=0,
)


class FlipFirstAction(Labeler):
    """Corrects step 0 of every other segment to the other action, and calls the rest "all good"."""

    def __init__(self) -> None:
        self.keys: list[tuple[int, int, int]] = []

    def label(self, queries):
        self.keys += [(query.iteration, query.segment_index, query.env_index) for query in queries]
        return [Correction({0: 1 - int(query.actions[0])}) if query.segment_index % 2 else Correction() for query in queries]


def uniform_run() -> tuple[np.ndarray, np.ndarray]:
    labeler = FlipFirstAction()
    env = ProxyRewardWrapper(gym.make("CartPole-v1"), zero_reward)
    model = ICoPro("MlpPolicy", env, labeler=labeler, seed=0, **SMALL_ICOPRO)
    model.learn(1000)
    parameters = th.cat([tensor.flatten() for tensor in model.policy.state_dict().values()]).numpy()
    return np.array(labeler.keys, dtype=np.int64), parameters


def store_queries() -> list[Query]:
    rng = np.random.default_rng(7)
    queries = []
    for segment in range(3):
        queries.append(
            Query(
                observations=rng.normal(size=(5, 4)).astype(np.float32),
                actions=rng.integers(0, 2, 5),
                rewards=np.zeros(5),
                infos=[{}] * 5,
                iteration=1,
                segment_index=segment,
                buffer_positions=np.arange(5) + 5 * segment,
            )
        )
    return queries


STORE_ANSWERS = [Correction({2: 1}), Correction(), Correction(skipped=True)]


def main(folder: pathlib.Path) -> None:
    keys, parameters = uniform_run()
    np.savez(folder / "uniform_selection_cartpole.npz", keys=keys, parameters=parameters, torch_version=th.__version__)
    path = folder / "label_store_v1.sqlite"
    path.unlink(missing_ok=True)
    with LabelStore(path, run_id="v1-run") as store:
        store.record(store_queries(), STORE_ANSWERS, labeler_name="scripted")
    print(f"{len(keys)} queries, {len(parameters)} parameters, torch {th.__version__}; store {path}")


if __name__ == "__main__":
    main(pathlib.Path(sys.argv[1]))
