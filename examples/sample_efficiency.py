"""Fewer episodes per candidate: the settings of the sample-efficiency pages (benchmarks/results/)."""

from sb3_vbppe import VBPPE
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.vbppe import PooledNoise, SampleMean

# Replicates only (the paper's reward posterior), J = 26, K = 13: the most robust setting of sample_efficiency.md
model = VBPPE("MlpPolicy", make_vec_pendulum(26 * 13, seed=0), n_eval_episodes=13, seed=0)
model.learn(total_timesteps=27_040_000)

# One episode per candidate, a population of 52, with common random numbers (every candidate starts from the same
# initial state), a larger step (ess_fraction 0.3, kl_bound 1) and v_tilde = 3% of the noise variance that 4 probe
# episodes per iteration measure (pooled over 10 iterations): the best setting over 1e7 steps in reward_model.md
# (seventh round: all 10 evaluation seeds at or above -200 to the end, 7 of 10 there at 2e6)
probed = VBPPE(
    "MlpPolicy",
    make_vec_pendulum(52 + 4, seed=0),  # common random numbers in process: one env per episode, the probes' too
    population_size=52,
    n_eval_episodes=1,
    ess_fraction=0.3,
    kl_bound=1.0,
    reward_model=PooledNoise(probes=4, pool=10, scale=0.03),
    common_random_numbers=True,
    seed=0,
)
probed.learn(total_timesteps=10_000_000)

# The same without the noise (each candidate scored by its own return, v_tilde = 0) and the paper's KL bound: as good
# over 6e6 steps (all 10 seeds at or above -200 from about 3e6-5e6 on), narrowing on noise over longer runs
steady = VBPPE(
    "MlpPolicy",
    make_vec_pendulum(52, seed=0),  # common random numbers in process: one env per episode of an iteration
    population_size=52,
    n_eval_episodes=1,
    ess_fraction=0.3,
    reward_model=SampleMean(),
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
    reward_model=SampleMean(),
    common_random_numbers=True,
    seed=0,
)
fast.learn(total_timesteps=2_000_000)
