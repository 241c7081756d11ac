"""
The rollout engine and its hot path: the vectorised Pendulum against gymnasium's, the Student-t draws, the unscaling
of actions, the batched forwards, the episode scheduler and the VecEnv layouts, the observation moments, the jobs and
the evaluator seam.

What must be bit for bit the same as a straightforward reference is (the pendulum's dynamics, the Student-t draws, the
unscaling of actions, the scheduler, whole runs on the hot path), and what may round differently is close (the numpy
forward against the policy's torch network).
"""

import copy
import functools
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn

from sb3_vbppe import EPHERW, VBPPE, rollout
from sb3_vbppe.common.distributions import sample_standard_t
from sb3_vbppe.common.obs_norm import ObservationNormalizer
from sb3_vbppe.common.policies import ParameterPolicy
from sb3_vbppe.envs import VecPendulum, make_vec_pendulum
from sb3_vbppe.envs import pendulum as pendulum_module
from sb3_vbppe.rollout import BatchedNetwork, Evaluator, job_seeds, make_slots, run_jobs
from sb3_vbppe.rollout.moments import JobMoments, ObservationMoments
from tests._helpers import ALGOS, ITER, SMALL, make

N_ENVS = 12

# --- the vectorised Pendulum ----------------------------------------------------------------------------------------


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


def test_vec_pendulum_validation():
    with pytest.raises(ValueError, match="n_envs"):
        VecPendulum(0)
    with pytest.raises(TypeError, match="n_envs"):
        VecPendulum(2.0)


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


# --- actions and the forwards ---------------------------------------------------------------------------------------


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
@pytest.mark.parametrize(
    "action_space", [gym.spaces.Box(-1.0, 3.0, (2,)), gym.spaces.Discrete(4)], ids=["Box-squashed", "Discrete-raw"]
)
def test_batched_forwards_are_the_policy_network(activation_fn, action_space):
    """
    Each row's outputs of the torch ``forward_batched`` and of the numpy ``BatchedNetwork`` equal the exported
    nn.Sequential for that row's parameters (numpy's in-place activations Tanh and ReLU, torch's ELU; with and without
    the output squash), the numpy one up to float32 rounding.
    """
    policy = ParameterPolicy(gym.spaces.Box(-5.0, 5.0, (5,)), action_space, net_arch=[7, 6], activation_fn=activation_fn)
    assert policy.n_params == sum(p.numel() for p in policy.make_network().parameters())
    generator = th.Generator().manual_seed(0)
    table = th.randn((4, policy.n_params), generator=generator)
    inputs = th.randn((4, 9, 5), generator=generator)
    batched = policy.forward_batched(table, inputs)
    for g in range(4):
        with th.no_grad():
            th.testing.assert_close(batched[g], policy.make_network(table[g])(inputs[g]))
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


# --- the scheduler and the layouts ----------------------------------------------------------------------------------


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


@pytest.mark.parametrize("algo", ALGOS)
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


# --- the observation moments (normalize_observations) ---------------------------------------------------------------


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


@pytest.mark.parametrize("algo", ALGOS)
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


def test_observation_normalisation_is_off_by_default():
    assert make(VBPPE, make_vec_pendulum(16, seed=0)).policy.obs_normalizer is None
    assert make(EPHERW, make_vec_pendulum(16, seed=0), normalize_observations=True).policy.obs_normalizer is not None


# --- the jobs and the evaluator seam -----------------------------------------------------------------------------------


@pytest.mark.parametrize(("env_id", "vectorized"), [("Pendulum-v1", False), ("Pendulum-v1", True), ("CartPole-v1", False)])
def test_job_returns_do_not_depend_on_slots_or_chunks(env_id, vectorized):
    env = gym.make(env_id)
    policy = ParameterPolicy(env.observation_space, env.action_space, net_arch=[16], ensemble_size=0)
    n_candidates, n_episodes = 5, 4
    candidates = 0.5 * th.randn(n_candidates, policy.n_params, generator=th.Generator().manual_seed(0)).numpy()
    seeds = job_seeds(123, n_candidates * n_episodes)
    outcomes = []
    for n_slots, n_chunks in [(1, 1), (3, 1), (20, 1), (2, 3), (7, 4)]:
        returns, lengths = np.zeros(20), np.zeros(20, dtype=np.int64)
        for chunk in np.array_split(np.arange(20), n_chunks):
            result = run_jobs(policy, make_slots(env_id, n_slots, vectorized), candidates, chunk, n_episodes, seeds[chunk])
            returns[result.jobs], lengths[result.jobs] = result.returns, result.lengths
            assert [info["episode"]["l"] for info in result.infos] == list(result.lengths)
        outcomes.append((returns, lengths))
    for returns, lengths in outcomes[1:]:
        np.testing.assert_array_equal(returns, outcomes[0][0])
        np.testing.assert_array_equal(lengths, outcomes[0][1])
    if env_id == "CartPole-v1":
        assert len(set(outcomes[0][1])) > 1  # unequal episode lengths were scheduled


def test_job_matches_a_plain_gymnasium_episode():
    """A job is exactly one episode from reset(seed) with the candidate's network (the reference: make_network)."""
    env = gym.make("Pendulum-v1")
    policy = ParameterPolicy(env.observation_space, env.action_space, net_arch=[16], ensemble_size=0)
    theta = 0.5 * th.randn(1, policy.n_params, generator=th.Generator().manual_seed(1))
    result = run_jobs(policy, make_slots("Pendulum-v1", 1), theta.numpy(), np.array([0]), 1, np.array([77]))
    network = policy.make_network(theta[0])
    obs, _ = env.reset(seed=77)
    total, done = 0.0, False
    while not done:
        with th.no_grad():
            action = network(th.as_tensor(obs[None])).numpy()[0] * 2.0  # squashed to [-1, 1], unscaled to [-2, 2]
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        done = terminated or truncated
    assert result.returns[0] == pytest.approx(total, rel=1e-5)
    assert result.lengths[0] == 200


def test_vectorized_pendulum_slots_match_gymnasium_resets():
    slots = make_slots("Pendulum-v1", 3, vectorized=True)
    obs = slots.reset_slots(np.array([0, 2]), np.array([5, 9]))
    for row, seed in enumerate([5, 9]):
        np.testing.assert_array_equal(obs[row], gym.make("Pendulum-v1").reset(seed=seed)[0])


def test_in_process_default_is_an_evaluator_too():
    from sb3_vbppe.common.base import _IN_PROCESS

    assert isinstance(_IN_PROCESS, Evaluator) and _IN_PROCESS.needs_learner_env
    model = make(VBPPE, make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    assert model.evaluator is None
