"""The population's episodes on Ray workers (``pip install "sb3-vbppe[ray]"``); the same run for any worker layout."""

from sb3_vbppe import VBPPE
from sb3_vbppe.distributed import RayEvaluator
from sb3_vbppe.envs import make_vec_pendulum

# Two workers, each stepping 338 numpy pendulums; RayEvaluator("Hopper-v5", num_workers=8, envs_per_worker=8,
# chunks_per_worker=4) runs gymnasium envs. A cluster: address="auto" (see the Ray guide).
evaluator = RayEvaluator("Pendulum-v1", num_workers=2, envs_per_worker=338, vectorized=True)
model = VBPPE("MlpPolicy", make_vec_pendulum(1, seed=0), evaluator=evaluator, seed=0)
model.learn(total_timesteps=100 * 135_200)
model.save("vbppe_ray")  # the evaluator is not saved, as an env is not
model = VBPPE.load("vbppe_ray", env=make_vec_pendulum(1, seed=0), evaluator=evaluator)
evaluator.close()  # releases the actors
