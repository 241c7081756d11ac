"""
The optimised hot path against straightforward references: what must be bit for bit the same is (the pendulum's
dynamics, the Student-t draws, the unscaling of actions, the scheduler), and what may round differently is close
(the numpy forward against the policy's torch network).
"""

import copy
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from torch import nn

from sb3_vbppe import EPHERW, VBPPE, rollout
from sb3_vbppe.common.distributions import sample_standard_t
from sb3_vbppe.common.policies import ParameterPolicy
from sb3_vbppe.envs import VecPendulum, make_vec_pendulum
from sb3_vbppe.envs import pendulum as pendulum_module
from sb3_vbppe.rollout import BatchedNetwork

# --- the pendulum ----------------------------------------------------------------------------------------------------


def reference_pendulum_step(theta, theta_dot, actions, g=10.0):
    """gymnasium's PendulumEnv.step written out plainly, vectorised (allocating every temporary)."""
    u = np.clip(actions, -2.0, 2.0)[:, 0]
    costs = pendulum_module.angle_normalize(theta) ** 2 + 0.1 * theta_dot**2 + 0.001 * (u**2)
    new_theta_dot = theta_dot + (3 * g / (2 * 1.0) * np.sin(theta) + 3.0 / (1.0 * 1.0**2) * u) * 0.05
    new_theta_dot = np.clip(new_theta_dot, -8.0, 8.0)
    new_theta = theta + new_theta_dot * 0.05
    obs = np.stack([np.cos(new_theta), np.sin(new_theta), new_theta_dot], axis=1).astype(np.float32)
    return new_theta, new_theta_dot, -costs, obs


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_in_place_pendulum_step_is_bitwise_the_reference(dtype):
    """Across episode ends (auto-resets) and actions beyond the torque limit, in float32 and float64 actions."""
    venv = VecPendulum(37, seed=3)
    obs = venv.reset()
    theta, theta_dot = venv.theta.copy(), venv.theta_dot.copy()
    rng = np.random.default_rng(0)
    for _ in range(450):
        actions = rng.uniform(-2.5, 2.5, size=(37, 1)).astype(dtype)
        theta, theta_dot, rewards_ref, obs_ref = reference_pendulum_step(theta, theta_dot, actions)
        obs, rewards, dones, infos = venv.step(actions)
        assert rewards.dtype == np.float64 and obs.dtype == np.float32
        np.testing.assert_array_equal(rewards, rewards_ref)
        ended = np.flatnonzero(dones)
        for i in ended:
            np.testing.assert_array_equal(infos[i]["terminal_observation"], obs_ref[i])
        continuing = np.flatnonzero(~dones)
        np.testing.assert_array_equal(obs[continuing], obs_ref[continuing])
        np.testing.assert_array_equal(venv.theta[continuing], theta[continuing])
        theta[ended], theta_dot[ended] = venv.theta[ended], venv.theta_dot[ended]  # the new episodes' states


def test_pendulum_state_is_read_only():
    venv = VecPendulum(3, seed=0)
    venv.reset()
    with pytest.raises(ValueError, match="read-only"):
        venv.theta[0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        venv.theta_dot[:] = 0.0


def test_seeded_reset_of_some_envs_is_gymnasiums():
    venv = VecPendulum(5, seed=0)
    venv.reset()
    before = venv.theta.copy()
    obs = venv.reset_envs(np.array([3, 1]), np.array([11, 2**31 - 1]))
    for row, (i, seed) in enumerate(((3, 11), (1, 2**31 - 1))):
        env = gym.make("Pendulum-v1")
        expected, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(obs[row], expected)
        np.testing.assert_array_equal(venv.theta[i], env.unwrapped.state[0])
        assert venv.episode_steps[i] == 0
    np.testing.assert_array_equal(venv.theta[[0, 2, 4]], before[[0, 2, 4]])
    # The stepped dynamics use the new states (sin(theta) is refreshed with them).
    env = gym.make("Pendulum-v1")
    env.reset(seed=11)
    action = np.full((5, 1), 0.7, dtype=np.float32)
    obs, rewards, _, _ = venv.step(action)
    expected, reward, *_ = env.step(action[0])
    np.testing.assert_array_equal(obs[3], expected)
    assert rewards[3] == reward


def test_reused_empty_infos_stay_empty_and_lists_are_new():
    venv = VecPendulum(4, seed=0, max_episode_steps=3)
    venv.reset()
    actions = np.zeros((4, 1), dtype=np.float32)
    first = venv.step(actions)[3]
    first[2]["mine"] = 1  # a consumer writes into an info dict
    second = venv.step(actions)[3]
    assert second is not first and all(info == {} for info in second)
    assert first[2] == {"mine": 1}  # what the consumer wrote stays where it wrote it
    third = venv.step(actions)[3]  # the episodes end
    assert all(set(info) == {"TimeLimit.truncated", "terminal_observation", "episode"} for info in third)
    fourth = venv.step(actions)[3]
    assert all(info == {} for info in fourth)
    # Every way of writing into a dict is seen, and the dicts still behave as dicts (pickle and copy included).
    long = VecPendulum(4, seed=0, max_episode_steps=100)
    long.reset()
    writes = [
        lambda d: d.update(a=1),
        lambda d: d.setdefault("a", 1),
        lambda d: d.__ior__({"a": 1}),
        lambda d: d.__setitem__("a", 1),
    ]
    for write in writes:
        write(long.step(actions)[3][1])
        assert all(info == {} for info in long.step(actions)[3])
    info = long.step(actions)[3][0]
    assert isinstance(info, dict) and pickle.loads(pickle.dumps(info)) == {} and copy.deepcopy(info) == {}


# --- the Student-t draws ---------------------------------------------------------------------------------------------


def reference_standard_t(df, shape, generator):
    """Bailey's polar method as first written (torch boolean selection, allocating every temporary)."""
    n_needed = math.prod(shape)
    accepted, n_have = [], 0
    while n_have < n_needed:
        n_proposals = int((n_needed - n_have) / (math.pi / 4.0) * 1.1) + 16
        uv = th.rand((2, n_proposals), generator=generator, dtype=th.float64) * 2.0 - 1.0
        u, v = uv[0], uv[1]
        w = u * u + v * v
        keep = (w <= 1.0) & (w > 0.0)
        u, w = u[keep], w[keep]
        accepted.append(u * th.sqrt(df * (th.pow(w, -2.0 / df) - 1.0) / w))
        n_have += int(u.shape[0])
    if not accepted:
        return th.empty(shape, dtype=th.float64)
    return th.cat(accepted)[:n_needed].reshape(shape)


@pytest.mark.parametrize("df", [0.7, 1.0, 2.5, 25.0, 1e4])
@pytest.mark.parametrize("shape", [(26, 1841), (3, 7), (1,), (0, 4)])
def test_student_t_draws_are_bitwise_the_reference(df, shape):
    expected = reference_standard_t(df, shape, th.Generator().manual_seed(5))
    generator = th.Generator().manual_seed(5)
    assert th.equal(sample_standard_t(df, shape, generator), expected)
    # The generator advanced exactly as much as the reference's.
    reference_generator = th.Generator().manual_seed(5)
    reference_standard_t(df, shape, reference_generator)
    assert th.equal(generator.get_state(), reference_generator.get_state())


# --- actions and the forward -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "low, high, dtype",
    [(-2.0, 2.0, np.float32), ([-1.0, 0.0, -3.5], [1.0, 7.25, 0.1], np.float32), ([-1e3, 0.0], [5.0, 1e-3], np.float64)],
)
def test_unscaling_is_bitwise_sb3s(low, high, dtype):
    low, high = np.array(low, dtype=dtype).reshape(-1), np.array(high, dtype=dtype).reshape(-1)
    space = gym.spaces.Box(low=low, high=high, dtype=dtype)
    policy = ParameterPolicy(gym.spaces.Box(-1.0, 1.0, (3,)), space)
    outputs = np.tanh(np.random.default_rng(0).normal(size=(500, space.shape[0])) * 3).astype(np.float32)
    outputs[:3], outputs[3:6] = 1.0, -1.0
    actions = policy.to_env_actions(outputs)
    expected = policy.unscale_action(outputs).astype(space.dtype, copy=False)
    assert actions.dtype == expected.dtype
    np.testing.assert_array_equal(actions, expected)
    np.testing.assert_array_equal(policy.to_env_actions(th.as_tensor(outputs)), expected)


@pytest.mark.parametrize("activation_fn", [nn.Tanh, nn.ReLU, nn.ELU])
@pytest.mark.parametrize("action_space", [gym.spaces.Box(-1.0, 3.0, (2,)), gym.spaces.Discrete(4)])
def test_numpy_forward_is_the_policy_network(activation_fn, action_space):
    """Each row's outputs equal the exported nn.Sequential for that row's parameters (up to float32 rounding)."""
    policy = ParameterPolicy(gym.spaces.Box(-5.0, 5.0, (5,)), action_space, net_arch=[7, 6], activation_fn=activation_fn)
    generator = th.Generator().manual_seed(0)
    table = th.randn((4, policy.n_params), generator=generator)
    inputs = th.randn((4, 9, 5), generator=generator)
    network = policy.batched_network(table)
    outputs = network(inputs.numpy())
    assert outputs.shape == (4, 9, policy.action_dim) and outputs.dtype == np.float32
    for g in range(4):
        expected = policy.make_network(table[g])(inputs[g]).detach().numpy()
        np.testing.assert_allclose(outputs[g], expected, rtol=1e-5, atol=1e-6)
    # set_rows replaces single rows: the same as a network built from the new table.
    network.set_rows(np.array([2]), table[:1])
    rebuilt = policy.batched_network(table[[0, 1, 0, 3]])
    np.testing.assert_array_equal(network(inputs.numpy()), rebuilt(inputs.numpy()))
    # Inputs of another N get buffers of their own; the result of a call is overwritten only by the next call.
    first = network(inputs.numpy()).copy()
    network(inputs[:, :3].numpy().copy())
    buffers, _ = network._buffers[9]
    np.testing.assert_array_equal(buffers[-1], first)


def test_numpy_forward_runs_the_same_algorithm_as_the_torch_forward(monkeypatch):
    """
    The first iteration's returns with the numpy forward and with a forward through the policy's torch network agree
    to float32 rounding (later iterations drift apart, as any change of rounding makes them). The pendulum is chaotic:
    over 200 steps a rounding difference grows in a few episodes (up to about 0.5% here), so the bound is on the
    typical episode (median 1e-8 measured) with a loose bound on the worst; a wrong forward is off by tens of percent.
    """

    class TorchNetwork(BatchedNetwork):
        def __init__(self, policy, params):
            super().__init__(policy, params)
            self.policy, self.table = policy, th.as_tensor(np.asarray(params), dtype=th.float32)

        def __call__(self, inputs):
            with th.no_grad():
                return self.policy.forward_batched(self.table, th.as_tensor(inputs)).numpy()

    returns = {}
    for name in ("numpy", "torch"):
        if name == "torch":
            monkeypatch.setattr(ParameterPolicy, "batched_network", lambda self, params: TorchNetwork(self, params))
        model = VBPPE("MlpPolicy", make_vec_pendulum(64, seed=0), population_size=8, n_eval_episodes=8, seed=0)
        model.learn(1, log_interval=None)
        returns[name] = model.last_iteration.returns
    relative = np.abs(returns["numpy"] - returns["torch"]) / np.abs(returns["torch"])
    assert np.median(relative) < 1e-6 and relative.max() < 2e-2


# --- the scheduler ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_envs", [1, 3, 8, 12])
def test_scheduler_matches_a_brute_force_reference(n_envs):
    """Random episode lengths: every job's return and length as a per-slot Python reference hands them out."""
    rng = np.random.default_rng(n_envs)
    n_candidates, n_episodes = 3, 4
    lengths = rng.integers(1, 6, size=n_candidates * n_episodes)
    scheduler = rollout.EpisodeScheduler(n_candidates * n_episodes, n_envs)
    slot_job, slot_step, next_job = list(range(n_envs)), [0] * n_envs, n_envs
    expected_returns = np.zeros(n_candidates * n_episodes)
    while not scheduler.finished:
        rewards = rng.normal(size=n_envs)
        dones = np.zeros(n_envs, dtype=bool)
        for s in range(n_envs):
            if slot_job[s] < 0:
                continue
            expected_returns[slot_job[s]] += rewards[s]
            slot_step[s] += 1
            dones[s] = slot_step[s] == lengths[slot_job[s]]
        scheduler.step(rewards, dones)
        for s in np.flatnonzero(dones):
            slot_job[s], slot_step[s] = (next_job, 0) if next_job < len(lengths) else (-1, 0)
            next_job += 1
    np.testing.assert_array_equal(scheduler.lengths.ravel(), lengths)
    np.testing.assert_allclose(scheduler.returns.ravel(), expected_returns, rtol=1e-12)


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_general_path_on_gymnasium_envs_still_runs(algo):
    """Any VecEnv (gymnasium's CartPole, unequal episode lengths, n_envs not a multiple of K) on the numpy forward."""
    env = make_vec_env("CartPole-v1", n_envs=5, seed=0)
    model = algo("MlpPolicy", env, population_size=4, n_eval_episodes=4, seed=0)
    model.learn(2_000, log_interval=None)
    assert model.num_timesteps >= 2_000 and len(set(model.last_iteration.returns.ravel())) > 1


# --- the whole hot path ----------------------------------------------------------------------------------------------


def _reference_step_arrays(self):
    """VecPendulum's step through the plain reference dynamics above."""
    theta, theta_dot, rewards, obs = reference_pendulum_step(self._theta, self._theta_dot, self._actions)
    self._theta[:], self._theta_dot[:], self._sin_theta[:] = theta, theta_dot, np.sin(theta)
    self.episode_steps += 1
    self.episode_return += rewards
    return obs, rewards, self.episode_steps >= self.max_episode_steps


def _reference_forward(self, inputs):
    """BatchedNetwork's forward written plainly: allocating matmul, broadcasting bias add, np.tanh."""
    hidden = inputs
    for weight, bias, activation in zip(self.weights, self.biases, self.activations, strict=True):
        hidden = np.matmul(hidden, weight) + bias
        if activation is not None:
            hidden = np.tanh(hidden)
    return hidden


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_hot_path_runs_are_bitwise_the_plain_references(algo, monkeypatch):
    """
    Three iterations of the paper's setting on the vectorised Pendulum give bit for bit the same search distribution
    and acting ensemble as with the plain reference dynamics and forward: the in-place env, the full-shape biases and
    every other shortcut of the hot path change nothing but speed (on any machine).
    """
    states = {}
    for name in ("fast", "reference"):
        if name == "reference":
            monkeypatch.setattr(VecPendulum, "_step_arrays", _reference_step_arrays)
            monkeypatch.setattr(BatchedNetwork, "__call__", _reference_forward)
        model = algo("MlpPolicy", make_vec_pendulum(676, seed=0), seed=5)
        model.learn(3 * 676 * 200, log_interval=None)
        states[name] = dict(model.search_distribution.state_dict(), ensemble=model.policy.ensemble.clone())
        states[name]["returns"] = th.tensor(model.last_iteration.returns)
    for key, value in states["fast"].items():
        assert th.equal(value, states["reference"][key]), key
