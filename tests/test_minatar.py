"""MinAtar as a task family: ids and proxies (true return kept), the network, the experts' decisions on constructed
grids, frames for the page, and ICoPro getting labels while a new agent's episodes are shorter than a segment."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv

pytest.importorskip("minatar")

from sb3_icopro import ICoPro, OracleLabeler
from sb3_icopro.common.minatar_policies import DuelingMinAtarCnnPolicy, MinAtarCnnPolicy
from sb3_icopro.common.policies import DuelingQNetwork
from sb3_icopro.common.torch_layers import MinAtarCNN
from sb3_icopro.envs.minatar import GAMES, HIT_KEY, PALETTE, MinAtarEnv, make_minatar_env, render_grid
from sb3_icopro.experts import (
    MINATAR_EXPERTS,
    AsterixExpert,
    BreakoutExpert,
    MinAtarFreewayExpert,
    SeaquestExpert,
    SpaceInvadersExpert,
)
from sb3_icopro.labelers import Correction, Labeler, LabelStore, NoisyLabeler, Query
from sb3_icopro.web.batch import PendingBatch
from sb3_icopro.web.frames import encode_png

ACTIONS = {
    "asterix": ["NOOP", "LEFT", "UP", "RIGHT", "DOWN"],
    "breakout": ["NOOP", "LEFT", "RIGHT"],
    "freeway": ["NOOP", "UP", "DOWN"],
    "seaquest": ["NOOP", "LEFT", "UP", "RIGHT", "DOWN", "FIRE"],
    "space_invaders": ["NOOP", "LEFT", "RIGHT", "FIRE"],
}
CHANNELS = {"asterix": 4, "breakout": 4, "freeway": 7, "seaquest": 10, "space_invaders": 6}


def game_env(game: str, **kwargs) -> MinAtarEnv:
    env = MinAtarEnv(game, sticky_action_prob=0.0, **kwargs)
    env.reset(seed=0)
    return env


# ------------------------------------------------------------------------------------------------ ids and proxies
@pytest.mark.parametrize("game", sorted(GAMES))
def test_each_game_has_an_id_whose_true_return_is_the_score(game):
    env = gym.make(f"sb3_icopro/MinAtar{GAMES[game]}Proxy-v1")
    assert env.observation_space == gym.spaces.Box(0, 1, (CHANNELS[game], 10, 10), np.uint8)
    assert env.unwrapped.get_action_meanings() == ACTIONS[game]
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    true_total = proxy_total = 0.0
    for _ in range(3000):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        true_total += info["true_reward"]
        proxy_total += float(reward)
        assert float(reward) == np.sign(info["true_reward"])  # the default proxy: the sign-clipped score
        if terminated or truncated:
            assert info["true_episode_return"] == true_total and info["proxy_episode_return"] == proxy_total
            break
    else:
        pytest.fail("no episode ended within 3000 steps")


def test_seaquest_score_proxy_clips_the_surfacing_bonus():
    env = make_minatar_env("seaquest", sticky_action_prob=0.0)
    env.reset(seed=0)
    game = env.unwrapped.game.env
    game.sub_y, game.surface, game.diver_count = 1, False, 6  # six divers aboard, one row below the surface
    _, reward, _, _, info = env.step(2)  # UP
    assert info["true_reward"] == 10 and reward == 1.0


def test_freeway_no_hit_proxy_punishes_a_car_and_pays_nothing_for_crossing():
    env = make_minatar_env("freeway", proxy="no_hit", sticky_action_prob=0.0)
    env.reset(seed=0)
    game = env.unwrapped.game.env
    # A car of the chicken's lane stands in its column: the chicken goes back to the bottom.
    game.pos, game.move_timer = 5, 1
    game.cars[4][0:2] = [4, 5]
    _, reward, terminated, _, info = env.step(0)
    assert info[HIT_KEY] and reward == -1.0 and info["true_reward"] == 0.0 and not terminated
    assert game.pos == 9
    # Crossing scores 1 but the proxy pays nothing.
    game.pos, game.move_timer = 1, 0
    _, reward, _, _, info = env.step(1)  # UP
    assert info["true_reward"] == 1.0 and reward == 0.0 and not info[HIT_KEY]


def test_the_no_hit_optimum_never_crosses():
    env = make_minatar_env("freeway", proxy="no_hit")
    env.reset(seed=0)
    done = False
    while not done:
        _, reward, terminated, truncated, info = env.step(0)
        assert reward == 0.0
        done = terminated or truncated
    assert info["true_episode_return"] == 0.0 and info["proxy_episode_return"] == 0.0


def test_asterix_survival_proxy_pays_each_step_alive_and_nothing_for_gold():
    env = make_minatar_env("asterix", proxy="survival", sticky_action_prob=0.0)
    env.reset(seed=0)
    game = env.unwrapped.game.env
    game.entities[4] = [game.player_x + 1, game.player_y, False, True]  # gold just right of the player
    _, reward, terminated, _, info = env.step(3)  # RIGHT: take it
    assert info["true_reward"] == 1.0 and reward == 1.0 and not terminated
    game.entities[4] = [game.player_x + 1, game.player_y, False, False]  # an enemy there
    _, reward, terminated, _, info = env.step(3)
    assert terminated and reward == 0.0 and info["true_reward"] == 0.0


def test_freeway_clock_truncates_and_the_time_limit_applies_to_every_game():
    env = game_env("freeway")
    env.game.env.terminate_timer = 0
    _, _, terminated, truncated, _ = env.step(0)
    assert truncated and not terminated
    env = game_env("freeway", max_episode_steps=3)
    assert [env.step(0)[2:4] for _ in range(3)] == [(False, False), (False, False), (False, True)]


def test_unknown_games_and_proxies_are_refused_by_name():
    with pytest.raises(ValueError, match="no game 'pacman'"):
        make_minatar_env("pacman")
    with pytest.raises(ValueError, match=r"has no proxy 'survival'.*'score'"):
        make_minatar_env("breakout", proxy="survival")
    with pytest.raises(ValueError, match="max_episode_steps"):
        MinAtarEnv("breakout", max_episode_steps=0)


# ------------------------------------------------------------------------------------------------------- network
def test_minatar_cnn_is_one_3x3_convolution_and_a_128_unit_layer():
    space = gym.spaces.Box(0, 1, (4, 10, 10), np.uint8)
    extractor = MinAtarCNN(space)
    conv, linear = extractor.cnn[0], extractor.linear[0]
    assert (conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride) == (4, 16, (3, 3), (1, 1))
    assert (linear.in_features, linear.out_features) == (16 * 8 * 8, 128)
    assert extractor(th.as_tensor(np.stack([space.sample()] * 2))).shape == (2, 128)
    with pytest.raises(TypeError, match="channel-first"):
        MinAtarCNN(gym.spaces.Box(0, 1, (400,), np.uint8))


def test_minatar_policies_put_the_q_values_straight_on_the_features():
    env = make_minatar_env("space_invaders")
    plain = ICoPro("MinAtarCnnPolicy", env, learning_starts=0)
    assert isinstance(plain.policy, MinAtarCnnPolicy)
    layers = [module for module in plain.q_net.q_net.modules() if isinstance(module, th.nn.Linear)]
    assert [(layer.in_features, layer.out_features) for layer in layers] == [(128, 4)]
    dueling = ICoPro("DuelingMinAtarCnnPolicy", env, learning_starts=0)
    assert isinstance(dueling.policy, DuelingMinAtarCnnPolicy) and isinstance(dueling.q_net, DuelingQNetwork)
    obs, _ = env.reset(seed=0)
    assert dueling.q_net(th.as_tensor(obs[None])).shape == (1, 4)


def test_a_minatar_model_saves_and_loads(tmp_path):
    env = make_minatar_env("breakout")
    model = ICoPro("DuelingMinAtarCnnPolicy", env, learning_starts=0, seed=0)
    model.save(tmp_path / "model.zip")
    loaded = ICoPro.load(tmp_path / "model.zip", env=env)
    obs = np.stack([env.observation_space.sample() for _ in range(8)])
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


# ------------------------------------------------------------------------------------------------------- experts
def decide(expert, env: MinAtarEnv) -> tuple[int, np.ndarray]:
    return expert.act_with_values(env.observation(), {})


def test_breakout_expert_moves_under_the_falling_ball():
    env = game_env("breakout")
    game = env.game.env
    # The ball at (row 6, column 2) came from (5, 3): it falls to the left and lands in 3 steps near column 0.
    game.ball_x, game.ball_y, game.last_x, game.last_y, game.ball_dir, game.pos = 2, 6, 3, 5, 3, 2
    action, values = decide(BreakoutExpert(), env)
    assert env.action_names[action] == "LEFT"
    assert values[2] < values[0] < values[1] == 0  # RIGHT loses the ball by more moves than NOOP
    game.pos = 0  # already there: no action loses it, staying is best
    action, values = decide(BreakoutExpert(), env)
    assert env.action_names[action] in ("NOOP", "LEFT") and values.min() > -1


def test_freeway_expert_waits_for_the_car_above_and_steps_back_from_its_own():
    env = game_env("freeway")
    game = env.game.env
    expert = MinAtarFreewayExpert()
    for car in game.cars:
        car[0:4] = [0, car[1], 5, 5]  # every car at column 0, speed 5, driving right: far from column 4
    game.pos = 6
    assert env.action_names[decide(expert, env)[0]] == "UP"
    game.cars[4][0:4] = [3, 5, 1, 1]  # lane 5 (above): a fast car one column left of the chicken's, driving right
    action, values = decide(expert, env)
    assert env.action_names[action] != "UP" and values[1] < -1
    game.cars[5][0:4] = [3, 6, 1, 1]  # its own lane 6: a car about to reach column 4
    assert env.action_names[decide(expert, env)[0]] == "DOWN"


def test_space_invaders_expert_dodges_and_fires_up_a_column_of_aliens():
    env = game_env("space_invaders")
    game = env.game.env
    game.pos = 4  # under the block of aliens (columns 2-7)
    assert env.action_names[decide(SpaceInvadersExpert(), env)[0]] == "FIRE"
    game.e_bullet_map[8, 4] = 1  # a bullet that lands on the cannon next step
    action, values = decide(SpaceInvadersExpert(), env)
    assert env.action_names[action] in ("LEFT", "RIGHT") and values[0] < -50 and values[3] < -50


def test_asterix_expert_fetches_gold_and_keeps_off_an_enemy_path():
    env = game_env("asterix")
    game = env.game.env
    game.player_x, game.player_y = 5, 5
    game.entities = [None] * 8
    game.entities[4] = [2, 5, True, True]  # gold in the player's row, to its left, drifting right
    assert env.action_names[decide(AsterixExpert(), env)[0]] == "LEFT"
    game.entities[4] = [7, 5, False, False]  # an enemy two cells right, coming left
    action, values = decide(AsterixExpert(), env)
    assert env.action_names[action] in ("UP", "DOWN", "LEFT") and values[3] < -50
    # Without seek_gold the gold does not pull it: with no enemy about, every move is as good.
    game.entities[4] = [2, 5, True, True]
    assert np.all(decide(AsterixExpert(seek_gold=False), env)[1] == 0)


def test_seaquest_expert_fires_ahead_surfaces_with_a_diver_and_never_without():
    env = game_env("seaquest")
    game = env.game.env
    game.sub_x, game.sub_y, game.sub_or = 5, 4, True
    game.e_fish = [[8, 4, False, 5]]  # a fish ahead in its row, coming left
    assert env.action_names[decide(SeaquestExpert(), env)[0]] == "FIRE"
    game.e_fish, game.oxygen, game.diver_count = [], 40, 1  # 2 tenths of air, one diver aboard
    assert env.action_names[decide(SeaquestExpert(), env)[0]] == "UP"
    game.sub_y, game.diver_count, game.oxygen = 1, 0, 150  # no diver: rising to the surface would end the game
    action, values = decide(SeaquestExpert(), env)
    assert env.action_names[action] != "UP" and values[2] < -50


@pytest.mark.parametrize("game", sorted(GAMES))
def test_experts_predict_one_state_or_a_batch(game):
    env = game_env(game)
    expert = MINATAR_EXPERTS[game]()
    obs = env.observation()
    action, _ = expert.predict(obs)
    assert np.ndim(action) == 0 and 0 <= action < env.action_space.n
    actions, values = expert.predict_with_values(np.stack([obs, obs, obs]))
    assert actions.shape == (3,) and values is not None and values.shape == (3, env.action_space.n)
    assert np.all(values.max(axis=1) == 0) and np.all(values[np.arange(3), actions] == 0)
    with pytest.raises(ValueError, match="MinAtar grid"):
        expert.act(np.zeros((3, 10, 10)), {})


# --------------------------------------------------------------------------------------------- frames and labels
def test_render_draws_each_channel_in_its_colour():
    env = game_env("breakout", cell_pixels=4)
    frame = env.render()
    assert frame.shape == (40, 40, 3) and frame.dtype == np.uint8
    paddle_cell = frame[9 * 4 : 10 * 4, 4 * 4 : 5 * 4]  # the paddle starts at column 4 of the bottom row
    assert (paddle_cell == PALETTE[0]).all()
    assert (frame[5 * 4 : 6 * 4, 5 * 4 : 6 * 4] == 0).all()  # an empty cell is black
    assert (frame[1 * 4 : 2 * 4, 0:4] == PALETTE[3]).all()  # a brick
    grid = np.zeros((2, 10, 10), np.uint8)
    grid[:, 3, 3] = 1  # both channels: the higher one shows
    assert (render_grid(grid, 1)[3, 3] == PALETTE[1]).all()
    assert encode_png(frame)[:4] == b"\x89PNG"


class Counting(Labeler):
    """Keeps the queries and passes them on to ``base``; without one, looks at the frames as a person would and
    answers "all good"."""

    def __init__(self, base: Labeler | None = None) -> None:
        self.base, self.queries = base, []
        self.needs_frames = base is None

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        self.queries.extend(queries)
        return self.base.label(queries) if self.base is not None else [Correction() for _ in queries]


SMALL = dict(
    steps_per_iteration=200,
    segment_length=20,
    queries_per_iteration=5,
    propagation_recent_iterations=2,
    n_steps=3,
    batch_size=32,
    buffer_size=1000,
    finetune_max_epochs=5,
    learning_starts=0,
    seed=0,
)


def test_the_page_gets_frames_and_action_names_of_short_segments(tmp_path):
    labeler = Counting()
    model = ICoPro("MinAtarCnnPolicy", DummyVecEnv([lambda: make_minatar_env("breakout")]), labeler=labeler, **SMALL)
    model.learn(200)
    query = min(labeler.queries, key=len)
    assert len(query) < SMALL["segment_length"]  # a whole game, shorter than a segment
    assert query.action_names == ACTIONS["breakout"]
    assert len(query.frames) == len(query) and query.frames[0].shape == (160, 160, 3)
    np.testing.assert_array_equal(query.frames[0], render_grid(query.observations[0]))
    batch = PendingBatch.from_queries([query], "run", n_actions=3)
    assert batch.action_names == ACTIONS["breakout"]
    batch.save(tmp_path / "pending")
    loaded = PendingBatch.load(tmp_path / "pending")
    last = len(query) - 1
    png = loaded.frame_png(query.segment_index, last) or b""
    decoded = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    np.testing.assert_array_equal(decoded, query.frames[last])
    assert loaded.frame_png(query.segment_index, last + 1) is None


def test_short_segments_go_through_selection_and_the_label_store(tmp_path):
    store = LabelStore(tmp_path / "labels.sqlite")
    labeler = Counting(OracleLabeler(BreakoutExpert(), corrections_per_segment=1))
    params = {**SMALL, "query_selection": "uncertainty+uniform"}
    model = ICoPro("MlpPolicy", make_minatar_env("breakout"), labeler=labeler, label_store=store, **params)
    model.learn(200)
    assert any(len(query) < SMALL["segment_length"] for query in labeler.queries)
    assert store.n_answers() == len(labeler.queries) == SMALL["queries_per_iteration"]
    assert len(store) == len(model.labeled_buffer) > 0
    store.close()


def test_icopro_gets_labels_while_episodes_are_shorter_than_a_segment():
    """A new agent's Breakout games last about 10 steps: with 20-step segments the whole cut can ask about the few
    longer games only, the partial one about any; the noisy expert labeler answers them."""
    asked = {}
    for cut in ("partial", "whole"):
        noisy = NoisyLabeler(OracleLabeler(BreakoutExpert(), corrections_per_segment=1), 0.3, seed=0)
        labeler = Counting(noisy)
        model = ICoPro("MlpPolicy", make_minatar_env("breakout"), labeler=labeler, segment_cut=cut, **SMALL)
        model.learn(400)
        asked[cut] = labeler.queries
        if cut == "partial":
            assert model.iteration == 2 and len(model.labeled_buffer) > 0 and model.labeled_buffer.n_corrections > 0
            assert len(labeler.queries) == 2 * SMALL["queries_per_iteration"]
            assert min(len(query) for query in labeler.queries) < SMALL["segment_length"]
    assert all(len(query) == SMALL["segment_length"] for query in asked["whole"])
    assert len(asked["partial"]) > len(asked["whole"])
