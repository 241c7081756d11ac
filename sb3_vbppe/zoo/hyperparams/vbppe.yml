# rl-baselines3-zoo hyperparameters for VBPPE (python -m sb3_vbppe.zoo --algo vbppe ...; read without -conf).

# The paper's experiment (section IV): J = K = 26, MLP 3-40-40-1 tanh, KL bound 0.5, ESS bound 13,
# alpha = 1 - 1/D, the reference prior, 1000 iterations of 135,200 steps. Through the zoo's DummyVecEnv this is
# 35-47 min per seed on one core (benchmarks/results/zoo.md); benchmarks/paper.py runs these settings on the
# vectorised Pendulum.
Pendulum-v1:
  n_envs: 676
  n_timesteps: !!float 1.352e8
  policy: 'MlpPolicy'
  population_size: 26
  n_eval_episodes: 26
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 1.0
  eq6_scale: 'results'
  policy_kwargs: "dict(net_arch=[40, 40], activation_fn=nn.Tanh)"

# MuJoCo (pip install -e ".[zoo,mujoco]"); tried, seed 0 (benchmarks/results/zoo.md).
# InvertedPendulum's episodes end early on failure, so their lengths vary.
InvertedPendulum-v5:
  n_envs: 8
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  population_size: 16
  n_eval_episodes: 4
  init_std: 0.5
  policy_kwargs: "dict(net_arch=[16], activation_fn=nn.Tanh)"

# MuJoCo locomotion for benchmarks/mujoco.py (issue 11): ARS's linear policy with ARS-style observation
# normalisation inside the policy, J = 16 candidates of K = 4 episodes (VBPPE's smallest K with the paper's
# prior), n_envs = J * K / 4. Hand-set, NOT tuned, except InvertedDoublePendulum-v5 (below): the studies of
# Hopper-v5 and HalfCheetah-v5 (benchmarks/results/tuning/README.md: the zoo's -optimize, one seed per trial,
# 3e5-1e6 steps, search space sb3_vbppe/zoo/samplers.py) found no setting that held on other seeds, so none is
# applied; n_timesteps are the benchmark's equal-step budgets.
Swimmer-v5:
  n_envs: 16
  n_timesteps: !!float 2e+06
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 4
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 0.25
  normalize_observations: True

# InvertedDoublePendulum-v5: TUNED, trial 20 of the study vbppe_idp_3seeds (benchmarks/results/tuning/README.md):
# python -m benchmarks.tune, 23 trials of the benchmark's 1e6 steps on each of seeds 101, 102, 103 (not the evaluation
# seeds 0-4), TPE over the search space of sb3_vbppe/zoo/samplers.py (J 16-64, K 4-32, KL bound 0.05-2, ESS fraction
# 0.1-0.9, init_std 0.1-2, linear / [16] / [32, 32] / [40, 40], normalisation on or off). Mean of its 3 seeds 5523.1
# (9345.5, 5404.2, 1819.5), against 3252.4 (207.8, 9333.3, 216.2) for the hand-set entry it replaces (linear,
# normalised, J = 16, K = 4, KL 0.5, ESS 0.5, init_std 0.25), scored in the same study (--enqueue-entry).
InvertedDoublePendulum-v5:
  n_envs: 16
  n_timesteps: !!float 1e+06
  policy: 'MlpPolicy'
  population_size: 42
  n_eval_episodes: 15
  kl_bound: 0.9313
  ess_fraction: 0.3491
  init_std: 0.2227
  normalize_observations: False
  policy_kwargs: "dict(net_arch=[16], activation_fn=nn.Tanh)"

# Hopper-v5, HalfCheetah-v5 and Walker2d-v5 (0.4.0): VBPPE set up as ARS searches (benchmarks/results/step_control.md,
# issue 33), the setting `vbppe_ars_clipup_tuned` of benchmarks/mujoco.py: ARS's linear policy and width (init_std
# 0.025, its delta_std) held fixed by ClipUpStep(scale_rate=0), which moves the location along eq. (6)'s direction by
# at most max_speed per iteration (chosen per task on the tuning seeds 100-101: 0.02 on Hopper and Walker2d, 0.05 on
# HalfCheetah); J = 16 mirrored candidates of one episode, each scored by its own return (SampleMean()), with common
# random numbers; the alive bonus cancelled in the fitness (alive_bonus_offset: -1, as the RL Zoo's ARS entries).
# Evaluated on seeds 0-4 at these budgets (10 deterministic episodes of u* at the end): Hopper 3222 (IQM; the entry
# of 0.3.0 1341, ARS's zoo entry 2979), Walker2d 2871 (361; ARS 486), HalfCheetah 3884 (1717; ARS 3907). Swimmer-v5
# and InvertedDoublePendulum-v5 keep their entries: the same setting scored 356 against 347 there (a tie) and 1277
# against 3254 (a loss). The entries of 0.3.0 (linear, J = 16, K = 4, init_std 0.25, eq. 6's own step and width):
# VBPPE_0_3_ENTRIES in benchmarks/mujoco.py.
Hopper-v5:
  n_envs: 16
  n_timesteps: !!float 3e+06
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 1
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 0.025
  normalize_observations: True
  common_random_numbers: True
  mirrored_sampling: True
  reward_model: 'SampleMean()'
  step_control: 'ClipUpStep(max_speed=0.02, scale_rate=0.0)'
  alive_bonus_offset: -1.0

HalfCheetah-v5:
  n_envs: 16
  n_timesteps: !!float 3e+06
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 1
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 0.025
  normalize_observations: True
  common_random_numbers: True
  mirrored_sampling: True
  reward_model: 'SampleMean()'
  step_control: 'ClipUpStep(max_speed=0.05, scale_rate=0.0)'
  alive_bonus_offset: -1.0

Walker2d-v5:
  n_envs: 16
  n_timesteps: !!float 3e+06
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 1
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 0.025
  normalize_observations: True
  common_random_numbers: True
  mirrored_sampling: True
  reward_model: 'SampleMean()'
  step_control: 'ClipUpStep(max_speed=0.02, scale_rate=0.0)'
  alive_bonus_offset: -1.0  # as the RL Zoo's ARS entry: cancels the alive bonus of 1 per step in the fitness

# Classic control and Box2D at the RL Zoo's ARS budgets, for benchmarks/zoo_table.py (issue 32; Box2D:
# pip install -e ".[box2d]"). TUNED where the comment says so (CartPole-v1, MountainCar-v0 and MountainCarContinuous-v0: benchmarks.tune on the tuning
# seeds 100-104, benchmarks/results/tuning/README.md); the others hand-set, one setting for all: ARS's linear policy
# with observation normalisation inside the policy, J = 16 candidates of one episode each scored by their own return (SampleMean(): these tasks' returns vary
# little between episodes of one policy next to the spread between candidates), n_envs = J. The tuning seeds' runs: benchmarks/results/zoo_table_tuning.
# Discrete actions (CartPole, Acrobot, MountainCar, LunarLander): the argmax of the network's outputs, the
# ensemble's majority vote (docs/algorithm.md "Acting and measuring"). MountainCarContinuous-v0 had a 2e6-step MLP entry
# (benchmarks/results/zoo.md: 95.2 with seed 0, solved only after 8e5 steps); it now has the zoo's ARS budget.
# CartPole-v1: TUNED, trial 11 of the study vbppe_cartpole_5seeds (benchmarks/results/tuning/README.md):
# python -m benchmarks.tune, 21 trials of the zoo's 5e4 steps on each of seeds 100-104, TPE over the search space of
# sb3_vbppe/zoo/samplers.py; 500.0 on all 5 seeds (the simplest of the five trials that scored 500 on every seed:
# linear, one episode per candidate, no step control), against 479.9 (399.5, 500, 500, 500, 500 in 10 episodes)
# for the hand-set entry it replaces (J = 8, KL 0.5, ESS 0.5), scored in the same study (--enqueue-entry).
CartPole-v1:
  n_envs: 23
  n_timesteps: !!float 5e4
  policy: 'LinearPolicy'
  population_size: 23
  n_eval_episodes: 1
  kl_bound: 0.5534
  ess_fraction: 0.3459
  init_std: 1.0583
  reward_model: 'SampleMean()'
  normalize_observations: True

Acrobot-v1:
  n_envs: 16
  n_timesteps: !!float 5e5
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 1
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 1.0
  reward_model: 'SampleMean()'
  normalize_observations: True

# MountainCar-v0: TUNED, trial 14 of the study vbppe_mountaincar_5seeds (benchmarks/results/tuning/README.md):
# python -m benchmarks.tune, 16 trials of the zoo's 5e5 steps on each of seeds 100-104, TPE over the search space of
# sb3_vbppe/zoo/samplers.py; mean -105.0 (-112.0, -108.4, -98.7, -99.6, -106.5), against -123.4 for the hand-set
# entry it replaces (linear, normalised, J = 16, one episode, SampleMean(), KL 0.5, ESS 0.5), scored in the same study
# (--enqueue-entry).
MountainCar-v0:
  n_envs: 16
  n_timesteps: !!float 5e5
  policy: 'MlpPolicy'
  population_size: 25
  n_eval_episodes: 6
  kl_bound: 1.3648
  ess_fraction: 0.1529
  init_std: 1.5182
  reward_model: 'PooledNoise(pool=5, scale=0.01006)'
  step_control: 'CumulativeStepSize(damping_factor=5.2282)'
  normalize_observations: True
  policy_kwargs: "dict(net_arch=[40, 40], activation_fn=nn.Tanh)"

# MountainCarContinuous-v0: TUNED, trial 13 of the study vbppe_mcc_5seeds (benchmarks/results/tuning/README.md):
# python -m benchmarks.tune, 16 trials of the zoo's 5e5 steps on each of seeds 100-104; mean 97.0 (97.1, 98.1, 97.2,
# 96.7, 95.8), against 93.4 for the hand-set entry it replaces (linear, normalised, J = 16, one episode, SampleMean(),
# KL 0.5, ESS 0.5, init_std 1), scored in the same study (--enqueue-entry).
MountainCarContinuous-v0:
  n_envs: 16
  n_timesteps: !!float 5e5
  policy: 'MlpPolicy'
  population_size: 26
  n_eval_episodes: 7
  kl_bound: 1.2206
  ess_fraction: 0.1177
  init_std: 0.8259
  mirrored_sampling: True
  step_control: 'CumulativeStepSize(damping_factor=1.8445)'
  normalize_observations: True
  policy_kwargs: "dict(net_arch=[16], activation_fn=nn.Tanh)"

# LunarLander-v3: trial 7 of the study vbppe_lunarlander_2seeds (benchmarks/results/tuning/README.md), stopped
# after 8 trials of 1e6 steps on tuning seeds 100 and 101: 133.1 (9.3, 256.8), against -17.2 (-138.9, 104.6) for
# the hand-set entry it replaces (linear, normalised, J = 16, one episode, SampleMean()), which collapsed on seed 100
# at the full 2e6 steps. Two seeds at half the budget: the evaluation seeds (benchmarks/results/zoo_table.md) decide.
LunarLander-v3:
  n_envs: 16
  n_timesteps: !!float 2e6
  policy: 'LinearPolicy'
  population_size: 28
  n_eval_episodes: 5
  kl_bound: 0.2894
  ess_fraction: 0.7503
  init_std: 0.1373
  reward_model: 'SampleMean()'
  mirrored_sampling: True
  normalize_observations: True

# LunarLanderContinuous-v3: trial 9 of the study vbppe_lunarlandercontinuous_2seeds (benchmarks/results/tuning/
# README.md), 10 trials of 1e6 steps on tuning seeds 100 and 101, scored within the budget: 68.9 (40.2, 97.5), against
# -17.9 (-29.6, -6.2) for LunarLander-v3's entry carried over (the study's trial 0) and -59.8 at 2e6 steps on seed 100
# for the hand-set entry (linear, normalised, J = 16, one episode, SampleMean()).
LunarLanderContinuous-v3:
  n_envs: 16
  n_timesteps: !!float 2e6
  policy: 'LinearPolicy'
  population_size: 46
  n_eval_episodes: 11
  kl_bound: 1.357
  ess_fraction: 0.2781
  init_std: 1.2591
  reward_model: 'PooledNoise(pool=2, scale=0.8327)'
  step_control: 'CumulativeStepSize(damping_factor=7.2505)'
  normalize_observations: True

# BipedalWalker-v3 at 1e6 steps for every algorithm (the zoo's ARS entry trains 1e8 steps: about 8 h per run here).
BipedalWalker-v3:
  n_envs: 16
  n_timesteps: !!float 1e6
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 1
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 1.0
  reward_model: 'SampleMean()'
  normalize_observations: True
