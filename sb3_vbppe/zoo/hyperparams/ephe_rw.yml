# rl-baselines3-zoo hyperparameters for EPHE-RW (python -m sb3_vbppe.zoo --algo ephe_rw ...; read without -conf).

# The paper's baseline (section IV) with the std floor that reproduces its entropy
# (docs/algorithm.md, section "EPHE-RW and its std floor").
Pendulum-v1:
  n_envs: 676
  n_timesteps: !!float 1.352e8
  policy: 'MlpPolicy'
  population_size: 26
  n_eval_episodes: 26
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 1.0
  min_std: 0.001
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
  min_std: 0.001
  policy_kwargs: "dict(net_arch=[16], activation_fn=nn.Tanh)"

# MuJoCo locomotion for benchmarks/mujoco.py (issue 11): ARS's linear policy with ARS-style observation
# normalisation inside the policy, J = 16 candidates of K = 4 episodes (VBPPE's smallest K with the paper's
# prior), n_envs = J * K / 4. Hand-set, NOT tuned: the studies run so far (benchmarks/results/tuning/README.md:
# VBPPE on Hopper-v5 and HalfCheetah-v5 with the zoo's -optimize, one seed per trial, 3e5-1e6 steps, search space
# sb3_vbppe/zoo/samplers.py) found no setting that held on other seeds, so none is applied; n_timesteps are the
# benchmark's equal-step budgets.
Swimmer-v5:
  n_envs: 16
  n_timesteps: !!float 2e+06
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 4
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 0.25
  min_std: 0.001
  normalize_observations: True

InvertedDoublePendulum-v5:
  n_envs: 16
  n_timesteps: !!float 1e+06
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 4
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 0.25
  min_std: 0.001
  normalize_observations: True

# Hopper-v5 without ARS's alive_bonus_offset: -1. With it, VBPPE's tuning trials (seed 100, 1e6 steps) mostly stayed
# below the ~1000 that a standing Hopper earns; without it they reached ~1000 (benchmarks/results/tuning/README.md).
# The benchmark's seed-0 runs with the offset (3e6 steps, VBPPE 629.7, EPHE-RW 153.5, against 1027.5 and 406.6
# without) agree, but an evaluation seed does not choose an entry: the tuning trials do.
Hopper-v5:
  n_envs: 16
  n_timesteps: !!float 3e+06
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 4
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 0.25
  min_std: 0.001
  normalize_observations: True

HalfCheetah-v5:
  n_envs: 16
  n_timesteps: !!float 3e+06
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 4
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 0.25
  min_std: 0.001
  normalize_observations: True

Walker2d-v5:
  n_envs: 16
  n_timesteps: !!float 3e+06
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 4
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 0.25
  min_std: 0.001
  normalize_observations: True
  alive_bonus_offset: -1  # as the RL Zoo's ARS entry: cancels the alive bonus of 1 per step in the fitness

# Classic control and Box2D at the RL Zoo's ARS budgets, for benchmarks/zoo_table.py (issue 32; Box2D:
# pip install -e ".[box2d]"). TUNED where the comment says so (CartPole-v1: benchmarks.tune on the tuning
# seeds 100-104, benchmarks/results/tuning/README.md); the others hand-set, one setting for all: ARS's linear policy
# with observation normalisation inside the policy, J = 16 candidates of one episode each (K = 1: the returns of one policy vary
# little next to the spread between candidates), n_envs = J. The tuning seeds' runs: benchmarks/results/zoo_table_tuning.
# Discrete actions (CartPole, Acrobot, MountainCar, LunarLander): the argmax of the network's outputs, the
# ensemble's majority vote (docs/algorithm.md "Acting and measuring"). MountainCarContinuous-v0 had a 2e6-step MLP entry
# (benchmarks/results/zoo.md: 95.2 with seed 0, solved only after 8e5 steps); it now has the zoo's ARS budget.
# CartPole-v1: TUNED, trial 15 of the study ephe_rw_cartpole_5seeds (benchmarks/results/tuning/README.md):
# python -m benchmarks.tune, 20 trials of the zoo's 5e4 steps on each of seeds 100-104, TPE over the search space of
# sb3_vbppe/zoo/samplers.py; 500.0 on all 5 seeds, against 270.6 for the hand-set entry it replaces (J = 8, KL 0.5,
# ESS 0.5, min_std 0.001), scored in the same study (--enqueue-entry).
CartPole-v1:
  n_envs: 34
  n_timesteps: !!float 5e4
  policy: 'LinearPolicy'
  population_size: 34
  n_eval_episodes: 1
  kl_bound: 0.3648
  ess_fraction: 0.3023
  init_std: 0.1046
  min_std: 0.00198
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
  min_std: 0.001
  normalize_observations: True

MountainCar-v0:
  n_envs: 16
  n_timesteps: !!float 5e5
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 1
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 1.0
  min_std: 0.001
  normalize_observations: True

MountainCarContinuous-v0:
  n_envs: 16
  n_timesteps: !!float 5e5
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 1
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 1.0
  min_std: 0.001
  normalize_observations: True

LunarLander-v3:
  n_envs: 16
  n_timesteps: !!float 2e6
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 1
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 1.0
  min_std: 0.001
  normalize_observations: True

LunarLanderContinuous-v3:
  n_envs: 16
  n_timesteps: !!float 2e6
  policy: 'LinearPolicy'
  population_size: 16
  n_eval_episodes: 1
  kl_bound: 0.5
  ess_fraction: 0.5
  init_std: 1.0
  min_std: 0.001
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
  min_std: 0.001
  normalize_observations: True
