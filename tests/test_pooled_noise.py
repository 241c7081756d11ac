"""
:class:`~sb3_vbppe.vbppe.reward_models.PooledNoise`'s options: noise probes at ``K = 1`` (the reward model's extra
episodes, :meth:`~sb3_vbppe.rollout.evaluator.PopulationRequest.with_extra_rows`), the pool and the scale.
"""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_vbppe import VBPPE
from sb3_vbppe.common.reward_model import RewardModelContext, ScoredCandidates
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.rollout import PopulationRequest, job_seeds, run_vec_env
from sb3_vbppe.vbppe import PooledNoise
from sb3_vbppe.vbppe.noise import NoiseHistory, noise_sums, pooled_noise_variance
from tests._helpers import Recording, assert_equal_tensors, assert_unchanged, search_state

J, M = 6, 2  # candidates and probes per iteration
ITER = (J + M) * 200  # Pendulum steps of one iteration with probes
NOISE = dict(probes=M, pool=3, scale=0.5)
PROBES = dict(
    population_size=J,
    n_eval_episodes=1,
    ensemble_size=3,
    policy_kwargs=dict(net_arch=[8]),
    seed=0,
    common_random_numbers=True,
)


def probe_model(n_envs=J + M, noise=None, **kwargs):
    """VBPPE with a fresh ``PooledNoise(**NOISE)`` (or ``noise``'s options; a reward model serves one algorithm)."""
    reward_model = PooledNoise(**(NOISE if noise is None else noise))
    return VBPPE("MlpPolicy", make_vec_pendulum(n_envs, seed=0), **(PROBES | dict(reward_model=reward_model) | kwargs))


class _Sink:
    def on_steps(self, n_steps, local_vars):
        return True

    def on_episodes(self, infos, dones):
        pass


def two_way_residual_brute_force(table):
    """Sum of squares of ``r_ij - r_i. - r_.j + r_..`` by explicit loops, and ``(n - 1)(k - 1)``."""
    n, k = len(table), len(table[0])
    rows = [sum(table[i]) / k for i in range(n)]
    cols = [sum(table[i][j] for i in range(n)) / n for j in range(k)]
    grand = sum(rows) / n
    ss = sum((table[i][j] - rows[i] - cols[j] + grand) ** 2 for i in range(n) for j in range(k))
    return ss, (n - 1) * (k - 1)


def test_job_seeds_with_state_offsets():
    np.testing.assert_array_equal(job_seeds(10, 6, 1, np.array([0, 0, 0, 0, 1, 1])), [10, 10, 10, 10, 11, 11])
    np.testing.assert_array_equal(job_seeds(10, 4, 2, np.array([0, 2])), [10, 11, 12, 13])
    with pytest.raises(ValueError, match="one entry per candidate"):
        job_seeds(10, 4, 2, np.array([0, 2, 2]))
    with pytest.raises(ValueError, match="common random numbers only"):
        job_seeds(10, 4, None, np.array([0, 0, 0, 0]))


@pytest.mark.parametrize("n_episodes", [1, 2])
def test_with_extra_rows_appends_the_rows_from_a_second_set_of_shared_states(n_episodes):
    """The rows again at the end; under common random numbers with seed shift K (0.2.0's probe offsets)."""
    candidates = np.arange(3 * 2, dtype=np.float32).reshape(3, 2)
    request = PopulationRequest(None, candidates, n_episodes, env_seed=10, common_random_numbers=True)
    extended = request.with_extra_rows(np.array([2, 0]))
    np.testing.assert_array_equal(extended.candidates, candidates[[0, 1, 2, 2, 0]])
    # 0.2.0's probe_state_offsets(J, m, K): 0 for the J candidates, K for the m rows.
    np.testing.assert_array_equal(extended.state_offsets, np.r_[np.zeros(3), np.full(2, n_episodes)])
    k = n_episodes
    first, second = [10 + e for e in range(k)], [10 + k + e for e in range(k)]
    np.testing.assert_array_equal(extended.job_seeds(), first * 3 + second * 2)
    assert request.state_offsets is None and request.candidates.shape == (3, 2)  # a new request
    assert (extended.n_candidates, extended.n_jobs) == (5, 5 * k)
    # Again: the new rows keep the offsets already there.
    twice = extended.with_extra_rows(np.array([4]))
    np.testing.assert_array_equal(twice.state_offsets, np.r_[extended.state_offsets, k])
    np.testing.assert_array_equal(twice.candidates[5], candidates[0])
    # Without common random numbers every episode has its own seed, and no offsets.
    independent = PopulationRequest(None, candidates, n_episodes, env_seed=10).with_extra_rows(np.array([1]))
    assert independent.state_offsets is None
    np.testing.assert_array_equal(independent.job_seeds(), 10 + np.arange(4 * k))
    np.testing.assert_array_equal(request.with_extra_rows(np.array([], dtype=int)).candidates, candidates)
    for rows in (np.array([3]), np.array([-1]), np.array([[0]])):
        with pytest.raises(ValueError, match=r"rows must be a 1-D array of candidate indices in \[0, 3\)"):
            request.with_extra_rows(rows)


def test_noise_sums_and_history():
    rng = np.random.default_rng(0)
    table = rng.normal(size=(5, 2)) * 7.0 + 3.0
    ss, dof = noise_sums(table, True)
    reference = two_way_residual_brute_force(table.tolist())
    assert dof == reference[1] == 4 and ss == pytest.approx(reference[0], rel=1e-12)
    ss_within, dof_within = noise_sums(table, False)
    assert dof_within == 5 and ss_within == pytest.approx(np.sum((table - table.mean(axis=1, keepdims=True)) ** 2))
    history = NoiseHistory(2)
    assert history.pooled() == (0.0, 0)
    for s, d in [(1.0, 1), (4.0, 3), (10.0, 2)]:
        history.add(s, d)
    assert history.pooled() == pytest.approx((14.0 / 5, 5))  # the oldest dropped out


def test_probes_run_with_the_population_from_a_second_shared_state():
    recording = Recording()
    model = probe_model(evaluator=recording).learn(4 * ITER)
    assert model.num_timesteps == 4 * ITER  # the probes' steps count
    assert model.n_iterations == 4 and model.last_iteration.returns.shape == (J, 1)
    tables = []
    for request, result in recording.calls:
        seeds = request.job_seeds()
        assert request.candidates.shape[0] == J + M
        np.testing.assert_array_equal(request.candidates[J:], request.candidates[:M])  # the first M candidates again
        assert len(set(seeds[:J])) == 1 and np.all(seeds[J:] == seeds[0] + 1)
        tables.append(np.column_stack([result.returns[:M, 0], result.returns[J:, 0]]))
    # A probe is what its candidate returns from the second state, run on its own.
    request, result = recording.calls[-1]
    second_state = int(request.env_seed) + 1
    alone = run_vec_env(model.policy, make_vec_pendulum(1), request.candidates[:1], 1, second_state, _Sink(), True)
    assert alone.returns[0, 0] == result.returns[J, 0]
    # v_tilde = scale * (pooled two-way residual of the last pool iterations' probe tables) / K.
    sums = [two_way_residual_brute_force(t.tolist()) for t in tables[-3:]]
    expected = 0.5 * sum(s for s, _ in sums) / sum(d for _, d in sums)
    last = model.last_iteration
    np.testing.assert_allclose(last.v_tilde, expected, rtol=1e-10)
    np.testing.assert_array_equal(last.r_tilde, recording.calls[-1][1].returns[:J, 0])
    assert last.reward_diagnostics["noise_dof"] == 3.0 and last.reward_fallback is None


def test_without_common_random_numbers_the_probes_are_a_second_episode():
    recording = Recording()
    model = probe_model(evaluator=recording, common_random_numbers=False, noise=NOISE | dict(pool=1))
    model.learn(ITER)
    request, result = recording.calls[0]
    assert len(set(request.job_seeds())) == J + M  # every episode from its own seed
    table = np.column_stack([result.returns[:M, 0], result.returns[J:, 0]])
    within = np.sum((table - table.mean(axis=1, keepdims=True)) ** 2) / M
    np.testing.assert_allclose(model.last_iteration.v_tilde, 0.5 * within, rtol=1e-12)


def test_shifted_or_scaled_fitness_moves_the_estimate_with_it():
    rng = np.random.default_rng(1)
    fitness, extra = rng.normal(size=(J, 1)) * 100, rng.normal(size=(M, 1)) * 100
    theta, loc, scale = np.zeros((J, 5)), np.zeros(5), np.ones(5)

    def estimate(fitness, extra):
        model = PooledNoise(**NOISE)  # each as fresh as the other
        model.bind(RewardModelContext(population_size=J, n_eval_episodes=1, n_params=5, common_random_numbers=True))
        return model.estimate(ScoredCandidates(theta, fitness, loc, scale, extra_fitness=extra))

    base = estimate(fitness, extra)
    moved = estimate(3.0 * fitness - 500.0, 3.0 * extra - 500.0)
    np.testing.assert_allclose(moved.r_tilde, 3.0 * base.r_tilde - 500.0)
    np.testing.assert_allclose(moved.v_tilde, 9.0 * base.v_tilde)
    # v_tilde = scale * (two-way residual of the probes' table of main and extra fitness) / K
    ss, dof = two_way_residual_brute_force(np.column_stack([fitness[:M, 0], extra[:, 0]]).tolist())
    np.testing.assert_allclose(base.v_tilde, 0.5 * ss / dof, rtol=1e-12)


def test_scale_and_pool_at_two_episodes():
    """At K >= 2 the replicates give the noise; pooled over `pool` iterations and scaled, without probes."""
    recording = Recording()
    model = probe_model(n_envs=2 * J, evaluator=recording, n_eval_episodes=2, noise=dict(pool=2, scale=0.25))
    model.learn(2 * 2 * J * 200)
    sums = [noise_sums(result.returns, True) for _, result in recording.calls]
    expected = 0.25 * sum(s for s, _ in sums) / sum(d for _, d in sums) / 2
    np.testing.assert_allclose(model.last_iteration.v_tilde, expected, rtol=1e-12)


def test_the_default_pooled_noise_is_this_iterations_replicates():
    """Without options, ``PooledNoise()`` is this iteration's two-way residual over K (0.2.0's ``"independent"``)."""
    model = probe_model(n_envs=2 * J, n_eval_episodes=2, noise={}).learn(2 * J * 200)
    assert model.reward_model == PooledNoise() and model.reward_model.noise_buffer is None
    assert len(model.reward_model_state) == 0
    last = model.last_iteration
    np.testing.assert_array_equal(last.v_tilde, np.full(J, pooled_noise_variance(last.returns, True) / 2))


def noise_state(model):
    return {k: v.clone() for k, v in model.reward_model.noise_buffer.state_dict().items()}


def test_the_pooled_noise_is_saved_loaded_and_resumed_exactly(tmp_path):
    straight = probe_model().learn(5 * ITER)
    first = probe_model().learn(3 * ITER)
    first.save(tmp_path / "model.zip")
    resumed = VBPPE.load(tmp_path / "model.zip", env=make_vec_pendulum(J + M, seed=0))
    assert resumed.reward_model == PooledNoise(**NOISE) and int(resumed.reward_model.noise_buffer.filled) == 3
    resumed.learn(2 * ITER, reset_num_timesteps=False)
    assert th.equal(straight.search_distribution.loc, resumed.search_distribution.loc)
    assert_equal_tensors(noise_state(straight), noise_state(resumed))
    with pytest.raises(ValueError, match=r"cannot change at load time.*asked: PooledNoise\(probes=2, pool=4, scale=0.5\)"):
        VBPPE.load(tmp_path / "model.zip", reward_model=PooledNoise(**NOISE | dict(pool=4)))


def test_a_stopped_iteration_leaves_the_pooled_noise_as_it_was():
    model = probe_model().learn(2 * ITER)
    before = noise_state(model)

    class StopSoon(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 150  # inside the iteration, the probes included

    model.learn(ITER, callback=StopSoon(), reset_num_timesteps=False)
    assert model.n_iterations == 2
    assert_equal_tensors(before, noise_state(model))


class _NanFromSecondEpisode(gym.Wrapper):
    """NaN rewards from this env's second episode on."""

    def __init__(self, env):
        super().__init__(env)
        self.resets = 0

    def reset(self, **kwargs):
        self.resets += 1
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, (math.nan if self.resets > 1 else reward), terminated, truncated, info


def test_a_non_finite_probe_return_stops_and_keeps_the_model():
    """In process with common random numbers env i runs row i: the last M envs run the probes."""

    def make(i):
        return lambda: Monitor(_NanFromSecondEpisode(gym.make("Pendulum-v1")) if i >= J else gym.make("Pendulum-v1"))

    model = VBPPE("MlpPolicy", DummyVecEnv([make(i) for i in range(J + M)]), **PROBES, reward_model=PooledNoise(**NOISE))
    model.learn(ITER)
    before, noise = search_state(model), noise_state(model)
    with pytest.raises(ValueError, match=r"extra episode 0 \(for the reward model\) of row 0 in iteration 2 returned nan"):
        model.learn(ITER, reset_num_timesteps=False)
    assert model.n_iterations == 1
    assert_unchanged(before, model)
    assert_equal_tensors(noise, noise_state(model))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(noise=NOISE | dict(probes=1)), "0 or >= 2"),
        (dict(noise=NOISE | dict(probes=-2)), "probes"),
        (dict(noise=NOISE | dict(probes=2.0)), "probes"),
        (dict(noise=NOISE | dict(probes=J + 1)), r"\[2, population_size=6\]"),
        (dict(noise=NOISE | dict(scale=0.0)), "scale"),
        (dict(noise=NOISE | dict(scale=math.nan)), "scale"),
        (dict(noise=NOISE | dict(pool=0)), "pool"),
        (dict(noise=NOISE | dict(probes=0)), "no replicates to measure the noise"),  # 0.2.0: v_tilde = 0, silently
        (dict(n_eval_episodes=2), "needs n_eval_episodes=1"),
    ],
)
def test_bad_noise_options(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        probe_model(**kwargs)


def test_in_process_common_random_numbers_count_the_probes_in_n_envs():
    counted = r"population_size \* n_eval_episodes \+ the extra episodes of PooledNoise\(probes=2, pool=3, scale=0.5\) = 8"
    with pytest.raises(ValueError, match=rf"n_envs = {counted}"):
        probe_model(n_envs=J)
    with pytest.raises(ValueError, match=r"n_envs <= 8"):
        probe_model(n_envs=9, common_random_numbers=False)
    probe_model(n_envs=3, common_random_numbers=False).learn(ITER)  # fewer envs are fine without them


def test_the_noise_is_logged(tmp_path):
    from stable_baselines3.common.logger import configure

    model = probe_model()
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(2 * ITER)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"train/reward_model/noise_std", "train/reward_model/noise_dof", "train/reward_model/n_points"} <= set(header)
