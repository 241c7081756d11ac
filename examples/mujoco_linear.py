"""A linear policy with ARS-style observation normalisation on Hopper-v5 (``pip install "sb3-vbppe[mujoco,zoo]"``)."""

from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_vbppe import VBPPE
from sb3_vbppe.zoo import load_entry

entry = load_entry("vbppe", "Hopper-v5")  # the shipped zoo entry: LinearPolicy, normalised observations, J=16, K=4
env = make_vec_env("Hopper-v5", n_envs=entry.pop("n_envs"), seed=0)
n_timesteps = int(entry.pop("n_timesteps"))
model = VBPPE(env=env, seed=0, **entry)  # entry has policy="LinearPolicy", normalize_observations=True, ...
model.learn(total_timesteps=n_timesteps)
print(evaluate_policy(model, make_vec_env("Hopper-v5", n_envs=1, seed=1), n_eval_episodes=10))
