# ICoProSAC (sb3_icopro.ICoProSAC: ICoPro's phases on SB3's SAC, for Box actions) in rl-zoo3's format:
#   python -m sb3_icopro.train --algo icopro_sac --env <id> -conf zoo_configs/icopro_sac.yml
# See docs/icopro.md, "Continuous actions (ICoProSAC)", for what differs from the (discrete) paper, and icopro.yml
# for the keys that are not rl-zoo3's own (labeler, eval_env_wrapper). Unset values are ICoProSAC's defaults: SAC's
# (learning rate 3e-4, tau 0.005, automatic entropy coefficient) and ICoPro's label weights 0.5 / 0.5.

# Pendulum whose proxy reward is always 0, so only the labels can teach it (the true reward is reported in info).
# Not a paper setting. No labeler is packaged for it: pass one with -params labeler:{...}.
Pendulum-v1:
  env_wrapper:
    - sb3_icopro.envs.proxy.ZeroProxyWrapper
  n_timesteps: 20000
  policy: MlpPolicy
  steps_per_iteration: 1000
  segment_length: 10
  segment_cut: whole  # episode tails shorter than a segment are not queried, as when docs/results.md was measured
  queries_per_iteration: 10
  propagation_recent_iterations: 10
  batch_size: 256
  buffer_size: 20000
  labeled_buffer_size: 2000

# ------------------------------------------------------------------------------------------ the benchmark's tasks
# sb3_icopro.benchmark.tasks reads the continuous tasks' settings from these entries (the env, labeler and full-mode steps
# from this file; pvp_td3.yml and sac.yml hold the same tasks for the baselines). Each trains the network of a cell
# of the benchmark; `python -m sb3_icopro.benchmark --commands` prints the command of every cell. The labelers' tolerance is left
# to the expert's own (PendulumExpert 0.25 N m; HighwayContinuousExpert 0.3 throttle, 0.1 steering).

# pendulum-spin: Pendulum-v1 whose proxy pays for angular speed (as sb3_icopro/PendulumSpinProxy-v1: its optimum spins
# the pendulum, true return about -1600); 10k steps, 1000-step iterations of 10 queries of 10 steps,
# every disagreement corrected (up to 100 labels an iteration), at most 1,000 labels. SAC's entropy coefficient
# starts at 1.0 and barely moves in ICoProSAC's ~220 propagation updates a run: ent_coef: auto_0.1 (benchmark variant
# icopro-sac-ent-0.1) reached the labeler on every seed (docs/results.md, "Continuous actions"); this entry keeps
# the matrix's setting.
sb3_icopro/BenchmarkPendulumSpin-v1:
  n_timesteps: 10000
  policy: MlpPolicy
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

# highway-continuous: highway-fast-v0 driven with (throttle, steering) and the lane-change proxy (as
# sb3_icopro/HighwayContinuousProxy-v0); 10k steps, the same iterations and label budget.
sb3_icopro/BenchmarkHighwayContinuous-v0:
  env_kwargs:
    proxy: lane_change
  n_timesteps: 10000
  policy: MlpPolicy
  steps_per_iteration: 1000
  segment_length: 10
  segment_cut: whole
  queries_per_iteration: 10
  propagation_recent_iterations: 10
  batch_size: 256
  buffer_size: 20000
  labeled_buffer_size: 2000
  max_labels: 1000
  labeler: &benchmark_highway_continuous_labeler
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model:
        class: sb3_icopro.experts.HighwayContinuousExpert
        method: from_config
        kwargs:
          config: {class: sb3_icopro.envs.highway.labeler_config, kwargs: {fast: true}}
      corrections_per_segment: null  # every state where the expert disagrees (a person nudges each step)
