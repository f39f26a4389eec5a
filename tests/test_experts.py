"""Scripted experts: observation decoding, decisions on hand-made states, RAM alignment, short games."""

from __future__ import annotations

import pathlib

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.atari_wrappers import AtariWrapper
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

from sb3_icopro import ICoPro
from sb3_icopro.envs.atari_ram import ACTION_HISTORY_KEY, RAM_HISTORY_KEY, RAM_KEY, AtariRamInfoWrapper
from sb3_icopro.envs.highway import REFERENCE_CONFIG, labeler_config
from sb3_icopro.experts import FreewayExpert, HighwayExpert, KinematicsLayout, PongExpert
from sb3_icopro.experts.highway import FASTER, IDLE, LANE_LEFT, LANE_RIGHT, SLOWER
from sb3_icopro.labelers import Correction, LabelerWrapper, OracleLabeler, Query

highway_env = pytest.importorskip("highway_env")
ale_py = pytest.importorskip("ale_py")
gym.register_envs(ale_py)


# ------------------------------------------------------------------------------------------------------ highway
@pytest.mark.parametrize(("env_id", "config"), [("highway-fast-v0", None), ("highway-v0", REFERENCE_CONFIG)])
def test_highway_observation_is_decoded_in_metres(env_id, config):
    env = gym.make(env_id, config=config) if config else gym.make(env_id)
    expert = HighwayExpert.from_env(env)
    layout = expert.layout
    assert layout.lanes_count == env.unwrapped.config["lanes_count"]
    if config:
        assert len(expert.target_speeds) == 12 and layout.features[-1] == "sin_h"
    observation, _ = env.reset(seed=3)
    for _ in range(3):
        observation, *_ = env.step(1)
    values = layout.decode(observation)
    ego = env.unwrapped.vehicle
    assert values["y"][0] == pytest.approx(ego.position[1], abs=1e-3)
    assert values["vx"][0] == pytest.approx(ego.speed * np.cos(ego.heading), abs=1e-3)
    seen = env.unwrapped.road.close_objects_to(ego, env.unwrapped.PERCEPTION_DISTANCE, count=4, see_behind=False)
    for row, vehicle in enumerate(seen, start=1):
        assert values["x"][row] == pytest.approx(vehicle.position[0] - ego.position[0], abs=1e-2)
        assert values["y"][row] == pytest.approx(vehicle.position[1] - ego.position[1], abs=1e-3)
    assert expert.predict(observation)[0].shape == ()
    assert expert.predict(np.stack([observation] * 3))[0].shape == (3,)


def kinematics(ego_lane: int, ego_speed: float, others: list[tuple[float, int, float]], lanes: int = 3) -> np.ndarray:
    """A normalised highway-fast observation: ego in ``ego_lane``; others as (dx m, lane, speed m/s)."""
    rows = [[1.0, 0.0, 4.0 * ego_lane, ego_speed, 0.0]]
    rows += [[1.0, dx, 4.0 * (lane - ego_lane), speed - ego_speed, 0.0] for dx, lane, speed in others]
    rows += [[0.0] * 5] * (5 - len(rows))
    ranges = [(0, 1), (-200, 200), (-4 * lanes, 4 * lanes), (-80, 80), (-80, 80)]
    array = np.array(rows)
    for column, (low, high) in enumerate(ranges[1:], start=1):
        array[:, column] = np.where(array[:, 0] > 0, 2 * (array[:, column] - low) / (high - low) - 1, 0)
    return array.astype(np.float32)


def test_highway_decisions_on_hand_made_traffic():
    expert = HighwayExpert(layout=KinematicsLayout(lanes_count=3))
    assert expert.act(kinematics(1, 25.0, []), {}) == FASTER
    # A slow car close ahead and a car beside on each side: brake.
    boxed = kinematics(1, 30.0, [(12.0, 1, 20.0), (0.0, 0, 30.0), (0.0, 2, 30.0)])
    assert expert.act(boxed, {}) == SLOWER
    # The same slow car with the right lane free: change lane to the right; only the left one free: left.
    assert expert.act(kinematics(1, 30.0, [(12.0, 1, 20.0), (0.0, 0, 30.0)]), {}) == LANE_RIGHT
    assert expert.act(kinematics(1, 30.0, [(12.0, 1, 20.0), (0.0, 2, 30.0)]), {}) == LANE_LEFT


def test_highway_expert_drives_highway_fast():
    env = gym.make("highway-fast-v0")
    expert = HighwayExpert.from_env(env)
    returns = []
    for seed in range(2):
        observation, info = env.reset(seed=seed)
        done, total = False, 0.0
        while not done:
            observation, reward, terminated, truncated, info = env.step(expert.act(observation, info))
            total, done = total + reward, terminated or truncated
        returns.append(total)
    assert min(returns) > 20  # always IDLE scores about 10.5, always FASTER 6.3 (docs/labelers.md)


# Observations of seeded highway-fast-v0 and reference highway-v0 episodes (make_highway_env(proxy="lane_change"),
# the expert's action with probability 0.85, else a random one) and the actions HighwayExpert.from_config(
# labeler_config(fast)).act took in them before act was split into plan values and a choice.
DECISIONS = pathlib.Path(__file__).parent / "data" / "highway_expert_decisions.npz"


@pytest.mark.parametrize("fast", [True, False])
def test_highway_expert_values_agree_with_its_decisions(fast):
    expert = HighwayExpert.from_config(labeler_config(fast=fast))
    with np.load(DECISIONS) as recorded:
        observations = recorded[f"{'fast' if fast else 'reference'}_observations"]
        decisions = recorded[f"{'fast' if fast else 'reference'}_actions"]
    actions = np.array([expert.act(observation, {}) for observation in observations])
    np.testing.assert_array_equal(actions, decisions)
    values = expert.predict_values(observations)
    assert values.shape == (len(observations), 5) and np.isfinite(values).all()
    assert expert.action_values(observations[0], {}).shape == (5,)
    # act is the argmax of the values, ties (common: e.g. LANE_LEFT in the leftmost lane is IDLE) broken in favour
    # of keeping the lane and speed.
    preference = [IDLE, FASTER, LANE_RIGHT, LANE_LEFT, SLOWER]
    for action, row in zip(actions, values, strict=True):
        best = np.flatnonzero(row >= row.max() - 1e-9)
        assert action == min(best, key=preference.index)
    both_actions, both_values = expert.predict_with_values(observations)
    np.testing.assert_array_equal(both_actions, decisions)
    np.testing.assert_array_equal(both_values, values)


def test_highway_values_on_hand_made_traffic():
    expert = HighwayExpert(layout=KinematicsLayout(lanes_count=3))
    free = expert.action_values(kinematics(1, 25.0, []), {})
    assert free.argmax() == FASTER and np.ptp(free) < 1.0  # on a free road no action costs much
    # Behind a slow car with a car on the left, only LANE_RIGHT avoids a crash: the other actions cost a crash.
    escape = expert.action_values(kinematics(1, 30.0, [(12.0, 1, 20.0), (0.0, 0, 30.0)]), {})
    assert escape.argmax() == LANE_RIGHT
    assert escape[LANE_RIGHT] - np.delete(escape, LANE_RIGHT).max() > expert.crash_penalty
    # In the leftmost lane, LANE_LEFT keeps the lane: the same value as IDLE.
    leftmost = expert.action_values(kinematics(0, 25.0, []), {})
    assert leftmost[LANE_LEFT] == leftmost[IDLE]


# ---------------------------------------------------------------------------------------------------- Atari RAM
def atari(game: str) -> gym.Env:
    return AtariRamInfoWrapper(AtariWrapper(gym.make(f"{game}NoFrameskip-v4"), terminal_on_life_loss=False))


def test_ram_wrapper_history_is_aligned():
    env = atari("Pong")
    _, info = env.reset(seed=0)
    assert (info[RAM_HISTORY_KEY] == info[RAM_KEY]).all() and (info[ACTION_HISTORY_KEY] == -1).all()
    previous = info
    for action in (2, 3, 0, 2, 3):
        _, _, _, _, info = env.step(action)
        assert (info[RAM_KEY] == np.asarray(env.unwrapped.ale.getRAM())).all()
        np.testing.assert_array_equal(info[RAM_HISTORY_KEY][1:], previous[RAM_HISTORY_KEY][:-1])
        assert info[ACTION_HISTORY_KEY][0] == -1 and info[ACTION_HISTORY_KEY][1] == action
        np.testing.assert_array_equal(info[ACTION_HISTORY_KEY][2:], previous[ACTION_HISTORY_KEY][1:-1])
        previous = info
    with pytest.raises(TypeError, match="ALE"):
        AtariRamInfoWrapper(gym.make("CartPole-v1"))


@pytest.mark.parametrize(("game", "expert_class"), [("Pong", PongExpert), ("Freeway", FreewayExpert)])
def test_labeler_role_judges_the_state_the_action_was_taken_in(game, expert_class):
    """As a labeler, the expert gets each step's info beside the observation the action was taken in; it must
    answer what it would have played there."""
    env = atari(game)
    player, labeler = expert_class(role="policy"), expert_class(role="labeler")
    observation, info = env.reset(seed=1)
    rng = np.random.default_rng(0)
    played, judged = [], []
    for _ in range(300):
        action = player.act(observation, info) if rng.random() < 0.7 else int(rng.integers(env.action_space.n))
        played.append(player.act(observation, info))
        observation, _, _, _, info = env.step(action)
        judged.append(labeler.act(None, info))  # type: ignore[arg-type]
    assert played == judged
    with pytest.raises(KeyError, match="AtariRamInfoWrapper"):
        labeler.act(observation, {})


def test_pong_expert_wins_points():
    env = AtariRamInfoWrapper(AtariWrapper(gym.make("PongNoFrameskip-v4"), terminal_on_life_loss=False))
    expert = PongExpert(role="policy")
    observation, info = env.reset(seed=0)
    won = lost = 0
    for _ in range(2500):
        observation, reward, _, _, info = env.step(expert.act(observation, info))
        won, lost = won + (reward > 0), lost + (reward < 0)
    assert won >= 5 and lost <= 1


def test_freeway_expert_beats_always_up():
    env = atari("Freeway")
    expert = FreewayExpert(role="policy")
    scores = {}
    for name in ("expert", "up"):
        observation, info = env.reset(seed=0)
        done, total = False, 0.0
        while not done:
            action = expert.act(observation, info) if name == "expert" else 1
            observation, reward, terminated, truncated, info = env.step(action)
            total, done = total + reward, terminated or truncated
        scores[name] = total
    assert scores["up"] <= 23 and scores["expert"] >= scores["up"] + 5


class CapturingLabeler(LabelerWrapper):
    def __init__(self, base):
        super().__init__(base)
        self.queries: list[Query] = []
        self.answers: list[Correction] = []

    def label(self, queries):
        answers = self.ask_base(queries)
        self.queries += queries
        self.answers += answers
        return answers


def test_oracle_over_pong_expert_in_icopro_queries():
    """Through ICoPro's own queries, each step's info holds the RAM of the state its action was taken in (row 1)
    and the labels are the expert's own play."""
    venv = VecFrameStack(DummyVecEnv([lambda: atari("Pong")]), 4)
    venv.seed(0)
    expert = PongExpert()
    labeler = CapturingLabeler(OracleLabeler(expert, corrections_per_segment=None))
    model = ICoPro(
        "CnnPolicy",
        venv,
        labeler=labeler,
        steps_per_iteration=120,
        segment_length=20,
        queries_per_iteration=3,
        n_steps=1,
        batch_size=16,
        buffer_size=500,
        finetune_max_epochs=1,
        propagation_recent_iterations=1,
        policy_kwargs={"net_arch": [32]},
        seed=0,
    )
    model.learn(120)
    assert len(labeler.queries) == 3
    for query, answer in zip(labeler.queries, labeler.answers, strict=True):
        infos = query.infos
        for step in range(len(query) - 1):
            np.testing.assert_array_equal(infos[step][RAM_HISTORY_KEY][0], infos[step + 1][RAM_HISTORY_KEY][1])
            assert infos[step + 1][ACTION_HISTORY_KEY][1] == query.actions[step + 1]
        wanted = [expert.act(None, info) for info in infos]  # type: ignore[arg-type]
        expected = {step: action for step, action in enumerate(wanted) if action != query.actions[step]}
        assert dict(answer.actions) == expected


def test_a_highway_driver_built_for_another_layout_says_how_to_build_it():
    """``HighwayExpert()`` reads highway-env's default 5 features; the package's envs observe 7: the error names
    ``from_env`` instead of failing inside numpy."""
    expert = HighwayExpert()
    observation = np.zeros((5, 7), dtype=np.float32)  # sb3_icopro/HighwayFastProxy-v0's Kinematics observation
    with pytest.raises(ValueError, match=r"5 vehicles x 5 features \(25 values\), got 35.*from_env"):
        expert.predict(observation)
    with pytest.raises(ValueError, match="from_env"):
        expert.action_values(observation, {})
    layout = KinematicsLayout(features=("presence", "x", "y", "vx", "vy", "cos_h", "sin_h"))
    assert HighwayExpert(layout=layout).predict(np.stack([observation, observation]))[0].shape == (2,)
