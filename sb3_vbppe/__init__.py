"""sb3-vbppe: Variational Bayesian Parameter-Based Policy Exploration for Stable-Baselines3."""

import os

from sb3_vbppe.common import NormalGammaPrior

# Read version from file (the single version source, as in Stable-Baselines3)
version_file = os.path.join(os.path.dirname(__file__), "version.txt")
with open(version_file) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = ["NormalGammaPrior", "__version__"]
