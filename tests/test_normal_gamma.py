"""Normal-Gamma posteriors (eqs. 5-8) against closed forms, replication and numerical integration."""

import math

import numpy as np
import pytest
from scipy import integrate, stats

from sb3_vbppe.common import (
    NormalGammaPrior,
    mean_reward_posterior,
    normal_gamma_posterior,
    weighted_gaussian_mle,
    weighted_parameter_posterior,
)

# kappa0 -> 0, alpha0 = -1/2, beta0 -> 0: the reference prior's limit
REFERENCE = NormalGammaPrior(mu0=0.0, kappa0=1e-13, alpha0=-0.5, beta0=0.0)


def test_paper_defaults():
    prior = NormalGammaPrior()
    assert (prior.mu0, prior.kappa0, prior.alpha0, prior.beta0) == (0.0, 1e-6, -0.5, 0.5e-7)


@pytest.mark.parametrize(
    "kwargs, error",
    [
        (dict(kappa0=0.0), ValueError),
        (dict(kappa0=-1.0), ValueError),
        (dict(beta0=-1e-9), ValueError),
        (dict(mu0=math.nan), ValueError),
        (dict(alpha0=math.inf), ValueError),
        (dict(beta0="1"), TypeError),
        (dict(kappa0=True), TypeError),
    ],
)
def test_prior_validation(kwargs, error):
    name = next(iter(kwargs))
    with pytest.raises(error, match=name):
        NormalGammaPrior(**kwargs)


def test_reference_prior_marginal_of_mean_is_t_k_minus_1():
    rng = np.random.default_rng(0)
    returns = rng.normal(-300.0, 40.0, size=(5, 9))
    n_episodes = returns.shape[1]
    post = normal_gamma_posterior(returns, prior=REFERENCE, axis=1).marginal_of_mean()
    mean = returns.mean(axis=1)
    s2 = returns.var(axis=1, ddof=1)
    np.testing.assert_allclose(post.df, n_episodes - 1)
    np.testing.assert_allclose(post.loc, mean, rtol=1e-12)
    np.testing.assert_allclose(post.scale, np.sqrt(s2 / n_episodes), rtol=1e-9)

    r_tilde, v_tilde = mean_reward_posterior(returns, REFERENCE)
    expected_var = stats.t(df=n_episodes - 1, loc=0.0, scale=np.sqrt(s2 / n_episodes)).var()
    np.testing.assert_allclose(r_tilde, mean, rtol=1e-12)
    np.testing.assert_allclose(v_tilde, expected_var, rtol=1e-9)


def test_mean_reward_posterior_shapes_and_paper_prior():
    returns = np.random.default_rng(1).normal(size=(26, 26))
    r_tilde, v_tilde = mean_reward_posterior(returns)
    assert r_tilde.shape == (26,) and v_tilde.shape == (26,)
    assert np.all(v_tilde > 0)


@pytest.mark.parametrize("n_episodes", [1, 2, 3])
def test_mean_reward_posterior_rejects_too_few_episodes(n_episodes):
    with pytest.raises(ValueError, match="alpha0 \\+ K/2"):
        mean_reward_posterior(np.zeros((3, n_episodes)))
    mean_reward_posterior(np.zeros((3, 4)))  # alpha_K = 1.5 > 1 is fine


@pytest.mark.parametrize("bad", [np.array([[0.0, np.nan, 1.0, 2.0]]), np.array([[np.inf] * 4]), np.zeros(4)])
def test_mean_reward_posterior_rejects_bad_returns(bad):
    with pytest.raises(ValueError, match="returns"):
        mean_reward_posterior(bad)


def test_marginal_of_mean_against_numerical_integration():
    """Integrate the unnormalised Normal-Gamma posterior over the precision numerically (proper prior)."""
    prior = NormalGammaPrior(mu0=1.0, kappa0=0.5, alpha0=2.0, beta0=1.5)
    x = np.array([0.3, 1.9, 2.4, 0.8, 1.1])
    marginal = normal_gamma_posterior(x, prior=prior).marginal_of_mean()

    def joint(lam: float, mu: float) -> float:
        like = np.prod(stats.norm.pdf(x, loc=mu, scale=1.0 / np.sqrt(lam)))
        prior_mu = stats.norm.pdf(mu, loc=prior.mu0, scale=1.0 / np.sqrt(prior.kappa0 * lam))
        prior_lam = stats.gamma.pdf(lam, a=prior.alpha0, scale=1.0 / prior.beta0)
        return like * prior_mu * prior_lam

    def density(mu: float) -> float:
        return integrate.quad(joint, 0.0, np.inf, args=(mu,))[0]

    norm_const = integrate.quad(density, -10.0, 12.0, limit=200)[0]
    for mu in (-0.5, 0.7, 1.3, 2.0, 3.5):
        expected = density(mu) / norm_const
        got = stats.t.pdf(mu, df=float(marginal.df), loc=float(marginal.loc), scale=float(marginal.scale))
        assert got == pytest.approx(expected, rel=1e-6)


def test_eq6_equal_weights_reference_limits():
    rng = np.random.default_rng(2)
    n_samples, dim = 26, 7
    theta = rng.normal(0.5, 2.0, size=(n_samples, dim))
    mean = theta.mean(axis=0)
    s2 = theta.var(axis=0, ddof=1)
    weights = np.ones(n_samples)

    default = weighted_parameter_posterior(theta, weights, REFERENCE)
    assert float(default.df) == pytest.approx(n_samples - 1)
    np.testing.assert_allclose(default.loc, mean, rtol=1e-10)
    np.testing.assert_allclose(default.scale, np.sqrt(s2), rtol=1e-9)

    printed = weighted_parameter_posterior(theta, weights, REFERENCE, eq6_scale="printed")
    assert float(printed.df) == pytest.approx(n_samples - 1)
    np.testing.assert_allclose(printed.loc, mean, rtol=1e-10)
    np.testing.assert_allclose(printed.scale, np.sqrt(s2 * (1 + 1 / n_samples)), rtol=1e-9)


def test_eq6_paper_prior_ratio_of_readings():
    """The printed scale exceeds the default by exactly sqrt((kappa_J + 1) / kappa_J) with kappa_J = kappa0 + J."""
    theta = np.random.default_rng(3).normal(size=(26, 4))
    w = np.full(26, 1.0)
    a = weighted_parameter_posterior(theta, w)
    b = weighted_parameter_posterior(theta, w, eq6_scale="printed")
    kappa_j = 1e-6 + 26
    np.testing.assert_allclose(b.scale / a.scale, np.sqrt((kappa_j + 1) / kappa_j), rtol=1e-12)


def test_integer_weights_equal_replicated_samples():
    rng = np.random.default_rng(4)
    theta = rng.normal(size=(5, 3))
    counts = np.array([2, 1, 3, 0, 4])
    prior = NormalGammaPrior(mu0=0.2, kappa0=0.3, alpha0=1.0, beta0=0.4)
    for eq6_scale in ("results", "printed"):
        weighted = weighted_parameter_posterior(theta, counts.astype(float), prior, eq6_scale)
        replicated = weighted_parameter_posterior(np.repeat(theta, counts, axis=0), np.ones(counts.sum()), prior, eq6_scale)
        assert float(weighted.df) == pytest.approx(float(replicated.df))
        np.testing.assert_allclose(weighted.loc, replicated.loc, rtol=1e-12)
        np.testing.assert_allclose(weighted.scale, replicated.scale, rtol=1e-12)


@pytest.mark.parametrize(
    "weights, match",
    [
        (np.array([1.0, np.nan, 1.0]), "finite"),
        (np.array([1.0, -0.1, 1.0]), "non-negative"),
        (np.zeros(3), "all zero"),
        (np.ones(4), "shape"),
    ],
)
def test_weight_validation(weights, match):
    theta = np.zeros((3, 2))
    with pytest.raises(ValueError, match=match):
        weighted_parameter_posterior(theta, weights)
    with pytest.raises(ValueError, match=match):
        weighted_gaussian_mle(theta, weights)


def test_eq6_rejects_unknown_reading_and_degenerate_scale():
    with pytest.raises(ValueError, match="eq6_scale"):
        weighted_parameter_posterior(np.zeros((3, 2)), np.ones(3), eq6_scale="textbook")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="beta0"):
        weighted_parameter_posterior(np.zeros((3, 2)), np.ones(3), NormalGammaPrior(beta0=0.0))
    # With the paper's beta0 > 0 a collapsed population still gives a finite, positive scale.
    params = weighted_parameter_posterior(np.zeros((3, 2)), np.ones(3))
    assert np.all(params.scale > 0) and np.all(np.isfinite(params.scale))


def test_weighted_gaussian_mle_against_numpy():
    rng = np.random.default_rng(5)
    theta = rng.normal(size=(10, 6))
    w = rng.random(10)
    mean, std = weighted_gaussian_mle(theta, 3.0 * w)  # only ratios matter
    np.testing.assert_allclose(mean, np.average(theta, axis=0, weights=w), rtol=1e-12)
    expected_var = np.array([np.cov(theta[:, d], aweights=w, bias=True) for d in range(6)])
    np.testing.assert_allclose(std, np.sqrt(expected_var), rtol=1e-10)


def test_weighted_gaussian_mle_floor():
    theta = np.vstack([np.full(4, 2.0), np.full(4, 2.0), np.array([2.0, 2.0, 2.0, 5.0])])
    mean, std = weighted_gaussian_mle(theta, np.array([1.0, 1.0, 0.0]), min_std=1e-3)
    np.testing.assert_allclose(mean, 2.0)
    np.testing.assert_allclose(std, 1e-3)
    with pytest.raises(ValueError, match="min_std"):
        weighted_gaussian_mle(theta, np.ones(3), min_std=-1.0)
