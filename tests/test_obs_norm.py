"""ARS-style observation normalisation (sb3_vbppe.common.obs_norm) and the LinearPolicy alias."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_vbppe import EPHERW, VBPPE, LinearPolicy
from sb3_vbppe.common.obs_norm import ObservationNormalizer
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.rollout.moments import JobMoments, ObservationMoments

SMALL = dict(population_size=4, n_eval_episodes=4, ensemble_size=3, policy_kwargs=dict(net_arch=[8]), seed=0)
ITER = 4 * 4 * 200


class Recording:
    """Wraps a VecEnv's reset and step to record what the engine fed to the policy (independently of the engine)."""

    def __init__(self, env):
        self.env, self.batches = env, []
        reset, step = env.reset, env.step

        def recorded_reset():
            obs = reset()
            self.batches.append(("reset", np.array(obs), None))
            return obs

        def recorded_step(actions):
            result = step(actions)
            self.batches.append(("step", np.array(result[0]), np.array(result[2])))
            return result

        env.reset, env.step = recorded_reset, recorded_step

    def fed_observations(self):
        """Per iteration, the observations the policy acted on: from each reset until each slot's episode ended."""
        iterations, current, running = [], None, None
        for kind, obs, dones in self.batches:
            if kind == "reset":
                if current is not None:
                    iterations.append(np.concatenate(current))
                current, running = [obs], np.ones(obs.shape[0], dtype=bool)
                last = obs
                continue
            running = running & ~dones
            last = obs
            current.append(last[running])
        iterations.append(np.concatenate(current[:-1]) if not running.any() else np.concatenate(current))
        return iterations


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_statistics_are_numpys_over_all_observations(algo):
    """n_envs = J*K on CartPole: every slot runs one episode of its own length, then idles (not counted)."""
    env = make_vec_env("CartPole-v1", n_envs=16, seed=0)
    recording = Recording(env)
    model = algo("MlpPolicy", env, normalize_observations=True, **SMALL)
    normalizer = model.policy.obs_normalizer
    model.learn(1, log_interval=None)
    first = recording.fed_observations()[0].astype(np.float64)
    assert float(normalizer.count) == first.shape[0] < model.num_timesteps  # idle slots stepped, not counted
    np.testing.assert_allclose(normalizer.mean.numpy(), first.mean(axis=0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(normalizer.var.numpy(), first.var(axis=0), rtol=1e-10)
    model.learn(1, log_interval=None, reset_num_timesteps=False)
    both = np.concatenate([first, recording.fed_observations()[1].astype(np.float64)])
    assert float(normalizer.count) == both.shape[0]
    np.testing.assert_allclose(normalizer.mean.numpy(), both.mean(axis=0), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(normalizer.var.numpy(), both.var(axis=0), rtol=1e-9)


def test_parallel_merge_against_numpy():
    rng = np.random.default_rng(0)
    normalizer = ObservationNormalizer(3)
    data = [rng.normal(loc=[1e3, -2.0, 0.0], scale=[1.0, 5.0, 1e-3], size=(n, 3)) for n in (5, 1, 200, 37)]
    for batch in data:
        moments = JobMoments(1, normalizer.mean.numpy())
        for row in batch:
            moments.add(row[None], np.array([0]))
        normalizer.update(moments.moments())
    everything = np.concatenate(data)
    np.testing.assert_allclose(normalizer.mean.numpy(), everything.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(normalizer.var.numpy(), everything.var(axis=0), rtol=1e-8)
    normalizer.update(ObservationMoments(0.0, np.zeros(3), np.zeros(3)))  # an empty update changes nothing
    assert float(normalizer.count) == everything.shape[0]


class FrozenCheck(BaseCallback):
    """Records the normaliser's state at every step of an iteration."""

    def __init__(self, normalizer):
        super().__init__()
        self.normalizer, self.seen = normalizer, []

    def _on_step(self) -> bool:
        self.seen.append((float(self.normalizer.count), self.normalizer.mean.clone()))
        return True


def test_frozen_within_an_iteration_unlike_vec_normalize():
    model = VBPPE("MlpPolicy", make_vec_pendulum(16, seed=0), normalize_observations=True, **SMALL)
    model.learn(ITER, log_interval=None)
    check = FrozenCheck(model.policy.obs_normalizer)
    model.learn(ITER, callback=check, log_interval=None, reset_num_timesteps=False)
    assert len(check.seen) == 200 and len({count for count, _ in check.seen}) == 1
    assert all(th.equal(mean, check.seen[0][1]) for _, mean in check.seen)
    assert float(model.policy.obs_normalizer.count) == 2 * ITER  # updated after the iteration
    # VecNormalize (norm_obs) updates its running statistics at every step of the iteration.
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=16, seed=0), norm_obs=True, norm_reward=False)
    wrapped = VBPPE("MlpPolicy", env, **SMALL)
    counts = []

    class Counts(BaseCallback):
        def _on_step(self) -> bool:
            counts.append(float(env.obs_rms.count))
            return True

    wrapped.learn(ITER, callback=Counts(), log_interval=None)
    assert len(set(counts)) == len(counts) == 200  # a new normalisation at every step


def test_predict_and_export_use_the_normalisation(tmp_path):
    model = VBPPE("MlpPolicy", make_vec_pendulum(16, seed=0), normalize_observations=True, **SMALL)
    model.learn(2 * ITER, log_interval=None)
    obs = make_vec_pendulum(5, seed=1).reset()
    with model.policy.mean_parameters():
        action, _ = model.predict(obs)
        exported = model.policy.make_network()(th.as_tensor(obs)).detach().numpy()
        np.testing.assert_allclose(action, model.policy.unscale_action(exported), rtol=1e-5, atol=1e-6)
    # Saved and loaded exactly; a resumed run continues as an uninterrupted one.
    model.save(tmp_path / "model")
    loaded = VBPPE.load(tmp_path / "model", env=make_vec_pendulum(16, seed=0))
    for key, value in model.policy.obs_normalizer.state_dict().items():
        assert th.equal(value, loaded.policy.obs_normalizer.state_dict()[key])
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])
    straight = VBPPE("MlpPolicy", make_vec_pendulum(16, seed=0), normalize_observations=True, **SMALL)
    straight.learn(3 * ITER, log_interval=None)
    loaded.learn(ITER, log_interval=None, reset_num_timesteps=False)
    assert th.equal(straight.search_distribution.loc, loaded.search_distribution.loc)
    assert th.equal(straight.policy.obs_normalizer.var, loaded.policy.obs_normalizer.var)


def test_normalisation_is_off_by_default_and_validated():
    model = VBPPE("MlpPolicy", make_vec_pendulum(16, seed=0), **SMALL)
    assert model.policy.obs_normalizer is None
    with pytest.raises(TypeError, match="normalize_observations"):
        VBPPE("MlpPolicy", make_vec_pendulum(16, seed=0), normalize_observations=1, **SMALL)
    with pytest.raises(ValueError, match="normalize_observations"):
        VBPPE(
            "MlpPolicy", "Pendulum-v1", policy_kwargs=dict(normalize_observations=True), population_size=4, n_eval_episodes=4
        )


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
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
