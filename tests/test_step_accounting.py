"""
``num_timesteps`` counts every environment step taken, as in SB3, whatever stops an iteration.

The reference is the envs' own ``Monitor`` (``get_total_steps()``: every step it saw, finished episodes or not).
The search state still rolls back to the last completed iteration, and a resumed run repeats the partial iteration
exactly, counting its steps again.
"""

import math

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import (
    CheckpointCallback,
    EvalCallback,
    StopTrainingOnMaxEpisodes,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_vbppe import EPHERW, VBPPE

ALGOS = [VBPPE, EPHERW]
SMALL = dict(population_size=4, n_eval_episodes=4, ensemble_size=3, policy_kwargs=dict(net_arch=[8]), seed=0)
ITER = 4 * 4 * 200  # J * K * Pendulum's episode length


def monitored(n_envs, env_id="Pendulum-v1", seed=0):
    return make_vec_env(env_id, n_envs=n_envs, seed=seed)


def monitor_steps(vec_env):
    """Steps recorded by the Monitors of a ``make_vec_env`` VecEnv."""
    return sum(vec_env.env_method("get_total_steps"))


def search_state(model):
    return {
        f"{key}.{name}": value.clone()
        for key in ("search_distribution", "rng")
        for name, value in model.get_parameters()[key].items()
    }


def assert_same_search_state(a, b):
    sa, sb = search_state(a), search_state(b)
    assert sa.keys() == sb.keys()
    for name in sa:
        assert th.equal(sa[name], sb[name]), name


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("n_envs", [1, 2, 5, 16])
def test_function_callback_stop_at_first_step_counts_that_step(algo, n_envs):
    env = monitored(n_envs)
    model = algo("MlpPolicy", env, **SMALL)
    before = search_state(model)
    model.learn(10 * ITER, callback=lambda _l, _g: False, log_interval=None)
    assert model.num_timesteps == n_envs == monitor_steps(env)
    assert model.n_iterations == 0
    after = search_state(model)
    assert all(th.equal(before[k], after[k]) for k in before)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("n_envs", [1, 3, 8])
def test_stop_on_max_episodes_agrees_with_monitor(algo, n_envs):
    # CartPole: episodes of different lengths, so the stop falls at an arbitrary step of an iteration.
    env = monitored(n_envs, "CartPole-v1", seed=3)
    model = algo("MlpPolicy", env, **SMALL)
    # SB3 counts max_episodes per env: 5 * n_envs episodes in all, 16 per iteration (idle slots may finish more)
    model.learn(10**6, callback=StopTrainingOnMaxEpisodes(max_episodes=5), log_interval=None)
    assert model.num_timesteps == monitor_steps(env)
    episodes = sum(len(lengths) for lengths in env.env_method("get_episode_lengths"))
    assert 5 * n_envs <= episodes < 6 * n_envs  # several envs can finish at the step that stops training
    # The finished episodes' steps plus the unfinished ones' add up to the counter.
    finished = sum(sum(lengths) for lengths in env.env_method("get_episode_lengths"))
    assert finished <= model.num_timesteps < finished + n_envs * 500


@pytest.mark.parametrize("algo", ALGOS)
def test_eval_callback_and_reward_threshold_stop(algo, tmp_path):
    env = monitored(2)
    eval_env = monitored(1, seed=7)
    stop = StopTrainingOnRewardThreshold(reward_threshold=-1e9, verbose=0)  # met at the first evaluation
    evaluation = EvalCallback(eval_env, callback_on_new_best=stop, eval_freq=50, n_eval_episodes=1, log_path=str(tmp_path))
    model = algo("MlpPolicy", env, **SMALL)
    model.learn(10 * ITER, callback=evaluation, log_interval=None)
    assert model.num_timesteps == 2 * 50 == monitor_steps(env)
    assert list(np.load(tmp_path / "evaluations.npz")["timesteps"]) == [100]


@pytest.mark.parametrize("algo", ALGOS)
def test_checkpoint_names_match_the_saved_counter_and_resume_exactly(algo, tmp_path):
    straight = algo("MlpPolicy", monitored(2), **SMALL).learn(3 * ITER, log_interval=None)

    env = monitored(2)
    model = algo("MlpPolicy", env, **SMALL)
    model.learn(
        3 * ITER, callback=CheckpointCallback(save_freq=750, save_path=str(tmp_path), name_prefix="c"), log_interval=None
    )
    assert model.num_timesteps == 3 * ITER == monitor_steps(env)
    files = sorted(tmp_path.glob("c_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
    assert [int(p.stem.split("_")[1]) for p in files] == [1500, 3000, 4500, 6000, 7500, 9000]
    for path in files:
        loaded = algo.load(path)
        assert loaded.num_timesteps == int(path.stem.split("_")[1])
        assert loaded.n_iterations == loaded.num_timesteps // ITER  # the committed search state

    # 4500 steps: 1300 into iteration 2. Learning on repeats that iteration exactly, counting its steps again.
    resumed = algo.load(tmp_path / "c_4500_steps.zip", env=monitored(2))
    resumed.learn(2 * ITER, reset_num_timesteps=False, log_interval=None)
    assert_same_search_state(straight, resumed)
    assert th.equal(straight.policy.ensemble, resumed.policy.ensemble)
    assert resumed.num_timesteps == straight.num_timesteps + (4500 - ITER)


@pytest.mark.parametrize("algo", ALGOS)
def test_keyboard_interrupt_counts_the_steps_taken(algo):
    env = monitored(4)
    calls = []

    def interrupt(_locals, _globals):
        calls.append(1)
        if len(calls) == 1234:
            raise KeyboardInterrupt
        return True

    model = algo("MlpPolicy", env, **SMALL)
    with pytest.raises(KeyboardInterrupt):
        model.learn(5 * ITER, callback=interrupt, log_interval=None)
    assert model.num_timesteps == 4 * 1234 == monitor_steps(env)
    assert model.n_iterations == 1


class _BadRewardAt(Monitor):
    """A Monitor whose env returns NaN at one chosen step."""

    def __init__(self, env, at):
        super().__init__(env)
        self.at = at

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, (math.nan if self.get_total_steps() == self.at else reward), terminated, truncated, info


@pytest.mark.parametrize("algo", ALGOS)
def test_non_finite_return_counts_the_iteration_steps(algo):
    import gymnasium as gym

    env = DummyVecEnv([lambda: _BadRewardAt(gym.make("Pendulum-v1"), at=ITER + 7)])
    model = algo("MlpPolicy", env, **SMALL)
    with pytest.raises(ValueError, match="iteration 2 returned nan"):
        model.learn(5 * ITER, log_interval=None)
    assert model.num_timesteps == 2 * ITER == env.envs[0].get_total_steps()
    assert model.n_iterations == 1


class _Capture(KVWriter):
    def __init__(self):
        self.steps = []

    def write(self, key_values, key_excluded, step=0):
        self.steps.append(step)


@pytest.mark.parametrize("algo", ALGOS)
def test_continuation_never_logs_at_a_logged_timestep(algo):
    capture = _Capture()
    model = algo("MlpPolicy", monitored(2), **SMALL)
    model.set_logger(Logger(folder=None, output_formats=[capture]))
    model.learn(2 * ITER)
    calls = []
    model.learn(ITER, callback=lambda _l, _g: calls.append(1) or len(calls) < 300, reset_num_timesteps=False)  # stopped
    model.learn(2 * ITER, reset_num_timesteps=False)
    assert capture.steps == sorted(set(capture.steps))
    assert capture.steps == [ITER, 2 * ITER, 3 * ITER + 600, 4 * ITER + 600]
