"""
The acting ensemble is drawn when something first acts (or saves), from a seed and a frozen copy of the distribution
of its iteration: whether, when and how often anyone acts never changes training or the ensemble itself.
"""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.common.distributions import DeferredSample, DiagonalGaussian, DiagonalStudentT

SMALL = dict(population_size=4, n_eval_episodes=4, ensemble_size=3, policy_kwargs=dict(net_arch=[8]), seed=0)
ITERATION = 4 * 4 * 200
OBS = np.random.default_rng(1).normal(size=(5, 3)).astype(np.float32)


def make(algo, **kwargs):
    return algo("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=4, seed=0), **dict(SMALL, **kwargs))


def search_state(model):
    return {k: v.clone() for k, v in model.search_distribution.state_dict().items()} | {"rng": model.rng.generator.get_state()}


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


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_acting_never_changes_training_or_the_ensemble(algo):
    quiet, acting = make(algo), make(algo)
    quiet.learn(3 * ITERATION)
    callback = _ActEveryIteration()
    acting.learn(3 * ITERATION, callback=callback)
    assert len(callback.actions) == 3
    quiet_state, acting_state = search_state(quiet), search_state(acting)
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
    model = make(VBPPE)
    model.learn(ITERATION)
    assert model.policy._pending_ensemble is not None  # nothing has acted yet
    model.save(tmp_path / "m.zip")  # saving draws it
    assert model.policy._pending_ensemble is None
    loaded = VBPPE.load(tmp_path / "m.zip")
    assert th.equal(loaded.policy.ensemble, model.policy.ensemble)
    np.testing.assert_array_equal(loaded.predict(OBS)[0], model.predict(OBS)[0])
    # A policy saved alone holds it too.
    fresh = make(VBPPE)
    fresh.learn(ITERATION)
    fresh.policy.save(tmp_path / "policy.pt")
    assert th.equal(type(fresh.policy).load(tmp_path / "policy.pt").ensemble, fresh.policy.ensemble)


def test_stopped_iteration_keeps_the_pending_ensemble():
    straight, stopped = make(VBPPE), make(VBPPE)
    straight.learn(ITERATION)
    stopped.learn(ITERATION)

    class StopMidway(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 10

    stopped.learn(ITERATION, callback=StopMidway(), reset_num_timesteps=False)
    assert th.equal(straight.policy.ensemble, stopped.policy.ensemble)
    straight.learn(ITERATION, reset_num_timesteps=False)
    stopped.learn(ITERATION, reset_num_timesteps=False)
    assert th.equal(straight.policy.ensemble, stopped.policy.ensemble)


def test_set_ensemble_size_keeps_the_observation_statistics():
    model = make(VBPPE, normalize_observations=True)
    model.learn(ITERATION)
    before = {k: v.clone() for k, v in model.policy.obs_normalizer.state_dict().items()}
    assert float(before["count"]) > 0
    model.set_ensemble_size(6)
    after = model.policy.obs_normalizer.state_dict()
    assert all(th.equal(before[k], after[k]) for k in before)
    assert model.policy.ensemble.shape[0] == 6
