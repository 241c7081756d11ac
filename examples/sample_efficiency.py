"""Fewer episodes per candidate: J = 26, K = 13, the most robust setting of the sample-efficiency sweep."""

from sb3_vbppe import VBPPE
from sb3_vbppe.envs import make_vec_pendulum

model = VBPPE("MlpPolicy", make_vec_pendulum(26 * 13, seed=0), n_eval_episodes=13, seed=0)
model.learn(total_timesteps=27_040_000)

# Faster at a few million steps, less robust (benchmarks/results/reward_model.md): one episode per candidate, each
# scored by its own return, with common random numbers (every candidate starts from the same initial state)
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
