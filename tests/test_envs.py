"""The vectorised Pendulum-v1 against gymnasium's, step for step."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.envs import VecPendulum, make_vec_pendulum

N_ENVS = 12


def step_gym_envs(envs, actions):
    obs, rewards, dones, infos = [], [], [], []
    for env, action in zip(envs, actions, strict=True):
        ob, reward, terminated, truncated, info = env.step(action)
        info = dict(info, terminated=terminated, truncated=truncated)
        if terminated or truncated:
            info["terminal_observation"] = ob
            ob, _ = env.reset()
        obs.append(ob)
        rewards.append(reward)
        dones.append(terminated or truncated)
        infos.append(info)
    return np.stack(obs), np.array(rewards), np.array(dones), infos


def test_matches_gymnasium_pendulum_step_for_step():
    venv = VecPendulum(N_ENVS, seed=7)
    envs = [Monitor(gym.make("Pendulum-v1")) for _ in range(N_ENVS)]
    obs = venv.reset()
    expected = np.stack([env.reset(seed=7 + i)[0] for i, env in enumerate(envs)])
    np.testing.assert_array_equal(obs, expected)
    assert obs.dtype == np.float32
    rng = np.random.default_rng(0)
    n_episode_ends = 0
    for _ in range(450):  # two auto-resets
        actions = rng.uniform(-2.5, 2.5, size=(N_ENVS, 1)).astype(np.float32)  # some beyond the torque limit
        obs, rewards, dones, infos = venv.step(actions)
        obs_g, rewards_g, dones_g, infos_g = step_gym_envs(envs, actions)
        np.testing.assert_array_equal(obs, obs_g)  # float64 state, float32 observations: exact
        np.testing.assert_allclose(rewards, rewards_g, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(dones, dones_g)
        for info, info_g in zip(infos, infos_g, strict=True):
            assert info["TimeLimit.truncated"] == (info_g["truncated"] and not info_g["terminated"])
            if "terminal_observation" in info_g:
                n_episode_ends += 1
                np.testing.assert_array_equal(info["terminal_observation"], info_g["terminal_observation"])
                assert info["episode"]["l"] == info_g["episode"]["l"] == 200
                assert info["episode"]["r"] == pytest.approx(info_g["episode"]["r"], abs=1e-4)
            else:
                assert "episode" not in info
    assert n_episode_ends == 2 * N_ENVS


def test_matches_sb3_make_vec_env_seeding():
    """Seeded like make_vec_env: env i gets seed + i, and the VecEnv API's seed() works the same way."""
    ours = make_vec_pendulum(5, seed=3)
    theirs = make_vec_env("Pendulum-v1", n_envs=5, seed=3)
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    ours.seed(11)
    theirs.seed(11)
    np.testing.assert_array_equal(ours.reset(), theirs.reset())
    actions = np.full((5, 1), 0.5, dtype=np.float32)
    for _ in range(3):
        np.testing.assert_array_equal(ours.step(actions)[0], theirs.step(actions)[0])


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
    np.testing.assert_allclose(sorted(model._last_returns.ravel()), sorted(ep["r"] for ep in list(model.ep_info_buffer)[16:]))


def test_grouped_and_per_slot_forward_agree(monkeypatch):
    """One iteration with the grouped forward and with the per-slot forward: the same episodes, the same returns."""
    import sb3_vbppe.common.rollout as rollout

    returns = {}
    for grouped in (True, False):
        monkeypatch.setattr(rollout, "GROUPED_FORWARD", grouped)
        model = VBPPE("MlpPolicy", make_vec_pendulum(16), population_size=4, n_eval_episodes=4, seed=0)
        model.learn(1, log_interval=None)
        returns[grouped] = model._last_returns
    np.testing.assert_allclose(returns[True], returns[False], rtol=1e-3)
