"""
``learn``: runs on any VecEnv and layout, the step and episode counters, seeding, stopping (whole iterations or none),
returns of any scale or none at all, and the arguments refused at construction.

``num_timesteps`` counts every environment step taken, as in SB3, whatever stops an iteration; the reference is the
envs' own ``Monitor`` (``get_total_steps()``). The search state still rolls back to the last completed iteration.
"""

import math
import re

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.envs import make_vec_pendulum
from tests._helpers import ALGOS, ITER, assert_unchanged, make, monitor_steps, pendulums, search_state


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


TOY_ITER = 4 * 4 * 20  # ToyEnv's steps of one iteration of SMALL


def assert_finite_distribution(model):
    for value in model.search_distribution.state_dict().values():
        assert th.all(th.isfinite(value))
    assert math.isfinite(model.search_distribution.entropy_per_param())


# --- runs on any VecEnv ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("env_id", ["Pendulum-v1", "CartPole-v1"])
@pytest.mark.parametrize("n_envs", [1, 3, 16])
def test_learn(algo, env_id, n_envs):
    env = make_vec_env(env_id, n_envs=n_envs, seed=0)
    model = make(algo, env)
    model.learn(1, log_interval=None)
    assert model.n_iterations == 1
    assert model.last_iteration.returns is not None and model.last_iteration.returns.shape == (4, 4)
    assert np.all(model.last_iteration.returns != 0.0)
    assert np.isfinite(model.search_distribution.entropy_per_param())
    obs = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (n_envs, *env.action_space.shape)
    assert env.action_space.contains(action[0])


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("vec_env", ["make_vec_env", "VecPendulum"])
def test_whole_iterations_count_every_step_and_episode_once(algo, vec_env):
    """
    n_envs divides J*K and episodes have a fixed length: no idle-slot waste, every episode counted once. On SB3's
    DummyVecEnv of 8 Monitor-wrapped Pendulums and in the grouped layout of the vectorised Pendulum (16 envs).
    """
    env = pendulums(8) if vec_env == "make_vec_env" else make_vec_pendulum(16, seed=0)
    model = make(algo, env)
    model.learn(2 * ITER, log_interval=None)
    assert model.num_timesteps == 2 * ITER
    if vec_env == "make_vec_env":
        assert monitor_steps(env) == 2 * ITER
    episodes = list(model.ep_info_buffer)
    assert len(episodes) == 2 * 16
    assert all(ep["l"] == 200 for ep in episodes)
    # The returns used for fitness are the Monitor-style episode returns of the last iteration.
    last = sorted(ep["r"] for ep in episodes[16:])
    np.testing.assert_allclose(sorted(model.last_iteration.returns.ravel()), last, rtol=1e-5)


@pytest.mark.parametrize(
    ("algo", "n_envs", "seed", "timesteps", "net_arch"),
    [
        (EPHERW, 3, 1, 1, [8]),  # fewer envs than K
        (EPHERW, 4, 2, 1, [8]),  # a multiple of K: blocks start grouped and break up as episodes end
        (EPHERW, 8, 2, 1, [8]),
        (VBPPE, 5, 0, 2_000, None),  # not a multiple of K, several iterations, the default network
        (EPHERW, 5, 0, 2_000, None),
    ],
)
def test_variable_length_episodes_use_monitor_returns(algo, n_envs, seed, timesteps, net_arch):
    """
    Any VecEnv with episodes of different lengths (gymnasium's CartPole) on the general path: every return used is
    one of the Monitor's episodes (idle slots may finish extra episodes, which are not used).
    """
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=seed)
    policy_kwargs = dict(net_arch=net_arch) if net_arch else {}
    model = make(algo, env, stats_window_size=10_000, policy_kwargs=policy_kwargs)
    model.learn(timesteps, log_interval=None)
    recorded = np.array([ep["r"] for ep in model.ep_info_buffer])
    lengths = np.array([ep["l"] for ep in model.ep_info_buffer])
    assert len(set(lengths)) > 1
    assert len(recorded) >= 16 * model.n_iterations
    assert model.num_timesteps >= timesteps and model.num_timesteps % n_envs == 0
    used = model.last_iteration.returns.ravel()
    assert len(set(used)) > 1
    for value in used:
        assert np.any(np.isclose(recorded, value))


def test_terminations_and_truncations_mixed():
    env = make_vec_env(lambda: ToyEnv(p_terminate=0.1, max_steps=15), n_envs=3, seed=0)
    model = make(VBPPE, env)
    model.learn(1, log_interval=None)
    lengths = [ep["l"] for ep in model.ep_info_buffer]
    assert len(set(lengths)) > 1 and max(lengths) <= 15
    assert_finite_distribution(model)


def test_vec_normalize_fitness_uses_raw_rewards():
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=16, seed=0), norm_reward=True, norm_obs=True)
    model = make(EPHERW, env)
    model.learn(1, log_interval=None)
    monitor_returns = [ep["r"] for ep in model.ep_info_buffer]
    # EPHE-RW's reward model (SampleMean) scores each candidate by its mean raw return.
    assert np.mean(model.last_iteration.r_tilde) == pytest.approx(np.mean(monitor_returns), rel=1e-5)
    np.testing.assert_allclose(model.last_iteration.r_tilde, model.last_iteration.returns.mean(axis=1), rtol=1e-12)
    assert np.mean(monitor_returns) < -100  # raw Pendulum returns, not normalised ones


def test_subproc_vec_env():
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        model = make(VBPPE, env)
        model.learn(1, log_interval=None)
        assert model.n_iterations == 1
    finally:
        env.close()


@pytest.mark.parametrize("algo", ALGOS)
def test_seeding(algo):
    a = make(algo, seed=3).learn(ITER, log_interval=None)
    b = make(algo, seed=3).learn(ITER, log_interval=None)
    c = make(algo, seed=4).learn(ITER, log_interval=None)
    assert th.equal(a.search_distribution.mean, b.search_distribution.mean)
    assert not th.equal(a.search_distribution.mean, c.search_distribution.mean)


@pytest.mark.parametrize("algo", ALGOS)
def test_alive_bonus_offset_scores_return_plus_offset_per_step(algo, tmp_path):
    """The fitness is ``return + offset * length`` (sb3-contrib ARS's ``alive_bonus_offset``); logged returns stay raw."""
    seen = []
    model = make(algo, "CartPole-v1", alive_bonus_offset=-0.75)
    original = model.reward_model.estimate

    def spy(scored):
        seen.append(scored.fitness.copy())
        return original(scored)

    model.reward_model.estimate = spy  # what the reward model is given (a ScoredCandidates)
    model.learn(1, log_interval=None)
    del model.reward_model.estimate
    returns = model.last_iteration.returns
    # CartPole pays 1 per step, so the raw return is the length and the fitness 0.25 per step.
    np.testing.assert_array_equal(seen[0], returns - 0.75 * returns)
    assert np.all(seen[0] == 0.25 * returns)
    episode_returns = [info["r"] for info in model.ep_info_buffer]
    assert sorted(episode_returns) == sorted(returns.ravel().tolist())  # the logs see raw returns
    # The offset is saved and loaded with the model.
    model.save(tmp_path / "model.zip")
    assert type(model).load(tmp_path / "model.zip").alive_bonus_offset == -0.75


# --- stopping: an iteration is taken whole or not at all -------------------------------------------------------------
# (stopped, interrupted or checkpointed inside an iteration, then resumed: tests/test_save_load.py)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(
    ("n_envs", "stop_value"),
    [(1, False), (2, np.bool_(False)), (5, th.tensor(False)), (16, False)],
    ids=["1-False", "2-numpy", "5-torch", "16-False"],
)
def test_function_callback_stop_at_first_step_counts_that_step(algo, n_envs, stop_value):
    """A function callback returning a false value (Python, numpy or torch) stops at once: the model is as it was."""
    calls = []

    def stop(_locals, _globals):
        calls.append(1)
        return stop_value

    env = pendulums(n_envs)
    model = make(algo, env)
    before = search_state(model)
    model.learn(10 * ITER, callback=stop, log_interval=None)
    assert len(calls) == 1
    assert model.num_timesteps == n_envs == monitor_steps(env)  # the one VecEnv step taken
    assert model.n_iterations == 0 and model.last_iteration is None
    assert_unchanged(before, model)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_return_stops_cleanly(algo, bad, tmp_path):
    """The error names the episode and iteration; the search state is iteration 1's, the failed iteration's steps count."""
    # 4 * 4 episodes of 20 steps = 320 steps per iteration: the bad reward lands in iteration 2
    env = DummyVecEnv([lambda: Monitor(ToyEnv(bad_reward_at=(TOY_ITER + 80, bad)))])
    model = make(algo, env)
    model.learn(TOY_ITER, log_interval=None)
    before, steps = search_state(model), model.num_timesteps
    pattern = rf"episode \d+ of candidate \d+ in iteration 2 returned {re.escape(str(bad))} "
    with pytest.raises(ValueError, match=pattern):
        model.learn(TOY_ITER * 5, reset_num_timesteps=False, log_interval=None)
    assert_unchanged(before, model)
    assert model.n_iterations == 1
    assert model.num_timesteps == steps + TOY_ITER == env.envs[0].get_total_steps()
    model.save(tmp_path / "still_fine.zip")  # nothing was lost
    assert type(model).load(tmp_path / "still_fine.zip").n_iterations == 1


# --- returns of any scale ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("scale", [1e9, 1e-9])
def test_extreme_reward_scales(algo, scale):
    model = make(algo, ToyEnv(scale=scale, offset=0.5))
    model.learn(TOY_ITER * 4, log_interval=None)
    assert_finite_distribution(model)
    assert model.last_iteration.solution is not None and model.last_iteration.solution.status in ("kl", "ess", "ess_at_zero")


@pytest.mark.parametrize("algo", ALGOS)
def test_all_equal_returns_in_a_run(algo):
    # alpha = 1: nothing distinguishes the candidates, the weights are uniform
    model = make(algo, ToyEnv(constant=-1.0), alpha=1.0)
    model.learn(TOY_ITER * 3, log_interval=None)
    assert_finite_distribution(model)
    np.testing.assert_allclose(model.last_iteration.solution.weights, 0.25)
    # EPHE-RW (v = 0): F has no finite minimiser, beta is the cap; VBPPE: v > 0 (from beta0) gives a finite beta*
    assert model.last_iteration.solution.status == ("cap" if algo is EPHERW else "kl")
    # alpha < 1: only the entropy term (log-densities) tells the candidates apart; still finite
    model = make(algo, ToyEnv(constant=-1.0))
    model.learn(TOY_ITER * 3, log_interval=None)
    assert_finite_distribution(model)


# --- arguments refused at construction ------------------------------------------------------------------------------

BOTH, ONLY_VBPPE, ONLY_EPHE_RW = (VBPPE, EPHERW), (VBPPE,), (EPHERW,)
ANY_ERROR = (ValueError, TypeError)
# (algorithms, argument, bad values, error type, what the message must contain (default: the argument's name))
BAD_ARGUMENTS = [
    (BOTH, "population_size", [1, 0, -3, 2.0, 2.5, "26", None, True], ANY_ERROR, None),
    (BOTH, "n_eval_episodes", [0, -1, 1.5, "k"], ANY_ERROR, None),
    (ONLY_VBPPE, "n_eval_episodes", [3], ANY_ERROR, None),  # EPHE-RW has no posterior: any K >= 1 is fine
    (BOTH, "kl_bound", [0.0, -0.5, math.nan, math.inf, "0.5", None], ANY_ERROR, None),
    (BOTH, "ess_fraction", [0.0, -0.1, 1.01, 1.5, math.nan, "half"], ANY_ERROR, None),
    (BOTH, "alpha", [-0.01, 1.01, 1.1, math.nan, "1", "0.5"], ANY_ERROR, None),
    (BOTH, "init_std", [0.0, -1.0, math.inf, "1"], ANY_ERROR, None),
    (BOTH, "ensemble_size", [-1, 2.5, "8"], ANY_ERROR, None),
    (BOTH, "seed", [-1, 1.5, "0"], ANY_ERROR, None),
    (BOTH, "alive_bonus_offset", [math.nan, -math.inf, "-1", None], ANY_ERROR, None),
    (ONLY_VBPPE, "prior", [dict(kappa0=0.0)], ANY_ERROR, "kappa0"),
    (ONLY_VBPPE, "prior", [dict(beta0=-1.0), dict(beta0=-1e-3)], ANY_ERROR, "beta0"),
    (ONLY_VBPPE, "prior", [dict(mu0=math.nan)], ANY_ERROR, "mu0"),
    (ONLY_VBPPE, "prior", [dict(gamma=1.0), "paper"], ANY_ERROR, "prior"),
    (ONLY_VBPPE, "eq6_scale", ["textbook"], ANY_ERROR, None),
    (ONLY_EPHE_RW, "min_std", [-1.0, -1e-3, math.nan, "0"], ANY_ERROR, None),
    (BOTH, "reuse_iterations", [-1], ValueError, None),
    (BOTH, "reuse_iterations", [1.5], TypeError, None),
    (BOTH, "normalize_observations", [1], TypeError, None),
    (BOTH, "policy_kwargs", [dict(normalize_observations=True)], ValueError, "normalize_observations"),
    (BOTH, "evaluator", [object()], TypeError, "evaluator must be"),
]
BAD_CASES = [
    pytest.param(algo, name, value, error, match or name, id=f"{algo.__name__}-{name}={value!r}")
    for algos, name, values, error, match in BAD_ARGUMENTS
    for algo in algos
    for value in values
]


@pytest.fixture(scope="module")
def one_pendulum():
    return pendulums(1)


@pytest.mark.parametrize(("algo", "name", "value", "error", "match"), BAD_CASES)
def test_bad_argument_is_refused_and_named(algo, name, value, error, match, one_pendulum):
    with pytest.raises(error, match=match):
        make(algo, one_pendulum, **{name: value})


@pytest.mark.parametrize("n_eval_episodes", [1, 3])
def test_ephe_rw_takes_any_number_of_episodes(n_eval_episodes):
    """No posterior: one episode per candidate (or three) is fine for EPHE-RW."""
    model = make(EPHERW, n_eval_episodes=n_eval_episodes)
    assert model.n_eval_episodes == n_eval_episodes
    model.learn(1, log_interval=None)
    assert model.last_iteration.returns.shape == (4, n_eval_episodes)


def test_too_many_envs():
    with pytest.raises(ValueError, match="n_envs"):
        make(VBPPE, DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 17))


def test_reuse_with_observation_normalisation_warns():
    with pytest.warns(UserWarning, match="stale"):
        make(VBPPE, make_vec_pendulum(16, seed=0), reuse_iterations=1, normalize_observations=True)
