"""Warm start (the search from given weights, init_std kept), and Discrete actions learnt, saved and loaded."""

import numpy as np
import pytest
import torch as th

from sb3_vbppe import EPHERW, VBPPE
from tests._helpers import ITER, make


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_warm_start_from_a_trained_model_its_policy_or_weights(algo, tmp_path):
    trained = make(algo).learn(2 * ITER)
    location = trained.search_distribution.loc.clone()
    sources = {"model": trained, "policy": trained.policy, "array": location.numpy(), "tensor": location}
    for name, source in sources.items():
        model = make(algo, init_std=0.05, seed=7, ensemble_size=0)
        rng_before = model.rng.generator.get_state()
        model.warm_start(source)
        # A policy keeps its mean parameters in float32: the location rounded to it.
        expected_loc = location.float().double() if name == "policy" else location
        assert th.equal(model.search_distribution.loc, expected_loc), name
        assert th.equal(model.search_distribution.coordinate_scale, th.full_like(location, 0.05)), name  # init_std kept
        assert th.equal(model.rng.generator.get_state(), rng_before), name  # the training stream did not move
        # With ensemble_size=0 the model acts with the location: the trained model's mean-parameter policy.
        obs = np.random.default_rng(0).uniform(-1, 1, (5, 3)).astype(np.float32)
        with trained.policy.mean_parameters():
            expected, _ = trained.predict(obs, deterministic=True)
        np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], expected, rtol=1e-6)
    # It learns from there, and a save keeps it.
    model = make(algo, init_std=0.05, seed=7)
    model.warm_start(trained)
    first = model.search_distribution.sample(64, th.Generator().manual_seed(0))
    assert float((first.mean(0) - location).abs().max()) < 0.1  # samples around the given weights
    model.learn(ITER)
    model.save(tmp_path / "warm")
    assert th.equal(algo.load(tmp_path / "warm").search_distribution.loc, model.search_distribution.loc)


def test_bad_warm_starts_are_refused():
    model = make(VBPPE)
    n = model.policy.n_params
    with pytest.raises(ValueError, match=rf"\({n},\)"):
        model.warm_start(np.zeros(n + 1))
    with pytest.raises(ValueError, match="finite"):
        model.warm_start(np.full(n, np.nan))
    with pytest.raises(TypeError, match="source must be"):
        model.warm_start([0.0] * n)
    with pytest.raises(ValueError, match="net_arch"):
        model.warm_start(make(VBPPE, policy_kwargs=dict(net_arch=[4])))


def test_vbppe_learns_cartpole_and_saves_loads_and_predicts_its_discrete_actions(tmp_path):
    """
    Discrete actions (argmax; the ensemble's majority vote): a linear VBPPE learns CartPole-v1 in 1e5 steps (a random
    linear policy scores about 20; measured here: 500, 459, 177, 500, 500 on seeds 0-4), and a loaded model takes the
    same actions.
    """
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    scores = []
    for seed in range(5):
        env = make_vec_env("CartPole-v1", n_envs=8, seed=seed)
        model = VBPPE("LinearPolicy", env, population_size=8, n_eval_episodes=4, ensemble_size=8, seed=seed)
        model.learn(100_000)
        scores.append(evaluate_policy(model, make_vec_env("CartPole-v1", n_envs=1, seed=100 + seed), n_eval_episodes=5)[0])
    assert np.median(scores) >= 400 and min(scores) >= 100, scores
    model.save(tmp_path / "cartpole")
    loaded = VBPPE.load(tmp_path / "cartpole")
    obs = np.random.default_rng(0).uniform(-0.2, 0.2, (64, 4)).astype(np.float32)
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.dtype.kind == "i" and set(np.unique(actions)) <= {0, 1}
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], actions)
