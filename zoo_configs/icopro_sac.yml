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
  queries_per_iteration: 10
  propagation_recent_iterations: 10
  batch_size: 256
  buffer_size: 20000
  labeled_buffer_size: 2000
