"""
Persistence: ``save`` / ``load`` (files and file objects, with or without an env, with overrides), checkpoints, and
exact resumption: saved and reloaded, even inside an iteration (stopped by a callback, interrupted by Ctrl-C or
checkpointed), a run continues bit for bit as the uninterrupted run would, repeating the partial iteration.
"""

import io

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_vbppe import EPHERW, VBPPE, MlpPolicy
from sb3_vbppe.envs import make_vec_pendulum
from tests._helpers import ALGOS, ITER, assert_same_state, make, monitor_steps, pendulums

# --- exact resumption -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("algo", "env", "kwargs"),
    [
        (VBPPE, "pendulums-4", {}),
        (EPHERW, "pendulums-4", {}),
        (VBPPE, "vec-pendulum-16", dict(normalize_observations=True)),  # the normaliser's statistics are saved too
    ],
    ids=["VBPPE", "EPHERW", "VBPPE-normalised"],
)
def test_save_load_predict_and_resume_exactly(algo, env, kwargs, tmp_path, reference_run):
    """Saved after an iteration: the same state and actions without an env; resumed, the uninterrupted run exactly."""
    straight = reference_run(algo, env, **kwargs)

    def new_env(seed=0):
        return pendulums(4, seed) if env == "pendulums-4" else make_vec_pendulum(16, seed=seed)

    model = make(algo, new_env(), **kwargs)
    model.learn(ITER, log_interval=None)
    obs = new_env(5).reset()
    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")

    loaded = algo.load(tmp_path / "model.zip")  # no env: predict only
    assert_same_state(model, loaded)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], action)

    # A different env seed does not matter: the env is reseeded from the model's generator at each iteration.
    resumed = algo.load(tmp_path / "model.zip", env=new_env(seed=123))
    resumed.learn(2 * ITER, reset_num_timesteps=False, log_interval=None)
    assert_same_state(straight, resumed)
    assert resumed.n_iterations == 3 and resumed.num_timesteps == 3 * ITER


STOP_AT = 1000  # VecEnv steps of 4 envs: 4000 steps, inside iteration 2 (800 VecEnv steps per iteration)


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("how", ["callback_returns_false", "keyboard_interrupt"])
def test_stopped_inside_an_iteration_then_resumed_exactly(algo, how, tmp_path, reference_run):
    """
    Every step taken counts, the stopped iteration's too; the search state is the last completed iteration's. Saved and
    loaded, or simply learning on, the model repeats the partial iteration exactly (counting its steps again).
    """
    straight = reference_run(algo)
    calls = []

    def stop(_locals, _globals):
        calls.append(1)
        if len(calls) == STOP_AT:
            if how == "keyboard_interrupt":
                raise KeyboardInterrupt
            return False
        return True

    env = pendulums(4)
    model = make(algo, env)
    if how == "keyboard_interrupt":
        with pytest.raises(KeyboardInterrupt):
            model.learn(3 * ITER, callback=stop, log_interval=None)
    else:
        model.learn(3 * ITER, callback=stop, log_interval=None)
    assert len(calls) == STOP_AT
    assert model.n_iterations == 1 and model.num_timesteps == 4 * STOP_AT == monitor_steps(env)
    model.save(tmp_path / "stopped.zip")
    resumed = algo.load(tmp_path / "stopped.zip", env=pendulums(4))
    assert resumed.n_iterations == 1 and resumed.num_timesteps == 4 * STOP_AT
    resumed.learn(2 * ITER, reset_num_timesteps=False, log_interval=None)
    assert_same_state(straight, resumed, repeated_steps=4 * STOP_AT - ITER)
    # The stopped model itself can also just continue.
    model.learn(2 * ITER, reset_num_timesteps=False, log_interval=None)
    assert_same_state(straight, model, repeated_steps=4 * STOP_AT - ITER)


@pytest.mark.parametrize("algo", ALGOS)
def test_checkpoints_inside_iterations_name_the_saved_counter_and_resume_exactly(algo, tmp_path, reference_run):
    straight = reference_run(algo)
    env = pendulums(4)
    model = make(algo, env)
    # Every 375 VecEnv steps of 4 envs (1500 steps); iterations are 3200 steps long.
    checkpoints = CheckpointCallback(save_freq=375, save_path=str(tmp_path), name_prefix="c")
    model.learn(3 * ITER, callback=checkpoints, log_interval=None)
    assert_same_state(straight, model)  # saving changes nothing
    assert monitor_steps(env) == 3 * ITER
    files = sorted(tmp_path.glob("c_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
    assert [int(p.stem.split("_")[1]) for p in files] == [1500, 3000, 4500, 6000, 7500, 9000]
    for path in files:
        loaded = algo.load(path)
        assert loaded.num_timesteps == int(path.stem.split("_")[1])  # the true step count (the file's name)
        assert loaded.n_iterations == loaded.num_timesteps // ITER  # the committed search state

    # 4500 steps: 1300 into iteration 2. Learning on repeats that iteration exactly, counting its steps again.
    resumed = algo.load(tmp_path / "c_4500_steps.zip", env=pendulums(4))
    resumed.learn(2 * ITER, reset_num_timesteps=False, log_interval=None)
    assert_same_state(straight, resumed, repeated_steps=4500 - ITER)


def test_vec_normalize_saved_and_restored_the_sb3_way(tmp_path):
    def make_env():
        return VecNormalize(make_vec_env("Pendulum-v1", n_envs=4, seed=0))

    straight_env = make_env()
    straight = make(VBPPE, straight_env).learn(2 * ITER, log_interval=None)

    env = make_env()
    model = make(VBPPE, env).learn(ITER, log_interval=None)
    model.save(tmp_path / "model.zip")
    env.save(str(tmp_path / "vec_normalize.pkl"))
    restored_env = VecNormalize.load(str(tmp_path / "vec_normalize.pkl"), make_vec_env("Pendulum-v1", n_envs=4, seed=0))
    resumed = VBPPE.load(tmp_path / "model.zip", env=restored_env)
    resumed.learn(ITER, reset_num_timesteps=False, log_interval=None)
    assert_same_state(straight, resumed)
    np.testing.assert_array_equal(straight_env.obs_rms.mean, restored_env.obs_rms.mean)


def test_reuse_buffer_saved_and_resumed_exactly(tmp_path):
    """Importance-sampled reuse (the linear policy, where reuse engages): the buffer is saved; its size is fixed."""

    def reusing():
        env = make_vec_pendulum(64, seed=0)
        return VBPPE("LinearPolicy", env, population_size=16, n_eval_episodes=4, seed=0, reuse_iterations=2)

    iteration = 16 * 4 * 200
    straight = reusing().learn(5 * iteration, log_interval=None)
    first = reusing().learn(3 * iteration, log_interval=None)
    first.save(tmp_path / "model")
    loaded = VBPPE.load(tmp_path / "model", env=make_vec_pendulum(64, seed=0))
    assert loaded.reuse_iterations == 2 and loaded.reuse_buffer is not None
    for key, value in first.reuse_buffer.state_dict().items():
        assert th.equal(value, loaded.reuse_buffer.state_dict()[key])
    loaded.learn(2 * iteration, log_interval=None, reset_num_timesteps=False)
    assert_same_state(straight, loaded)
    for key, value in straight.reuse_buffer.state_dict().items():
        assert th.equal(value, loaded.reuse_buffer.state_dict()[key]), key
    with pytest.raises(ValueError, match="reuse_iterations cannot change"):
        VBPPE.load(tmp_path / "model", reuse_iterations=1)


# --- what load takes and what it refuses ---------------------------------------------------------------------------


def test_load_with_device_auto_and_another_ensemble_size(tmp_path):
    model = make(VBPPE, pendulums(4)).learn(ITER, log_interval=None)
    model.save(tmp_path / "m.zip")
    obs = np.zeros((2, 3), dtype=np.float32)
    loaded = VBPPE.load(tmp_path / "m.zip", device="auto")
    np.testing.assert_array_equal(loaded.predict(obs)[0], model.predict(obs)[0])

    bigger = VBPPE.load(tmp_path / "m.zip", env=pendulums(4), ensemble_size=7)
    assert bigger.ensemble_size == 7 and bigger.policy.ensemble.shape == (7, model.policy.n_params)
    assert bigger.predict(obs)[0].shape == (2, 1)
    mean_only = VBPPE.load(tmp_path / "m.zip", ensemble_size=0)
    th.testing.assert_close(mean_only.policy.mean_params, model.policy.mean_params)
    # Changing the acting ensemble does not change training.
    model.learn(ITER, reset_num_timesteps=False, log_interval=None)
    bigger.learn(ITER, reset_num_timesteps=False, log_interval=None)
    assert th.equal(model.search_distribution.scale, bigger.search_distribution.scale)
    bigger.save(tmp_path / "bigger.zip")
    assert VBPPE.load(tmp_path / "bigger.zip").policy.ensemble.shape[0] == 7


def test_set_env_and_load_overrides(tmp_path):
    model = make(VBPPE)
    model.set_env(pendulums(2))
    assert model.n_envs == 2
    with pytest.raises(ValueError, match="n_envs"):
        model.set_env(make_vec_env("Pendulum-v1", n_envs=17))
    model.save(tmp_path / "m.zip")
    loaded = VBPPE.load(tmp_path / "m.zip", env=make_vec_env("Pendulum-v1", n_envs=2), n_eval_episodes=8, ess_fraction=1.0)
    assert loaded.n_eval_episodes == 8 and loaded.ess_bound == 4.0
    loaded.learn(1, log_interval=None)
    assert loaded.last_iteration.returns.shape == (4, 8)


def test_policy_save_load_and_parameters(tmp_path):
    model = make(VBPPE)
    model.learn(ITER, log_interval=None)
    obs = np.zeros((2, 3), dtype=np.float32)
    model.policy.save(str(tmp_path / "policy.pt"))
    policy = MlpPolicy.load(str(tmp_path / "policy.pt"))
    np.testing.assert_array_equal(policy.predict(obs)[0], model.predict(obs)[0])

    other = make(VBPPE, seed=9)
    other.set_parameters(model.get_parameters())
    np.testing.assert_array_equal(other.predict(obs)[0], model.predict(obs)[0])
    assert th.equal(other.search_distribution.scale, model.search_distribution.scale)


def test_load_from_file_object():
    model = make(VBPPE)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    loaded = VBPPE.load(buffer)
    assert th.equal(loaded.policy.ensemble, model.policy.ensemble)


def test_learn_without_env_says_so(tmp_path):
    make(VBPPE).save(tmp_path / "m.zip")
    model = VBPPE.load(tmp_path / "m.zip")
    with pytest.raises(ValueError, match="no env to learn from"):
        model.learn(100)
