"""Fewer episodes per candidate: the settings of the sample-efficiency pages (benchmarks/results/)."""

from sb3_vbppe import VBPPE
from sb3_vbppe.envs import make_vec_pendulum

# Replicates only (the paper's reward posterior), J = 26, K = 13: the most robust setting of sample_efficiency.md
model = VBPPE("MlpPolicy", make_vec_pendulum(26 * 13, seed=0), n_eval_episodes=13, seed=0)
model.learn(total_timesteps=27_040_000)

# One episode per candidate, a population of 52, each scored by its own return, with common random numbers (every
# candidate starts from the same initial state) and a larger step (ess_fraction 0.3: the KL bound, not the ESS bound,
# sets it): the best setting over 6e6 steps in reward_model.md (all 10 seeds at or above -200 from about 3e6-5e6 on)
steady = VBPPE(
    "MlpPolicy",
    make_vec_pendulum(52, seed=0),  # common random numbers in process: one env per episode of an iteration
    population_size=52,
    n_eval_episodes=1,
    ess_fraction=0.3,
    reward_model="regression",
    reward_history=0,
    reward_model_kwargs=dict(kernel="none"),
    common_random_numbers=True,
    seed=0,
)
steady.learn(total_timesteps=6_000_000)

# J = 26, one episode per candidate, the paper's step: the fastest median at 2e6 steps, but seeds can stick (one of
# 10 at -827) and it narrows on noise and gives ground on longer runs
fast = VBPPE(
    "MlpPolicy",
    make_vec_pendulum(26, seed=0),
    n_eval_episodes=1,
    reward_model="regression",
    reward_history=0,
    reward_model_kwargs=dict(kernel="none"),
    common_random_numbers=True,
    seed=0,
)
fast.learn(total_timesteps=2_000_000)
