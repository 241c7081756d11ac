"""
The noise of a one-episode comparison, for :class:`~sb3_vbppe.vbppe.reward_models.PooledNoise`: each candidate is
scored by its own mean fitness, and ``v_tilde = scale * sigma**2 / K`` with ``sigma**2`` one noise variance of a single
episode's fitness, pooled over the population (homoscedastic noise; ``docs/algorithm.md``, section 11, its paragraph
on an honest noise at ``K = 1``).

Where ``sigma**2`` comes from:

* ``K >= 2``: the iteration's own ``(J, K)`` table (:func:`pooled_noise_variance`: the within-candidate variance, or
  under common random numbers the residual of the two-way model candidate + episode).
* ``K = 1`` with ``probes = m`` (``m >= 2``): a candidate's one return says nothing about its noise, so the
  iteration's first ``m`` candidates (i.i.d. draws, or mirrored pairs) run one more episode each, in the same request
  as the ``J`` main episodes (:class:`~sb3_vbppe.common.reward_model.ExtraEpisodes`). Under common random numbers the
  ``m`` probes share a second initial state (seed ``env_seed + 1``, where the main episodes all start from
  ``env_seed``), so the ``(m, 2)`` table of main and probe fitness gives the two-way residual with ``m - 1`` degrees of
  freedom; without them every episode has its own seed and the table gives the within-candidate variance with ``m``
  degrees of freedom. The probes' steps count in ``num_timesteps`` like any other; their returns do not score the
  candidates.
* ``pool = N`` (``N >= 1``): the sums of squares and degrees of freedom of this iteration and the last ``N - 1`` are
  pooled (:class:`NoiseHistory`, saved, loaded and rolled back with the model), so that a few probes per iteration
  still give a steady estimate. ``N = 1``: this iteration's table alone.
"""

from __future__ import annotations

import numpy as np
import torch as th

from sb3_vbppe.common.ring import IterationRing


def pooled_noise_variance(fitness: np.ndarray, common_episodes: bool = False) -> float:
    """
    One noise variance of a single episode's fitness, pooled over all candidates (homoscedastic noise).

    Without common random numbers it is the within-candidate variance, ``sum (R_jk - Rbar_j)**2 / (J (K - 1))``; with
    them (episode ``k`` of every candidate starts from the same state) the part of the spread that all candidates share
    (episode ``k``'s own difficulty) does not affect their comparison, and it is the residual of the two-way model
    ``R_jk = a_j + b_k + e_jk``: ``sum (R_jk - Rbar_j - Rbar_k + Rbar)**2 / ((J - 1)(K - 1))``.

    :param fitness: ``(J, K)`` with ``K >= 2`` (and ``J >= 2`` with ``common_episodes``)
    :param common_episodes: whether episode ``k`` of every candidate shares its initial state
    """
    fitness = np.asarray(fitness, dtype=np.float64)
    residual = fitness - fitness.mean(axis=1, keepdims=True)
    if common_episodes:
        residual = residual - residual.mean(axis=0, keepdims=True)
    return float(np.sum(residual**2)) / noise_dof(fitness.shape, common_episodes)


def noise_dof(shape: tuple[int, ...], common_episodes: bool = False) -> int:
    """
    The degrees of freedom of :func:`pooled_noise_variance` for a ``(J, K)`` table: ``(J - 1)(K - 1)`` under common
    random numbers (the two-way residual), else ``J (K - 1)`` (within each candidate).
    """
    n_candidates, replicates = shape
    return (n_candidates - 1) * (replicates - 1) if common_episodes else n_candidates * (replicates - 1)


def noise_sums(table: np.ndarray, common_episodes: bool) -> tuple[float, int]:
    """
    The noise sum of squares and its degrees of freedom (:func:`noise_dof`) of one ``(n, k)`` table (``k >= 2``).
    """
    dof = noise_dof(np.shape(table), common_episodes)
    return pooled_noise_variance(table, common_episodes) * dof, dof


class NoiseHistory(IterationRing):
    """
    The noise sums ``(SS, dof)`` of the last ``pool`` iterations, as module buffers (saved, loaded and rolled
    back with the model).

    :param pool: iterations pooled, >= 1
    """

    ss: th.Tensor
    dof: th.Tensor

    def __init__(self, pool: int) -> None:
        super().__init__(pool, 1, dict(ss=(), dof=()))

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
