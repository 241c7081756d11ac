"""
Conjugate Normal-Gamma machinery (paper section II.D, eqs. 5-8).

One weighted Normal-Gamma update serves both uses in the paper:

* the **mean-reward posterior** of each candidate from its K episode returns (eqs. 7, 8; unit weights), and
* the **parameter posterior** of each policy coordinate from the J weighted candidates (eq. 6).

Everything here is float64 numpy and free of side effects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sb3_vbppe.common.validation import check_array, check_real

#: How the Student-t scale of eq. (6) is read (``docs/algorithm.md``, section "Updating the search distribution (eq. 6)").
#:
#: * ``"results"`` (default): ``scale**2 = beta_J / alpha_J``, the reading that reproduces the paper's figures and tables.
#: * ``"printed"``: ``scale**2 = beta_J * (kappa_J + 1) / (alpha_J * kappa_J)``, the textbook posterior predictive
#:   exactly as eq. (6) is printed.
Eq6Scale = Literal["results", "printed"]
EQ6_SCALES: tuple[str, ...] = ("results", "printed")


@dataclass(frozen=True)
class NormalGammaPrior:
    """
    Normal-Gamma prior ``NG(mu, lambda | mu0, kappa0, alpha0, beta0)`` of eq. (5):
    ``mu | lambda ~ N(mu0, 1 / (kappa0 lambda))`` and ``lambda ~ Gamma(alpha0, rate=beta0)``.

    The defaults are the paper's (section IV), an almost non-informative *reference* prior; ``alpha0 = -1/2`` makes it
    improper, which is fine because it is only ever combined with data.

    :param mu0: prior mean of the mean (units of the quantity modelled: return, or a policy weight)
    :param kappa0: prior pseudo-count of the mean, > 0
    :param alpha0: Gamma shape (any finite real; the posterior needs ``alpha0 + n / 2`` large enough, see the users)
    :param beta0: Gamma rate (units of the quantity squared), >= 0
    """

    mu0: float = 0.0
    kappa0: float = 1e-6
    alpha0: float = -0.5
    beta0: float = 0.5e-7

    def __post_init__(self) -> None:
        object.__setattr__(self, "mu0", check_real("mu0", self.mu0))
        object.__setattr__(self, "kappa0", check_real("kappa0", self.kappa0, low=0.0, low_inclusive=False))
        object.__setattr__(self, "alpha0", check_real("alpha0", self.alpha0))
        object.__setattr__(self, "beta0", check_real("beta0", self.beta0, low=0.0))


@dataclass(frozen=True)
class NormalGammaPosterior:
    """
    Posterior Normal-Gamma parameters; each field is an array (one entry per modelled quantity) or a float.

    ``mu`` is the posterior mean of the mean, ``kappa`` the posterior pseudo-count, ``alpha`` the Gamma shape and ``beta``
    the Gamma rate.
    """

    mu: np.ndarray
    kappa: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray

    def marginal_of_mean(self) -> StudentTParams:
        """
        Marginal posterior of the mean: ``t_{2 alpha}(mu, beta / (alpha kappa))`` (the display after eq. 8).
        """
        return StudentTParams(df=2.0 * self.alpha, loc=self.mu, scale=np.sqrt(self.beta / (self.alpha * self.kappa)))


@dataclass(frozen=True)
class StudentTParams:
    """
    Parameters of a (diagonal) Student-t: degrees of freedom ``df``, location ``loc`` and scale ``scale``
    (``scale`` is the square root of the ``sigma**2`` in the paper's ``t_nu(x | mu, sigma**2)``).
    """

    df: np.ndarray | float
    loc: np.ndarray
    scale: np.ndarray


def normal_gamma_posterior(
    samples: np.ndarray,
    weights: np.ndarray | None = None,
    prior: NormalGammaPrior = NormalGammaPrior(),
    axis: int = 0,
) -> NormalGammaPosterior:
    """
    Weighted conjugate Normal-Gamma update along ``axis`` (the ``mu_J, kappa_J, alpha_J, beta_J`` of eq. 6; with unit
    weights, the ``mu_K, kappa_K, alpha_K, beta_K`` of eqs. 7, 8):

    ``n = sum w``, ``xbar = sum w x / n``, ``kappa = kappa0 + n``, ``mu = (kappa0 mu0 + n xbar) / kappa``,
    ``alpha = alpha0 + n / 2``, ``beta = beta0 + 1/2 sum w (x - xbar)**2 + kappa0 n (xbar - mu0)**2 / (2 kappa)``.

    :param samples: observations, any shape; reduced along ``axis``
    :param weights: non-negative weights of shape ``(samples.shape[axis],)``; ``None`` means all ones
    :param prior: the Normal-Gamma prior
    :param axis: the axis holding the observations
    :return: posterior parameters with ``axis`` removed
    """
    x = np.asarray(samples, dtype=np.float64)
    x = np.moveaxis(x, axis, 0)
    n_obs = x.shape[0]
    if weights is None:
        w = np.ones(n_obs)
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (n_obs,):
            raise ValueError(f"weights must have shape ({n_obs},), got {w.shape}")
    w_b = w.reshape((n_obs,) + (1,) * (x.ndim - 1))
    n = float(w.sum())
    xbar = (w_b * x).sum(axis=0) / n
    kappa = prior.kappa0 + n
    mu = (prior.kappa0 * prior.mu0 + n * xbar) / kappa
    alpha = prior.alpha0 + 0.5 * n
    # Two-pass weighted sum of squares (numerically stable for large offsets).
    sum_sq = (w_b * (x - xbar) ** 2).sum(axis=0)
    beta = prior.beta0 + 0.5 * sum_sq + prior.kappa0 * n * (xbar - prior.mu0) ** 2 / (2.0 * kappa)
    shape = np.shape(xbar)
    return NormalGammaPosterior(
        mu=np.asarray(mu),
        kappa=np.full(shape, kappa),
        alpha=np.full(shape, alpha),
        beta=np.asarray(beta),
    )


def check_episodes_for_prior(prior: NormalGammaPrior, n_episodes: int, name: str = "K") -> None:
    """
    Raise a ``ValueError`` naming ``name`` unless ``alpha0 + K/2 > 1``, which eq. (8)'s variance of the mean needs
    (``K >= 4`` with the paper's ``alpha0 = -1/2``).
    """
    if prior.alpha0 + 0.5 * n_episodes <= 1.0:
        raise ValueError(
            f"{name}={n_episodes} is too small for the prior: alpha0 + K/2 = {prior.alpha0 + 0.5 * n_episodes} must be > 1 "
            f"for a finite variance of the mean (eq. 8); use {name} >= {math.floor(2.0 * (1.0 - prior.alpha0)) + 1} "
            f"or a larger alpha0"
        )


def mean_reward_posterior(returns: np.ndarray, prior: NormalGammaPrior = NormalGammaPrior()) -> tuple[np.ndarray, np.ndarray]:
    """
    Posterior of each candidate's mean return (eqs. 7, 8).

    ``r_tilde_j = mu_K`` and ``v_tilde_j = beta_K / ((alpha_K - 1) kappa_K)``, the posterior mean and variance of the
    mean return (not of a return). ``v_tilde`` is finite and positive only if ``alpha_K = alpha0 + K / 2 > 1``; with the
    paper's ``alpha0 = -1/2`` that needs ``K >= 4``.

    :param returns: episode returns ``R[j, k]``, shape ``(J, K)`` (raw, undiscounted sums)
    :param prior: the Normal-Gamma prior of the mean return
    :return: ``(r_tilde, v_tilde)``, each of shape ``(J,)``
    """
    returns = check_array("returns", returns, ndim=2)
    check_episodes_for_prior(prior, returns.shape[1])
    post = normal_gamma_posterior(returns, prior=prior, axis=1)
    v_tilde = post.beta / ((post.alpha - 1.0) * post.kappa)
    return post.mu, v_tilde


def check_weights(weights: np.ndarray, n_samples: int) -> np.ndarray:
    """
    Validate sample weights: shape ``(n_samples,)``, finite, non-negative and not all zero.

    :return: the weights as float64
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n_samples,):
        raise ValueError(f"weights must have shape ({n_samples},), got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("weights must be finite; they hold NaN or inf")
    if np.any(w < 0.0):
        raise ValueError(f"weights must be non-negative, got min {w.min()}")
    if not np.any(w > 0.0):
        raise ValueError("weights must not be all zero")
    return w


def weighted_parameter_posterior(
    samples: np.ndarray,
    weights: np.ndarray,
    prior: NormalGammaPrior = NormalGammaPrior(),
    eq6_scale: Eq6Scale = "results",
) -> StudentTParams:
    """
    Next search distribution from weighted samples: the per-coordinate Student-t of eq. (6).

    The prior is applied afresh at every call (the posterior is not carried forward as the next prior). The result is
    ``t_{2 alpha_J}(mu_J, scale**2)`` per coordinate with

    * ``eq6_scale="results"`` (default): ``scale**2 = beta_J / alpha_J``. With the reference prior and equal weights this
      is ``t_{J-1}(mean, s**2)``, ``s**2`` the unbiased sample variance. This is the reading that reproduces the
      paper's results (``docs/algorithm.md``, section "Updating the search distribution (eq. 6)").
    * ``eq6_scale="printed"``: ``scale**2 = beta_J (kappa_J + 1) / (alpha_J kappa_J)``, the posterior predictive as
      printed; ``t_{J-1}(mean, s**2 (1 + 1/J))`` in the same limit.

    :param samples: candidate parameter vectors ``theta_j``, shape ``(J, D)``
    :param weights: weights ``w_j`` (the paper uses ``w = J * w_tilde``, so ``sum w = J``), shape ``(J,)``; finite,
        non-negative, not all zero
    :param prior: the Normal-Gamma prior of each coordinate
    :param eq6_scale: which scale reading to use, ``"results"`` or ``"printed"``
    :return: ``df`` (float), ``loc`` and ``scale`` of shape ``(D,)``
    """
    if eq6_scale not in EQ6_SCALES:
        raise ValueError(f"eq6_scale must be one of {EQ6_SCALES}, got {eq6_scale!r}")
    samples = check_array("samples", samples, ndim=2)
    w = check_weights(weights, samples.shape[0])
    post = normal_gamma_posterior(samples, w, prior, axis=0)
    alpha_j = float(post.alpha[0])
    if alpha_j <= 0.0:
        raise ValueError(
            f"alpha0 + sum(weights)/2 must be > 0 for a proper Student-t (eq. 6); got alpha0={prior.alpha0}, "
            f"sum(weights)={w.sum()}"
        )
    scale_sq = post.beta / post.alpha
    if eq6_scale == "printed":
        scale_sq = scale_sq * (post.kappa + 1.0) / post.kappa
    if np.any(scale_sq <= 0.0):
        raise ValueError(
            "the updated scale is zero in some coordinate (all weighted samples equal the prior mean and beta0 == 0); "
            "use beta0 > 0"
        )
    return StudentTParams(df=2.0 * alpha_j, loc=post.mu, scale=np.sqrt(scale_sq))


def weighted_gaussian_mle(samples: np.ndarray, weights: np.ndarray, min_std: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """
    Weighted maximum-likelihood diagonal Gaussian (EPHE-RW's update, the maximiser of eq. 3 for a Gaussian):
    ``mean = sum w_tilde theta``, ``var = sum w_tilde (theta - mean)**2`` with ``w_tilde = w / sum w``, and
    ``std = max(sqrt(var), min_std)``.

    :param samples: candidate parameter vectors, shape ``(J, D)``
    :param weights: weights, shape ``(J,)``; finite, non-negative, not all zero (only their ratios matter)
    :param min_std: floor on the standard deviation, >= 0 (the paper's EPHE-RW baseline uses 1e-3)
    :return: ``(mean, std)``, each of shape ``(D,)``
    """
    min_std = check_real("min_std", min_std, low=0.0)
    samples = check_array("samples", samples, ndim=2)
    w = check_weights(weights, samples.shape[0])
    w = w / w.sum()
    mean = w @ samples
    var = w @ (samples - mean) ** 2
    return mean, np.maximum(np.sqrt(var), min_std)
