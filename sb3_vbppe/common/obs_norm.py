"""
Observation normalisation as in ARS "V2" (Mania et al. 2018): a running mean and variance of the observations, part
of the policy, frozen during an iteration and updated after it from all observations of its episodes.

* :class:`ObservationNormalizer` is the policy's state (an ``nn.Module`` of float64 buffers, saved and loaded with
  the model). The network sees ``(x - mean) / sqrt(var + EPSILON)``, in rollouts and in ``predict`` alike.
* :class:`~sb3_vbppe.rollout.moments.JobMoments` (the rollout engine's) collects, during an iteration, each job's
  (episode's) count, sum and sum of squares of its observations, shifted by the frozen mean. Per-job sums make the
  iteration's statistics independent of which slot or worker ran a job (the Ray workers return their jobs' sums), and
  they are combined in job order.
* :meth:`ObservationNormalizer.update` merges an iteration's moments into the running ones (Chan, Golub and LeVeque's
  parallel mean/variance update).

Unlike wrapping the env in SB3's ``VecNormalize``, whose statistics move at every step (so the candidates of one
iteration are evaluated under different normalisations, and the statistics must be saved beside the model), every
candidate of an iteration here sees the same normalisation, and the statistics are part of the saved policy.
Normalised observations are not clipped (ARS does not clip; ``VecNormalize`` clips at 10 by default).
"""

from __future__ import annotations

import numpy as np
import torch as th
from torch import nn

from sb3_vbppe.rollout.moments import ObservationMoments

#: Added to the variance before the square root (as SB3's ``VecNormalize``): constant features stay finite.
EPSILON = 1e-8


class ObservationNormalizer(nn.Module):
    """
    Running mean and variance of ``obs_dim`` features; starts at mean 0, variance 1 and count 0.

    :param obs_dim: number of (flattened) features
    """

    count: th.Tensor
    mean: th.Tensor
    var: th.Tensor

    def __init__(self, obs_dim: int) -> None:
        super().__init__()
        self.register_buffer("count", th.zeros((), dtype=th.float64))
        self.register_buffer("mean", th.zeros(obs_dim, dtype=th.float64))
        self.register_buffer("var", th.ones(obs_dim, dtype=th.float64))

    def shift_and_scale(self) -> tuple[np.ndarray, np.ndarray]:
        """The float32 ``mean`` and ``sqrt(var + EPSILON)`` the network's inputs are normalised with."""
        return self.mean_array().astype(np.float32), np.sqrt(_to_numpy(self.var) + EPSILON).astype(np.float32)

    def mean_array(self) -> np.ndarray:
        """The running mean as a float64 numpy array (wherever the policy's buffers live)."""
        return _to_numpy(self.mean)

    def normalize(self, features: np.ndarray) -> np.ndarray:
        """Normalised float32 features ``(n, obs_dim)`` (a new array)."""
        shift, scale = self.shift_and_scale()
        out = features - shift
        out /= scale
        return out

    def normalize_tensor(self, features: th.Tensor) -> th.Tensor:
        """:meth:`normalize` for a float32 tensor on any device (``predict``)."""
        shift, scale = (th.as_tensor(a, device=features.device) for a in self.shift_and_scale())
        return (features - shift) / scale

    def update(self, moments: ObservationMoments) -> None:
        """Merge an iteration's moments into the running statistics (parallel update; exact for count 0)."""
        if moments.count <= 0:
            return
        count_a, mean_a = float(self.count), self.mean_array()
        m2_a = _to_numpy(self.var) * count_a
        count = count_a + moments.count
        delta = moments.mean - mean_a
        mean = mean_a + delta * (moments.count / count)
        m2 = m2_a + moments.m2 + delta**2 * (count_a * moments.count / count)
        self.count.fill_(count)
        self.mean.copy_(th.as_tensor(mean))  # copy_ moves to the buffers' device
        self.var.copy_(th.as_tensor(m2 / count))


def _to_numpy(tensor: th.Tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy()
