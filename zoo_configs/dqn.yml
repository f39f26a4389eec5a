# DQN on the proxy reward only (SB3's own DQN, no labels): the baseline that shows what the proxy alone teaches.
#   python -m sb3_icopro.train --algo dqn --env <id> -conf zoo_configs/dqn.yml
# Same network, learning rate, batch, discount, n-step returns and env steps as icopro.yml. Unlike ICoPro it needs its
# own exploration (epsilon annealed from 1 to 0.05 over the first 10%), because it has no labels to learn from, and
# it updates every 4 steps with the target network copied once per ICoPro iteration.

sb3_icopro/CartPoleZeroProxy-v1:
  n_timesteps: 5000
  policy: MlpPolicy
  learning_rate: !!float 1e-4
  batch_size: 128
  buffer_size: 10000
  learning_starts: 500
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 500
  n_steps: 5
  exploration_fraction: 0.1
  exploration_final_eps: 0.05

sb3_icopro/HighwayProxy-v0: &highway
  env_kwargs:
    proxy: lane_change
  n_timesteps: 150000
  policy: MlpPolicy
  learning_rate: !!float 1e-4
  batch_size: 128
  buffer_size: 100000
  learning_starts: 1000
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 1000
  n_steps: 20
  gamma: 0.99
  exploration_fraction: 0.1
  exploration_final_eps: 0.05

sb3_icopro/HighwayFastProxy-v0:
  <<: *highway

atari: &atari
  env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper
  eval_env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {terminal_on_life_loss: false}
  frame_stack: 4
  policy: CnnPolicy
  n_timesteps: !!float 2e6
  learning_rate: !!float 1e-4
  batch_size: 128
  buffer_size: 320001  # as ICoPro's (its propagation window, 64 x 5000 steps, and one slot)
  # Each frame stored once, as for ICoPro: 2.4 GB where SB3's NStepReplayBuffer takes 18 GB. SB3's DQN passes
  # n_steps only to a buffer it chose itself, so they are given here too.
  replay_buffer_class: {class: sb3_icopro.common.frame_buffer.FrameStackReplayBuffer, call: false}
  replay_buffer_kwargs: {n_stack: 4, n_steps: 20, gamma: 0.99}
  learning_starts: 5000
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 5000
  n_steps: 20
  exploration_fraction: 0.1
  exploration_final_eps: 0.01

# ---------------------------------------------------------------------------------------------------------------------
# The benchmark's tasks (sb3_icopro.benchmark.tasks, docs/results.md), sized for a 2-core CPU: the ids, networks, buffers,
# n-step returns and env steps of icopro.yml's entries of the same ids. As there, DQN updates every 4 steps with the
# target network copied once per ICoPro iteration; its epsilon goes from 1 to 0.05 over the first 20% of the run.
# python -m sb3_icopro.benchmark reads them from here; see icopro.yml.
#   python -m sb3_icopro.train --algo dqn --env sb3_icopro/BenchmarkCartPoleZero-v1 -conf zoo_configs/dqn.yml \
#       --seed 0 --num-threads 1

sb3_icopro/BenchmarkCartPoleZero-v1:
  n_timesteps: 10000
  policy: MlpPolicy
  learning_rate: !!float 1e-4
  batch_size: 128
  buffer_size: 20000
  learning_starts: 500
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 500
  n_steps: 5
  exploration_fraction: 0.2
  exploration_final_eps: 0.05

sb3_icopro/BenchmarkHighwayFast-v0:
  env_kwargs:
    proxy: lane_change
  n_timesteps: 4000
  policy: MlpPolicy
  learning_rate: !!float 1e-4
  batch_size: 128
  buffer_size: 50000
  learning_starts: 500
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 500
  n_steps: 20
  exploration_fraction: 0.2
  exploration_final_eps: 0.05

# The same dueling network as ICoPro's (rl-zoo3 imports a policy given by its dotted path).
sb3_icopro/BenchmarkHighwayFast20k-v0:
  env_kwargs:
    proxy: lane_change
  n_timesteps: 20000
  policy: sb3_icopro.common.policies.DuelingMlpPolicy
  learning_rate: !!float 1e-4
  batch_size: 128
  buffer_size: 50000
  learning_starts: 500
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 500
  n_steps: 20
  exploration_fraction: 0.2
  exploration_final_eps: 0.05

# SB3's own replay buffer (SB3's DQN picks its NStepReplayBuffer for n_steps), as the benchmark has always run it.
sb3_icopro/BenchmarkPong-v4:
  env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {ram_in_info: true}
  eval_env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {terminal_on_life_loss: false, ram_in_info: true}
  frame_stack: 4
  n_timesteps: 30000
  policy: CnnPolicy
  policy_kwargs: &benchmark_atari_policy_kwargs
    features_extractor_class: {class: sb3_icopro.common.torch_layers.SmallAtariCNN, call: false}
  learning_rate: !!float 1e-4
  batch_size: 128
  buffer_size: 30000
  learning_starts: 1000
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 2000
  n_steps: 20
  exploration_fraction: 0.2
  exploration_final_eps: 0.05

sb3_icopro/BenchmarkFreeway-v4:
  env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {ram_in_info: true}
  eval_env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {terminal_on_life_loss: false, ram_in_info: true}
  frame_stack: 4
  n_timesteps: 30720
  policy: CnnPolicy
  policy_kwargs: *benchmark_atari_policy_kwargs
  learning_rate: !!float 1e-4
  batch_size: 128
  buffer_size: 30000
  learning_starts: 1000
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 2048
  n_steps: 20
  exploration_fraction: 0.2
  exploration_final_eps: 0.05
