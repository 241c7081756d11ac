"""EPHE-RW, the paper's baseline, with its std floor, on Pendulum-v1."""

from sb3_vbppe import EPHERW
from sb3_vbppe.envs import evaluate_pendulum, make_vec_pendulum

model = EPHERW("MlpPolicy", make_vec_pendulum(26 * 26, seed=0), min_std=1e-3, seed=0)
model.learn(total_timesteps=1000 * 135_200)
print(f"u*: {evaluate_pendulum(model, n_episodes=100, seed=1).mean():.1f}")
