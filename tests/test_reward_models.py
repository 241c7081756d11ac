"""
The reward models (:mod:`sb3_vbppe.vbppe.reward_models` behind the seam of :mod:`sb3_vbppe.common.reward_model`):
the Gaussian process's maths against independent references, each model in training, their spellings (the 0.2.0 one,
a ``repr`` in a string), their validation, save and load (files saved by 0.2.0 too), a custom model on the public
seam; mirrored sampling and common random numbers. :class:`~sb3_vbppe.vbppe.reward_models.PooledNoise`'s noise probes
and pool: ``tests/test_pooled_noise.py``.
"""

import io
import json
import math
import pathlib
import re
import warnings
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from scipy import stats
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from torch import nn

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.common.distributions import DiagonalGaussian, DiagonalStudentT
from sb3_vbppe.common.reward_model import (
    ExtraEpisodes,
    RewardEstimate,
    RewardModel,
    RewardModelContext,
    ScoredCandidates,
)
from sb3_vbppe.common.temperature import solve_temperature
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.experimental import ExperimentalGaussianProcess
from sb3_vbppe.rollout import job_seeds, run_vec_env
from sb3_vbppe.vbppe import GaussianProcess, PooledNoise, Replicates, SampleMean
from sb3_vbppe.vbppe.gaussian_process import (
    LENGTH_SCALES,
    NOISE_RATIOS,
    gp_posterior,
    kernel_matrices,
    rank_correlation,
    regression_estimate,
)
from sb3_vbppe.vbppe.noise import pooled_noise_variance
from sb3_vbppe.vbppe.reward_models import from_020_spelling, parse_reward_model
from tests._helpers import Recording, assert_equal_tensors, assert_same_state, reward_model_state
from tests.data.make_files_020 import CASES_020
from tests.recorded_runs import machine_fingerprint

SMALL = dict(population_size=4, n_eval_episodes=1, ensemble_size=3, policy_kwargs=dict(net_arch=[8]), seed=0)
ITER = 4 * 200  # Pendulum steps of one iteration of SMALL
DATA = pathlib.Path(__file__).parent / "data"


def gp_options(**kwargs):
    """SMALL with a fresh ``GaussianProcess(history=2)`` (a reward model holds its algorithm's state: one each)."""
    return dict(SMALL, reward_model=GaussianProcess(history=2)) | kwargs


def context(population_size=8, n_eval_episodes=2, n_params=6, **kwargs):
    return RewardModelContext(population_size=population_size, n_eval_episodes=n_eval_episodes, n_params=n_params, **kwargs)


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


@pytest.mark.parametrize(
    "model",
    [GaussianProcess(history=2), ExperimentalGaussianProcess(history=2, kernel="linear", iteration_offsets=True)],
    ids=repr,
)
def test_the_gaussian_process_fits_on_this_and_the_last_history_iterations(model):
    """Each estimate is the regression on this iteration and the last ``history`` ones' mean fitness, newest first."""
    model.bind(context())
    kernel, offsets = ("linear", True) if isinstance(model, ExperimentalGaussianProcess) else ("rbf", False)
    seen = []
    for seed in range(4):
        theta, fitness, loc, scale, _ = _estimate_case(seed=10 + seed)
        kept = seen[::-1][:2]  # the last two iterations, newest first
        history = (np.concatenate([t for t, _ in kept]), np.concatenate([f for _, f in kept])) if kept else None
        expected = regression_estimate(theta, fitness, loc, scale, history, kernel, offsets)
        estimate = model.estimate(ScoredCandidates(theta, fitness, loc, scale))
        np.testing.assert_array_equal(estimate.r_tilde, expected.r_tilde)
        np.testing.assert_array_equal(estimate.v_tilde, expected.v_tilde)
        assert estimate.diagnostics == expected.diagnostics
        seen.append((theta, fitness.mean(axis=1)))
    assert int(model.reward_buffer.filled) == 2


# --- VBPPE(reward_model=GaussianProcess(...)) ------------------------------------------------------------------------


def test_gaussian_process_learns_at_one_episode_and_logs(tmp_path):
    model = VBPPE("MlpPolicy", make_vec_pendulum(4), **gp_options())
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(4 * ITER)
    record = model.last_iteration
    assert model.n_iterations == 4 and record.reward_fallback is None
    assert record.reward_diagnostics["n_points"] == 4 * 3  # this iteration and the last two
    assert np.all(record.v_tilde >= 0) and np.all(np.isfinite(record.r_tilde))
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"train/reward_model/n_points", "train/reward_model/noise_ratio", "train/reward_model/length_scale"} <= set(header)
    assert "train/reward_model/rank_corr_unseen" in header


def test_gaussian_process_with_replicates_runs():
    model = VBPPE("MlpPolicy", make_vec_pendulum(8), **gp_options(n_eval_episodes=2)).learn(2 * 2 * ITER)
    assert model.n_iterations == 2 and model.last_iteration.reward_fallback is None


def search_state(model):
    state = {f"dist.{k}": v.clone() for k, v in model.search_distribution.state_dict().items()}
    state |= {f"buffer.{k}": v.clone() for k, v in model.reward_model.reward_buffer.state_dict().items()}
    return state | {"rng": model.rng.state.clone()}


def test_the_gaussian_process_data_is_saved_loaded_and_resumed_exactly(tmp_path):
    straight = VBPPE("MlpPolicy", make_vec_pendulum(4), **gp_options()).learn(5 * ITER)
    first = VBPPE("MlpPolicy", make_vec_pendulum(4), **gp_options()).learn(3 * ITER)
    first.save(tmp_path / "model.zip")
    resumed = VBPPE.load(tmp_path / "model.zip", env=make_vec_pendulum(4))
    assert resumed.reward_model == GaussianProcess(history=2) and int(resumed.reward_model.reward_buffer.filled) == 2
    resumed.learn(2 * ITER, reset_num_timesteps=False)
    assert_equal_tensors(search_state(straight), search_state(resumed))


def test_a_stopped_iteration_leaves_the_gaussian_process_data_as_it_was():
    model = VBPPE("MlpPolicy", make_vec_pendulum(4), **gp_options()).learn(2 * ITER)
    before = search_state(model)

    class StopSoon(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 50

    model.learn(ITER, callback=StopSoon(), reset_num_timesteps=False)
    assert model.n_iterations == 2
    assert_equal_tensors(before, search_state(model))


class _NanAfter(gym.Wrapper):
    def __init__(self, env, steps):
        super().__init__(env)
        self.steps = steps
        self.count = 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.count += 1
        return obs, (math.nan if self.count > self.steps else reward), terminated, truncated, info


def test_non_finite_returns_stop_and_keep_the_gaussian_process_data():
    env = make_vec_env(lambda: _NanAfter(gym.make("Pendulum-v1"), 2 * ITER), n_envs=1)
    model = VBPPE("MlpPolicy", env, **gp_options()).learn(2 * ITER)
    before = search_state(model)
    with pytest.raises(ValueError, match="non-finite"):
        model.learn(ITER, reset_num_timesteps=False)
    assert model.n_iterations == 2
    assert_equal_tensors(before, search_state(model))


def test_too_few_replicates_points_at_the_other_reward_models():
    with pytest.raises(ValueError, match=r"n_eval_episodes=1 is too small.*SampleMean\(\), PooledNoise\(probes=\.\.\.\)"):
        VBPPE("MlpPolicy", make_vec_pendulum(4), **SMALL)
    with pytest.raises(ValueError, match=r"n_eval_episodes=1 is too small.*GaussianProcess\(\)"):
        VBPPE("MlpPolicy", make_vec_pendulum(4), **dict(SMALL, reward_model=Replicates()))


# --- the spellings: 0.2.0's (deprecated) and a repr in a string ------------------------------------------------------

#: Each 0.2.0 spelling, the reward model it now is (the same run, bit for bit: tests/test_recorded_runs.py), the names
#: of its state modules, and the K it runs at
SPELLINGS_020 = [
    (dict(reward_model="replicates"), Replicates(), set(), 4),
    (dict(reward_model="replicates", reward_model_kwargs={}), Replicates(), set(), 4),
    (dict(reward_model="regression", reward_model_kwargs=dict(kernel="none")), SampleMean(), set(), 1),
    (dict(reward_model="regression", reward_model_kwargs=dict(kernel="independent")), PooledNoise(), set(), 2),
    (
        dict(reward_model="regression", reward_history=0, reward_model_kwargs=dict(kernel="independent", noise_pool=3)),
        PooledNoise(pool=3),
        {"noise_buffer"},
        2,
    ),
    (
        dict(
            reward_model="regression",
            reward_model_kwargs=dict(kernel="independent", noise_probes=4, noise_pool=10, noise_scale=0.03),
        ),
        PooledNoise(probes=4, pool=10, scale=0.03),
        {"noise_buffer"},
        1,
    ),
    (dict(reward_model="regression"), GaussianProcess(), {"reward_buffer"}, 1),
    (dict(reward_model="regression", reward_model_kwargs=dict(kernel="rbf")), GaussianProcess(), {"reward_buffer"}, 1),
    (dict(reward_model="regression", reward_history=2), GaussianProcess(history=2), {"reward_buffer"}, 1),
    (dict(reward_model="regression", reward_history=0), GaussianProcess(history=0), set(), 1),
    (
        dict(reward_model="regression", reward_model_kwargs=dict(kernel="linear")),
        ExperimentalGaussianProcess(kernel="linear"),
        {"reward_buffer"},
        1,
    ),
    (
        dict(reward_model="regression", reward_history=3, reward_model_kwargs=dict(iteration_offsets=True)),
        ExperimentalGaussianProcess(history=3, iteration_offsets=True),
        {"reward_buffer"},
        1,
    ),
]


@pytest.mark.parametrize(
    ("spelling", "expected", "state", "n_eval_episodes"), [pytest.param(*row, id=repr(row[1])) for row in SPELLINGS_020]
)
def test_each_020_spelling_warns_with_the_new_one_and_is_its_reward_model(spelling, expected, state, n_eval_episodes):
    options = dict(SMALL, n_eval_episodes=n_eval_episodes, population_size=5)
    module = "sb3_vbppe.experimental" if isinstance(expected, ExperimentalGaussianProcess) else "sb3_vbppe.vbppe"
    new = f"write reward_model={expected!r} (from {module} import {type(expected).__name__})"
    with pytest.warns(DeprecationWarning, match="0.2.0 spelling of the reward model, which goes in 0.4.0; " + re.escape(new)):
        model = VBPPE("MlpPolicy", make_vec_pendulum(4), **options, **spelling)
    assert type(model.reward_model) is type(expected) and model.reward_model == expected
    assert set(model.reward_model_state) == state
    assert not any(hasattr(model, name) for name in ("reward_history", "reward_model_kwargs"))
    kwargs = spelling.get("reward_model_kwargs")
    assert from_020_spelling(spelling["reward_model"], spelling.get("reward_history"), kwargs) == expected
    # The same run as the new spelling (two iterations: the state's too).
    new_spelling = VBPPE("MlpPolicy", make_vec_pendulum(4), **options, reward_model=parse_reward_model(repr(expected)))
    for run in (model, new_spelling):
        run.learn(1, log_interval=None).learn(1, log_interval=None, reset_num_timesteps=False)
    assert_same_state(model, new_spelling)
    assert_equal_tensors(reward_model_state(model), reward_model_state(new_spelling))


def test_the_deprecation_warning_points_at_the_callers_line():
    with pytest.warns(DeprecationWarning) as record:
        VBPPE("MlpPolicy", make_vec_pendulum(4), **SMALL, reward_model="regression", reward_history=2)
    assert [warning.filename for warning in record] == [__file__]


INDEPENDENT = dict(kernel="independent")


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (dict(reward_model="regression", reward_history=-1), ValueError, "reward_history"),
        (dict(reward_model="regression", reward_history=1.5), TypeError, "reward_history"),
        (dict(reward_history=3), ValueError, r'reward_history and reward_model_kwargs apply to reward_model="regression"'),
        (dict(reward_model="replicates", reward_model_kwargs=dict(kernel="rbf")), ValueError, "reward_model_kwargs"),
        (dict(reward_model="regression", reward_model_kwargs=dict(kernel="matern")), ValueError, r"\['kernel'\]"),
        (dict(reward_model="regression", reward_model_kwargs=dict(width=2)), ValueError, r"unknown keys \['width'\]"),
        (dict(reward_model="regression", reward_model_kwargs=dict(iteration_offsets=1)), TypeError, "iteration_offsets"),
        (
            dict(reward_model="regression", reward_model_kwargs=dict(kernel="none", noise_probes=2)),
            ValueError,
            r"\['noise_probes'\] apply to kernel='independent' only",
        ),
        (dict(reward_model="regression", reward_model_kwargs=INDEPENDENT | dict(noise_probes=1)), ValueError, "probes"),
        (dict(reward_model="regression", reward_model_kwargs=INDEPENDENT | dict(noise_probes=-2)), ValueError, "probes"),
        (dict(reward_model="regression", reward_model_kwargs=INDEPENDENT | dict(noise_probes=2.0)), TypeError, "probes"),
        (dict(reward_model="regression", reward_model_kwargs=INDEPENDENT | dict(noise_pool=0)), ValueError, "pool"),
        (dict(reward_model="regression", reward_model_kwargs=INDEPENDENT | dict(noise_scale=0.0)), ValueError, "scale"),
        (dict(reward_model="regression", reward_model_kwargs=INDEPENDENT | dict(noise_scale=math.nan)), ValueError, "scale"),
        (
            dict(reward_model="regression", reward_model_kwargs=INDEPENDENT | dict(noise_probes=5), n_eval_episodes=1),
            ValueError,
            r"probes must be in \[2, population_size=4\]",
        ),
        (
            dict(reward_model="regression", reward_model_kwargs=INDEPENDENT | dict(noise_probes=2), n_eval_episodes=2),
            ValueError,
            "needs n_eval_episodes=1",
        ),
        (dict(reward_model=Replicates(), reward_history=2), ValueError, r"\['reward_history'\] are the 0.2.0 spelling"),
        (dict(reward_model=GaussianProcess(), reward_model_kwargs={}), ValueError, r"\['reward_model_kwargs'\]"),
    ],
)
def test_what_020_refused_is_still_refused_and_named(kwargs, error, match):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        with pytest.raises(error, match=match):
            VBPPE("MlpPolicy", make_vec_pendulum(4), **dict(SMALL, n_eval_episodes=4) | kwargs)


ALL_MODELS = [
    Replicates(),
    SampleMean(),
    PooledNoise(),
    PooledNoise(probes=4, pool=10, scale=0.03),
    PooledNoise(scale=2),
    GaussianProcess(),
    GaussianProcess(history=0),
    ExperimentalGaussianProcess(),
    ExperimentalGaussianProcess(history=2, kernel="linear", iteration_offsets=True),
]


@pytest.mark.parametrize("model", ALL_MODELS, ids=repr)
def test_a_reward_model_is_its_repr(model):
    parsed = parse_reward_model(repr(model))
    assert type(parsed) is type(model) and parsed == model and repr(parsed) == repr(model) and parsed is not model
    assert eval(repr(model), {type(model).__name__: type(model)}) == model  # the repr is the Python that builds it
    assert model != ExperimentalGaussianProcess(history=5) and hash(parsed) == hash(model)


def test_a_reward_model_spelled_as_a_string_in_training():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # not the 0.2.0 spelling
        model = VBPPE("MlpPolicy", make_vec_pendulum(6), **SMALL, reward_model="PooledNoise(probes=2, pool=3)")
    assert model.reward_model == PooledNoise(probes=2, pool=3) and set(model.reward_model_state) == {"noise_buffer"}
    model.learn(6 * 200)
    assert model.n_iterations == 1 and model.last_iteration.v_tilde[0] > 0


@pytest.mark.parametrize(
    "text",
    [
        "os.system('x')",
        "__import__('os').system('x')",
        "PooledNoise(4)",
        "Unknown()",
        "PooledNoise(probes=x)",
        "PooledNoise(probes=__import__('os'))",
        "PooledNoise(**{'probes': 4})",
        "PooledNoise(probes=4",
        "PooledNoise",
        "",
        "regression()",
    ],
)
def test_bad_reward_model_strings_are_refused(text):
    with pytest.raises(ValueError, match=re.escape(f"reward_model={text!r} is neither a reward model's spelling")):
        parse_reward_model(text)
    with pytest.raises(ValueError, match="is neither a reward model's spelling"):
        VBPPE("MlpPolicy", make_vec_pendulum(4), **SMALL, reward_model=text)


# --- validation: early, naming the argument --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("build", "error", "match"),
    [
        (lambda: PooledNoise(probes=1), ValueError, "probes must be 0 or >= 2"),
        (lambda: PooledNoise(probes=-1), ValueError, "probes"),
        (lambda: PooledNoise(probes=2.0), TypeError, "probes"),
        (lambda: PooledNoise(pool=0), ValueError, "pool"),
        (lambda: PooledNoise(pool=1.5), TypeError, "pool"),
        (lambda: PooledNoise(scale=0), ValueError, "scale"),
        (lambda: PooledNoise(scale=-1.0), ValueError, "scale"),
        (lambda: PooledNoise(scale=math.nan), ValueError, "scale"),
        (lambda: PooledNoise(scale="1"), TypeError, "scale"),
        (lambda: GaussianProcess(history=-1), ValueError, "history"),
        (lambda: GaussianProcess(history=1.5), TypeError, "history"),
        (lambda: ExperimentalGaussianProcess(kernel="x"), ValueError, r"kernel must be one of \('rbf', 'linear'\)"),
        (lambda: ExperimentalGaussianProcess(kernel="independent"), ValueError, "kernel"),
        (lambda: ExperimentalGaussianProcess(iteration_offsets=1), TypeError, "iteration_offsets"),
        (lambda: ExperimentalGaussianProcess(history=-2), ValueError, "history"),
    ],
)
def test_bad_input_of_a_reward_model_is_refused_at_its_construction(build, error, match):
    with pytest.raises(error, match=match):
        build()


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (dict(reward_model=PooledNoise(probes=2), n_eval_episodes=2), ValueError, r"needs n_eval_episodes=1.*use probes=0"),
        (dict(reward_model=PooledNoise(probes=5)), ValueError, r"probes must be in \[2, population_size=4\]"),
        (dict(reward_model=PooledNoise()), ValueError, r"no replicates.*give it probes >= 2"),
        (dict(reward_model=PooledNoise(pool=4)), ValueError, r"no replicates.*n_eval_episodes >= 2"),
        (dict(reward_model=Replicates()), ValueError, r"n_eval_episodes=1 is too small.*SampleMean\(\)"),
        (dict(reward_model=3), TypeError, "reward_model must be a RewardModel"),
        (dict(reward_model=Replicates), TypeError, "reward_model must be a RewardModel"),
        (dict(reward_model=["replicates"]), TypeError, "reward_model must be a RewardModel"),
        (dict(reward_model="gp"), ValueError, "reward_model='gp' is neither"),
        (dict(reward_histroy=2), TypeError, r"unexpected keyword arguments \['reward_histroy'\]"),
        (dict(reward_model_kwarg={}), TypeError, "reward_model_kwarg"),
        (dict(mirrored_sampling=True, population_size=5, reward_model=SampleMean()), ValueError, "even"),
        (dict(mirrored_sampling=1, reward_model=SampleMean()), TypeError, "mirrored_sampling must be a bool"),
    ],
)
def test_a_reward_model_that_does_not_fit_the_algorithm_is_refused_at_construction(kwargs, error, match):
    with pytest.raises(error, match=match):
        VBPPE("MlpPolicy", make_vec_pendulum(4), **SMALL | kwargs)


def test_replicates_need_a_prior_and_an_unbound_model_says_so():
    with pytest.raises(ValueError, match="Replicates needs an algorithm with a Normal-Gamma prior"):
        Replicates().bind(context())
    with pytest.raises(RuntimeError, match="not bound"):
        PooledNoise().estimate(ScoredCandidates(*_estimate_case()[:2], np.zeros(6), np.ones(6)))


# --- the models in training; save and load ---------------------------------------------------------------------------

#: name: (a fresh reward model, VBPPE's options, n_envs: every episode of an iteration at once)
SAVE_CASES = {
    "replicates": (Replicates, dict(n_eval_episodes=4), 16),
    "sample_mean": (SampleMean, dict(), 4),
    "pooled_noise": (lambda: PooledNoise(pool=2, scale=0.5), dict(n_eval_episodes=2, common_random_numbers=True), 8),
    "pooled_noise_probes": (lambda: PooledNoise(probes=2, pool=3, scale=0.5), dict(common_random_numbers=True), 6),
    "gaussian_process": (lambda: GaussianProcess(history=2), dict(), 4),
    "experimental": (
        lambda: ExperimentalGaussianProcess(history=2, kernel="linear", iteration_offsets=True),
        dict(common_random_numbers=True),
        4,
    ),
}


def build_case(name):
    make_model, options, n_envs = SAVE_CASES[name]
    return VBPPE("MlpPolicy", make_vec_pendulum(n_envs, seed=0), **SMALL | options, reward_model=make_model())


@pytest.mark.parametrize("name", sorted(SAVE_CASES))
def test_each_reward_model_is_saved_loaded_and_resumed_exactly(name, tmp_path):
    make_model, _, n_envs = SAVE_CASES[name]
    iteration = n_envs * 200
    straight = build_case(name).learn(4 * iteration)
    first = build_case(name).learn(2 * iteration)
    first.save(tmp_path / "model.zip")
    resumed = VBPPE.load(tmp_path / "model.zip", env=make_vec_pendulum(n_envs, seed=0))
    assert type(resumed.reward_model) is type(first.reward_model) and repr(resumed.reward_model) == repr(make_model())
    assert resumed.reward_model is not first.reward_model
    assert_equal_tensors(reward_model_state(first), reward_model_state(resumed))
    # The saved and rolled-back modules are the ones the reward model uses.
    assert resumed.reward_model.state_modules() == dict(resumed.reward_model_state.items())
    assert bool(len(resumed.reward_model_state)) == (name not in ("replicates", "sample_mean"))
    resumed.learn(2 * iteration, reset_num_timesteps=False)
    assert_same_state(straight, resumed)
    assert_equal_tensors(reward_model_state(straight), reward_model_state(resumed))
    parameters = resumed.get_parameters()
    assert ("reward_model_state" in parameters) == bool(len(resumed.reward_model_state))
    assert not {"reward_buffer", "noise_buffer"} & set(parameters)


def test_load_takes_a_reward_model_of_the_same_layout(tmp_path):
    """Another scale (or probes) over the same state is fine, as an object or a string; another state size is not."""
    model = build_case("pooled_noise_probes").learn(2 * 6 * 200)
    model.save(tmp_path / "model.zip")
    saved = reward_model_state(model)
    model.learn(6 * 200, reset_num_timesteps=False)
    for override in (PooledNoise(probes=2, pool=3, scale=0.1), "PooledNoise(probes=2, pool=3, scale=0.1)"):
        loaded = VBPPE.load(tmp_path / "model.zip", env=make_vec_pendulum(6, seed=0), reward_model=override)
        assert loaded.reward_model == PooledNoise(probes=2, pool=3, scale=0.1)
        assert_equal_tensors(saved, reward_model_state(loaded))
        loaded.learn(6 * 200, reset_num_timesteps=False)  # the same episodes, a fifth of the noise in v_tilde
        np.testing.assert_array_equal(loaded.last_iteration.returns, model.last_iteration.returns)
        np.testing.assert_allclose(loaded.last_iteration.v_tilde, 0.2 * model.last_iteration.v_tilde, rtol=1e-12)
        assert_equal_tensors(reward_model_state(model), reward_model_state(loaded))
    for other in (PooledNoise(probes=2, pool=4, scale=0.5), PooledNoise(probes=2), SampleMean(), GaussianProcess(history=3)):
        refusal = f"cannot change at load time to one that keeps other state (saved: {model.reward_model!r}, asked: {other!r})"
        with pytest.raises(ValueError, match=re.escape(refusal)):
            VBPPE.load(tmp_path / "model.zip", reward_model=other)


def test_the_gaussian_process_data_cannot_change_size_at_load(tmp_path):
    model = VBPPE("MlpPolicy", make_vec_pendulum(4), **dict(SMALL, reward_model=GaussianProcess())).learn(ITER)
    model.save(tmp_path / "m.zip")
    for other in (GaussianProcess(history=2), GaussianProcess(history=0), Replicates(), PooledNoise(probes=2, pool=4)):
        with pytest.raises(ValueError, match="cannot change at load time"):
            VBPPE.load(tmp_path / "m.zip", reward_model=other)
    linear = VBPPE.load(tmp_path / "m.zip", reward_model=ExperimentalGaussianProcess(kernel="linear"))  # the same data
    assert linear.reward_model == ExperimentalGaussianProcess(kernel="linear")
    assert_equal_tensors(reward_model_state(model), reward_model_state(linear))
    # The 0.2.0 spelling at load time too, with its warning.
    refused = pytest.raises(ValueError, match="cannot change at load time")
    with pytest.warns(DeprecationWarning, match=r"write reward_model=GaussianProcess\(history=2\)"), refused:
        VBPPE.load(tmp_path / "m.zip", reward_history=2)
    with pytest.warns(DeprecationWarning, match=r"write reward_model=GaussianProcess\(\)"):
        assert VBPPE.load(tmp_path / "m.zip", reward_history=4).reward_model == GaussianProcess()


# --- files saved by 0.2.0 --------------------------------------------------------------------------------------------

#: tests/data/vbppe_020_<case>.sb3 (made by tests/data/make_files_020.py on the 0.2.0 code): the reward model each is now
FILES_020 = {
    "replicates": Replicates(),
    "regression": GaussianProcess(history=2),
    "independent": PooledNoise(probes=2, pool=3, scale=0.5),
}


def _continued(model, case):
    _, iteration, _ = CASES_020[case]
    model.learn(2 * iteration, reset_num_timesteps=False)
    out = {f"search_distribution.{k}": v.numpy() for k, v in model.search_distribution.state_dict().items()}
    out["rng.state"] = model.rng.state.numpy()
    out["num_timesteps"] = np.array([model.num_timesteps])
    return out | {key: value.numpy() for key, value in reward_model_state(model).items()}


@pytest.mark.parametrize("case", sorted(FILES_020))
def test_a_file_saved_by_020_loads_with_its_reward_model_and_state(case, tmp_path):
    path = DATA / f"vbppe_020_{case}.sb3"
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
        names = [name for name in ("reward_buffer", "noise_buffer") if f"{name}.pth" in archive.namelist()]
        raw = {f"{name}.{k}": v for name in names for k, v in th.load(io.BytesIO(archive.read(f"{name}.pth"))).items()}
    assert data["reward_model"] in ("replicates", "regression") and "reward_model_kwargs" in data  # the 0.2.0 layout
    n_envs, _, _ = CASES_020[case]
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # the file's spelling is not the user's: no warning
        model = VBPPE.load(path, env=make_vec_pendulum(n_envs, seed=0))
    expected = FILES_020[case]
    assert type(model.reward_model) is type(expected) and model.reward_model == expected
    assert set(model.reward_model_state) == set(names) and model.reward_model.state_modules() == dict(model.reward_model_state)
    assert_equal_tensors(raw, reward_model_state(model))
    assert not {"reward_history", "reward_model_kwargs", "reward_buffer", "noise_buffer"} & set(model.__dict__)
    # Saved again, it is a 0.3.0 file (the object, its state under reward_model_state) that resumes as the 0.2.0 one does.
    model.save(tmp_path / "resaved.zip")
    with zipfile.ZipFile(tmp_path / "resaved.zip") as archive:
        members, data = archive.namelist(), json.loads(archive.read("data"))
    assert ("reward_model_state.pth" in members) == bool(names)
    assert not {"reward_buffer.pth", "noise_buffer.pth"} & set(members)
    assert not {"reward_history", "reward_model_kwargs"} & set(data)
    resaved = VBPPE.load(tmp_path / "resaved.zip", env=make_vec_pendulum(n_envs, seed=0))
    a, b = _continued(model, case), _continued(resaved, case)
    assert a.keys() == b.keys() and all(np.array_equal(a[key], b[key]) for key in a)


@pytest.mark.parametrize("case", sorted(FILES_020))
def test_a_file_saved_by_020_resumes_as_020_resumed_it(case):
    """Bit for bit what the 0.2.0 model went on to do (tests/data/vbppe_020_continued.npz), on the machine that ran it."""
    recorded = np.load(DATA / "vbppe_020_continued.npz")
    if str(recorded["fingerprint"]) != machine_fingerprint():
        pytest.skip("vbppe_020_continued.npz was made on another processor or numpy/torch build (float32 rounding differs)")
    n_envs, _, _ = CASES_020[case]
    outcome = _continued(VBPPE.load(DATA / f"vbppe_020_{case}.sb3", env=make_vec_pendulum(n_envs, seed=0)), case)
    expected = {key.split("/", 1)[1]: recorded[key] for key in recorded.files if key.startswith(f"{case}/")}
    assert outcome.keys() == expected.keys()
    for key, value in outcome.items():
        assert np.array_equal(value, expected[key]), f"{key} differs from 0.2.0's run"


def test_a_file_saved_by_020_refuses_a_reward_model_of_another_layout():
    path = DATA / "vbppe_020_regression.sb3"
    with pytest.raises(ValueError, match=r"saved: GaussianProcess\(history=2\), asked: GaussianProcess\(\)"):
        VBPPE.load(path, reward_model=GaussianProcess())
    with pytest.raises(ValueError, match=r"saved: PooledNoise\(probes=2, pool=3, scale=0.5\), asked: PooledNoise\(\)"):
        VBPPE.load(DATA / "vbppe_020_independent.sb3", reward_model=PooledNoise())
    with pytest.warns(DeprecationWarning, match=r"write reward_model=GaussianProcess\(history=2\)"):
        model = VBPPE.load(path, reward_model="regression", reward_history=2)
    assert model.reward_model == GaussianProcess(history=2) and int(model.reward_model.reward_buffer.filled) == 2


# --- a reward model of one's own, on the public seam only -----------------------------------------------------------


class _Tally(nn.Module):
    """The custom model's state: the sum of squared differences between a row's two runs, and their count."""

    def __init__(self):
        super().__init__()
        self.register_buffer("ss", th.zeros((), dtype=th.float64))
        self.register_buffer("count", th.zeros((), dtype=th.int64))


class ReplayedRows(RewardModel):
    """
    The candidates ``rows`` run their ``K`` episodes twice. ``r_tilde`` is each candidate's mean over all its episodes;
    ``v_tilde`` its variance under one noise level, estimated from the differences between the rows' two runs pooled
    over every iteration so far (the state).
    """

    def __init__(self, rows=(3, 1)):
        self.rows = tuple(int(row) for row in rows)
        self.tally = None

    def bind(self, context):
        if max(self.rows) >= context.population_size:
            raise ValueError(f"rows must be below population_size={context.population_size}, got {self.rows}")
        super().bind(context)
        self.tally = _Tally()

    def extra_episodes(self):
        return ExtraEpisodes(np.array(self.rows))

    def estimate(self, scored):
        rows, (n_candidates, k) = list(self.rows), scored.fitness.shape
        assert scored.extra_fitness.shape == (len(rows), k)
        sums, counts = scored.fitness.sum(axis=1), np.full(n_candidates, float(k))
        sums[rows] += scored.extra_fitness.sum(axis=1)
        counts[rows] += k
        difference = scored.fitness[rows].mean(axis=1) - scored.extra_fitness.mean(axis=1)
        self.tally.ss += float(np.sum(difference**2))
        self.tally.count += len(rows)
        noise = float(self.tally.ss) / int(self.tally.count) * k / 2  # Var(difference) = 2 sigma**2 / K
        return RewardEstimate(sums / counts, noise / counts, diagnostics={"noise_std": math.sqrt(noise)})

    def state_modules(self):
        return {"tally": self.tally}

    def state_layout(self):
        return ("ReplayedRows", len(self.rows))

    def __repr__(self):
        return f"ReplayedRows(rows={self.rows!r})"


CUSTOM = dict(SMALL, n_eval_episodes=2, alive_bonus_offset=-0.5)
CUSTOM_ITER = (4 + 2) * 2 * 200  # J = 4 candidates and 2 rows again, K = 2 episodes each


def custom_model(**kwargs):
    return VBPPE("MlpPolicy", make_vec_pendulum(12, seed=0), **CUSTOM | dict(reward_model=ReplayedRows()) | kwargs)


def test_a_custom_reward_model_gets_its_extra_episodes():
    recording = Recording()
    model = custom_model(evaluator=recording)
    scored = []
    estimate = model.reward_model.estimate

    def spy(candidates):
        scored.append(candidates)
        return estimate(candidates)

    model.reward_model.estimate = spy
    model.learn(2 * CUSTOM_ITER)
    assert model.num_timesteps == 2 * CUSTOM_ITER and model.n_iterations == 2  # the extra episodes' steps count
    assert model.last_iteration.returns.shape == (4, 2)  # the record has the candidates' episodes only
    for (request, result), candidates in zip(recording.calls, scored, strict=True):
        np.testing.assert_array_equal(request.candidates[4:], request.candidates[[3, 1]])  # the rows, in their order
        assert candidates.extra_fitness.shape == (2, 2) and candidates.fitness.shape == (4, 2)
        # The fitness: the returns plus alive_bonus_offset per step (Pendulum's episodes are 200 steps long).
        np.testing.assert_array_equal(candidates.extra_fitness, result.returns[4:] - 0.5 * result.lengths[4:])
        np.testing.assert_array_equal(candidates.fitness, result.returns[:4] - 0.5 * result.lengths[:4])
        np.testing.assert_array_equal(candidates.theta.astype(np.float32), request.candidates[:4])
        assert not np.array_equal(candidates.extra_fitness, candidates.fitness[[3, 1]])  # other episodes
    assert int(model.reward_model.tally.count) == 4
    record = model.last_iteration
    np.testing.assert_array_equal(record.v_tilde[[0, 2]], 2 * record.v_tilde[[1, 3]])  # twice the episodes, half the noise
    assert record.reward_diagnostics["noise_std"] > 0
    del model.reward_model.estimate


def test_a_custom_reward_model_is_saved_loaded_and_rolled_back(tmp_path):
    straight = custom_model().learn(4 * CUSTOM_ITER)
    first = custom_model().learn(2 * CUSTOM_ITER)
    first.save(tmp_path / "model.zip")
    resumed = VBPPE.load(tmp_path / "model.zip", env=make_vec_pendulum(12, seed=0))
    assert isinstance(resumed.reward_model, ReplayedRows) and resumed.reward_model == ReplayedRows((3, 1))
    assert resumed.reward_model.tally is resumed.reward_model_state["tally"]
    assert_equal_tensors(reward_model_state(first), reward_model_state(resumed))
    assert int(resumed.reward_model.tally.count) == 4

    # A callback that stops inside an iteration (its extra episodes run in the same batch as the candidates') leaves
    # the state as it was; so does an interruption after the model updated its state.
    class StopMidway(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 100  # of the iteration's 200 steps of the 12 envs

    before = reward_model_state(resumed)
    resumed.learn(CUSTOM_ITER, callback=StopMidway(), reset_num_timesteps=False)
    assert resumed.n_iterations == 2
    assert_equal_tensors(before, reward_model_state(resumed))
    estimate = resumed.reward_model.estimate

    def interrupted(scored):
        estimate(scored)
        assert int(resumed.reward_model.tally.count) == 6  # updated, then put back
        raise KeyboardInterrupt

    resumed.reward_model.estimate = interrupted
    with pytest.raises(KeyboardInterrupt):
        resumed.learn(CUSTOM_ITER, reset_num_timesteps=False)
    del resumed.reward_model.estimate
    assert resumed.n_iterations == 2
    assert_equal_tensors(before, reward_model_state(resumed))
    resumed.learn(2 * CUSTOM_ITER, reset_num_timesteps=False)
    assert_same_state(straight, resumed, repeated_steps=100 * 12 + CUSTOM_ITER)
    assert_equal_tensors(reward_model_state(straight), reward_model_state(resumed))
    with pytest.raises(ValueError, match="cannot change at load time"):
        VBPPE.load(tmp_path / "model.zip", reward_model=ReplayedRows(rows=(0,)))
    with pytest.raises(ValueError, match="rows must be below population_size=4"):
        custom_model(reward_model=ReplayedRows(rows=(4,)))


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
    kwargs = dict(SMALL, n_eval_episodes=4) if algo is EPHERW else gp_options()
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
    model = VBPPE("MlpPolicy", make_env(12), **dict(SMALL, n_eval_episodes=3, reward_model=GaussianProcess()))
    candidates = np.repeat(model.search_distribution.sample(1, th.Generator().manual_seed(1)).float().numpy(), 4, axis=0)
    common = run_vec_env(model.policy, make_env(12), candidates, 3, 77, _Sink(), common_random_numbers=True)
    assert np.all(common.returns == common.returns[:1]) and len(set(common.returns[0])) == 3
    independent = run_vec_env(model.policy, make_env(12), candidates, 3, 77, _Sink())
    assert len(set(independent.returns.ravel())) == 12


def test_common_random_numbers_job_seeds():
    np.testing.assert_array_equal(job_seeds(10, 6, common_episodes=3), [10, 11, 12, 10, 11, 12])
    np.testing.assert_array_equal(job_seeds(2**31 - 1, 2, common_episodes=2), [2**31 - 1, 0])


def test_common_random_numbers_in_training_and_its_requirement():
    model = VBPPE("MlpPolicy", make_vec_pendulum(4), common_random_numbers=True, **gp_options()).learn(2 * ITER)
    returns = model.last_iteration.returns
    assert model.n_iterations == 2 and returns.shape == (4, 1)
    with pytest.raises(ValueError, match=r"common_random_numbers in process needs n_envs = .* = 4"):
        VBPPE("MlpPolicy", make_vec_pendulum(2), common_random_numbers=True, **gp_options())
    with pytest.raises(ValueError, match="common_random_numbers"):
        model.set_env(make_vec_pendulum(3))


def test_sample_mean_is_each_candidates_own_mean():
    theta, fitness, loc, scale, _ = _estimate_case()
    model = SampleMean()
    model.bind(context())
    estimate = model.estimate(ScoredCandidates(theta, fitness, loc, scale))
    np.testing.assert_array_equal(estimate.r_tilde, fitness.mean(axis=1))
    assert not estimate.v_tilde.any() and estimate.fallback is None and model.state_modules() == {}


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
def test_pooled_noise_is_each_candidates_own_mean_with_the_pooled_noise(common):
    theta, fitness, loc, scale, _ = _estimate_case()

    def estimate(fitness):
        model = PooledNoise()
        model.bind(context(common_random_numbers=common))
        return model.estimate(ScoredCandidates(theta, fitness, loc, scale))

    base = estimate(fitness)
    np.testing.assert_array_equal(base.r_tilde, fitness.mean(axis=1))
    np.testing.assert_allclose(base.v_tilde, pooled_noise_variance(fitness, common) / fitness.shape[1])
    assert base.fallback is None and base.diagnostics["noise_std"] > 0
    moved = estimate(3e4 + 40.0 * fitness)
    np.testing.assert_allclose(moved.v_tilde, 1600.0 * base.v_tilde, rtol=1e-9)
    # One episode per candidate: no replicates to measure the noise (0.2.0 fell back to v_tilde = 0; now refused).
    with pytest.raises(ValueError, match="no replicates"):
        PooledNoise().bind(context(n_eval_episodes=1, common_random_numbers=common))


def test_pooled_noise_in_training():
    model = VBPPE(
        "MlpPolicy",
        make_vec_pendulum(8),
        **dict(SMALL, n_eval_episodes=2, common_random_numbers=True),
        reward_model=PooledNoise(),
    ).learn(3 * 2 * ITER)
    record = model.last_iteration
    assert record.reward_fallback is None and model.reward_model.noise_buffer is None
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
        base = regression_estimate(theta, fitness, loc, scale, (old_theta, old_fitness), kernel, iteration_offsets=offsets)
        moved = regression_estimate(
            theta, fitness + 7.0, loc, scale, (old_theta, old_fitness + levels), kernel, iteration_offsets=offsets
        )
        assert base.fallback is None and moved.fallback is None
        if offsets:
            np.testing.assert_allclose(moved.r_tilde, base.r_tilde + 7.0, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(moved.v_tilde, base.v_tilde, rtol=1e-7)
        else:
            assert not np.allclose(moved.r_tilde - moved.r_tilde.mean(), base.r_tilde - base.r_tilde.mean(), rtol=1e-3)


def test_iteration_offsets_in_training():
    offsets = ExperimentalGaussianProcess(history=2, iteration_offsets=True)
    model = VBPPE("MlpPolicy", make_vec_pendulum(4), **dict(SMALL, common_random_numbers=True, reward_model=offsets))
    model.learn(4 * ITER)
    assert model.reward_model == ExperimentalGaussianProcess(history=2, iteration_offsets=True)
    assert model.last_iteration.reward_fallback is None
