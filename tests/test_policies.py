import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DQN
from torch import nn

from sb3_icopro.common.policies import (
    DUELING_POLICY_ALIASES,
    DuelingCnnPolicy,
    DuelingDQNPolicy,
    DuelingMlpPolicy,
    DuelingMultiInputPolicy,
    DuelingQNetwork,
)


def constant_schedule(_: float) -> float:
    return 1e-3


def linear_shapes(module: nn.Module) -> list[tuple[int, int]]:
    return [(layer.in_features, layer.out_features) for layer in module.modules() if isinstance(layer, nn.Linear)]


def tiny_policy(seed: int = 0) -> DuelingDQNPolicy:
    th.manual_seed(seed)
    space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    return DuelingMlpPolicy(space, gym.spaces.Discrete(4), constant_schedule, net_arch=[5], dueling_arch=[6])


def test_q_is_value_plus_centred_advantage_by_hand():
    q_net = tiny_policy().q_net
    obs = th.randn(7, 3)
    head = q_net.q_net
    with th.no_grad():
        latent = head.trunk(obs)  # FlattenExtractor leaves a flat vector unchanged
        value, advantage = head.value_net(latent), head.advantage_net(latent)
        expected = value + advantage - advantage.mean(dim=1, keepdim=True)
        q_values = q_net(obs)
    assert value.shape == (7, 1) and advantage.shape == (7, 4)
    assert not th.allclose(advantage.mean(dim=1), th.zeros(7))  # the raw advantage is not centred already
    th.testing.assert_close(q_values, expected)
    # Without centring, Q would differ: the test can tell a wrong combination.
    assert not th.allclose(q_values, value + advantage)
    assert th.equal(q_net._predict(obs), q_values.argmax(dim=1))


def test_mean_q_over_actions_is_the_value():
    q_net = tiny_policy(seed=1).q_net
    obs = th.randn(11, 3)
    with th.no_grad():
        value, _ = q_net.value_and_advantage(obs)
        q_values = q_net(obs)
    th.testing.assert_close(q_values.mean(dim=1), value.squeeze(1))


def test_default_architecture_is_the_icopro_reference_network():
    space = gym.spaces.Box(-1.0, 1.0, (25,), np.float32)
    policy = DuelingMlpPolicy(space, gym.spaces.Discrete(5), constant_schedule)
    head = policy.q_net.q_net
    assert policy.net_arch == [128, 128] and policy.dueling_arch == [128]
    assert linear_shapes(head.trunk) == [(25, 128), (128, 128)]
    assert linear_shapes(head.value_net) == [(128, 128), (128, 1)]
    assert linear_shapes(head.advantage_net) == [(128, 128), (128, 5)]
    # The parent's plain MLP is replaced, not kept beside the head: 6 Linear layers in all.
    assert len(linear_shapes(policy.q_net)) == 6
    assert isinstance(policy.q_net_target, DuelingQNetwork)
    optimized = {id(p) for group in policy.optimizer.param_groups for p in group["params"]}
    assert optimized == {id(p) for p in policy.q_net.parameters()}


def test_cnn_variant_builds_on_small_images():
    space = gym.spaces.Box(0, 255, (4, 36, 36), np.uint8)  # the smallest NatureCNN's three convolutions accept
    policy = DuelingCnnPolicy(space, gym.spaces.Discrete(3), constant_schedule)
    assert policy.net_arch == [] and policy.dueling_arch == [512]
    head = policy.q_net.q_net
    assert linear_shapes(head.trunk) == []
    assert linear_shapes(head.value_net) == [(512, 512), (512, 1)]
    assert linear_shapes(head.advantage_net) == [(512, 512), (512, 3)]
    obs = th.as_tensor(np.stack([space.sample() for _ in range(2)]))
    with th.no_grad():
        assert policy.q_net(obs.float() / 255).shape == (2, 3)
    actions, _ = policy.predict(obs.numpy(), deterministic=True)
    assert actions.shape == (2,)


def test_multi_input_variant_builds_on_dict_observations():
    space = gym.spaces.Dict({"a": gym.spaces.Box(-1.0, 1.0, (3,), np.float32), "b": gym.spaces.Discrete(4)})
    policy = DuelingMultiInputPolicy(space, gym.spaces.Discrete(2), constant_schedule)
    actions, _ = policy.predict(space.sample(), deterministic=True)
    assert actions.shape == ()
    assert linear_shapes(policy.q_net.q_net.trunk) == [(7, 128), (128, 128)]


def test_aliases_name_the_three_flavours():
    flavours = (DuelingMlpPolicy, DuelingCnnPolicy, DuelingMultiInputPolicy)
    names = ("DuelingMlpPolicy", "DuelingCnnPolicy", "DuelingMultiInputPolicy")
    assert sorted(DUELING_POLICY_ALIASES) == sorted(names)
    for name, flavour in zip(names, flavours, strict=True):
        assert DUELING_POLICY_ALIASES[name] is flavour


def test_sb3_dqn_learns_and_round_trips(tmp_path):
    policy_kwargs = dict(net_arch=[32], dueling_arch=[16])
    model = DQN(
        DuelingMlpPolicy,
        "CartPole-v1",
        policy_kwargs=policy_kwargs,
        learning_starts=50,
        train_freq=4,
        target_update_interval=50,
        batch_size=16,
        seed=0,
    )
    model.learn(200)
    assert model._n_updates > 0
    obs = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(8)]))
    with th.no_grad():
        q_before = model.q_net(obs)

    model.save(tmp_path / "model")
    loaded = DQN.load(tmp_path / "model")
    assert isinstance(loaded.policy, DuelingDQNPolicy) and loaded.policy.dueling_arch == [16]
    with th.no_grad():
        assert th.equal(loaded.q_net(obs), q_before)
        assert th.equal(loaded.q_net_target(obs), model.q_net_target(obs))

    # The policy alone round-trips through _get_constructor_parameters.
    model.policy.save(tmp_path / "policy.pt")
    policy = DuelingDQNPolicy.load(tmp_path / "policy.pt")
    assert policy.dueling_arch == [16] and policy.net_arch == [32]
    assert policy.q_net.dueling_arch == [16]
    with th.no_grad():
        assert th.equal(policy.q_net(obs), q_before)
