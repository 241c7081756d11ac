"""
The noise of a one-episode comparison, for ``reward_model="regression"`` with ``kernel="independent"``: each
candidate is scored by its own mean fitness, and ``v_tilde = noise_scale * sigma**2 / K`` with ``sigma**2`` one noise
variance of a single episode's fitness (``docs/algorithm.md``, section 11, its paragraph on an honest noise at ``K = 1``).

Where ``sigma**2`` comes from:

* ``K >= 2``: the iteration's own ``(J, K)`` table (:func:`~sb3_vbppe.common.reward_models.pooled_noise_variance`:
  the within-candidate variance, or under common random numbers the residual of the two-way model candidate +
  episode).
* ``K = 1`` with ``noise_probes = m`` (``m >= 2``): a candidate's one return says nothing about its noise, so the
  iteration's first ``m`` candidates (i.i.d. draws, or mirrored pairs) run one more episode each, in the same request
  as the ``J`` main episodes. Under common random numbers the ``m`` probes share a second initial state
  (:func:`probe_state_offsets`: seed ``env_seed + 1``, where the main episodes all start from ``env_seed``), so the
  ``(m, 2)`` table of main and probe fitness gives the two-way residual with ``m - 1`` degrees of freedom; without
  them every episode has its own seed and the table gives the within-candidate variance with ``m`` degrees of
  freedom. The probes' steps count in ``num_timesteps`` like any other; their returns do not score the candidates.
* ``noise_pool = N`` (``N >= 1``): the sums of squares and degrees of freedom of this iteration and the last ``N - 1``
  are pooled (:class:`NoiseHistory`, saved, loaded and rolled back with the model), so that a few probes per
  iteration still give a steady estimate. ``N = 1``: this iteration's table alone.

``noise_scale`` (``> 0``, default 1: the honest noise) tempers it: Pendulum's measurements (``benchmarks/results/
reward_model.md``, fifth and sixth rounds) found the honest noise too strong a brake at ``K = 1`` and 3% of it the
best trade of speed against the search's width.
"""

from __future__ import annotations

import numpy as np
import torch as th

from sb3_vbppe.common.reward_models import noise_dof, pooled_noise_variance
from sb3_vbppe.common.ring import IterationRing


def probe_state_offsets(population_size: int, noise_probes: int, n_episodes: int) -> np.ndarray:
    """
    The per-row seed shifts of an iteration's request with probes (common random numbers): 0 for the ``J`` candidates,
    ``K`` for the ``m`` probe rows, which therefore start from the second shared state.
    """
    return np.r_[np.zeros(population_size, dtype=np.int64), np.full(noise_probes, n_episodes, dtype=np.int64)]


def noise_sums(table: np.ndarray, common_episodes: bool) -> tuple[float, int]:
    """
    The noise sum of squares and its degrees of freedom
    (:func:`~sb3_vbppe.common.reward_models.noise_dof`) of one ``(n, k)`` table (``k >= 2``).
    """
    dof = noise_dof(np.shape(table), common_episodes)
    return pooled_noise_variance(table, common_episodes) * dof, dof


class NoiseHistory(IterationRing):
    """
    The noise sums ``(SS, dof)`` of the last ``noise_pool`` iterations, as module buffers (saved, loaded and rolled
    back with the model).

    :param noise_pool: iterations pooled, >= 1
    """

    ss: th.Tensor
    dof: th.Tensor

    def __init__(self, noise_pool: int) -> None:
        super().__init__(noise_pool, 1, dict(ss=(), dof=()))

    def add(self, ss: float, dof: int) -> None:  # type: ignore[override]
        """Keep one iteration's sum of squares and degrees of freedom (the oldest iteration drops out)."""
        super().add(ss=np.array([ss]), dof=np.array([dof]))

    def pooled(self) -> tuple[float, int]:
        """The pooled noise variance ``sum SS / sum dof`` of the iterations kept, and ``sum dof`` (``(0, 0)`` if none)."""
        slots = self.slots_newest_first()
        if not slots:
            return 0.0, 0
        dof = int(self.rows("dof", slots).sum())
        return (float(self.rows("ss", slots).sum()) / dof if dof else 0.0), dof
