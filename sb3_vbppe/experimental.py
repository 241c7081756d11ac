"""
Experimental options: kept so that earlier runs can be repeated, not recommended. Each measured as losing everywhere
it was tried (``benchmarks/results/reward_model.md`` and its appendix); they may change or go without a deprecation
period.

* :class:`ExperimentalGaussianProcess`: :class:`~sb3_vbppe.vbppe.reward_models.GaussianProcess` with the linear kernel
  (no better than the squared exponential on Pendulum's tuning seeds, -1213 against -1210 at 2e6 steps) and the
  per-iteration offsets for common random numbers (third round: they changed nothing that matters).
"""

from sb3_vbppe.vbppe.reward_models import ExperimentalGaussianProcess

__all__ = ["ExperimentalGaussianProcess"]
