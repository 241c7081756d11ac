"""The reward model (``reward_model="regression"``), mirrored sampling and common random numbers."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from scipy import stats
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.common.distributions import DiagonalGaussian, DiagonalStudentT
from sb3_vbppe.common.reward_models import (
    LENGTH_SCALES,
    NOISE_RATIOS,
    gp_posterior,
    kernel_matrices,
    pooled_noise_variance,
    rank_correlation,
    regression_estimate,
)
from sb3_vbppe.common.temperature import solve_temperature
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.rollout import job_seeds, run_vec_env

SMALL = dict(population_size=4, n_eval_episodes=1, ensemble_size=3, policy_kwargs=dict(net_arch=[8]), seed=0)
ITER = 4 * 200  # Pendulum steps of one iteration of SMALL
REGRESSION = dict(SMALL, reward_model="regression", reward_history=2)


# --- the maths against independent references ------------------------------------------------------------------------


@pytest.mark.parametrize("kernel", ["rbf", "linear"])
def test_gp_posterior_is_the_best_evidence_and_its_closed_form(kernel):
    rng = np.random.default_rng(0)
    z = rng.normal(size=(30, 12))
    y = np.sin(z[:, 0]) + 0.3 * rng.normal(size=30)
    y = (y - y.mean()) / y.std()
    fit = gp_posterior(z, y, 8, kernel)
    # Brute force over the same grid with scipy's multivariate normal and sigma_f**2 profiled by a 1-D search.
    best = -math.inf
    for ell, corr in kernel_matrices(z, kernel):
        for lam in NOISE_RATIOS:
            cov = corr + lam * np.eye(30)
            signal = y @ np.linalg.solve(cov, y) / 30
            value = stats.multivariate_normal(np.zeros(30), signal * cov, allow_singular=True).logpdf(y)
            if value > best:
                best, chosen = value, (ell, lam, signal, corr)
    ell, lam, signal, corr = chosen
    assert fit.log_evidence * 30 == pytest.approx(best, rel=1e-6)
    assert fit.noise_ratio == lam and (kernel == "linear" or fit.length_scale == ell)
    mean = corr[:8] @ np.linalg.solve(corr + lam * np.eye(30), y)
    var = signal * (np.diag(corr)[:8] - np.einsum("ij,ji->i", corr[:8], np.linalg.solve(corr + lam * np.eye(30), corr[:, :8])))
    np.testing.assert_allclose(fit.mean, mean, atol=1e-10)
    np.testing.assert_allclose(fit.var, var, atol=1e-10)
    assert fit.signal_var == pytest.approx(signal)


def test_gp_finds_a_smooth_signal_and_noise():
    """A smooth function of the first coordinate, noise 0.1: the fit predicts held-out points well."""
    rng = np.random.default_rng(1)
    z = rng.normal(size=(200, 3))
    f = np.sin(1.5 * z[:, 0])
    y = f + 0.1 * rng.normal(size=200)
    fit = gp_posterior(z, (y - y.mean()) / y.std(), 200, "rbf")
    assert fit.length_scale in LENGTH_SCALES and fit.noise_ratio < 0.1
    assert np.corrcoef(fit.mean, f)[0, 1] > 0.95


def test_rank_correlation_is_spearmans():
    rng = np.random.default_rng(2)
    a, b = rng.integers(0, 4, size=40).astype(float), rng.normal(size=40)
    assert rank_correlation(a, b) == pytest.approx(stats.spearmanr(a, b).statistic)
    assert math.isnan(rank_correlation(np.ones(5), b[:5]))


def _estimate_case(seed=3, n_history=12):
    rng = np.random.default_rng(seed)
    loc, scale = rng.normal(size=6), rng.uniform(0.5, 2.0, size=6)
    theta = loc + scale * rng.normal(size=(8, 6))
    fitness = (theta[:, :1] - loc[0]) + rng.normal(size=(8, 2))
    history = (loc + scale * rng.normal(size=(n_history, 6)), rng.normal(size=n_history))
    return theta, fitness, loc, scale, history


@pytest.mark.parametrize(("shift", "factor"), [(0.0, 1.0), (-1234.5, 1.0), (0.0, 1e-3), (7e4, 250.0)])
def test_shifted_or_scaled_fitness_gives_the_same_weights(shift, factor):
    theta, fitness, loc, scale, (old_theta, old_fitness) = _estimate_case()
    base = regression_estimate(theta, fitness, loc, scale, (old_theta, old_fitness))
    moved = regression_estimate(theta, shift + factor * fitness, loc, scale, (old_theta, shift + factor * old_fitness))
    np.testing.assert_allclose(moved.r_tilde, shift + factor * base.r_tilde, rtol=1e-9, atol=1e-9 * (abs(shift) + factor))
    np.testing.assert_allclose(moved.v_tilde, factor**2 * base.v_tilde, rtol=1e-7)
    log_prob = np.zeros(8)
    weights = [solve_temperature(e.r_tilde, e.v_tilde, log_prob, 0.9, 0.5, 4.0).weights for e in (base, moved)]
    np.testing.assert_allclose(weights[0], weights[1], atol=1e-8)


def test_replicates_are_the_full_likelihood_of_every_return():
    """
    K returns per point: the fit's evidence is the likelihood of all n K returns (each point's K copies perfectly
    correlated, independent noise on each return), up to the constant -n/2 log K, and the same hyperparameters win.
    """
    rng = np.random.default_rng(0)
    n, k = 12, 3
    z = rng.normal(size=(n, 5))
    returns = np.sin(z[:, 0])[:, None] + 0.5 * rng.normal(size=(n, k))
    returns = (returns - returns.mean()) / returns.std()
    means = returns.mean(axis=1)
    fit = gp_posterior(z, means, n, "rbf", k, (float(np.sum((returns - means[:, None]) ** 2)), n * (k - 1)))
    best = -math.inf
    for ell, corr in kernel_matrices(z, "rbf"):
        for lam in NOISE_RATIOS:
            cov = np.kron(corr, np.ones((k, k))) + lam * np.eye(n * k)
            signal = returns.ravel() @ np.linalg.solve(cov, returns.ravel()) / (n * k)
            value = stats.multivariate_normal(np.zeros(n * k), signal * cov).logpdf(returns.ravel())
            if value > best:
                best, chosen = value, (ell, lam, signal)
    assert (fit.length_scale, fit.noise_ratio) == chosen[:2] and fit.signal_var == pytest.approx(chosen[2])
    assert fit.log_evidence * n * k == pytest.approx(best + 0.5 * n * math.log(k), rel=1e-9)


def test_the_replicates_spread_tells_noise_from_signal():
    theta, fitness, loc, scale, history = _estimate_case()
    noise = np.random.default_rng(4).normal(size=(8, 4))
    quiet = regression_estimate(theta, fitness[:, :1] + 0.01 * noise, loc, scale, history)
    loud = regression_estimate(theta, fitness[:, :1] + 10.0 * noise, loc, scale, history)
    assert quiet.diagnostics["noise_ratio"] < loud.diagnostics["noise_ratio"]


def test_named_fallbacks_never_nan(monkeypatch):
    theta, fitness, loc, scale, history = _estimate_case()
    few = regression_estimate(theta[:2], fitness[:2, :1], loc, scale)
    assert few.fallback == "too_few_points" and np.array_equal(few.r_tilde, fitness[:2, 0]) and not few.v_tilde.any()
    flat = regression_estimate(theta, np.full((8, 1), -3.0), loc, scale)
    assert flat.fallback == "constant_fitness" and np.all(flat.r_tilde == -3.0)

    def broken(matrix):
        raise np.linalg.LinAlgError("eigh did not converge")

    monkeypatch.setattr(np.linalg, "eigh", broken)
    failed = regression_estimate(theta, fitness, loc, scale, history)
    assert failed.fallback == "linalg_error" and np.allclose(failed.r_tilde, fitness.mean(axis=1))


def test_diagnostics_include_the_fit_quality():
    theta, fitness, loc, scale, history = _estimate_case()
    estimate = regression_estimate(theta, fitness, loc, scale, history)
    assert estimate.fallback is None
    diagnostics = estimate.diagnostics
    assert diagnostics["n_points"] == 20 and diagnostics["length_scale"] in LENGTH_SCALES
    assert diagnostics["noise_ratio"] in NOISE_RATIOS and diagnostics["signal_std"] > 0
    assert -1.0 <= diagnostics["rank_corr_unseen"] <= 1.0


# --- VBPPE(reward_model="regression") --------------------------------------------------------------------------------


def test_regression_learns_at_one_episode_and_logs(tmp_path):
    model = VBPPE("MlpPolicy", make_vec_pendulum(4), **REGRESSION)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(4 * ITER)
    record = model.last_iteration
    assert model.n_iterations == 4 and record.reward_fallback is None
    assert record.reward_diagnostics["n_points"] == 4 * 3  # this iteration and the last two
    assert np.all(record.v_tilde >= 0) and np.all(np.isfinite(record.r_tilde))
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"train/reward_model/n_points", "train/reward_model/noise_ratio", "train/reward_model/length_scale"} <= set(header)
    assert "train/reward_model/rank_corr_unseen" in header


def test_regression_with_replicates_runs():
    model = VBPPE("MlpPolicy", make_vec_pendulum(8), **dict(REGRESSION, n_eval_episodes=2)).learn(2 * 2 * ITER)
    assert model.n_iterations == 2 and model.last_iteration.reward_fallback is None


def search_state(model):
    state = {f"dist.{k}": v.clone() for k, v in model.search_distribution.state_dict().items()}
    state |= {f"buffer.{k}": v.clone() for k, v in model.reward_buffer.state_dict().items()}
    return state | {"rng": model.rng.state.clone()}


def test_the_regression_data_is_saved_loaded_and_resumed_exactly(tmp_path):
    straight = VBPPE("MlpPolicy", make_vec_pendulum(4), **REGRESSION).learn(5 * ITER)
    first = VBPPE("MlpPolicy", make_vec_pendulum(4), **REGRESSION).learn(3 * ITER)
    first.save(tmp_path / "model.zip")
    resumed = VBPPE.load(tmp_path / "model.zip", env=make_vec_pendulum(4))
    assert int(resumed.reward_buffer.filled) == 2
    resumed.learn(2 * ITER, reset_num_timesteps=False)
    a, b = search_state(straight), search_state(resumed)
    for key in a:
        assert th.equal(a[key], b[key]), key


def test_a_stopped_iteration_leaves_the_regression_data_as_it_was():
    model = VBPPE("MlpPolicy", make_vec_pendulum(4), **REGRESSION).learn(2 * ITER)
    before = search_state(model)

    class StopSoon(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 50

    model.learn(ITER, callback=StopSoon(), reset_num_timesteps=False)
    after = search_state(model)
    assert model.n_iterations == 2 and all(th.equal(before[k], after[k]) for k in before)


class _NanAfter(gym.Wrapper):
    def __init__(self, env, steps):
        super().__init__(env)
        self.steps = steps
        self.count = 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.count += 1
        return obs, (math.nan if self.count > self.steps else reward), terminated, truncated, info


def test_non_finite_returns_stop_and_keep_the_regression_data():
    env = make_vec_env(lambda: _NanAfter(gym.make("Pendulum-v1"), 2 * ITER), n_envs=1)
    model = VBPPE("MlpPolicy", env, **REGRESSION).learn(2 * ITER)
    before = search_state(model)
    with pytest.raises(ValueError, match="non-finite"):
        model.learn(ITER, reset_num_timesteps=False)
    after = search_state(model)
    assert model.n_iterations == 2 and all(th.equal(before[k], after[k]) for k in before)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(reward_model="gp"), "reward_model must be one of"),
        (dict(reward_model="regression", reward_history=-1), "reward_history"),
        (dict(reward_model="regression", reward_history=1.5), "reward_history"),
        (dict(reward_history=3), "regression"),
        (dict(reward_model="regression", reward_model_kwargs=dict(kernel="matern")), "kernel"),
        (dict(reward_model="regression", reward_model_kwargs=dict(width=2)), "unknown keys"),
        (dict(reward_model="regression", reward_model_kwargs=dict(iteration_offsets=1)), "iteration_offsets"),
        (dict(mirrored_sampling=True, population_size=5), "even"),
        (dict(mirrored_sampling=1), "mirrored_sampling must be a bool"),
    ],
)
def test_bad_reward_model_arguments(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        VBPPE("MlpPolicy", make_vec_pendulum(4), **dict(REGRESSION, reward_model="replicates", reward_history=None) | kwargs)


def test_too_few_replicates_points_at_the_regression():
    with pytest.raises(ValueError, match=r"n_eval_episodes=1 is too small.*reward_model=\"regression\""):
        VBPPE("MlpPolicy", make_vec_pendulum(4), **dict(SMALL, n_eval_episodes=1))


# --- mirrored sampling -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "distribution", [DiagonalStudentT(5.0, np.arange(3.0), np.full(3, 2.0)), DiagonalGaussian(np.ones(3), np.full(3, 0.5))]
)
def test_mirrored_pairs_are_symmetric_and_marginally_the_distribution(distribution):
    theta = distribution.sample(4000, th.Generator().manual_seed(0), mirrored=True)
    loc = distribution.loc
    np.testing.assert_allclose((theta[0::2] + theta[1::2]).numpy(), 2 * np.broadcast_to(loc.numpy(), (2000, 3)), atol=1e-12)
    # The odd rows alone are a sample of the distribution (Kolmogorov-Smirnov against its CDF, first coordinate).
    scale = float(getattr(distribution, distribution._scale_name)[0])
    z = ((theta[1::2, 0] - loc[0]) / scale).numpy()
    reference = stats.t(5.0).cdf if isinstance(distribution, DiagonalStudentT) else stats.norm.cdf
    assert stats.kstest(z, reference).pvalue > 0.01
    with pytest.raises(ValueError, match="even"):
        distribution.sample(3, mirrored=True)


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_mirrored_sampling_in_training(algo):
    kwargs = dict(SMALL, n_eval_episodes=4) if algo is EPHERW else dict(REGRESSION)
    model = algo("MlpPolicy", make_vec_pendulum(4 * kwargs["n_eval_episodes"]), mirrored_sampling=True, **kwargs)
    loc = model.search_distribution.loc.numpy().copy()
    model.learn(kwargs["n_eval_episodes"] * ITER)
    theta = model.last_iteration.theta
    assert model.n_iterations == 1 and theta.shape == (4, model.policy.n_params)
    np.testing.assert_allclose(theta[0::2] + theta[1::2], 2 * np.broadcast_to(loc, (2, loc.size)), atol=1e-12)
    assert not np.allclose(theta[0], theta[2])


# --- common random numbers -------------------------------------------------------------------------------------------


class _Sink:
    def on_steps(self, n_steps, local_vars):
        return True

    def on_episodes(self, infos, dones):
        pass


@pytest.mark.parametrize("make_env", [lambda n: make_vec_pendulum(n), lambda n: make_vec_env("Pendulum-v1", n_envs=n)])
def test_common_random_numbers_give_every_candidate_the_same_episodes(make_env):
    """Four copies of one candidate: with common random numbers their returns agree episode by episode."""
    model = VBPPE("MlpPolicy", make_env(12), **dict(SMALL, n_eval_episodes=3, reward_model="regression"))
    candidates = np.repeat(model.search_distribution.sample(1, th.Generator().manual_seed(1)).float().numpy(), 4, axis=0)
    common = run_vec_env(model.policy, make_env(12), candidates, 3, 77, _Sink(), common_random_numbers=True)
    assert np.all(common.returns == common.returns[:1]) and len(set(common.returns[0])) == 3
    independent = run_vec_env(model.policy, make_env(12), candidates, 3, 77, _Sink())
    assert len(set(independent.returns.ravel())) == 12


def test_common_random_numbers_job_seeds():
    np.testing.assert_array_equal(job_seeds(10, 6, common_episodes=3), [10, 11, 12, 10, 11, 12])
    np.testing.assert_array_equal(job_seeds(2**31 - 1, 2, common_episodes=2), [2**31 - 1, 0])


def test_common_random_numbers_in_training_and_its_requirement():
    model = VBPPE("MlpPolicy", make_vec_pendulum(4), common_random_numbers=True, **REGRESSION).learn(2 * ITER)
    returns = model.last_iteration.returns
    assert model.n_iterations == 2 and returns.shape == (4, 1)
    with pytest.raises(ValueError, match=r"common_random_numbers in process needs n_envs = .* = 4"):
        VBPPE("MlpPolicy", make_vec_pendulum(2), common_random_numbers=True, **REGRESSION)
    with pytest.raises(ValueError, match="common_random_numbers"):
        model.set_env(make_vec_pendulum(3))


def test_kernel_none_is_each_candidates_own_mean():
    theta, fitness, loc, scale, history = _estimate_case()
    estimate = regression_estimate(theta, fitness, loc, scale, history, kernel="none")
    np.testing.assert_array_equal(estimate.r_tilde, fitness.mean(axis=1))
    assert not estimate.v_tilde.any() and estimate.fallback is None


def test_pooled_noise_is_the_within_and_the_two_way_residual_variance():
    rng = np.random.default_rng(3)
    fitness = rng.normal(size=(7, 3)) * 5.0 + rng.normal(size=(7, 1)) * 40.0 + rng.normal(size=(1, 3)) * 90.0
    # Without common episodes: the mean of each candidate's unbiased variance (equal K).
    assert pooled_noise_variance(fitness) == pytest.approx(np.mean(fitness.var(axis=1, ddof=1)), rel=1e-12)
    # With them: the residual mean square of the additive two-way model, fitted by least squares.
    n, k = fitness.shape
    design = np.concatenate([np.kron(np.eye(n), np.ones((k, 1))), np.kron(np.ones((n, 1)), np.eye(k))[:, 1:]], axis=1)
    _, residual_ss, *_ = np.linalg.lstsq(design, fitness.ravel(), rcond=None)
    assert pooled_noise_variance(fitness, True) == pytest.approx(residual_ss[0] / ((n - 1) * (k - 1)), rel=1e-10)
    # The episodes' shared difficulty (90) is removed, the noise (5) is what is left.
    big = rng.normal(size=(400, 4)) * 5.0 + rng.normal(size=(1, 4)) * 90.0
    assert pooled_noise_variance(big, True) == pytest.approx(25.0, rel=0.1)
    assert pooled_noise_variance(big) > 1000.0


@pytest.mark.parametrize("common", [False, True])
def test_kernel_independent_is_each_candidates_own_mean_with_the_pooled_noise(common):
    theta, fitness, loc, scale, history = _estimate_case()
    estimate = regression_estimate(theta, fitness, loc, scale, history, kernel="independent", common_episodes=common)
    np.testing.assert_array_equal(estimate.r_tilde, fitness.mean(axis=1))
    np.testing.assert_allclose(estimate.v_tilde, pooled_noise_variance(fitness, common) / fitness.shape[1])
    assert estimate.fallback is None and estimate.diagnostics["noise_std"] > 0
    moved = regression_estimate(theta, 3e4 + 40.0 * fitness, loc, scale, None, kernel="independent", common_episodes=common)
    np.testing.assert_allclose(moved.v_tilde, 1600.0 * estimate.v_tilde, rtol=1e-9)
    one = regression_estimate(theta, fitness[:, :1], loc, scale, None, kernel="independent")
    assert one.fallback == "no_replicates" and not one.v_tilde.any()


@pytest.mark.parametrize(("kernel", "history"), [("rbf", 4), ("linear", 4), ("independent", 0), ("none", 0)])
def test_the_default_history_is_kept_only_for_kernels_that_use_it(kernel, history):
    model = VBPPE(
        "MlpPolicy", make_vec_pendulum(4), **REGRESSION | dict(reward_history=None, reward_model_kwargs=dict(kernel=kernel))
    )
    assert model.reward_history == history and (model.reward_buffer is None) == (history == 0)


def test_kernel_independent_in_training():
    model = VBPPE(
        "MlpPolicy",
        make_vec_pendulum(8),
        **dict(SMALL, n_eval_episodes=2, common_random_numbers=True),
        reward_model="regression",
        reward_history=0,
        reward_model_kwargs=dict(kernel="independent"),
    ).learn(3 * 2 * ITER)
    record = model.last_iteration
    assert record.reward_fallback is None
    np.testing.assert_allclose(record.v_tilde, pooled_noise_variance(record.returns, True) / 2)


@pytest.mark.parametrize("kernel", ["rbf", "linear"])
def test_iteration_offsets_make_each_iterations_level_irrelevant(kernel):
    """
    With ``iteration_offsets``, a constant added to each earlier iteration's fitness (its initial states' shared effect
    under common random numbers) changes nothing, and one added to this iteration moves ``r_tilde`` by it; without
    them, the same constants change the fit.
    """
    rng = np.random.default_rng(5)
    theta, fitness, loc, scale, _ = _estimate_case()
    old_theta = loc + scale * rng.normal(size=(3 * 8, 6))  # three earlier iterations of J = 8
    old_fitness = (old_theta[:, 0] - loc[0]) + 0.3 * rng.normal(size=24)
    levels = np.repeat([40.0, -25.0, 90.0], 8)  # one constant per earlier iteration
    for offsets in (True, False):
        base = regression_estimate(theta, fitness, loc, scale, (old_theta, old_fitness), kernel, True, offsets)
        moved = regression_estimate(theta, fitness + 7.0, loc, scale, (old_theta, old_fitness + levels), kernel, True, offsets)
        assert base.fallback is None and moved.fallback is None
        if offsets:
            np.testing.assert_allclose(moved.r_tilde, base.r_tilde + 7.0, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(moved.v_tilde, base.v_tilde, rtol=1e-7)
        else:
            assert not np.allclose(moved.r_tilde - moved.r_tilde.mean(), base.r_tilde - base.r_tilde.mean(), rtol=1e-3)


def test_iteration_offsets_in_training():
    options = dict(REGRESSION, common_random_numbers=True, reward_model_kwargs=dict(iteration_offsets=True))
    model = VBPPE("MlpPolicy", make_vec_pendulum(4), **options).learn(4 * ITER)
    assert model.reward_model_kwargs == dict(iteration_offsets=True) and model.last_iteration.reward_fallback is None


def test_the_regression_data_cannot_change_size_at_load(tmp_path):
    VBPPE("MlpPolicy", make_vec_pendulum(4), **REGRESSION).learn(ITER).save(tmp_path / "model.zip")
    for kwargs in (dict(reward_history=3), dict(reward_model="replicates")):
        with pytest.raises(ValueError, match="cannot change at load time"):
            VBPPE.load(tmp_path / "model.zip", **kwargs)
    assert VBPPE.load(tmp_path / "model.zip", reward_history=2).reward_history == 2
