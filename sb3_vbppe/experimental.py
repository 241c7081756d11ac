"""
Experimental options: kept so that earlier runs can be repeated, not recommended. Each measured as losing everywhere
it was tried (``benchmarks/results/reward_model.md`` and its appendix); they may change or go without a deprecation
period.

* :class:`ExperimentalGaussianProcess`: :class:`~sb3_vbppe.vbppe.reward_models.GaussianProcess` with the linear kernel
  (no better than the squared exponential on Pendulum's tuning seeds, -1213 against -1210 at 2e6 steps) and the
  per-iteration offsets for common random numbers (third round: they changed nothing that matters).
"""

from __future__ import annotations

from typing import Any

from sb3_vbppe.vbppe.gaussian_process import KERNELS, Kernel
from sb3_vbppe.vbppe.reward_models import DEFAULT_HISTORY, GaussianProcess

__all__ = ["ExperimentalGaussianProcess"]


class ExperimentalGaussianProcess(GaussianProcess):
    """
    :class:`~sb3_vbppe.vbppe.reward_models.GaussianProcess` with the options that measured as losing.

    :param history: ``N`` >= 0, the earlier iterations it also fits on
    :param kernel: ``"rbf"`` (squared exponential, the package's) or ``"linear"`` (Bayesian linear regression on the
        whitened parameters)
    :param iteration_offsets: give each iteration its own fixed offset: every iteration's mean fitness is taken out
        before the fit, so only the comparisons within an iteration inform it (what common random numbers would call
        for)
    """

    def __init__(self, history: int = DEFAULT_HISTORY, kernel: Kernel = "rbf", iteration_offsets: bool = False) -> None:
        super().__init__(history)
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
        if not isinstance(iteration_offsets, bool):
            raise TypeError(f"iteration_offsets must be a bool, got {iteration_offsets!r}")
        self._kernel = kernel
        self._iteration_offsets = iteration_offsets

    def _arguments(self) -> dict[str, Any]:
        arguments = super()._arguments()
        if self._kernel != "rbf":
            arguments["kernel"] = self._kernel
        if self._iteration_offsets:
            arguments["iteration_offsets"] = True
        return arguments
