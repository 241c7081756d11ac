"""Search distributions and entropies against scipy.stats."""

import math

import numpy as np
import pytest
import torch as th
from scipy import stats

from sb3_vbppe.common import (
    DiagonalGaussian,
    DiagonalStudentT,
    NormalGammaPrior,
    gaussian_entropy_per_param,
    sample_standard_t,
    student_t_entropy_per_param,
    weighted_gaussian_mle,
    weighted_parameter_posterior,
)


@pytest.mark.parametrize("df", [0.6, 1.0, 3.0, 25.0, 1e4])
def test_student_t_entropy_against_scipy(df):
    scale = np.array([0.01, 0.5, 1.0, 7.0])
    expected = np.mean([stats.t(df=df, scale=s).entropy() for s in scale])
    assert student_t_entropy_per_param(df, scale) == pytest.approx(expected, rel=1e-10)


def test_gaussian_entropy_against_scipy():
    std = np.array([1e-3, 0.2, 1.0, 3.0])
    assert gaussian_entropy_per_param(std) == pytest.approx(np.mean([stats.norm(scale=s).entropy() for s in std]), rel=1e-12)
    assert gaussian_entropy_per_param(np.ones(1841)) == pytest.approx(1.4189385332, abs=1e-9)
    # The Gaussian is the df -> infinity limit of the Student-t.
    assert student_t_entropy_per_param(math.inf, std) == gaussian_entropy_per_param(std)
    assert student_t_entropy_per_param(1e8, std) == pytest.approx(gaussian_entropy_per_param(std), abs=1e-6)


@pytest.mark.parametrize("bad", [np.array([1.0, 0.0]), np.array([1.0, np.nan]), np.array([])])
def test_entropy_rejects_bad_scales(bad):
    with pytest.raises(ValueError, match="scale"):
        student_t_entropy_per_param(3.0, bad)
    with pytest.raises(ValueError, match="std"):
        gaussian_entropy_per_param(bad)


@pytest.mark.parametrize("df", [0.7, 3.0, 25.0])
def test_sampler_matches_student_t_distribution(df):
    generator = th.Generator().manual_seed(123)
    x = sample_standard_t(df, (20000,), generator).numpy()
    assert x.dtype == np.float64 and np.all(np.isfinite(x))
    assert stats.kstest(x, stats.t(df=df).cdf).pvalue > 1e-3
    # A 10% scale error is detected by the same test: the check has power.
    assert stats.kstest(x, stats.t(df=df, scale=1.1).cdf).pvalue < 1e-3


def test_student_t_module_log_prob_sample_entropy():
    loc, scale, df = np.array([0.0, 1.0, -2.0]), np.array([1.0, 0.1, 3.0]), 5.0
    dist = DiagonalStudentT(df, loc, scale)
    theta = dist.sample(4000, th.Generator().manual_seed(0))
    assert theta.shape == (4000, 3) and theta.dtype == th.float64
    expected = stats.t.logpdf(theta.numpy(), df=df, loc=loc, scale=scale).sum(axis=1)
    np.testing.assert_allclose(dist.log_prob(theta).numpy(), expected, rtol=1e-10)
    assert dist.entropy_per_param() == pytest.approx(np.mean(stats.t(df=df, loc=loc, scale=scale).entropy()), rel=1e-10)
    for d in range(3):
        assert stats.kstest(theta[:, d].numpy(), stats.t(df=df, loc=loc[d], scale=scale[d]).cdf).pvalue > 1e-3
    th.testing.assert_close(dist.mean, th.as_tensor(loc))


def test_student_t_gaussian_limit_is_the_initial_distribution():
    dist = DiagonalStudentT(math.inf, np.zeros(1841), np.ones(1841))
    assert dist.is_gaussian
    assert dist.entropy_per_param() == pytest.approx(1.41894, abs=1e-5)
    theta = dist.sample(3, th.Generator().manual_seed(0))
    np.testing.assert_allclose(dist.log_prob(theta).numpy(), stats.norm.logpdf(theta.numpy()).sum(axis=1), rtol=1e-12)


def test_gaussian_module_against_scipy():
    mean, std = np.array([0.5, -1.0]), np.array([2.0, 0.3])
    dist = DiagonalGaussian(mean, std)
    theta = dist.sample(5, th.Generator().manual_seed(1))
    np.testing.assert_allclose(dist.log_prob(theta).numpy(), stats.norm.logpdf(theta.numpy(), mean, std).sum(axis=1))
    assert dist.entropy_per_param() == pytest.approx(np.mean(stats.norm(mean, std).entropy()))


def test_sampling_is_seeded_and_leaves_global_rng_alone():
    for dist in (DiagonalStudentT(4.0, np.zeros(6), np.ones(6)), DiagonalGaussian(np.zeros(6), np.ones(6))):
        global_state = th.get_rng_state()
        a = dist.sample(10, th.Generator().manual_seed(42))
        b = dist.sample(10, th.Generator().manual_seed(42))
        c = dist.sample(10, th.Generator().manual_seed(43))
        assert th.equal(th.get_rng_state(), global_state)
        assert th.equal(a, b) and not th.equal(a, c)


def test_student_t_update_uses_eq6_and_state_dict_round_trip():
    rng = np.random.default_rng(0)
    samples, weights = rng.normal(size=(26, 9)), rng.random(26) * 2
    prior = NormalGammaPrior()
    for eq6_scale in ("results", "printed"):
        dist = DiagonalStudentT(math.inf, np.zeros(9), np.ones(9), prior=prior, eq6_scale=eq6_scale)
        dist.update(samples, weights)
        expected = weighted_parameter_posterior(samples, weights, prior, eq6_scale)
        assert float(dist.df) == pytest.approx(float(expected.df))
        np.testing.assert_allclose(dist.loc.numpy(), expected.loc)
        np.testing.assert_allclose(dist.scale.numpy(), expected.scale)
        assert set(dist.state_dict()) == {"df", "loc", "scale"}

        restored = DiagonalStudentT(math.inf, np.zeros(9), np.ones(9), prior=prior, eq6_scale=eq6_scale)
        restored.load_state_dict(dist.state_dict())
        assert th.equal(restored.sample(3, th.Generator().manual_seed(5)), dist.sample(3, th.Generator().manual_seed(5)))


def test_gaussian_update_with_floor_and_state_dict():
    rng = np.random.default_rng(1)
    samples, weights = rng.normal(size=(26, 4)), rng.random(26)
    samples[:, 0] = 3.0  # a collapsed coordinate meets the floor
    dist = DiagonalGaussian(np.zeros(4), np.ones(4), min_std=1e-3)
    dist.update(samples, weights)
    mean, std = weighted_gaussian_mle(samples, weights, 1e-3)
    np.testing.assert_allclose(dist.mean.numpy(), mean)
    np.testing.assert_allclose(dist.std.numpy(), std)
    assert dist.std[0] == 1e-3
    assert set(dist.state_dict()) == {"loc", "std"}


@pytest.mark.parametrize(
    "make",
    [
        lambda: DiagonalStudentT(0.0, np.zeros(2), np.ones(2)),
        lambda: DiagonalStudentT(3.0, np.zeros(2), np.zeros(2)),
        lambda: DiagonalStudentT(3.0, np.zeros(2), np.ones(3)),
        lambda: DiagonalStudentT(3.0, np.array([np.nan, 0.0]), np.ones(2)),
        lambda: DiagonalGaussian(np.zeros(2), -np.ones(2)),
        lambda: DiagonalGaussian(np.zeros(2), np.ones(2), min_std=-1.0),
    ],
)
def test_module_validation(make):
    with pytest.raises(ValueError):
        make()


def test_sample_count_validation():
    with pytest.raises(ValueError, match="n must be"):
        DiagonalGaussian(np.zeros(2), np.ones(2)).sample(-1)
    assert DiagonalStudentT(2.0, np.zeros(2), np.ones(2)).sample(0).shape == (0, 2)


# --- degenerate populations ----------------------------------------------------------------------------------------


def test_collapsed_gaussian_stays_finite():
    """min_std=0 and a population that has collapsed onto one point: the update stays proper."""
    dist = DiagonalGaussian(np.zeros(3), np.ones(3), min_std=0.0)
    dist.update(np.ones((4, 3)), np.ones(4))
    assert th.all(dist.std > 0)
    theta = dist.sample(4, th.Generator().manual_seed(0))
    assert th.all(th.isfinite(dist.log_prob(theta))) and math.isfinite(dist.entropy_per_param())


def test_student_t_scale_floor_from_prior():
    """A collapsed population still leaves scale**2 >= beta0 / alpha_J (the prior's floor)."""
    prior = NormalGammaPrior()
    dist = DiagonalStudentT(math.inf, np.zeros(3), np.ones(3), prior=prior)
    dist.update(np.full((26, 3), 0.3), np.ones(26))
    floor = math.sqrt(prior.beta0 / (prior.alpha0 + 13))
    assert th.all(dist.scale >= floor * (1 - 1e-9))
    assert math.isfinite(dist.entropy_per_param())
