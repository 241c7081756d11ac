"""
Acting: ``predict`` (single and batched observations, SB3's ``evaluate_policy``), the acting ensemble (the mean of its
members' actions, a majority vote for discrete actions), the mean-parameter policy, the observation normalisation at
prediction time and the linear policy.

The acting ensemble is drawn when something first acts (or saves), from a seed and a frozen copy of the distribution
of its iteration: whether, when and how often anyone acts never changes training or the ensemble itself.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_vbppe import EPHERW, VBPPE, LinearPolicy
from sb3_vbppe.common.distributions import DeferredSample, DiagonalGaussian, DiagonalStudentT
from sb3_vbppe.envs import evaluate_pendulum, make_vec_pendulum
from tests._helpers import ALGOS, ITER, make, pendulums, search_state

OBS = np.random.default_rng(1).normal(size=(5, 3)).astype(np.float32)

# --- predict --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ALGOS)
def test_predict_single_and_batched_and_evaluate(algo):
    model = make(algo)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=0)
    single, _ = model.predict(obs, deterministic=True)
    assert single.shape == (1,)
    batch, _ = model.predict(np.stack([obs, obs]), deterministic=True)
    np.testing.assert_allclose(batch[0], single, rtol=1e-6)
    mean_a, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=2)
    mean_b, _ = evaluate_policy(model.policy, model.get_env(), n_eval_episodes=2)
    assert np.isfinite(mean_a) and np.isfinite(mean_b)


def test_ensemble_action_is_mean_of_member_networks():
    model = make(VBPPE, ensemble_size=5)
    policy = model.policy
    obs = np.random.default_rng(0).normal(size=(7, 3)).astype(np.float32)
    with th.no_grad():
        member_actions = [policy.make_network(theta)(th.as_tensor(obs)).numpy() for theta in policy.ensemble]
    expected = policy.unscale_action(np.mean(member_actions, axis=0))
    np.testing.assert_allclose(model.predict(obs, deterministic=True)[0], expected, rtol=1e-5, atol=1e-6)

    mean_model = make(VBPPE, ensemble_size=0)
    with th.no_grad():
        expected = mean_model.policy.unscale_action(mean_model.policy.make_network()(th.as_tensor(obs)).numpy())
    np.testing.assert_allclose(mean_model.predict(obs)[0], expected, rtol=1e-5, atol=1e-6)


def test_discrete_ensemble_is_majority_vote():
    model = make(EPHERW, "CartPole-v1", ensemble_size=5)
    obs = np.random.default_rng(0).normal(size=(20, 4)).astype(np.float32)
    with th.no_grad():
        votes = np.stack([model.policy.make_network(t)(th.as_tensor(obs)).argmax(-1).numpy() for t in model.policy.ensemble])
    expected = (votes.sum(axis=0) >= 3).astype(int)  # two actions, five members: majority
    np.testing.assert_array_equal(model.predict(obs)[0], expected)


def test_evaluate_pendulum_ensemble_and_mean_parameters():
    model = VBPPE("MlpPolicy", make_vec_pendulum(16), population_size=4, n_eval_episodes=4, ensemble_size=3, seed=0)
    returns = evaluate_pendulum(model, 5, seed=1)
    assert returns.shape == (5,) and np.all(returns < 0)
    np.testing.assert_array_equal(returns, evaluate_pendulum(model.policy, 5, seed=1))
    with model.policy.mean_parameters():
        mean_returns = evaluate_pendulum(model, 5, seed=1)
        obs = np.zeros((1, 3), dtype=np.float32)
        expected = model.policy.unscale_action(model.policy.make_network()(th.as_tensor(obs)).detach().numpy())
        np.testing.assert_allclose(model.predict(obs)[0], expected, rtol=1e-5, atol=1e-6)
    assert model.policy.ensemble_size == 3
    assert not np.array_equal(returns, mean_returns)


def test_predict_and_export_use_the_observation_normalisation():
    model = make(VBPPE, make_vec_pendulum(16, seed=0), normalize_observations=True)
    model.learn(2 * ITER, log_interval=None)
    normalizer = model.policy.obs_normalizer
    assert float(normalizer.count) > 0 and not th.equal(normalizer.mean, th.zeros_like(normalizer.mean))
    obs = make_vec_pendulum(5, seed=1).reset()
    with model.policy.mean_parameters():
        action, _ = model.predict(obs)
        exported = model.policy.make_network()(th.as_tensor(obs)).detach().numpy()
        np.testing.assert_allclose(action, model.policy.unscale_action(exported), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("algo", ALGOS)
def test_linear_policy(algo, tmp_path):
    model = algo("LinearPolicy", "Pendulum-v1", population_size=4, n_eval_episodes=4, seed=0)
    assert isinstance(model.policy, LinearPolicy)
    assert model.policy.n_params == 3 * 1 + 1 and model.policy.layer_sizes == [(3, 1)]
    model.learn(ITER, log_interval=None)
    model.save(tmp_path / "linear")
    loaded = algo.load(tmp_path / "linear")
    assert isinstance(loaded.policy, LinearPolicy)
    obs = np.zeros((2, 3), dtype=np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
    with pytest.raises(ValueError, match="no hidden layers"):
        algo("LinearPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), population_size=4, n_eval_episodes=4)


# --- the acting ensemble --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "distribution",
    [
        DiagonalStudentT(4.0, np.arange(6.0), np.full(6, 0.5)),
        DiagonalStudentT(float("inf"), np.zeros(6), np.ones(6)),
        DiagonalGaussian(np.arange(6.0), np.full(6, 2.0)),
    ],
)
def test_deferred_sample_is_the_seeded_draw_of_the_distribution_as_it_was(distribution):
    reference = distribution.sample(5, th.Generator().manual_seed(123)).float()
    deferred = DeferredSample(distribution, 5, 123)
    distribution.update(np.random.default_rng(0).normal(size=(4, 6)), np.ones(4))  # the original moves on
    first = deferred()
    assert th.equal(first, reference) and th.equal(deferred(), first)
    assert not th.equal(distribution.sample(5, th.Generator().manual_seed(123)).float(), reference)


class _ActEveryIteration(BaseCallback):
    def __init__(self):
        super().__init__()
        self.actions = []

    def _on_rollout_start(self) -> None:
        self.actions.append(self.model.predict(OBS, deterministic=True)[0])

    def _on_step(self) -> bool:
        return True


@pytest.mark.parametrize("algo", ALGOS)
def test_acting_never_changes_training_or_the_ensemble(algo):
    quiet, acting = make(algo, pendulums(4)), make(algo, pendulums(4))
    quiet.learn(3 * ITER)
    callback = _ActEveryIteration()
    acting.learn(3 * ITER, callback=callback)
    assert len(callback.actions) == 3
    quiet_state, acting_state = search_state(quiet, policy=False), search_state(acting, policy=False)
    assert quiet_state.keys() == acting_state.keys()
    assert all(th.equal(quiet_state[k], acting_state[k]) for k in quiet_state)
    # The quiet model has not drawn its last ensemble yet; it is the seeded draw of the final distribution.
    pending = quiet.policy._pending_ensemble
    assert isinstance(pending, DeferredSample)
    expected = quiet.search_distribution.sample(3, th.Generator().manual_seed(pending.seed)).float()
    assert th.equal(quiet.policy.ensemble, expected) and quiet.policy._pending_ensemble is None
    # Drawn late in one model and early in the other, the last ensemble is the same; so are the actions.
    assert th.equal(quiet.policy.ensemble, acting.policy.ensemble)
    np.testing.assert_array_equal(quiet.predict(OBS)[0], acting.predict(OBS)[0])
    assert th.equal(acting.policy.mean_params, acting.search_distribution.mean.float())


def test_deferred_ensemble_is_what_is_saved_and_acted_with(tmp_path):
    model = make(VBPPE, pendulums(4))
    model.learn(ITER)
    assert model.policy._pending_ensemble is not None  # nothing has acted yet
    model.save(tmp_path / "m.zip")  # saving draws it
    assert model.policy._pending_ensemble is None
    loaded = VBPPE.load(tmp_path / "m.zip")
    assert th.equal(loaded.policy.ensemble, model.policy.ensemble)
    np.testing.assert_array_equal(loaded.predict(OBS)[0], model.predict(OBS)[0])
    # A policy saved alone holds it too.
    fresh = make(VBPPE, pendulums(4))
    fresh.learn(ITER)
    fresh.policy.save(tmp_path / "policy.pt")
    assert th.equal(type(fresh.policy).load(tmp_path / "policy.pt").ensemble, fresh.policy.ensemble)


def test_stopped_iteration_keeps_the_pending_ensemble():
    straight, stopped = make(VBPPE, pendulums(4)), make(VBPPE, pendulums(4))
    straight.learn(ITER)
    stopped.learn(ITER)

    class StopMidway(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 10

    stopped.learn(ITER, callback=StopMidway(), reset_num_timesteps=False)
    assert th.equal(straight.policy.ensemble, stopped.policy.ensemble)
    straight.learn(ITER, reset_num_timesteps=False)
    stopped.learn(ITER, reset_num_timesteps=False)
    assert th.equal(straight.policy.ensemble, stopped.policy.ensemble)


def test_set_ensemble_size_keeps_the_observation_statistics():
    model = make(VBPPE, pendulums(4), normalize_observations=True)
    model.learn(ITER)
    before = {k: v.clone() for k, v in model.policy.obs_normalizer.state_dict().items()}
    assert float(before["count"]) > 0
    model.set_ensemble_size(6)
    after = model.policy.obs_normalizer.state_dict()
    assert all(th.equal(before[k], after[k]) for k in before)
    assert model.policy.ensemble.shape[0] == 6
