# SB3's own SAC on the proxy reward (no labels): the "proxy only" baseline of the benchmark's continuous tasks, as
# dqn.yml is for the discrete ones, in rl-zoo3's format:
#   python -m sb3_icopro.train --algo sac --env <id> -conf zoo_configs/sac.yml
# The tasks and their env settings are icopro_sac.yml's; the network, batch and replay buffer are ICoProSAC's there,
# SAC updating once per env step after its default 100 random steps (benchmarks/studies/proxy_greedy.py's SAC, -1583.4 on
# the Pendulum spin proxy after 10k steps).

sb3_icopro/BenchmarkPendulumSpin-v1:
  n_timesteps: 10000
  policy: MlpPolicy
  batch_size: 256
  buffer_size: 20000
  learning_starts: 100

sb3_icopro/BenchmarkHighwayContinuous-v0:
  env_kwargs:
    proxy: lane_change
  n_timesteps: 10000
  policy: MlpPolicy
  batch_size: 256
  buffer_size: 20000
  learning_starts: 100
