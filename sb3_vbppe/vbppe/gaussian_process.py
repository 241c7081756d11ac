"""
The Gaussian-process reward regression of :class:`~sb3_vbppe.vbppe.reward_models.GaussianProcess` (the paper's
section V.A, "first way"): the Bayesian reward regression (4) solved explicitly, as pure functions.

The mean fitness ``r(theta)`` does not change between iterations, so the (theta, fitness) pairs of this iteration and
of the last ``N`` all inform every candidate, with no importance weights. The regression is a Gaussian process
(:func:`gp_posterior`) in the whitened coordinates of the distribution the candidates were drawn from,
``z = (theta - loc) / scale``, with its hyperparameters by marginal likelihood (type-II maximum likelihood);
``r_tilde`` and ``v_tilde`` are the posterior mean and variance of the latent mean fitness ``f(theta_j)`` (not of a
return), exactly the two moments eqs. (7, 8) give for replicates. Works at ``K = 1``; replicates enter as their
mean, whose noise variance is ``sigma_n**2 / K``. ``docs/algorithm.md``, section 11, derives it and gives the
evidence for the choices.

The regression is invariant to shifting and scaling the fitness: it standardises the fitness before the fit and maps
the posterior back, so ``r_tilde`` moves with the shift and scale and ``v_tilde`` with the square of the scale, and the
temperature solve (whose ``beta`` absorbs the scale) gives the same weights. When it cannot fit (fewer than
:data:`MIN_POINTS` points, fitness all equal, a failed decomposition or a non-finite result) it falls back, by name
(``RewardEstimate.fallback``, logged), to each candidate's sample mean with ``v_tilde = 0``; it never raises or
returns a NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from sb3_vbppe.common.reward_model import RewardEstimate

#: The regression's kernels: ``"rbf"`` (squared exponential in the whitened coordinates; the package's) and
#: ``"linear"`` (Bayesian linear regression on them; experimental, :mod:`sb3_vbppe.experimental`).
KERNELS = ("rbf", "linear")
Kernel = Literal["rbf", "linear"]
#: Fewer points than this: no fit (the fallback).
MIN_POINTS = 3
#: Length scales tried for the ``"rbf"`` kernel, in units of the typical whitened distance ``sqrt(D)``: two draws of
#: the current distribution are about ``sqrt(2)`` apart in these units.
LENGTH_SCALES = (0.5, 0.7, 1.0, 1.4, 2.0, 4.0)
#: Noise-to-signal variance ratios tried (log-spaced); the smallest is also the jitter that keeps the solve definite.
NOISE_RATIOS = tuple(float(x) for x in np.logspace(-4, 2, 25))


@dataclass(frozen=True)
class GPFit:
    """The regression's posterior at the query points and its fitted hyperparameters (standardised units)."""

    #: posterior mean of the latent function at the query points
    mean: np.ndarray
    #: posterior variance of the latent function at the query points (>= 0)
    var: np.ndarray
    #: the chosen length scale (``"rbf"``; ``nan`` for ``"linear"``)
    length_scale: float
    #: the chosen noise-to-signal variance ratio ``sigma_n**2 / sigma_f**2``
    noise_ratio: float
    #: the signal variance ``sigma_f**2`` (profiled, for standardised targets)
    signal_var: float
    #: log marginal likelihood per point at the chosen hyperparameters
    log_evidence: float


def whiten(theta: np.ndarray, loc: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Whitened coordinates ``(theta - loc) / scale`` (per coordinate) of parameter vectors ``(n, D)``."""
    return (np.asarray(theta, dtype=np.float64) - loc) / scale


def _gram(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Gram matrix ``z z^T / D`` and the squared distances ``|z_i - z_j|**2 / D``."""
    dim = z.shape[1]
    gram = z @ z.T / dim
    sq = np.diag(gram)
    return gram, np.maximum(sq[:, None] + sq[None, :] - 2.0 * gram, 0.0)


def kernel_matrices(z: np.ndarray, kernel: Kernel) -> list[tuple[float, np.ndarray]]:
    """The candidate correlation matrices ``R`` (unit signal variance) of a kernel: ``(length scale, R)`` pairs."""
    gram, sq_dist = _gram(z)
    if kernel == "linear":
        # f(theta) = w . z with w ~ N(0, sigma_f**2 I / D): correlation z_i . z_j / D.
        return [(math.nan, gram)]
    return [(ell, np.exp(-0.5 * sq_dist / (ell * ell))) for ell in LENGTH_SCALES]


def gp_posterior(
    z: np.ndarray,
    y: np.ndarray,
    n_query: int,
    kernel: Kernel = "rbf",
    replicates: int = 1,
    within: tuple[float, int] = (0.0, 0),
) -> GPFit:
    """
    Gaussian-process regression of standardised targets ``y`` on points ``z``; the posterior of the latent function at
    the first ``n_query`` points.

    The model is ``y_i = f(z_i) + e_i`` with ``f ~ GP(0, sigma_f**2 R)``, where each ``y_i`` is the mean of
    ``replicates = K`` returns with noise ``N(0, sigma_n**2)`` each, so ``e_i ~ N(0, sigma_n**2 / K)``. For each
    correlation matrix ``R`` of the kernel (one per length scale) one eigendecomposition ``R = U diag(e) U^T`` gives
    the log marginal likelihood for every noise ratio ``lam = sigma_n**2 / sigma_f**2`` at once, with ``sigma_f**2``
    profiled out. With replicates, the returns' spread about their own means (``within = (SS, dof)``, the sum of
    squares and its degrees of freedom ``n (K - 1)``, standardised) is the rest of the likelihood, and it is what
    tells noise from signal::

        log p = -1/2 [n log(sigma_f**2) + sum log(e_i + lam / K) + q / sigma_f**2]
                - 1/2 [dof log(lam sigma_f**2) + SS / (lam sigma_f**2)] - (n + dof)/2 log(2 pi)
        q = y^T (R + lam / K I)^{-1} y,   sigma_f**2 = (q + SS / lam) / (n + dof)

    (constants that depend on neither hyperparameter dropped). The best ``(R, lam)`` gives the posterior mean
    ``R_q (R + lam / K I)^{-1} y`` and variance ``sigma_f**2 (diag R_qq - diag R_q (R + lam / K I)^{-1} R_q^T)`` at
    the query rows ``q``. At ``K = 1`` there is no ``within`` term and, where all points are about equally far apart
    (few points in many dimensions), signal and noise cannot be told apart.

    :param z: whitened points ``(n, D)``
    :param y: standardised targets ``(n,)`` (means of ``replicates`` returns each)
    :param n_query: the first ``n_query`` points are the query points
    :param kernel: ``"rbf"`` or ``"linear"``
    :param replicates: ``K``, returns per point
    :param within: ``(SS, dof)`` of the returns about their points' means, standardised
    :raises numpy.linalg.LinAlgError: if a decomposition fails
    """
    n = y.shape[0]
    ss_within, dof = float(within[0]), int(within[1])
    lam = np.asarray(NOISE_RATIOS)
    noise = lam / float(replicates)
    best: tuple[float, float, float, float, np.ndarray, np.ndarray, np.ndarray] | None = None
    for ell, corr in kernel_matrices(z, kernel):
        eigvals, eigvecs = np.linalg.eigh(corr)
        eigvals = np.maximum(eigvals, 0.0)
        proj = eigvecs.T @ y
        denom = eigvals[None, :] + noise[:, None]  # (n_lam, n)
        quad = np.sum(proj[None, :] ** 2 / denom, axis=1)
        signal = np.maximum((quad + ss_within / lam) / (n + dof), np.finfo(float).tiny)
        evidence = (
            -0.5 * (n + dof) * (np.log(signal) + 1.0 + math.log(2 * math.pi))
            - 0.5 * np.sum(np.log(denom), axis=1)
            - 0.5 * dof * np.log(lam)
        )
        i = int(np.argmax(evidence))
        if best is None or evidence[i] > best[0]:
            best = (float(evidence[i]), ell, float(lam[i]), float(signal[i]), corr, eigvals, eigvecs)
    assert best is not None
    evidence_best, ell, ratio, signal_var, corr, eigvals, eigvecs = best
    inverse_diag = 1.0 / (eigvals + ratio / float(replicates))
    weights = eigvecs @ (inverse_diag * (eigvecs.T @ y))  # (R + lam I)^{-1} y
    cross = corr[:n_query]  # R_q, (n_query, n)
    mean = cross @ weights
    projected = cross @ eigvecs  # R_q U
    var = signal_var * (np.diag(corr)[:n_query] - np.sum(projected * projected * inverse_diag, axis=1))
    return GPFit(mean, np.maximum(var, 0.0), ell, ratio, signal_var, evidence_best / (n + dof))


def average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks ``0 .. n-1`` of ``x``, tied values sharing their average rank."""
    order = np.argsort(x, kind="stable")
    boundaries = np.flatnonzero(np.diff(x[order])) + 1
    starts, ends = np.r_[0, boundaries], np.r_[boundaries, x.shape[0]]
    ranks = np.empty(x.shape[0])
    ranks[order] = np.repeat((starts + ends - 1) / 2.0, ends - starts)
    return ranks


def rank_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation of two vectors (average ranks for ties); ``nan`` if either is constant."""
    ra, rb = average_ranks(np.asarray(a, dtype=float)), average_ranks(np.asarray(b, dtype=float))
    if np.ptp(ra) == 0 or np.ptp(rb) == 0:
        return math.nan
    return float(np.corrcoef(ra, rb)[0, 1])


def _fallback(name: str, mean_fitness: np.ndarray, n_points: int) -> RewardEstimate:
    """The named fallback: each candidate's sample mean, ``v_tilde = 0``."""
    return RewardEstimate(mean_fitness.copy(), np.zeros_like(mean_fitness), name, {"n_points": float(n_points)})


def regression_estimate(
    theta: np.ndarray,
    fitness: np.ndarray,
    loc: np.ndarray,
    scale: np.ndarray,
    history: tuple[np.ndarray, np.ndarray] | None = None,
    kernel: Kernel = "rbf",
    iteration_offsets: bool = False,
) -> RewardEstimate:
    """
    ``(r_tilde, v_tilde)`` of this iteration's candidates by the Bayesian reward regression (see the module docstring).

    :param theta: this iteration's candidates ``(J, D)``
    :param fitness: their fitness ``(J, K)``
    :param loc: location of the distribution they were drawn from ``(D,)``
    :param scale: its scale ``(D,)``
    :param history: earlier iterations' candidates ``(n, D)`` and mean fitness ``(n,)`` (``None``: none)
    :param kernel: one of :data:`KERNELS`
    :param iteration_offsets: (experimental) give each iteration its own fixed offset: every iteration's
        mean fitness is subtracted from its candidates' before the fit, so only the comparisons within an iteration
        inform it. Under common random numbers all candidates of an iteration share their episodes' initial states,
        whose effect on the return is the same for all of them and differs between iterations; without offsets, the
        regression reads that difference as noise (or as signal). The history then has ``len(old_fitness) / J`` whole
        iterations of ``J = len(theta)`` rows each.
    """
    fitness = np.asarray(fitness, dtype=np.float64)
    mean_fitness = fitness.mean(axis=1)
    n_current, replicates = fitness.shape
    old_theta, old_fitness = history if history is not None else (np.zeros((0, theta.shape[1])), np.zeros(0))
    if iteration_offsets:
        old_fitness = np.asarray(old_fitness, dtype=np.float64).reshape(-1, n_current)
        old_fitness = (old_fitness - old_fitness.mean(axis=1, keepdims=True)).reshape(-1)
    # The current iteration's offset is its mean, taken out for the fit and added back to r_tilde.
    offset = float(mean_fitness.mean()) if iteration_offsets else 0.0
    y = np.concatenate([mean_fitness - offset, old_fitness])
    n_points = y.shape[0]
    if n_points < MIN_POINTS:
        return _fallback("too_few_points", mean_fitness, n_points)
    shift, spread = float(y.mean()), float(y.std())
    if not spread > 0.0 or not math.isfinite(spread):
        return _fallback("constant_fitness", mean_fitness, n_points)
    z = whiten(np.concatenate([theta, old_theta]), loc, scale)
    standardised = (y - shift) / spread
    ss_within = float(np.sum((fitness - mean_fitness[:, None]) ** 2)) / (spread * spread)
    try:
        fit = gp_posterior(z, standardised, n_current, kernel, replicates, (ss_within, n_current * (replicates - 1)))
    except np.linalg.LinAlgError:
        return _fallback("linalg_error", mean_fitness, n_points)
    r_tilde = offset + shift + spread * fit.mean
    v_tilde = spread * spread * fit.var
    if not (np.all(np.isfinite(r_tilde)) and np.all(np.isfinite(v_tilde))):
        return _fallback("non_finite", mean_fitness, n_points)
    diagnostics: dict[str, Any] = {
        "n_points": float(n_points),
        "noise_ratio": fit.noise_ratio,
        "signal_std": spread * math.sqrt(fit.signal_var),
        "log_evidence": fit.log_evidence,
    }
    if kernel == "rbf":
        diagnostics["length_scale"] = fit.length_scale
    if old_fitness.size >= MIN_POINTS:
        diagnostics["rank_corr_unseen"] = _prediction_before_seen(z, standardised, n_current, fit, replicates)
    return RewardEstimate(r_tilde, v_tilde, None, {k: v for k, v in diagnostics.items() if math.isfinite(v)})


def _prediction_before_seen(z: np.ndarray, y: np.ndarray, n_current: int, fit: GPFit, replicates: int) -> float:
    """
    The fit quality: the rank correlation between this iteration's fitness and what the earlier iterations' data alone
    predicted for these candidates (with this fit's hyperparameters), i.e. a prediction made before the fitness was
    seen.
    """
    old = z[n_current:]
    if np.isnan(fit.length_scale):
        corr = z @ old.T / z.shape[1]
        old_corr = corr[n_current:]
    else:
        _, sq = _gram(z)
        corr = np.exp(-0.5 * sq[:, n_current:] / fit.length_scale**2)
        old_corr = corr[n_current:]
    try:
        weights = np.linalg.solve(old_corr + fit.noise_ratio / replicates * np.eye(old.shape[0]), y[n_current:])
    except np.linalg.LinAlgError:
        return math.nan
    return rank_correlation(corr[:n_current] @ weights, y[:n_current])
