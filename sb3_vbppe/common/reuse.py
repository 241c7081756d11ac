"""
Importance-sampled reuse of the last ``L`` iterations' samples (paper section V.A; ``docs/algorithm.md`` section 10).

Each iteration's candidates ``theta_j``, their reward estimates ``(r_j, v_j)`` (eqs. 7, 8: a candidate's mean return
does not depend on the iteration it was drawn in) and ``log q_j(theta_j)`` under the distribution ``q_j`` they were
drawn from are kept for ``L`` iterations. The next iterations weight them together with their own candidates, with
the paper's ``H^(theta) = H(theta) + log p(theta) - log q(theta)``, i.e. an importance log-ratio
``rho_j = log p(theta_j) - log q_j(theta_j)`` under the *current* distribution ``p``. Guards against degenerate
importance weights, all standard:

* an old iteration is reused only while its own importance weights are usable: their effective sample size (Kish's,
  ``(sum exp rho)**2 / sum exp(2 rho)`` over that iteration's samples) must be at least :data:`MIN_REUSE_ESS_FRACTION`
  of its ``J`` samples. In high dimension successive distributions are tens of nats apart (the paper's 1841-weight
  Pendulum network: log-ratios spread over hundreds of nats, ``benchmarks/results/sample_efficiency.md``) and this
  check drops them; with few weights they pass;
* samples whose ratio ``p / q`` has fallen below :data:`MIN_RATIO` are dropped (the current distribution has left
  them; they would only carry rounding noise);
* ratios above ``sqrt(N)`` times their mean are truncated to it (truncated importance sampling, Ionides 2008,
  J. Comput. Graph. Stat. 17(2)), so no single old sample can take over the weights;
* and :func:`weigh_samples` solves again without reuse when the pooled weights break the ESS bound already at
  ``c1 = 0``, so reuse never makes an update rest on fewer effective samples than the paper's algorithm would.

The buffer is an ``nn.Module`` whose state lives in buffers, so it is saved, loaded and rolled back with the model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_vbppe.common.distributions import SearchDistribution
from sb3_vbppe.common.ring import IterationRing
from sb3_vbppe.common.temperature import TemperatureSolution

#: Reused samples with ``p(theta) / q(theta)`` below this are dropped.
MIN_RATIO = 1e-3
#: An old iteration is reused only if the effective sample size of its importance weights is at least this fraction
#: of its samples (half: below it, a few of them would carry most of the weight).
MIN_REUSE_ESS_FRACTION = 0.5


def importance_ess(log_ratio: np.ndarray) -> float:
    """Kish's effective sample size of the importance weights ``exp(log_ratio)``."""
    if log_ratio.size == 0:
        return 0.0
    weights = np.exp(log_ratio - log_ratio.max())
    return float(weights.sum() ** 2 / np.sum(weights * weights))


@dataclass(frozen=True)
class PooledSamples:
    """The samples an update weights: this iteration's candidates first, then the reused ones (newest first)."""

    #: parameter vectors ``(N, D)`` (float64)
    theta: np.ndarray
    #: ``log p(theta)`` under the current distribution, ``(N,)``
    log_prob: np.ndarray
    #: posterior mean returns ``(N,)``
    r_tilde: np.ndarray
    #: posterior variances of the mean returns ``(N,)``
    v_tilde: np.ndarray
    #: importance log-ratios ``log p - log q`` (truncated), ``(N,)``; 0 for the current candidates
    log_ratio: np.ndarray
    #: how many of the ``N`` are reused
    n_reused: int


def truncate_log_ratios(log_ratio: np.ndarray) -> np.ndarray:
    """Cap the ratios ``exp(rho)`` at ``sqrt(N)`` times their mean (Ionides 2008), in log space."""
    n = log_ratio.shape[0]
    peak = float(log_ratio.max())
    log_mean = peak + math.log(float(np.mean(np.exp(log_ratio - peak))))
    return np.minimum(log_ratio, log_mean + 0.5 * math.log(n))


class ReuseBuffer(IterationRing):
    """
    A ring of the last ``n_iterations`` iterations' samples: their candidates ``theta``, ``log q`` and reward
    estimates.

    :param n_iterations: ``L`` >= 1
    :param population_size: ``J``
    :param n_params: ``D``
    """

    theta: th.Tensor
    log_q: th.Tensor
    r_tilde: th.Tensor
    v_tilde: th.Tensor

    def __init__(self, n_iterations: int, population_size: int, n_params: int) -> None:
        super().__init__(n_iterations, population_size, dict(theta=(n_params,), log_q=(), r_tilde=(), v_tilde=()))

    def add(self, theta: np.ndarray, log_q: np.ndarray, r_tilde: np.ndarray, v_tilde: np.ndarray) -> None:  # type: ignore[override]
        """Keep one iteration's candidates, their ``log q`` and reward estimates (the oldest iteration drops out)."""
        super().add(theta=theta, log_q=log_q, r_tilde=r_tilde, v_tilde=v_tilde)

    def pool(
        self,
        distribution: SearchDistribution,
        theta: np.ndarray,
        log_prob: np.ndarray,
        r_tilde: np.ndarray,
        v_tilde: np.ndarray,
    ) -> PooledSamples:
        """
        This iteration's candidates (drawn from ``distribution``, with ``log_prob`` under it) and the kept ones that
        are not dropped, with their importance log-ratios under ``distribution``.
        """
        slots = self.slots_newest_first()
        if not slots:
            zeros = np.zeros(theta.shape[0])
            return PooledSamples(theta, log_prob, r_tilde, v_tilde, zeros, 0)
        old_theta = self.theta[slots].reshape(-1, self.theta.shape[-1])
        old_log_p = distribution.log_prob(old_theta).numpy()
        old_rho = old_log_p - self.log_q[slots].reshape(-1).numpy()
        population = self.theta.shape[1]
        usable = np.repeat(
            [importance_ess(rho) >= MIN_REUSE_ESS_FRACTION * population for rho in old_rho.reshape(len(slots), population)],
            population,
        )
        keep = usable & (old_rho >= math.log(MIN_RATIO))
        rho = truncate_log_ratios(np.concatenate([np.zeros(theta.shape[0]), old_rho[keep]]))
        return PooledSamples(
            theta=np.concatenate([theta, old_theta.numpy()[keep]]),
            log_prob=np.concatenate([log_prob, old_log_p[keep]]),
            r_tilde=np.concatenate([r_tilde, self.r_tilde[slots].reshape(-1).numpy()[keep]]),
            v_tilde=np.concatenate([v_tilde, self.v_tilde[slots].reshape(-1).numpy()[keep]]),
            log_ratio=rho,
            n_reused=int(keep.sum()),
        )


@dataclass(frozen=True)
class WeightedSamples:
    """What an update uses: the samples and their temperature solution (``weights`` align with ``theta``)."""

    theta: np.ndarray
    solution: TemperatureSolution
    n_reused: int


#: ``solve(r_tilde, v_tilde, log_prob, log_ratio) -> TemperatureSolution`` (``log_ratio`` ``None``: no reuse)
Solve = Callable[[np.ndarray, np.ndarray, np.ndarray, "np.ndarray | None"], TemperatureSolution]


def weigh_samples(
    buffer: ReuseBuffer | None,
    distribution: SearchDistribution,
    theta: np.ndarray,
    log_prob: np.ndarray,
    r_tilde: np.ndarray,
    v_tilde: np.ndarray,
    solve: Solve,
) -> WeightedSamples:
    """
    Weight this iteration's candidates (Algorithm 1, lines 10-12), together with the reused ones when there is a
    buffer; then keep this iteration's candidates in the buffer for the next iterations.

    Without a buffer this is exactly ``solve(r_tilde, v_tilde, log_prob, None)`` on the current candidates. With one,
    if the pooled weights break the ESS bound already at ``c1 = 0``, the update goes without the reused samples.
    """
    if buffer is None:
        return WeightedSamples(theta, solve(r_tilde, v_tilde, log_prob, None), 0)
    pooled = buffer.pool(distribution, theta, log_prob, r_tilde, v_tilde)
    solution = solve(pooled.r_tilde, pooled.v_tilde, pooled.log_prob, pooled.log_ratio)
    weighted = WeightedSamples(pooled.theta, solution, pooled.n_reused)
    if pooled.n_reused and solution.status == "ess_at_zero":
        weighted = WeightedSamples(theta, solve(r_tilde, v_tilde, log_prob, None), 0)
    buffer.add(theta=theta, log_q=log_prob, r_tilde=r_tilde, v_tilde=v_tilde)
    return weighted
