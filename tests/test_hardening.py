"""Bad input, numerical extremes, interruption and exact persistence."""

import io
import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.common import (
    DiagonalGaussian,
    DiagonalStudentT,
    NormalGammaPrior,
    mean_reward_posterior,
    solve_temperature,
)

SMALL = dict(population_size=4, n_eval_episodes=4, ensemble_size=3, policy_kwargs=dict(net_arch=[8]), seed=0)


class ToyEnv(gym.Env):
    """1-D observation, 1-D action in [-1, 1]; reward = scale * (offset - (obs - action)^2), episodes of random length."""

    def __init__(self, scale=1.0, offset=0.0, constant=None, max_steps=20, p_terminate=0.0, bad_reward_at=None):
        self.observation_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self.scale, self.offset, self.constant = scale, offset, constant
        self.max_steps, self.p_terminate, self.bad_reward_at = max_steps, p_terminate, bad_reward_at
        self.total_steps = 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.obs = self.np_random.uniform(-1, 1, size=(1,)).astype(np.float32)
        return self.obs, {}

    def step(self, action):
        self.t += 1
        self.total_steps += 1
        if self.constant is not None:
            reward = self.constant
        else:
            reward = self.scale * (self.offset - float((self.obs[0] - action[0]) ** 2))
        if self.bad_reward_at is not None and self.total_steps == self.bad_reward_at[0]:
            reward = self.bad_reward_at[1]
        terminated = bool(self.np_random.random() < self.p_terminate)
        truncated = self.t >= self.max_steps
        self.obs = self.np_random.uniform(-1, 1, size=(1,)).astype(np.float32)
        return self.obs, reward, terminated, truncated, {}


def state_of(model):
    return {k: v.clone() for k, v in model.get_parameters()["search_distribution"].items()}


def assert_finite_distribution(model):
    for value in model.search_distribution.state_dict().values():
        assert th.all(th.isfinite(value))
    assert math.isfinite(model.search_distribution.entropy_per_param())


# --- bad input ------------------------------------------------------------------------------------------------------

BAD_VALUES = {
    "population_size": [1, 0, -3, 2.0, "26", None, True],
    "n_eval_episodes": [0, -1, 3, 1.5, "k"],
    "kl_bound": [0.0, -0.5, math.nan, math.inf, "0.5", None],
    "ess_fraction": [0.0, -0.1, 1.01, math.nan, "half"],
    "alpha": [-0.01, 1.01, math.nan, "1"],
    "init_std": [0.0, -1.0, math.inf, "1"],
    "ensemble_size": [-1, 2.5, "8"],
    "seed": [-1, 1.5, "0"],
    "alive_bonus_offset": [math.nan, -math.inf, "-1", None],
}


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(sorted(BAD_VALUES)), st.data())
def test_fuzz_constructor_rejections_name_the_argument(name, data):
    value = data.draw(st.sampled_from(BAD_VALUES[name]))
    algo = data.draw(st.sampled_from([VBPPE, EPHERW]))
    kwargs = dict(SMALL)
    kwargs[name] = value
    if algo is EPHERW and name == "n_eval_episodes" and value == 3:
        return  # EPHE-RW has no posterior: any K >= 1 is fine
    with pytest.raises((ValueError, TypeError)) as info:
        algo("MlpPolicy", "Pendulum-v1", **kwargs)
    assert name in str(info.value)


@pytest.mark.parametrize(
    "prior, name",
    [(dict(kappa0=0.0), "kappa0"), (dict(beta0=-1e-3), "beta0"), (dict(mu0=math.nan), "mu0"), ("paper", "prior")],
)
def test_bad_priors(prior, name):
    with pytest.raises((ValueError, TypeError), match=name):
        VBPPE("MlpPolicy", "Pendulum-v1", prior=prior, **SMALL)


def test_bad_min_std():
    for value in (-1e-3, math.nan, "0"):
        with pytest.raises((ValueError, TypeError), match="min_std"):
            EPHERW("MlpPolicy", "Pendulum-v1", min_std=value, **SMALL)


def test_load_rejects_foreign_files(tmp_path):
    (tmp_path / "junk.zip").write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="not a saved VBPPE model"):
        VBPPE.load(tmp_path / "junk.zip")
    PPO("MlpPolicy", "Pendulum-v1", n_steps=64).save(tmp_path / "ppo.zip")
    with pytest.raises(ValueError, match="not a model saved by sb3-vbppe"):
        VBPPE.load(tmp_path / "ppo.zip")
    EPHERW("MlpPolicy", "Pendulum-v1", **SMALL).save(tmp_path / "ephe.zip")
    with pytest.raises(ValueError, match=r"holds a model of EPHERW, not of VBPPE; load it with EPHERW\.load"):
        VBPPE.load(tmp_path / "ephe.zip")
    with pytest.raises(ValueError, match=r"[Oo]bservation spaces do not match"):
        EPHERW.load(tmp_path / "ephe.zip", env=gym.make("CartPole-v1"))


def test_load_from_file_object(tmp_path):
    model = VBPPE("MlpPolicy", "Pendulum-v1", **SMALL)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    loaded = VBPPE.load(buffer)
    assert th.equal(loaded.policy.ensemble, model.policy.ensemble)


# --- numerical extremes ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_nan_or_inf_reward_stops_cleanly(algo, tmp_path):
    for bad in (math.nan, math.inf, -math.inf):
        # 4 * 4 episodes of 20 steps = 320 steps per iteration: the bad reward lands in iteration 2
        model = algo("MlpPolicy", ToyEnv(bad_reward_at=(400, bad)), **SMALL)
        model.learn(320, log_interval=None)
        before, steps = state_of(model), model.num_timesteps
        with pytest.raises(ValueError, match=r"episode \d+ of candidate \d+ in iteration 2 returned"):
            model.learn(320 * 5, reset_num_timesteps=False, log_interval=None)
        after = state_of(model)
        assert all(th.equal(before[k], after[k]) for k in before)
        # The search state is that of iteration 1; the steps of the failed iteration 2 were taken and are counted.
        assert model.n_iterations == 1 and model.num_timesteps == steps + 320
        model.save(tmp_path / "still_fine.zip")  # nothing was lost


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
@pytest.mark.parametrize("scale", [1e9, 1e-9])
def test_extreme_reward_scales(algo, scale):
    model = algo("MlpPolicy", ToyEnv(scale=scale, offset=0.5), **SMALL)
    model.learn(320 * 4, log_interval=None)
    assert_finite_distribution(model)
    assert model.last_iteration.solution is not None and model.last_iteration.solution.status in ("kl", "ess", "ess_at_zero")


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_all_equal_returns(algo):
    # alpha = 1: nothing distinguishes the candidates, the weights are uniform
    model = algo("MlpPolicy", ToyEnv(constant=-1.0), alpha=1.0, **SMALL)
    model.learn(320 * 3, log_interval=None)
    assert_finite_distribution(model)
    np.testing.assert_allclose(model.last_iteration.solution.weights, 0.25)
    # EPHE-RW (v = 0): F has no finite minimiser, beta is the cap; VBPPE: v > 0 (from beta0) gives a finite beta*
    assert model.last_iteration.solution.status == ("cap" if algo is EPHERW else "kl")
    # alpha < 1: only the entropy term (log-densities) tells the candidates apart; still finite
    model = algo("MlpPolicy", ToyEnv(constant=-1.0), **SMALL)
    model.learn(320 * 3, log_interval=None)
    assert_finite_distribution(model)


def test_terminations_and_truncations_mixed():
    env = make_vec_env(lambda: ToyEnv(p_terminate=0.1, max_steps=15), n_envs=3, seed=0)
    model = VBPPE("MlpPolicy", env, **SMALL)
    model.learn(1, log_interval=None)
    lengths = [ep["l"] for ep in model.ep_info_buffer]
    assert len(set(lengths)) > 1 and max(lengths) <= 15
    assert_finite_distribution(model)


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


finite_returns = st.floats(min_value=-1e9, max_value=1e9, allow_nan=False)


@settings(max_examples=80, deadline=None)
@given(
    st.integers(min_value=2, max_value=12),
    st.integers(min_value=4, max_value=8),
    st.sampled_from([1e-9, 1.0, 1e3, 1e9]),
    st.data(),
)
def test_property_whole_update(n_candidates, n_episodes, scale, data):
    """Random returns (of any scale, ties included) through posterior, solve and both updates: all finite and valid."""
    raw = data.draw(st.lists(finite_returns, min_size=n_candidates * n_episodes, max_size=n_candidates * n_episodes))
    returns = np.array(raw).reshape(n_candidates, n_episodes) * scale / 1e9
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    theta = rng.normal(size=(n_candidates, 5))
    for dist, (r, v) in (
        (DiagonalStudentT(math.inf, np.zeros(5), np.ones(5)), mean_reward_posterior(returns)),
        (DiagonalGaussian(np.zeros(5), np.ones(5), min_std=1e-3), (returns.mean(axis=1), np.zeros(n_candidates))),
    ):
        log_prob = dist.log_prob(th.as_tensor(theta)).numpy()
        sol = solve_temperature(r, v, log_prob, alpha=1 - 1 / 5, kl_bound=0.5, ess_bound=0.5 * n_candidates)
        assert np.all(np.isfinite(sol.weights)) and sol.weights.sum() == pytest.approx(1.0)
        assert 1.0 - 1e-9 <= sol.ess <= n_candidates + 1e-9 and 0.0 <= sol.kl <= math.log(n_candidates) + 1e-12
        dist.update(theta, n_candidates * sol.weights)
        assert th.all(th.isfinite(dist.mean)) and th.all(dist.log_scale().exp() > 0)


# --- persistence ----------------------------------------------------------------------------------------------------


def test_vec_normalize_saved_and_restored_the_sb3_way(tmp_path):
    def make_env():
        return VecNormalize(make_vec_env("Pendulum-v1", n_envs=4, seed=0))

    straight_env = make_env()
    straight = VBPPE("MlpPolicy", straight_env, **SMALL).learn(2 * 3200, log_interval=None)

    env = make_env()
    model = VBPPE("MlpPolicy", env, **SMALL).learn(3200, log_interval=None)
    model.save(tmp_path / "model.zip")
    env.save(str(tmp_path / "vec_normalize.pkl"))
    restored_env = VecNormalize.load(str(tmp_path / "vec_normalize.pkl"), make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    resumed = VBPPE.load(tmp_path / "model.zip", env=restored_env)
    resumed.learn(3200, reset_num_timesteps=False, log_interval=None)
    for key, value in straight.search_distribution.state_dict().items():
        assert th.equal(value, resumed.search_distribution.state_dict()[key])
    np.testing.assert_array_equal(straight_env.obs_rms.mean, restored_env.obs_rms.mean)


def test_load_with_device_auto_and_another_ensemble_size(tmp_path):
    model = VBPPE("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=4, seed=0), **SMALL).learn(3200, log_interval=None)
    model.save(tmp_path / "m.zip")
    obs = np.zeros((2, 3), dtype=np.float32)
    loaded = VBPPE.load(tmp_path / "m.zip", device="auto")
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])

    bigger = VBPPE.load(tmp_path / "m.zip", env=make_vec_env("Pendulum-v1", n_envs=4, seed=0), ensemble_size=7)
    assert bigger.ensemble_size == 7 and bigger.policy.ensemble.shape == (7, model.policy.n_params)
    assert bigger.predict(obs)[0].shape == (2, 1)
    mean_only = VBPPE.load(tmp_path / "m.zip", ensemble_size=0)
    th.testing.assert_close(mean_only.policy.mean_params, model.policy.mean_params)
    # Changing the acting ensemble does not change training.
    model.learn(3200, reset_num_timesteps=False, log_interval=None)
    bigger.learn(3200, reset_num_timesteps=False, log_interval=None)
    assert th.equal(model.search_distribution.scale, bigger.search_distribution.scale)
    bigger.save(tmp_path / "bigger.zip")
    assert VBPPE.load(tmp_path / "bigger.zip").policy.ensemble.shape[0] == 7


def test_callback_stop_mid_iteration_then_exact_resume(tmp_path):
    straight = VBPPE("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=4, seed=0), **SMALL)
    straight.learn(3 * 3200, log_interval=None)

    calls = []

    def stop_in_second_iteration(_locals, _globals):
        calls.append(1)
        return len(calls) < 1000  # 800 VecEnv steps per iteration

    model = VBPPE("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=4, seed=0), **SMALL)
    model.learn(3 * 3200, callback=stop_in_second_iteration, log_interval=None)
    assert model.n_iterations == 1 and model.num_timesteps == 4000  # 1000 VecEnv steps of 4 envs
    model.save(tmp_path / "stopped.zip")
    resumed = VBPPE.load(tmp_path / "stopped.zip", env=make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    resumed.learn(2 * 3200, reset_num_timesteps=False, log_interval=None)
    for key, value in straight.get_parameters()["search_distribution"].items():
        assert th.equal(value, resumed.get_parameters()["search_distribution"][key])
    assert th.equal(straight.policy.ensemble, resumed.policy.ensemble)
    assert resumed.num_timesteps == straight.num_timesteps + 800  # the repeated part of iteration 2


def test_learn_without_env_says_so(tmp_path):
    VBPPE("MlpPolicy", "Pendulum-v1", **SMALL).save(tmp_path / "m.zip")
    model = VBPPE.load(tmp_path / "m.zip")
    with pytest.raises(ValueError, match="no env to learn from"):
        model.learn(100)
