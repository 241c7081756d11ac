"""The SB3 contract of VBPPE and EPHERW, in the manner of SB3's own test-suite."""

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import (
    CallbackList,
    CheckpointCallback,
    ConvertCallback,
    EvalCallback,
    EveryNTimesteps,
    StopTrainingOnMaxEpisodes,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import KVWriter, Logger, configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from sb3_vbppe import EPHERW, VBPPE, MlpPolicy

ALGOS = [VBPPE, EPHERW]
SMALL = dict(population_size=4, n_eval_episodes=4, ensemble_size=3, policy_kwargs=dict(net_arch=[8]))
PENDULUM_ITER_STEPS = 4 * 4 * 200  # J * K * episode length


def make(algo, env="Pendulum-v1", **kwargs):
    params = dict(SMALL, seed=0)
    params.update(kwargs)
    return algo("MlpPolicy", env, **params)


def distribution_state(model):
    return {k: v.clone() for k, v in model.search_distribution.state_dict().items()}


def assert_same_state(a, b, repeated_steps=0):
    """Same search state; ``b``'s step counter is ahead by the steps of a repeated partial iteration."""
    for key in ("search_distribution", "policy", "rng"):
        sa, sb = a.get_parameters()[key], b.get_parameters()[key]
        assert sa.keys() == sb.keys()
        for name in sa:
            assert th.equal(sa[name], sb[name]), f"{key}.{name} differs"
    assert a.num_timesteps + repeated_steps == b.num_timesteps
    assert a.n_iterations == b.n_iterations


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("env_id", ["Pendulum-v1", "CartPole-v1"])
@pytest.mark.parametrize("n_envs", [1, 3, 16])
def test_learn(algo, env_id, n_envs):
    env = make_vec_env(env_id, n_envs=n_envs, seed=0)
    model = make(algo, env)
    model.learn(1, log_interval=None)
    assert model.n_iterations == 1
    assert model.last_iteration.returns is not None and model.last_iteration.returns.shape == (4, 4)
    assert np.all(model.last_iteration.returns != 0.0)
    assert np.isfinite(model.search_distribution.entropy_per_param())
    obs = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (n_envs, *env.action_space.shape)
    assert env.action_space.contains(action[0])


@pytest.mark.parametrize("algo", ALGOS)
def test_num_timesteps_and_episodes_match_monitor(algo):
    """n_envs divides J*K and episodes have a fixed length: no idle-slot waste, every episode counted once."""
    env = make_vec_env("Pendulum-v1", n_envs=8, seed=0)
    model = make(algo, env)
    model.learn(2 * PENDULUM_ITER_STEPS, log_interval=None)
    assert model.num_timesteps == 2 * PENDULUM_ITER_STEPS
    episodes = [info for info in model.ep_info_buffer]
    assert len(episodes) == 2 * 16
    assert all(ep["l"] == 200 for ep in episodes)
    # The returns used for fitness are the Monitor's episode returns of the last iteration.
    last = sorted(ep["r"] for ep in episodes[16:])
    np.testing.assert_allclose(sorted(model.last_iteration.returns.ravel()), last, rtol=1e-5)


def test_variable_length_episodes_use_monitor_returns():
    env = make_vec_env("CartPole-v1", n_envs=3, seed=1)
    model = make(EPHERW, env, stats_window_size=10_000)
    model.learn(1, log_interval=None)
    recorded = [ep["r"] for ep in model.ep_info_buffer]
    used = model.last_iteration.returns.ravel()
    # Every used return is one of the Monitor's episodes (idle slots may finish extra episodes, which are not used).
    for value in used:
        assert np.any(np.isclose(recorded, value))
    assert len(recorded) >= 16
    assert model.num_timesteps % 3 == 0


def test_vec_normalize_fitness_uses_raw_rewards():
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=16, seed=0), norm_reward=True, norm_obs=True)
    model = make(EPHERW, env)
    model.learn(1, log_interval=None)
    monitor_returns = [ep["r"] for ep in model.ep_info_buffer]
    assert np.mean(model._reward_estimate(model.last_iteration.returns)[0]) == pytest.approx(
        np.mean(monitor_returns), rel=1e-5
    )
    assert np.mean(monitor_returns) < -100  # raw Pendulum returns, not normalised ones


@pytest.mark.parametrize("algo", ALGOS)
def test_save_load_predict_and_continue(algo, tmp_path):
    env = make_vec_env("Pendulum-v1", n_envs=4, seed=0)
    model = make(algo, env)
    model.learn(PENDULUM_ITER_STEPS, log_interval=None)
    obs = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")

    loaded = algo.load(tmp_path / "model.zip")  # no env: predict only
    assert_same_state(model, loaded)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], action)

    loaded = algo.load(tmp_path / "model.zip", env=env)
    loaded.learn(PENDULUM_ITER_STEPS, reset_num_timesteps=False, log_interval=None)
    assert loaded.n_iterations == 2 and loaded.num_timesteps == 2 * PENDULUM_ITER_STEPS


@pytest.mark.parametrize("algo", ALGOS)
def test_exact_resume(algo, tmp_path):
    """Saved and reloaded mid-way, a run continues exactly as the uninterrupted run would."""
    straight = make(algo, make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    straight.learn(3 * PENDULUM_ITER_STEPS, log_interval=None)

    first = make(algo, make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    first.learn(PENDULUM_ITER_STEPS, log_interval=None)
    first.save(tmp_path / "half.zip")
    # A different env seed does not matter: the env is reseeded from the model's generator at each iteration.
    resumed = algo.load(tmp_path / "half.zip", env=make_vec_env("Pendulum-v1", n_envs=4, seed=123))
    resumed.learn(2 * PENDULUM_ITER_STEPS, reset_num_timesteps=False, log_interval=None)
    assert_same_state(straight, resumed)


@pytest.mark.parametrize("algo", ALGOS)
def test_checkpoint_mid_iteration_resumes_exactly(algo, tmp_path):
    straight = make(algo, make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    straight.learn(3 * PENDULUM_ITER_STEPS, log_interval=None)

    model = make(algo, make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    # 1000 VecEnv steps = 4000 transitions: inside iteration 2 (iterations are 3200 transitions long)
    checkpoint = CheckpointCallback(save_freq=1000, save_path=str(tmp_path), name_prefix="ckpt")
    model.learn(3 * PENDULUM_ITER_STEPS, callback=checkpoint, log_interval=None)
    assert_same_state(straight, model)

    resumed = algo.load(tmp_path / "ckpt_4000_steps.zip", env=make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    # The committed search state of iteration 1 with the true step count (the file's name)
    assert resumed.n_iterations == 1 and resumed.num_timesteps == 4000
    resumed.learn(2 * PENDULUM_ITER_STEPS, reset_num_timesteps=False, log_interval=None)
    assert_same_state(straight, resumed, repeated_steps=4000 - PENDULUM_ITER_STEPS)


@pytest.mark.parametrize("algo", ALGOS)
def test_seeding(algo):
    a = make(algo, seed=3).learn(PENDULUM_ITER_STEPS, log_interval=None)
    b = make(algo, seed=3).learn(PENDULUM_ITER_STEPS, log_interval=None)
    c = make(algo, seed=4).learn(PENDULUM_ITER_STEPS, log_interval=None)
    assert th.equal(a.search_distribution.mean, b.search_distribution.mean)
    assert not th.equal(a.search_distribution.mean, c.search_distribution.mean)


@pytest.mark.parametrize("stop_value", [False, np.bool_(False), th.tensor(False)])
@pytest.mark.parametrize("algo", ALGOS)
def test_callback_stops_at_first_step(algo, stop_value):
    calls = []

    def stop(_locals, _globals):
        calls.append(1)
        return stop_value

    model = make(algo)
    before = distribution_state(model)
    model.learn(10 * PENDULUM_ITER_STEPS, callback=stop, log_interval=None)
    assert len(calls) == 1
    assert model.n_iterations == 0 and model.num_timesteps == 1  # the one step taken (one env)
    for name, value in distribution_state(model).items():
        assert th.equal(value, before[name])


def test_callback_locals_and_class_callbacks(tmp_path):
    model = make(VBPPE, make_vec_env("Pendulum-v1", n_envs=2, seed=0))
    seen = {}

    def spy(_locals, _globals):
        for key in ("new_obs", "rewards", "dones", "infos"):
            seen[key] = key in _locals
        return True

    stop = StopTrainingOnMaxEpisodes(max_episodes=3)
    every = EveryNTimesteps(n_steps=500, callback=CheckpointCallback(save_freq=1, save_path=str(tmp_path)))
    model.learn(10 * PENDULUM_ITER_STEPS, callback=CallbackList([ConvertCallback(spy), stop, every]), log_interval=None)
    assert all(seen.values()) and len(seen) == 4
    assert stop.n_episodes == 3 * 2
    assert model.n_iterations == 0  # stopped during the first iteration: the model is left as it was
    assert len(list(tmp_path.glob("*.zip"))) >= 1


def test_eval_callback_timesteps_and_threshold(tmp_path):
    eval_env = make_vec_env("Pendulum-v1", n_envs=1, seed=5)
    threshold = StopTrainingOnRewardThreshold(reward_threshold=1e9)  # never reached
    eval_callback = EvalCallback(
        eval_env, n_eval_episodes=1, eval_freq=400, callback_on_new_best=threshold, log_path=str(tmp_path)
    )
    model = make(EPHERW, make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    model.learn(PENDULUM_ITER_STEPS, callback=eval_callback, log_interval=None)
    # eval_freq counts VecEnv steps: 800 steps / 400 = 2 evaluations at 1600 and 3200 transitions
    assert list(eval_callback.evaluations_timesteps) == [1600, 3200]
    assert eval_callback.best_mean_reward < 0
    assert list(np.load(tmp_path / "evaluations.npz")["timesteps"]) == [1600, 3200]

    # A reachable threshold stops training after the first evaluation, inside the first iteration.
    stop_now = EvalCallback(
        eval_env, n_eval_episodes=1, eval_freq=400, callback_on_new_best=StopTrainingOnRewardThreshold(reward_threshold=-1e9)
    )
    model.learn(10 * PENDULUM_ITER_STEPS, callback=stop_now, log_interval=None)
    assert stop_now.n_calls == 400 and model.n_iterations == 1


def test_logger_keys_and_constraints(tmp_path):
    model = make(VBPPE, make_vec_env("Pendulum-v1", n_envs=4, seed=0), alpha=1.0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(3 * PENDULUM_ITER_STEPS)
    with open(tmp_path / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 3
    expected = {
        "rollout/ep_rew_mean",
        "rollout/ep_len_mean",
        "train/iterations",
        "train/beta",
        "train/c1",
        "train/kl",
        "train/ess",
        "train/entropy_per_param",
        "train/reward_mean",
        "train/reward_var_mean",
        "time/fps",
        "time/total_timesteps",
    }
    assert expected <= set(rows[0])
    for row in rows:
        # alpha = 1: KL(w || U) <= c1 <= kl_bound by the first-order condition
        assert float(row["train/kl"]) <= 0.5 + 1e-9
        assert float(row["train/c1"]) <= 0.5
        if row["train/solve_status"] in ("kl", "ess"):
            assert float(row["train/ess"]) >= 0.5 * 4
    assert [int(r["train/iterations"]) for r in rows] == [1, 2, 3]


def test_tensorboard_run_naming(tmp_path):
    model = make(VBPPE, tensorboard_log=str(tmp_path))
    model.learn(PENDULUM_ITER_STEPS)
    model.learn(PENDULUM_ITER_STEPS, reset_num_timesteps=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["VBPPE_1"]
    model.learn(PENDULUM_ITER_STEPS)
    EPHERW("MlpPolicy", "Pendulum-v1", **SMALL, tensorboard_log=str(tmp_path)).learn(PENDULUM_ITER_STEPS)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["EPHERW_1", "VBPPE_1", "VBPPE_2"]
    assert any("events.out.tfevents" in f.name for f in (tmp_path / "VBPPE_1").iterdir())


def test_progress_bar():
    make(EPHERW).learn(PENDULUM_ITER_STEPS, progress_bar=True, log_interval=None)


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


def test_policy_save_load_and_parameters(tmp_path):
    model = make(VBPPE)
    model.learn(PENDULUM_ITER_STEPS, log_interval=None)
    obs = np.zeros((2, 3), dtype=np.float32)
    model.policy.save(str(tmp_path / "policy.pt"))
    policy = MlpPolicy.load(str(tmp_path / "policy.pt"))
    np.testing.assert_array_equal(policy.predict(obs)[0], model.predict(obs)[0])

    other = make(VBPPE, seed=9)
    other.set_parameters(model.get_parameters())
    np.testing.assert_array_equal(other.predict(obs)[0], model.predict(obs)[0])
    assert th.equal(other.search_distribution.scale, model.search_distribution.scale)


def test_set_env_and_load_overrides(tmp_path):
    model = make(VBPPE)
    model.set_env(make_vec_env("Pendulum-v1", n_envs=2, seed=0))
    assert model.n_envs == 2
    with pytest.raises(ValueError, match="n_envs"):
        model.set_env(make_vec_env("Pendulum-v1", n_envs=17))
    model.save(tmp_path / "m.zip")
    loaded = VBPPE.load(tmp_path / "m.zip", env=make_vec_env("Pendulum-v1", n_envs=2), n_eval_episodes=8, ess_fraction=1.0)
    assert loaded.n_eval_episodes == 8 and loaded.ess_bound == 4.0
    loaded.learn(1, log_interval=None)
    assert loaded.last_iteration.returns.shape == (4, 8)


def test_subproc_vec_env():
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        model = make(VBPPE, env)
        model.learn(1, log_interval=None)
        assert model.n_iterations == 1
    finally:
        env.close()


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(population_size=1), "population_size"),
        (dict(population_size=2.5), "population_size"),
        (dict(n_eval_episodes=3), "n_eval_episodes"),
        (dict(kl_bound=0.0), "kl_bound"),
        (dict(ess_fraction=0.0), "ess_fraction"),
        (dict(ess_fraction=1.5), "ess_fraction"),
        (dict(alpha=1.1), "alpha"),
        (dict(alpha="0.5"), "alpha"),
        (dict(init_std=0.0), "init_std"),
        (dict(ensemble_size=-1), "ensemble_size"),
        (dict(prior=dict(kappa0=0.0)), "kappa0"),
        (dict(prior=dict(beta0=-1.0)), "beta0"),
        (dict(prior=dict(gamma=1.0)), "prior"),
        (dict(eq6_scale="textbook"), "eq6_scale"),
        (dict(kl_bound=float("nan")), "kl_bound"),
    ],
)
def test_invalid_vbppe_arguments(kwargs, name):
    with pytest.raises((ValueError, TypeError), match=name):
        make(VBPPE, **kwargs)


def test_invalid_ephe_rw_arguments():
    with pytest.raises(ValueError, match="min_std"):
        make(EPHERW, min_std=-1.0)
    make(EPHERW, n_eval_episodes=1)  # no posterior: one episode per candidate is fine


class _SpaceEnv(gym.Env):
    def __init__(self, observation_space, action_space):
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, True, False, {}


@pytest.mark.parametrize(
    "observation_space, action_space, match",
    [
        (spaces.Box(-1, 1, (3,)), spaces.MultiDiscrete([2, 3]), "action space"),
        (spaces.Box(-1, 1, (3,)), spaces.MultiBinary(2), "action space"),
        (spaces.Box(-1, 1, (3,)), spaces.Dict({"a": spaces.Discrete(2)}), "action space"),
        (spaces.Box(-1, 1, (3,)), spaces.Box(-np.inf, np.inf, (2,)), "finite bounds"),
        (spaces.Box(0, 255, (32, 32, 3), dtype=np.uint8), spaces.Discrete(2), "image"),
        (spaces.Dict({"x": spaces.Box(-1, 1, (3,))}), spaces.Discrete(2), "Dict"),
    ],
)
def test_invalid_spaces(observation_space, action_space, match):
    with pytest.raises(ValueError, match=match):
        VBPPE("MlpPolicy", _SpaceEnv(observation_space, action_space), **SMALL)


def test_too_many_envs():
    with pytest.raises(ValueError, match="n_envs"):
        make(VBPPE, DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 17))


@pytest.mark.parametrize("activation_fn", [th.nn.Tanh, th.nn.ReLU, th.nn.ELU])
@pytest.mark.parametrize("env_id", ["Pendulum-v1", "CartPole-v1"])
def test_batched_forward_matches_torch_network(activation_fn, env_id):
    """numpy in-place activations (Tanh, ReLU), torch ones (ELU), with and without the output squash."""
    model = make(VBPPE, env_id, policy_kwargs=dict(net_arch=[5, 6], activation_fn=activation_fn))
    policy = model.policy
    assert policy.n_params == sum(p.numel() for p in policy.make_network().parameters())
    thetas = th.randn(3, policy.n_params)
    obs = th.randn(3, 4, policy.obs_dim)
    out = policy.forward_batched(thetas, obs)
    for g in range(3):
        with th.no_grad():
            th.testing.assert_close(out[g], policy.make_network(thetas[g])(obs[g]))


class _CaptureFormat(KVWriter):
    def __init__(self):
        self.records = []

    def write(self, key_values, key_excluded, step=0):
        self.records.append((step, dict(key_values)))


def test_histograms_and_log_interval():
    model = make(VBPPE)
    capture = _CaptureFormat()
    model.set_logger(Logger(folder=None, output_formats=[capture]))
    model.learn(4 * PENDULUM_ITER_STEPS, log_interval=2)
    assert [step for step, _ in capture.records] == [2 * PENDULUM_ITER_STEPS, 4 * PENDULUM_ITER_STEPS]
    values = capture.records[-1][1]
    assert values["train/iterations"] == 4
    assert tuple(values["train/param_mean"].shape) == (model.policy.n_params,)
    assert th.allclose(values["train/param_log_scale"], model.search_distribution.scale.log().float())


def test_keyboard_interrupt_mid_iteration_then_exact_resume(tmp_path):
    straight = make(VBPPE, make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    straight.learn(3 * PENDULUM_ITER_STEPS, log_interval=None)

    calls = []

    def interrupt(_locals, _globals):
        calls.append(1)
        if len(calls) == 1000:  # inside the second iteration (800 VecEnv steps per iteration)
            raise KeyboardInterrupt
        return True

    model = make(VBPPE, make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    with pytest.raises(KeyboardInterrupt):
        model.learn(3 * PENDULUM_ITER_STEPS, callback=interrupt, log_interval=None)
    assert model.n_iterations == 1 and model.num_timesteps == 4 * 1000  # every step taken, the interrupted ones too
    model.save(tmp_path / "interrupted.zip")
    resumed = VBPPE.load(tmp_path / "interrupted.zip", env=make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    resumed.learn(2 * PENDULUM_ITER_STEPS, reset_num_timesteps=False, log_interval=None)
    assert_same_state(straight, resumed, repeated_steps=4000 - PENDULUM_ITER_STEPS)
    # The interrupted model itself can also just continue.
    model.learn(2 * PENDULUM_ITER_STEPS, reset_num_timesteps=False, log_interval=None)
    assert_same_state(straight, model, repeated_steps=4000 - PENDULUM_ITER_STEPS)


def test_discrete_observations():
    model = VBPPE("MlpPolicy", gym.make("FrozenLake-v1"), **SMALL)
    assert model.policy.obs_dim == 16  # one-hot, as SB3 preprocesses Discrete observations
    model.learn(1, log_interval=None)
    assert model.predict(np.int64(3))[0].shape == ()


@pytest.mark.parametrize("n_envs", [4, 8])
def test_layout_switches_between_grouped_and_per_slot(n_envs):
    """n_envs a multiple of K with episodes of different lengths: blocks start grouped and break up as episodes end."""
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=2)
    model = make(EPHERW, env, stats_window_size=10_000)
    model.learn(1, log_interval=None)
    recorded = np.array([ep["r"] for ep in model.ep_info_buffer])
    lengths = np.array([ep["l"] for ep in model.ep_info_buffer])
    assert len(set(lengths)) > 1
    for value in model.last_iteration.returns.ravel():
        assert np.any(np.isclose(recorded, value))


@pytest.mark.parametrize("algo", ALGOS)
def test_alive_bonus_offset_scores_return_plus_offset_per_step(algo):
    """The fitness is ``return + offset * length`` (sb3-contrib ARS's ``alive_bonus_offset``); logged returns stay raw."""
    seen = []
    model = make(algo, "CartPole-v1", alive_bonus_offset=-0.75)
    original = model._reward_estimate

    def spy(fitness):
        seen.append(fitness.copy())
        return original(fitness)

    model._reward_estimate = spy
    model.learn(1, log_interval=None)
    returns = model.last_iteration.returns
    # CartPole pays 1 per step, so the raw return is the length and the fitness 0.25 per step.
    np.testing.assert_array_equal(seen[0], returns - 0.75 * returns)
    assert np.all(seen[0] == 0.25 * returns)
    episode_returns = [info["r"] for info in model.ep_info_buffer]
    assert sorted(episode_returns) == sorted(returns.ravel().tolist())  # the logs see raw returns
    # The offset is saved and loaded with the model.
    assert type(model).load(_saved(model)).alive_bonus_offset == -0.75


def _saved(model):
    import io

    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    return buffer


def test_an_evaluator_of_the_0_2_0_interface_still_works_with_a_warning():
    """evaluate(algo, candidates, n_episodes, callback, env_seed) with the 0.2.0 helpers: the same run as in-process."""
    import warnings

    from sb3_vbppe.common.evaluation import report_finished_episodes
    from sb3_vbppe.envs import make_vec_pendulum
    from sb3_vbppe.rollout import Evaluator, PopulationResult

    class OldStyle(Evaluator):
        def __init__(self, env):
            self.env = env

        def evaluate(self, algo, candidates, n_episodes, callback, env_seed):
            from sb3_vbppe.common.rollout import evaluate_population

            return evaluate_population(algo, self.env, candidates, n_episodes, callback, env_seed)

    class CountsOnly(Evaluator):
        def evaluate(self, algo, candidates, n_episodes, callback, env_seed):
            infos = [{"episode": {"r": -1.0, "l": 2, "t": 0.0}}] * (candidates.shape[0] * n_episodes)
            assert report_finished_episodes(algo, callback, 2 * len(infos), infos)
            shape = (candidates.shape[0], n_episodes)
            return PopulationResult(-np.ones(shape), np.full(shape, 2))

    reference = VBPPE("MlpPolicy", make_vec_pendulum(16), seed=0, **SMALL).learn(2 * 3200, log_interval=None)
    with pytest.warns(DeprecationWarning, match="0.2.0 signature"):
        old = VBPPE("MlpPolicy", make_vec_pendulum(16), seed=0, evaluator=OldStyle(make_vec_pendulum(16)), **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        old.learn(2 * 3200, log_interval=None)
        counted = VBPPE("MlpPolicy", "Pendulum-v1", seed=0, evaluator=CountsOnly(), **SMALL).learn(64, log_interval=None)
    for key, value in reference.search_distribution.state_dict().items():
        assert th.equal(value, old.search_distribution.state_dict()[key]), key
    assert old.num_timesteps == reference.num_timesteps
    assert counted.num_timesteps == 64 and counted.n_iterations == 2 and len(counted.ep_info_buffer) == 32
