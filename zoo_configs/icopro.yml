# ICoPro hyperparameters in rl-zoo3's format:
#   python -m sb3_icopro.train --algo icopro --env <id> -conf zoo_configs/icopro.yml
#
# Values are those of the reference code (github.com/JiangZhaoh/ICoPro, see docs/environments.md) unless a
# comment says otherwise. Three differences hold everywhere:
# - The reference agent is C51 (51 atoms on [-10, 10]) with a dueling network; ICoPro here is an SB3 DQN on
#   expected Q-values with SB3's networks (Nature CNN for Atari, an MLP for highway).
# - margin is left at ICoPro's default 0.5: the reference's 0.05 is 0.25% of C51's value range; with rewards in
#   [-1, 1] expected Q spans about +-1/(1-gamma) = +-100, and 0.5 keeps that proportion.
# - Buffer sizes are not in the reference's command lines: buffer_size holds at least the propagation window
#   (propagation_recent_iterations x steps_per_iteration), labeled_buffer_size the most labels a run can add
#   (iterations x queries_per_iteration x segment_length, when every answer is "all good").
# Shared by every entry (ICoPro's defaults, the reference's values): batch_size 128, gamma 0.99, learning rates
# 1e-4 (propagation and finetune), max_grad_norm 50, epsilon 0.001, tau 1 (a hard target copy each iteration),
# label_weight = pseudo_label_weight = 0.5, finetune to 98% accuracy or 6000 epochs. They are repeated below where
# the reference's command lines set them.
#
# Keys that are not rl-zoo3's own, read by sb3_icopro.train:
# - labeler (and any hyperparameter given as {class: dotted.path, kwargs: {...}}): built into an object, see
#   sb3_icopro/zoo/specs.py. Without one, pass it on the command line, e.g.
#     -params 'labeler:{"class": "sb3_icopro.labelers.OracleLabeler", "method": "from_checkpoint",
#              "kwargs": {"path": "oracle.zip", "algo": "dqn"}}'
# - eval_env_wrapper: wraps the evaluation envs (and enjoy's) instead of env_wrapper.

# A fast check on a CPU (about a minute): CartPole whose proxy reward is always 0, so only the labels can teach
# it; the labeler is a scripted controller. Not a paper setting: iteration sizes are those of sb3_icopro.demo.
sb3_icopro/CartPoleZeroProxy-v1:
  n_timesteps: 5000
  policy: MlpPolicy
  steps_per_iteration: 500
  segment_length: 10
  segment_cut: whole  # episode tails shorter than a segment are not queried, as when docs/results.md was measured
  queries_per_iteration: 10
  propagation_recent_iterations: 10
  n_steps: 5
  batch_size: 128
  learning_rate: !!float 1e-4
  buffer_size: 10000
  labeled_buffer_size: 1000
  labeler:
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model: {class: sb3_icopro.experts.CartPoleExpert}
      corrections_per_segment: 1

# highway-env in the reference setting (highway-v0, 5 lanes, 40 vehicles, 50 decisions an episode), agent on the
# reference run's lane-change-rewarding proxy; judged on the "default" preset (the true reward). Pick another proxy
# with --env-kwargs proxy:"'sparse'" (presets: docs/environments.md). About 4-13 env steps/s on a CPU.
sb3_icopro/HighwayProxy-v0: &highway
  env_kwargs:
    proxy: lane_change
  n_timesteps: 150000
  policy: DuelingMlpPolicy  # the reference's highway network: a 128-128 trunk, 128-unit value and advantage streams
  # Ego-attention features before that trunk cloned the expert better from the same labels and raised the mean
  # return of ICoPro (+1.5, 2 seeds of 3) and of DQN (+2.5, every seed) on highway-fast-20k (docs/results.md); to
  # use them, add:
  # policy_kwargs: {features_extractor_class: {class: sb3_icopro.common.torch_layers.EgoAttentionExtractor, call: false}}
  steps_per_iteration: 1000
  segment_length: 10
  segment_cut: whole
  segment_alignment: end  # the steps before a crash can be queried (docs/results.md, highway-fast 20k)
  queries_per_iteration: 10
  propagation_recent_iterations: 100
  n_steps: 20
  batch_size: 128
  learning_rate: !!float 1e-4
  # The reference's 1e-4 leaves highway's finetune phase short of its 0.98 target within 500 epochs (63-64%);
  # 1e-3 reaches it (docs/results.md, "highway-fast, 20,000 env steps").
  finetune_learning_rate: !!float 1e-3
  finetune_max_epochs: 1000
  buffer_size: 150000  # the whole run (the propagation window is 100 x 1000)
  labeled_buffer_size: 15000  # 150 iterations x 10 queries x 10 steps
  # The reference labels with a Rainbow agent trained on the true reward. Here: the rule-based driver of
  # sb3_icopro.experts.highway, set up from the env's config and the true reward's weights.
  labeler:
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model:
        class: sb3_icopro.experts.highway.HighwayExpert
        method: from_config
        kwargs:
          config: {class: sb3_icopro.envs.highway.labeler_config, kwargs: {fast: false}}
      corrections_per_segment: 1

# The same on highway-fast-v0 (3 lanes, 20 vehicles, 30 decisions an episode, about 40 env steps/s on a CPU), with
# the reference's observation, actions and rewards. Not a paper setting: a cheaper stand-in for highway-v0.
sb3_icopro/HighwayFastProxy-v0:
  <<: *highway
  labeler:
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model:
        class: sb3_icopro.experts.highway.HighwayExpert
        method: from_config
        kwargs:
          config: {class: sb3_icopro.envs.highway.labeler_config, kwargs: {fast: true}}
      corrections_per_segment: 1

# Atari <Game>NoFrameskip-v4 with the reference preprocessing (noop 30, frame skip 4, FIRE reset, 84x84 gray,
# 4 stacked frames, life loss terminal in training only) and the sign-clipped score as the proxy; judged on the raw
# score. rl-zoo3 uses this entry for any Atari id not listed below. The reference labels with Rainbow agents
# trained on the proxy; pass one as the labeler (see above): these entries have none, and train stops at set-up
# until one is given.
atari: &atari
  env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper
  eval_env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {terminal_on_life_loss: false}
  frame_stack: 4
  policy: CnnPolicy
  n_timesteps: !!float 2e6
  steps_per_iteration: 5000
  segment_length: 25
  segment_cut: whole
  queries_per_iteration: 20
  propagation_recent_iterations: 64
  n_steps: 20
  batch_size: 128
  learning_rate: !!float 1e-4
  finetune_learning_rate: !!float 1e-4
  # The propagation window, 64 x 5000 transitions, and the slot at the buffer's `pos`, which the propagation phase
  # never reads. Stored one frame a transition (7.4 KB, where SB3's NStepReplayBuffer keeps two 4x84x84 stacks,
  # 56 KB): 2.4 GB instead of 18 GB (benchmarks/memory.py, docs/results.md). ICoPro would choose this buffer by itself
  # for frame_stack's VecFrameStack; it is named here so that the config says what it runs.
  buffer_size: 320001
  replay_buffer_class: {class: sb3_icopro.common.frame_buffer.FrameStackReplayBuffer, call: false}
  replay_buffer_kwargs: {n_stack: 4}  # frame_stack above; n_steps and gamma are ICoPro's own
  labeled_buffer_size: 200000  # 400 iterations x 20 queries x 25 steps, allocated lazily (about 5.7 GB if full)

# Pong and Freeway have scripted labelers that read the emulator RAM (sb3_icopro.envs.atari_ram,
# sb3_icopro.experts.pong / .freeway).
PongNoFrameskip-v4:
  <<: *atari
  env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {ram_in_info: true}
  eval_env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {terminal_on_life_loss: false, ram_in_info: true}
  labeler:
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model: {class: sb3_icopro.experts.pong.PongExpert}
      corrections_per_segment: 1

# Freeway: most queried segments are "all good" (UP), which flood the labels; corrections (wait for a car) get half
# of the label losses' weight, or the network never fits them (docs/results.md, "Freeway").
FreewayNoFrameskip-v4:
  <<: *atari
  correction_share: 0.5
  env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {ram_in_info: true}
  eval_env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {terminal_on_life_loss: false, ram_in_info: true}
  labeler:
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model: {class: sb3_icopro.experts.freeway.FreewayExpert}
      corrections_per_segment: 1

BoxingNoFrameskip-v4:
  <<: *atari

# The proxy's flaw here: +1 per enemy shot, nothing for the divers the game needs (docs/environments.md).
SeaquestNoFrameskip-v4:
  <<: *atari

MsPacmanNoFrameskip-v4:
  <<: *atari

BattleZoneNoFrameskip-v4:
  <<: *atari

FrostbiteNoFrameskip-v4:
  <<: *atari

AlienNoFrameskip-v4:
  <<: *atari

HeroNoFrameskip-v4:
  <<: *atari

# ---------------------------------------------------------------------------------------------------------------------
# The benchmark's tasks (sb3_icopro.benchmark.tasks, docs/results.md), sized for a 2-core CPU. Not paper settings. Each has an
# id of its own (sb3_icopro/Benchmark<Task>-v<N>, registered by sb3_icopro.envs: the same env as the id it is named
# after), so that its settings can differ from the entries above. python -m sb3_icopro.benchmark reads them from here, and
#   python -m sb3_icopro.train --algo icopro --env sb3_icopro/BenchmarkCartPoleZero-v1 -conf zoo_configs/icopro.yml \
#       --seed 0 --num-threads 1
# trains the network of the benchmark's cell (task cartpole-zero, icopro, expert labeler, seed 0);
# `python -m sb3_icopro.benchmark --commands` prints the command of every cell. n_timesteps and max_labels are those of the tables
# in docs/results.md; the benchmark's variants (ablations, other labelers) are -params on top of these entries.
# pvp.yml, rlif.yml, dqfd.yml and dqn.yml hold the same tasks for the baselines. Values left at ICoPro's defaults by
# the benchmark are written out where the entries above write them.

# cartpole-zero: CartPole-v1 whose proxy reward is 0 (as sb3_icopro/CartPoleZeroProxy-v1); 10k steps, 500 labels.
sb3_icopro/BenchmarkCartPoleZero-v1:
  n_timesteps: 10000
  policy: MlpPolicy
  steps_per_iteration: 500
  segment_length: 10
  segment_cut: whole
  queries_per_iteration: 10
  propagation_recent_iterations: 10
  n_steps: 5
  batch_size: 128
  learning_rate: !!float 1e-4
  buffer_size: 20000
  labeled_buffer_size: 100000
  max_labels: 500
  labeler:
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model: {class: sb3_icopro.experts.CartPoleExpert}
      corrections_per_segment: 1

# highway-fast: highway-fast-v0 with the lane-change proxy, judged on the default preset (as
# sb3_icopro/HighwayFastProxy-v0), SB3's 64-64 MLP; 4k steps (the 12k-step table: -n 12000), 500 labels.
sb3_icopro/BenchmarkHighwayFast-v0:
  env_kwargs:
    proxy: lane_change
  n_timesteps: 4000
  policy: MlpPolicy
  steps_per_iteration: 500
  segment_length: 10
  segment_cut: whole
  queries_per_iteration: 10
  propagation_recent_iterations: 100
  n_steps: 20
  batch_size: 128
  learning_rate: !!float 1e-4
  finetune_max_epochs: 500
  buffer_size: 50000
  labeled_buffer_size: 100000
  max_labels: 500
  labeler: &benchmark_highway_labeler
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model:
        class: sb3_icopro.experts.highway.HighwayExpert
        method: from_config
        kwargs:
          config: {class: sb3_icopro.envs.highway.labeler_config, kwargs: {fast: true}}
      corrections_per_segment: 1

# highway-fast-20k: the same env, with the settings that made the corrections stick (docs/results.md, "highway-fast,
# 20,000 env steps"): the reference's dueling network, segments cut back from episode ends, 30 queries per iteration,
# finetune at 1e-3 for at most 1,000 epochs; 20k steps, 1,000 labels.
sb3_icopro/BenchmarkHighwayFast20k-v0:
  env_kwargs:
    proxy: lane_change
  n_timesteps: 20000
  policy: DuelingMlpPolicy
  steps_per_iteration: 500
  segment_length: 10
  segment_cut: whole
  segment_alignment: end
  queries_per_iteration: 30
  propagation_recent_iterations: 100
  n_steps: 20
  batch_size: 128
  learning_rate: !!float 1e-4
  finetune_learning_rate: !!float 1e-3
  finetune_max_epochs: 1000
  buffer_size: 50000
  labeled_buffer_size: 2000  # the budget and one iteration's queries
  max_labels: 1000
  labeler: *benchmark_highway_labeler

# pong: PongNoFrameskip-v4 with the reference preprocessing and the sign-clipped score as proxy, SmallAtariCNN (the
# 2013 DQN network, half of NatureCNN's time per step on a CPU); 2000-step iterations of 100 propagation gradient
# steps; 30k steps, 500 labels.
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
  steps_per_iteration: 2000
  segment_length: 25
  segment_cut: whole
  queries_per_iteration: 20
  propagation_recent_iterations: 5
  n_steps: 20
  gradient_steps: 100
  batch_size: 128
  learning_rate: !!float 1e-4
  finetune_max_epochs: 200
  buffer_size: 30000
  labeled_buffer_size: 20000
  max_labels: 500
  labeler:
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model: {class: sb3_icopro.experts.pong.PongExpert}
      corrections_per_segment: 1

# freeway: FreewayNoFrameskip-v4, the same preprocessing and network; 2048-step iterations (about one game each);
# 30,720 steps, 1,000 labels. Every label weighs the same here (the reference's rule); the table's icopro-balanced
# adds -params correction_share:0.5, the setting of the paper-scale entry above.
sb3_icopro/BenchmarkFreeway-v4:
  env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {ram_in_info: true}
  eval_env_wrapper:
    - sb3_icopro.envs.atari.AtariProxyWrapper: {terminal_on_life_loss: false, ram_in_info: true}
  frame_stack: 4
  n_timesteps: 30720
  policy: CnnPolicy
  policy_kwargs: *benchmark_atari_policy_kwargs
  steps_per_iteration: 2048
  segment_length: 25
  segment_cut: whole
  queries_per_iteration: 20
  propagation_recent_iterations: 5
  n_steps: 20
  gradient_steps: 100
  batch_size: 128
  learning_rate: !!float 1e-4
  finetune_max_epochs: 200
  buffer_size: 30000
  labeled_buffer_size: 20000
  max_labels: 1000
  labeler:
    class: sb3_icopro.labelers.OracleLabeler
    kwargs:
      model: {class: sb3_icopro.experts.freeway.FreewayExpert}
      corrections_per_segment: 1
