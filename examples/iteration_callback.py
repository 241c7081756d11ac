"""A callback called after every completed iteration, beside SB3's own callbacks."""

from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

from sb3_vbppe import VBPPE, IterationCallback
from sb3_vbppe.envs import make_vec_pendulum


class PrintEss(IterationCallback):
    def _on_iteration_end(self) -> bool:
        record = self.model.last_iteration  # a frozen IterationRecord of what the iteration did
        print(record.iteration, record.returns.mean(), record.ess, record.status)
        return bool(record.returns.mean() < -200)  # False stops training after this iteration, which is kept


model = VBPPE("MlpPolicy", make_vec_pendulum(676, seed=0), seed=0)
checkpoints = CheckpointCallback(save_freq=50 * 135_200 // 676, save_path="checkpoints")  # every 50 iterations
model.learn(total_timesteps=1000 * 135_200, callback=CallbackList([PrintEss(), checkpoints]))
