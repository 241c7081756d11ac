"""sb3-vbppe: Variational Bayesian Parameter-Based Policy Exploration for Stable-Baselines3."""

import os

from sb3_vbppe.common.normal_gamma import NormalGammaPrior
from sb3_vbppe.common.policies import LinearPolicy, MlpPolicy, ParameterPolicy
from sb3_vbppe.common.record import IterationCallback, IterationRecord
from sb3_vbppe.ephe_rw import EPHERW
from sb3_vbppe.vbppe import VBPPE

# Read version from file (the single version source, as in Stable-Baselines3)
version_file = os.path.join(os.path.dirname(__file__), "version.txt")
with open(version_file) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = [
    "EPHERW",
    "VBPPE",
    "IterationCallback",
    "IterationRecord",
    "LinearPolicy",
    "MlpPolicy",
    "NormalGammaPrior",
    "ParameterPolicy",
    "__version__",
]
