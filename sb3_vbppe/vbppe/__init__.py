from sb3_vbppe.common.policies import MlpPolicy
from sb3_vbppe.vbppe.vbppe import VBPPE

__all__ = ["VBPPE", "MlpPolicy"]
