"""Corrections for Box action spaces: validation, the oracle's choice of step, noise, and the two continuous tasks."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import sb3_icopro.envs  # noqa: F401  (registers the ids)
from sb3_icopro.envs import make_highway_continuous_env, make_pendulum_spin_proxy
from sb3_icopro.envs.highway import labeler_config
from sb3_icopro.experts import HighwayContinuousExpert, PendulumExpert
from sb3_icopro.labelers import Correction, InvalidCorrectionError, NoisyLabeler, OracleLabeler, Query, validate_corrections

BOX = spaces.Box(low=np.array([-2.0, -1.0]), high=np.array([2.0, 1.0]), dtype=np.float32)


def box_query(actions: np.ndarray, observations: np.ndarray | None = None, segment_index: int = 0) -> Query:
    n = len(actions)
    return Query(
        observations=np.zeros((n, 3), np.float32) if observations is None else observations,
        actions=np.asarray(actions, dtype=np.float32),
        rewards=np.zeros(n),
        infos=[{}] * n,
        iteration=1,
        segment_index=segment_index,
        buffer_positions=np.arange(n),
    )


# ------------------------------------------------------------------------------------------------ validation
def test_action_vectors_within_the_box_are_valid():
    query = box_query(np.zeros((4, 2)))
    good = [Correction({0: np.array([2.0, -1.0]), 3: np.array([0.5, 0.25], np.float32)}), Correction()]
    validate_corrections([query, query], good, BOX)
    validate_corrections([query], [Correction({1: [1, 0]})], BOX)  # any array of numbers


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.array([0.0, 1.5]), r"step 2: action element 1 = 1.5 is outside the action space's bounds \[-1, 1\]"),
        (np.array([-2.5, 0.0]), r"step 2: action element 0 = -2.5 is outside .* \[-2, 2\]"),
        (np.array([np.nan, 0.0]), r"step 2: action element 0 is nan, not a finite number"),
        (np.array([0.0, np.inf]), r"step 2: action element 1 is inf"),
        (np.array([0.0]), r"step 2: action of shape \(1,\), the action space's is \(2,\)"),
        (np.zeros((1, 2)), r"step 2: action of shape \(1, 2\)"),
        (1, r"step 2: action of shape \(\)"),
        (np.array(["a", "b"]), r"step 2: action .* is not an array of numbers"),
    ],
)
def test_a_bad_action_vector_is_refused_naming_query_step_and_element(action, message):
    query = box_query(np.zeros((4, 2)))
    with pytest.raises(InvalidCorrectionError, match=r"query \(iteration 1, segment 0\), " + message):
        validate_corrections([query], [Correction({2: action})], BOX)


def test_the_discrete_path_is_unchanged_and_other_spaces_are_refused():
    query = Query(np.zeros((3, 4)), np.zeros(3, np.int64), np.zeros(3), [{}] * 3, 1, 0, np.arange(3))
    for space in (spaces.Discrete(2), 2):
        validate_corrections([query], [Correction({0: 1})], space)
    validate_corrections([query], [Correction({0: 1})], n_actions=2)
    with pytest.raises(InvalidCorrectionError, match=r"step 0: action 2 is outside the action space \(0..1\)"):
        validate_corrections([query], [Correction({0: 2})], spaces.Discrete(2))
    with pytest.raises(InvalidCorrectionError, match="is not an integer"):
        validate_corrections([query], [Correction({0: np.array([1.0])})], 2)
    with pytest.raises(TypeError, match="Discrete and Box"):
        validate_corrections([query], [Correction()], spaces.MultiDiscrete([2, 2]))
    with pytest.raises(TypeError, match="exactly one"):
        validate_corrections([query], [Correction()])


def test_corrections_with_vectors_compare_by_value():
    assert Correction({1: np.array([0.5, 1.0])}) == Correction({1: np.array([0.5, 1.0], np.float32)})
    assert Correction({1: np.array([0.5, 1.0])}) != Correction({1: np.array([0.5, 0.0])})
    assert Correction({1: np.array([0.5, 1.0])}) != Correction({2: np.array([0.5, 1.0])})
    assert Correction({0: 1}) == Correction({0: 1}) and Correction() != Correction(skipped=True)


# ------------------------------------------------------------------------------------------- oracle and noise
def pendulum_segment(length: int = 10, seed: int = 0) -> np.ndarray:
    env = make_pendulum_spin_proxy()
    observation, _ = env.reset(seed=seed)
    observations = []
    for _ in range(length):
        observations.append(observation)
        observation, *_ = env.step(env.action_space.sample())
    return np.array(observations, dtype=np.float32)


def test_oracle_corrects_the_step_of_largest_disagreement_beyond_tolerance():
    expert = PendulumExpert()
    observations = pendulum_segment()
    own, _ = expert.predict(observations)
    assert own.shape == (10, 1) and own.dtype == np.float32
    labeler = OracleLabeler(expert)
    # The agent acts as the expert, within tolerance: all good.
    near = np.clip(own + 0.2, -2, 2)
    assert labeler.label([box_query(near, observations)]) == [Correction()]
    # Off by 0.5 at step 3 and by 1.5 at step 7: step 7 is corrected, with the expert's action.
    actions = own.copy()
    actions[3] = np.clip(own[3] + 0.5, -2, 2) if own[3] < 1.5 else own[3] - 0.5
    actions[7] = own[7] - 1.5 if own[7] > 0 else own[7] + 1.5
    query = box_query(actions, observations)
    (correction,) = labeler.label([query])
    assert list(correction.actions) == [7]
    np.testing.assert_array_equal(correction.actions[7], own[7])
    validate_corrections([query], [correction], make_pendulum_spin_proxy().action_space)
    preferred = labeler.preferred_actions(query)
    np.testing.assert_array_equal(preferred[[3, 7]], own[[3, 7]])
    np.testing.assert_array_equal(np.delete(preferred, [3, 7], axis=0), np.delete(actions, [3, 7], axis=0))
    # Up to 3 per segment, earliest first.
    (earliest,) = OracleLabeler(expert, corrections_per_segment=3, correct_by="earliest").label([query])
    assert list(earliest.actions) == [3, 7]


def test_oracle_needs_a_tolerance_for_action_vectors():
    class Plain:
        def predict(self, observation, state=None, episode_start=None, deterministic=False):
            return np.zeros((len(observation), 2), np.float32), None

    query = box_query(np.ones((3, 2)))
    with pytest.raises(ValueError, match="needs a tolerance"):
        OracleLabeler(Plain()).label([query])
    (correction,) = OracleLabeler(Plain(), tolerance=[0.5, 2.0]).label([query])
    assert list(correction.actions) == [0]
    with pytest.raises(ValueError, match="tolerance must be > 0"):
        OracleLabeler(Plain(), tolerance=0.0)


def test_noisy_labeler_draws_random_vectors_from_the_box():
    class Always(OracleLabeler):
        def label(self, queries):
            return [Correction({0: np.array([1.0, 0.5], np.float32)}) for _ in queries]

    queries = [box_query(np.zeros((2, 2)), segment_index=i) for i in range(2000)]
    noisy = NoisyLabeler(Always(PendulumExpert()), 0.3, seed=0, action_space=BOX)
    answers = noisy.label(queries)
    validate_corrections(queries, answers, BOX)
    replaced = [not np.array_equal(answer.actions[0], [1.0, 0.5]) for answer in answers]
    assert abs(np.mean(replaced) - 0.3) < 0.03 and noisy.n_replaced == sum(replaced)
    drawn = np.array([answer.actions[0] for answer, r in zip(answers, replaced, strict=True) if r])
    assert drawn.dtype == np.float32 and drawn.min(axis=0) == pytest.approx([-2, -1], abs=0.05)
    assert drawn.max(axis=0) == pytest.approx([2, 1], abs=0.05)
    with pytest.raises(ValueError, match="bounded Box"):
        NoisyLabeler(Always(PendulumExpert()), 0.3, action_space=spaces.Box(-np.inf, np.inf, (2,)))


# ------------------------------------------------------------------------------------------------------ tasks
def run(env: gym.Env, policy, seed: int, max_steps: int | None = None) -> tuple[dict, int]:
    observation, info = env.reset(seed=seed)
    steps, done = 0, False
    while not done and (max_steps is None or steps < max_steps):
        observation, _, terminated, truncated, info = env.step(policy(observation, info))
        steps, done = steps + 1, terminated or truncated
    return info, steps


def test_pendulum_spin_proxy_rewards_speed_and_the_expert_balances():
    env = gym.make("sb3_icopro/PendulumSpinProxy-v1")
    assert env.action_space == spaces.Box(-2.0, 2.0, (1,), np.float32)
    env.reset(seed=0)
    _, proxy, _, _, info = env.step(np.array([1.0], np.float32))
    assert proxy == pytest.approx(abs(env.unwrapped.state[1]) / 8) and info["true_reward"] <= 0
    expert = PendulumExpert()
    info, steps = run(env, expert.act, seed=1)
    assert steps == 200 and info["true_episode_return"] > -300
    _, theta_dot = env.unwrapped.state
    assert abs(theta_dot) < 0.5  # balanced at the top, not spinning


def test_highway_continuous_env_and_expert():
    env = gym.make("sb3_icopro/HighwayContinuousProxy-v0")
    assert env.action_space == spaces.Box(-1.0, 1.0, (2,), np.float32) and env.observation_space.shape == (35,)
    expert = HighwayContinuousExpert.from_config(labeler_config(fast=True))
    assert expert.planner.layout.lanes_count == 3 and tuple(expert.acceleration_range) == (-5.0, 5.0)
    info, steps = run(env, expert.act, seed=0, max_steps=40)
    assert steps == 40 and not info["crashed"] and env.unwrapped.vehicle.on_road
    features = info["reward_features"]
    assert set(features) >= {"lane_change", "right_lane", "high_speed"} and features["lane_change"] in (0.0, 1.0)
    actions, _ = expert.predict(np.zeros((3, 35), np.float32))
    assert actions.shape == (3, 2) and np.all(np.abs(actions) <= 1)


def test_highway_continuous_lane_change_counts_crossed_lanes():
    env = make_highway_continuous_env()
    env.reset(seed=0)
    lanes = [env.unwrapped.vehicle.lane_index[2]]
    towards_middle = 1.0 if lanes[0] == 0 else -1.0  # steering > 0 turns towards higher lane indices
    changes = 0.0
    for step in range(20):  # steer towards the middle for a second, then straighten up
        steering = 0.15 * towards_middle if step < 5 else -0.15 * towards_middle if step < 10 else 0.0
        _, _, terminated, _, info = env.step(np.array([0.0, steering], np.float32))
        changes += info["reward_features"]["lane_change"]
        lanes.append(env.unwrapped.vehicle.lane_index[2])
        if terminated:
            break
    assert changes == sum(a != b for a, b in itertools.pairwise(lanes)) >= 1


def test_the_continuous_labelers_build_from_yaml_specs():
    """As a zoo entry's ``labeler`` describes them: the expert, and the noisy one drawing from the env's Box."""
    import yaml

    from sb3_icopro.zoo.specs import build_from_spec

    specs = yaml.safe_load(
        """
        pendulum:
          class: sb3_icopro.labelers.NoisyLabeler
          kwargs:
            base: {class: sb3_icopro.labelers.OracleLabeler, kwargs: {model: {class: sb3_icopro.experts.PendulumExpert}}}
            random_action_prob: 0.3
            seed: 0
            action_space: {class: gymnasium.spaces.Box, kwargs: {low: -2.0, high: 2.0, shape: [1]}}
        highway:
          class: sb3_icopro.labelers.OracleLabeler
          kwargs:
            model:
              class: sb3_icopro.experts.HighwayContinuousExpert
              method: from_config
              kwargs:
                config: {class: sb3_icopro.envs.highway.labeler_config, kwargs: {fast: true}}
        """
    )
    pendulum, highway = build_from_spec(specs["pendulum"]), build_from_spec(specs["highway"])
    assert isinstance(pendulum, NoisyLabeler) and pendulum.action_space == make_pendulum_spin_proxy().action_space
    (answer,) = pendulum.label([box_query(np.full((10, 1), 2.0), pendulum_segment())])
    validate_corrections([box_query(np.full((10, 1), 2.0))], [answer], pendulum.action_space)
    assert isinstance(highway.model, HighwayContinuousExpert)
    np.testing.assert_array_equal(highway.model.action_tolerance, [0.3, 0.1])


def test_highway_continuous_lane_offsets_are_the_ego_lane_coordinates_and_leave_the_expert_unchanged():
    plain, offsets = make_highway_continuous_env(), make_highway_continuous_env(lane_offsets=True)
    assert offsets.observation_space.shape == (45,)  # 5 vehicles x 9 features
    expert = HighwayContinuousExpert.from_config(labeler_config(fast=True))
    expert_offsets = HighwayContinuousExpert.from_config(labeler_config(fast=True, lane_offsets=True))
    obs, info = plain.reset(seed=1)
    obs_offsets, info_offsets = offsets.reset(seed=1)
    largest_offset = 0.0
    for step in range(12):  # the expert's action with a push to one side for 3 steps, so the car leaves the centre
        rows = obs_offsets.reshape(5, 9)
        largest_offset = max(largest_offset, abs(float(rows[0, 7])))
        np.testing.assert_allclose(rows[:, :7].ravel(), obs, atol=1e-6)  # the same 7 features first
        vehicle = offsets.unwrapped.vehicle
        _, lateral = vehicle.lane.local_coordinates(vehicle.position)
        assert rows[0, 7] == pytest.approx(lateral, abs=1e-5)  # lat_off, in metres
        action = expert.act(obs, info)
        np.testing.assert_allclose(expert_offsets.act(obs_offsets, info_offsets), action, atol=1e-6)
        action = action + np.array([0.0, 0.1 if step < 3 else 0.0], np.float32)
        obs, *_, info = plain.step(action)
        obs_offsets, *_, info_offsets = offsets.step(action)
    assert largest_offset > 0.1  # metres: the push moved it off the centre line, and lat_off followed


def test_highway_continuous_expert_gains_set_how_sharply_it_steers():
    """Off the lane's centre, lower gains steer back more gently; the defaults are highway-env's controller's."""

    from sb3_icopro.experts.highway_continuous import KP_HEADING, KP_LATERAL

    config = labeler_config(fast=True)
    sharp = HighwayContinuousExpert.from_config(config)
    gentle = HighwayContinuousExpert.from_config(config, lateral_gain=KP_LATERAL / 2, heading_gain=KP_HEADING / 2)
    assert (sharp.lateral_gain, sharp.heading_gain) == (KP_LATERAL, KP_HEADING)
    env = make_highway_continuous_env()
    obs, _ = env.reset(seed=0)
    for _ in range(3):  # a push to one side, so the car leaves its lane's centre
        obs, *_ = env.step(np.array([0.0, 0.1], np.float32))
    lane = current_lane_of(sharp, obs)
    sharp_steer = sharp.control(obs, lane, 25.0)[1]
    gentle_steer = gentle.control(obs, lane, 25.0)[1]
    assert np.sign(gentle_steer) == np.sign(sharp_steer) and 0 < abs(gentle_steer) < abs(sharp_steer)
    # The benchmark's experts take the same settings (bc_ceiling.py's --expert-settings).
    from sb3_icopro.benchmark.tasks import TASKS

    built = TASKS["highway-continuous"].make_expert("policy", lateral_gain=0.5)
    assert built.lateral_gain == 0.5 and built.heading_gain == KP_HEADING


def current_lane_of(expert, observation):
    """The lane index the expert's planner sees the ego car in."""
    from sb3_icopro.experts.highway import current_lane

    car = expert._ego(observation)
    return current_lane(car["y"], car["vy"], expert.planner.layout.lanes_count)


def test_highway_planner_lane_with_and_without_anticipation():
    """Off its lane's centre and moving sideways, the car is in the lane it heads to, unless the expert is told to
    plan from the nearest lane (the lead that its labels flip between two lanes on a drifting car's states)."""
    config = labeler_config(fast=True)
    anticipating = HighwayContinuousExpert.from_config(config)
    nearest = HighwayContinuousExpert.from_config(config, anticipate_lane_change=False)
    assert anticipating.planner.anticipate_lane_change and not nearest.planner.anticipate_lane_change
    # 0.5 m right of lane 1's centre (4 m): drifting right at 0.5 m/s it heads to lane 2; held still it is in lane 1
    assert anticipating.planner.lane_of(4.5, 0.5) == 2 and anticipating.planner.lane_of(4.5, 0.0) == 1
    assert nearest.planner.lane_of(4.5, 0.5) == 1 and nearest.planner.lane_of(5.9, -3.0) == 1
    assert nearest.planner.lane_of(-3.0, 0.0) == 0 and nearest.planner.lane_of(20.0, 0.0) == 2  # clipped to the road


def test_highway_continuous_expert_steering_inputs_are_what_it_steers_back_from():
    """steering_inputs gives the offset from the target lane and the heading; the steering opposes both."""
    expert = HighwayContinuousExpert.from_config(labeler_config(fast=True))
    env = make_highway_continuous_env()
    obs, info = env.reset(seed=0)
    for _ in range(3):  # a push to one side
        obs, *_, info = env.step(np.array([0.0, 0.1], np.float32))
    offset, heading = expert.steering_inputs(obs, info)
    target_lane, target_speed = expert.targets(obs, info)
    car = expert._ego(obs)
    assert offset == pytest.approx(car["y"] - 4.0 * target_lane) and heading == pytest.approx(car["heading"])
    assert abs(heading) > 0.01  # the push turned the car
    steering = expert.control(obs, target_lane, target_speed)[1]
    assert np.sign(steering) == -np.sign(offset + 15 * heading)  # back towards the lane's centre line
