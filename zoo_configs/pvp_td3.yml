# PVPTD3 (sb3_icopro.PVPTD3: PVP on SB3's TD3, for Box actions) on the settings of icopro_sac.yml, in rl-zoo3's format:
#   python -m sb3_icopro.train --algo pvp_td3 --env <id> -conf zoo_configs/pvp_td3.yml
# PVP ignores the env reward: TD3 with reward 0 plus proxy values +1 / -1 on labels; no finetune phase. Unset values
# are PVPTD3's defaults: TD3's, with Peng et al.'s learning rate 1e-4. TD3 explores only through its action noise.

# Pendulum whose proxy reward is always 0, so only the labels can teach it (the true reward is reported in info).
# Not a paper setting. No labeler is packaged for it: pass one with -params labeler:{...}.
Pendulum-v1:
  env_wrapper:
    - sb3_icopro.envs.proxy.ZeroProxyWrapper
  n_timesteps: 20000
  policy: MlpPolicy
  noise_type: normal
  noise_std: 0.3
  steps_per_iteration: 1000
  segment_length: 10
  segment_cut: whole  # episode tails shorter than a segment are not queried, as when docs/results.md was measured
  queries_per_iteration: 10
  propagation_recent_iterations: 10
  batch_size: 256
  buffer_size: 20000
  labeled_buffer_size: 2000

# ------------------------------------------------------------------------------------------ the benchmark's tasks
# The continuous tasks of sb3_icopro.benchmark.tasks (their settings: icopro_sac.yml's entries), with the same iterations,
# buffers, labeler and label budget; TD3's Gaussian action noise as above.
sb3_icopro/BenchmarkPendulumSpin-v1:
  n_timesteps: 10000
  policy: MlpPolicy
  noise_type: normal
  noise_std: 0.3
  steps_per_iteration: 1000
  segment_length: 10
  segment_cut: whole
  queries_per_iteration: 10
  propagation_recent_iterations: 10
  batch_size: 256
  buffer_size: 20000
  labeled_buffer_size: 2000
  max_labels: 1000
  labeler:
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model: {class: sb3_icopro.experts.PendulumExpert}
      corrections_per_segment: null  # every state where the expert disagrees (a person nudges each step)

sb3_icopro/BenchmarkHighwayContinuous-v0:
  env_kwargs:
    proxy: lane_change
  n_timesteps: 10000
  policy: MlpPolicy
  noise_type: normal
  noise_std: 0.3
  steps_per_iteration: 1000
  segment_length: 10
  segment_cut: whole
  queries_per_iteration: 10
  propagation_recent_iterations: 10
  batch_size: 256
  buffer_size: 20000
  labeled_buffer_size: 2000
  max_labels: 1000
  labeler:
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model:
        class: sb3_icopro.experts.HighwayContinuousExpert
        method: from_config
        kwargs:
          config: {class: sb3_icopro.envs.highway.labeler_config, kwargs: {fast: true}}
      corrections_per_segment: null  # every state where the expert disagrees (a person nudges each step)
