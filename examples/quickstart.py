"""Quick start: train VBPPE on Pendulum-v1, save, load, act and evaluate."""

import gymnasium as gym
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_vbppe import VBPPE
from sb3_vbppe.envs import make_vec_pendulum

# The paper's settings are the defaults: J = 26 candidates x K = 26 episodes per iteration, MLP [40, 40] tanh.
# make_vec_pendulum steps 676 numpy pendulums at once (any gymnasium env or SB3 VecEnv works, only slower).
model = VBPPE("MlpPolicy", make_vec_pendulum(676, seed=0), verbose=1, seed=0)
model.learn(total_timesteps=200 * 135_200)  # 200 iterations of 676 episodes of 200 steps
model.save("vbppe_pendulum")

model = VBPPE.load("vbppe_pendulum")
env = gym.make("Pendulum-v1")
obs, _ = env.reset(seed=0)
action, _ = model.predict(obs, deterministic=True)  # the ensemble policy u*: the mean action of 32 sampled policies
mean_return, std_return = evaluate_policy(model, env, n_eval_episodes=5)
print(f"u* over 5 episodes: {mean_return:.1f} +- {std_return:.1f}")
