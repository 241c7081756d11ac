"""
Export a trained VBPPE policy to ONNX and TorchScript, then drive Pendulum-v1 with each file and compare the actions
with ``model.predict`` at every step (docs/guide/export.md). Needs the `export` extra: pip install "sb3-vbppe[export]".
"""

import gymnasium as gym
import numpy as np
import onnxruntime as ort
import torch as th

from sb3_vbppe import VBPPE
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.export import export_onnx, export_torchscript

# A small run: 8 candidates x 8 episodes per iteration, the observation normalisation on (it is exported too)
model = VBPPE(
    "MlpPolicy", make_vec_pendulum(64, seed=0), population_size=8, n_eval_episodes=8, normalize_observations=True, seed=0
)
model.learn(total_timesteps=10 * 12_800)  # 10 iterations of 64 episodes of 200 steps

# The acting ensemble u* (32 networks, their mean action), observation normalisation and action unscaling in one graph
export_onnx(model, "vbppe_pendulum.onnx")
export_torchscript(model, "vbppe_pendulum.pt")

session = ort.InferenceSession("vbppe_pendulum.onnx", providers=["CPUExecutionProvider"])
scripted = th.jit.load("vbppe_pendulum.pt")  # plain torch: neither this package nor SB3 is needed to run it

env = gym.make("Pendulum-v1")
obs, _ = env.reset(seed=0)
episode_return, done = 0.0, False
while not done:
    batch = obs[None].astype(np.float32)  # the files take a batch: (batch, 3) float32
    (action,) = session.run(None, {"observation": batch})[0]
    with th.no_grad():
        scripted_action = scripted(th.as_tensor(batch))[0].numpy()
    expected, _ = model.predict(obs, deterministic=True)
    # Equal up to float32 rounding (the runtimes sum the matrix products in other orders)
    np.testing.assert_allclose(action, expected, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(scripted_action, expected, rtol=1e-6, atol=1e-5)
    obs, reward, terminated, truncated, _ = env.step(action)
    episode_return += float(reward)
    done = terminated or truncated
print(f"ONNX policy, one episode: return {episode_return:.1f} (the same actions as model.predict at every step)")
