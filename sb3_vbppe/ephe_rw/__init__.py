from sb3_vbppe.common.policies import LinearPolicy, MlpPolicy
from sb3_vbppe.ephe_rw.ephe_rw import EPHERW

__all__ = ["EPHERW", "LinearPolicy", "MlpPolicy"]
