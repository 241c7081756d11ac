from sb3_vbppe.common.policies import LinearPolicy, MlpPolicy
from sb3_vbppe.vbppe.vbppe import VBPPE

__all__ = ["VBPPE", "LinearPolicy", "MlpPolicy"]
