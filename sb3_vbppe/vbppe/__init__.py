from sb3_vbppe.common.policies import LinearPolicy, MlpPolicy
from sb3_vbppe.common.reward_model import RewardModel, SampleMean
from sb3_vbppe.vbppe.reward_models import GaussianProcess, PooledNoise, Replicates
from sb3_vbppe.vbppe.vbppe import VBPPE

__all__ = ["VBPPE", "GaussianProcess", "LinearPolicy", "MlpPolicy", "PooledNoise", "Replicates", "RewardModel", "SampleMean"]
