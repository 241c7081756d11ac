"""The vectorised Pendulum-v1 against gymnasium's, step for step."""

import functools

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.monitor import Monitor

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.envs import VecPendulum, make_vec_pendulum

N_ENVS = 12


def copy_states(venv, envs, indices):
    """Put the gymnasium envs in the vectorised env's states ("driven with the same initial states")."""
    for i in indices:
        envs[i].unwrapped.state = np.array([venv.theta[i], venv.theta_dot[i]])


def step_gym_envs(envs, actions):
    obs, rewards, dones, infos = [], [], [], []
    for env, action in zip(envs, actions, strict=True):
        ob, reward, terminated, truncated, info = env.step(action)
        info = dict(info, terminated=terminated, truncated=truncated)
        if terminated or truncated:
            info["terminal_observation"] = ob
            env.reset()
        obs.append(ob)
        rewards.append(reward)
        dones.append(terminated or truncated)
        infos.append(info)
    return obs, np.array(rewards), np.array(dones), infos


def test_matches_gymnasium_pendulum_step_for_step():
    venv = VecPendulum(N_ENVS, seed=7)
    envs = [Monitor(gym.make("Pendulum-v1")) for _ in range(N_ENVS)]
    for i, env in enumerate(envs):
        env.reset(seed=i)
    obs = venv.reset()
    copy_states(venv, envs, range(N_ENVS))
    np.testing.assert_array_equal(obs, np.stack([env.unwrapped._get_obs() for env in envs]))
    assert obs.dtype == np.float32 and venv.observation_space.contains(obs[0])
    assert np.all(np.abs(venv.theta) <= np.pi) and np.all(np.abs(venv.theta_dot) <= 1.0)
    rng = np.random.default_rng(0)
    n_episode_ends = 0
    for _ in range(450):  # two auto-resets
        actions = rng.uniform(-2.5, 2.5, size=(N_ENVS, 1)).astype(np.float32)  # some beyond the torque limit
        obs, rewards, dones, infos = venv.step(actions)
        obs_g, rewards_g, dones_g, infos_g = step_gym_envs(envs, actions)
        np.testing.assert_allclose(rewards, rewards_g, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(dones, dones_g)
        if dones.any():
            copy_states(venv, envs, np.flatnonzero(dones))  # both reset: continue from the same new states
            obs_g = [env.unwrapped._get_obs() if done else ob for env, ob, done in zip(envs, obs_g, dones, strict=True)]
        np.testing.assert_array_equal(obs, np.stack(obs_g))  # float64 state, float32 observations: exact
        for info, info_g in zip(infos, infos_g, strict=True):
            assert info.get("TimeLimit.truncated", False) == (info_g["truncated"] and not info_g["terminated"])
            if "terminal_observation" in info_g:
                n_episode_ends += 1
                np.testing.assert_array_equal(info["terminal_observation"], info_g["terminal_observation"])
                assert info["episode"]["l"] == info_g["episode"]["l"] == 200
                assert info["episode"]["r"] == pytest.approx(info_g["episode"]["r"], abs=1e-4)
            else:
                assert "episode" not in info and "terminal_observation" not in info
    assert n_episode_ends == 2 * N_ENVS


def test_vec_env_seed_api():
    """``seed(s)`` then ``reset()`` is the same as a fresh ``VecPendulum(n, seed=s)``; auto-resets continue the stream."""
    a, b = make_vec_pendulum(5, seed=3), make_vec_pendulum(5)
    b.seed(3)
    np.testing.assert_array_equal(a.reset(), b.reset())
    actions = np.full((5, 1), 0.5, dtype=np.float32)
    for _ in range(201):
        np.testing.assert_array_equal(a.step(actions)[0], b.step(actions)[0])


def test_seeding_reproducible():
    a, b, c = VecPendulum(4, seed=1), VecPendulum(4, seed=1), VecPendulum(4, seed=2)
    oa, ob, oc = a.reset(), b.reset(), c.reset()
    np.testing.assert_array_equal(oa, ob)
    assert not np.array_equal(oa, oc)


def test_validation():
    with pytest.raises(ValueError, match="n_envs"):
        VecPendulum(0)
    with pytest.raises(TypeError, match="n_envs"):
        VecPendulum(2.0)


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_algorithms_run_on_vec_pendulum(algo):
    """Grouped layout (n_envs a multiple of K): whole iterations, Monitor-style episode statistics."""
    model = algo("MlpPolicy", make_vec_pendulum(16, seed=0), population_size=4, n_eval_episodes=4, seed=0)
    model.learn(2 * 4 * 4 * 200, log_interval=None)
    assert model.num_timesteps == 2 * 4 * 4 * 200
    assert len(model.ep_info_buffer) == 32
    np.testing.assert_allclose(
        sorted(model.last_iteration.returns.ravel()), sorted(ep["r"] for ep in list(model.ep_info_buffer)[16:])
    )


def test_grouped_and_per_slot_forward_agree(monkeypatch):
    """One iteration with the grouped forward and with the per-slot forward: the same episodes, the same returns."""
    import sb3_vbppe.rollout.engine as engine
    from sb3_vbppe.rollout.layout import VecEnvLayout

    returns = {}
    for grouped in (True, False):
        layout = functools.partial(VecEnvLayout, allow_grouped=grouped)
        monkeypatch.setattr(engine, "VecEnvLayout", layout)
        model = VBPPE("MlpPolicy", make_vec_pendulum(16), population_size=4, n_eval_episodes=4, seed=0)
        model.learn(1, log_interval=None)
        returns[grouped] = model.last_iteration.returns
    np.testing.assert_allclose(returns[True], returns[False], rtol=1e-3)


def test_evaluate_pendulum_ensemble_and_mean_parameters():
    from sb3_vbppe.envs import evaluate_pendulum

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


def test_vectorised_seeding_is_numpys_bit_for_bit():
    """seeded_uniform equals np.random.default_rng(seed).uniform(low, high), for edge and random seeds."""
    from sb3_vbppe.envs.pendulum import INIT_HIGH
    from sb3_vbppe.envs.seeding import seeded_uniform

    seeds = np.concatenate(
        [np.arange(40), [2**31 - 1, 2**32 - 1, 12345678], np.random.default_rng(0).integers(0, 2**31, 3000)]
    )
    for low, high in ((-INIT_HIGH, INIT_HIGH), (np.array([0.0, -5.0, 1e-3]), np.array([1.0, 5.0, 1e6]))):
        expected = np.stack([np.random.default_rng(int(seed)).uniform(low, high) for seed in seeds])
        np.testing.assert_array_equal(seeded_uniform(seeds, low, high), expected)
    assert seeded_uniform(np.array([], dtype=np.int64), -INIT_HIGH, INIT_HIGH).shape == (0, 2)
    with pytest.raises(ValueError, match="seeds"):
        seeded_uniform(np.array([-1]), -INIT_HIGH, INIT_HIGH)
    with pytest.raises(ValueError, match="seeds"):
        seeded_uniform(np.array([2**32]), -INIT_HIGH, INIT_HIGH)
