"""
Observation moments of an iteration's rollouts, for ARS-style observation normalisation (:mod:`sb3_vbppe.common.obs_norm`
holds the running statistics, part of the policy).

* :class:`JobMoments` collects each job's (episode's) count, sum and sum of squares of its observations, shifted by
  the iteration's frozen mean. Per-job sums make the iteration's statistics independent of which slot or worker ran a
  job (the Ray workers return their jobs' sums); they are combined in job order (:func:`moments_from_sums`).
* :class:`RolloutInputs` turns a step's observations into the network's float32 inputs, recording the moments and
  applying the frozen normalisation on the way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sb3_vbppe.rollout.protocols import RolloutPolicy


@dataclass(frozen=True)
class ObservationMoments:
    """Count, mean and sum of squared deviations ``m2`` (float64, per feature) of a set of observations."""

    count: float
    mean: np.ndarray
    m2: np.ndarray


class JobMoments:
    """
    Per-job shifted sums of the observations fed to the network during one iteration.

    :param n_jobs: number of jobs (``J * K``, or a worker's chunk)
    :param shift: the frozen mean the sums are taken around (float64, ``(obs_dim,)``)
    """

    def __init__(self, n_jobs: int, shift: np.ndarray) -> None:
        self.shift = np.asarray(shift, dtype=np.float64)
        self.counts = np.zeros(n_jobs)
        self.sums = np.zeros((n_jobs, self.shift.shape[0]))
        self.squares = np.zeros((n_jobs, self.shift.shape[0]))

    def add(self, features: np.ndarray, jobs: np.ndarray) -> None:
        """Add one observation per row of ``features`` to the job of that row (``jobs`` are distinct)."""
        deviation = features - self.shift
        self.counts[jobs] += 1.0
        self.sums[jobs] += deviation
        self.squares[jobs] += deviation * deviation

    def moments(self) -> ObservationMoments:
        """The moments of all jobs' observations together (sums taken in job order)."""
        return moments_from_sums(self.counts, self.sums, self.squares, self.shift)


def moments_from_sums(counts: np.ndarray, sums: np.ndarray, squares: np.ndarray, shift: np.ndarray) -> ObservationMoments:
    """Combine per-job shifted sums ``(n_jobs,)``, ``(n_jobs, d)``, ``(n_jobs, d)`` into :class:`ObservationMoments`."""
    count = float(counts.sum())
    if count == 0.0:
        return ObservationMoments(0.0, np.asarray(shift, dtype=np.float64).copy(), np.zeros(shift.shape[0]))
    total, total_sq = sums.sum(axis=0), squares.sum(axis=0)
    return ObservationMoments(count, shift + total / count, np.maximum(total_sq - total * total / count, 0.0))


class RolloutInputs:
    """
    The rollouts' seam: observations to the network's float32 inputs for one iteration. Without normalisation it is
    the policy's ``obs_to_array``; with it, it also records each job's moments and applies the frozen normalisation.

    :param policy: the policy (its ``obs_to_array`` and ``obs_normalizer``)
    :param n_jobs: the jobs of this iteration (or chunk), indexed ``0 .. n_jobs - 1``
    """

    def __init__(self, policy: RolloutPolicy, n_jobs: int) -> None:
        self.obs_to_array = policy.obs_to_array
        normalizer = policy.obs_normalizer
        self.moments = None if normalizer is None else JobMoments(n_jobs, normalizer.mean_array())
        self._normalizer = normalizer

    def __call__(self, observations: np.ndarray, jobs: np.ndarray) -> np.ndarray:
        """Inputs for a batch of observations; ``jobs[i]`` is the job of row ``i`` (negative: an idle slot)."""
        features = self.obs_to_array(observations)
        if self.moments is None or self._normalizer is None:
            return features
        busy = jobs >= 0
        if busy.all():
            self.moments.add(features, jobs)
        else:
            self.moments.add(features[busy], jobs[busy])
        return self._normalizer.normalize(features)
