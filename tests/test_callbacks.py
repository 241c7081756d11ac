"""
Callbacks: SB3's function and class callbacks (their locals, stopping, evaluation, checkpoints) and this package's
public iteration record (``n_iterations``, ``last_iteration``) with the ``on_iteration_end`` hook.
"""

import dataclasses

import numpy as np
import pytest
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    ConvertCallback,
    EvalCallback,
    EveryNTimesteps,
    StopTrainingOnMaxEpisodes,
    StopTrainingOnRewardThreshold,
)

from sb3_vbppe import EPHERW, VBPPE, IterationCallback, IterationRecord
from sb3_vbppe.envs import make_vec_pendulum
from tests._helpers import ALGOS, ITER, SMALL, make, monitor_steps, pendulums

# --- SB3's callbacks ------------------------------------------------------------------------------------------------


def test_callback_locals_and_class_callbacks(tmp_path):
    model = make(VBPPE, pendulums(2))
    seen = {}

    def spy(_locals, _globals):
        for key in ("new_obs", "rewards", "dones", "infos"):
            seen[key] = key in _locals
        return True

    stop = StopTrainingOnMaxEpisodes(max_episodes=3)
    every = EveryNTimesteps(n_steps=500, callback=CheckpointCallback(save_freq=1, save_path=str(tmp_path)))
    model.learn(10 * ITER, callback=CallbackList([ConvertCallback(spy), stop, every]), log_interval=None)
    assert all(seen.values()) and len(seen) == 4
    assert stop.n_episodes == 3 * 2
    assert model.n_iterations == 0  # stopped during the first iteration: the model is left as it was
    assert len(list(tmp_path.glob("*.zip"))) >= 1


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("n_envs", [1, 3, 8])
def test_stop_on_max_episodes_agrees_with_monitor(algo, n_envs):
    # CartPole: episodes of different lengths, so the stop falls at an arbitrary step of an iteration.
    env = pendulums(n_envs, seed=3, env_id="CartPole-v1")
    model = make(algo, env)
    # SB3 counts max_episodes per env: 5 * n_envs episodes in all, 16 per iteration (idle slots may finish more)
    model.learn(10**6, callback=StopTrainingOnMaxEpisodes(max_episodes=5), log_interval=None)
    assert model.num_timesteps == monitor_steps(env)
    episodes = sum(len(lengths) for lengths in env.env_method("get_episode_lengths"))
    assert 5 * n_envs <= episodes < 6 * n_envs  # several envs can finish at the step that stops training
    # The finished episodes' steps plus the unfinished ones' add up to the counter.
    finished = sum(sum(lengths) for lengths in env.env_method("get_episode_lengths"))
    assert finished <= model.num_timesteps < finished + n_envs * 500


@pytest.mark.parametrize("algo", ALGOS)
def test_eval_callback_timesteps_and_reward_threshold(algo, tmp_path):
    eval_env = pendulums(1, seed=5)
    env = pendulums(4)
    never = StopTrainingOnRewardThreshold(reward_threshold=1e9)
    evaluation = EvalCallback(eval_env, n_eval_episodes=1, eval_freq=400, callback_on_new_best=never, log_path=str(tmp_path))
    model = make(algo, env)
    model.learn(ITER, callback=evaluation, log_interval=None)
    # eval_freq counts VecEnv steps: 800 steps / 400 = 2 evaluations at 1600 and 3200 transitions
    assert list(evaluation.evaluations_timesteps) == [1600, 3200]
    assert evaluation.best_mean_reward < 0
    assert list(np.load(tmp_path / "evaluations.npz")["timesteps"]) == [1600, 3200]

    # A reachable threshold stops training at the first evaluation, inside the first iteration of this learn call.
    met = StopTrainingOnRewardThreshold(reward_threshold=-1e9, verbose=0)
    stop_now = EvalCallback(
        eval_env, n_eval_episodes=1, eval_freq=400, callback_on_new_best=met, log_path=str(tmp_path / "stopped")
    )
    model.learn(10 * ITER, callback=stop_now, log_interval=None)
    assert stop_now.n_calls == 400 and model.n_iterations == 1
    assert model.num_timesteps == 4 * 400 and monitor_steps(env) == ITER + 4 * 400
    assert list(np.load(tmp_path / "stopped" / "evaluations.npz")["timesteps"]) == [1600]


# --- the iteration record and on_iteration_end ----------------------------------------------------------------------


class Records(IterationCallback):
    """Keeps every iteration's record and the step counter at each on_iteration_end; stops after ``stop_after``."""

    def __init__(self, stop_after: int | None = None) -> None:
        super().__init__()
        self.records: list[IterationRecord] = []
        self.stop_after = stop_after

    def _on_iteration_end(self) -> bool:
        record = self.model.last_iteration
        assert record is not None and record.num_timesteps == self.model.num_timesteps
        self.records.append(record)
        return self.stop_after is None or len(self.records) < self.stop_after


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_record_of_each_iteration(algo):
    model = algo("MlpPolicy", make_vec_pendulum(16), **SMALL)
    assert model.n_iterations == 0 and model.last_iteration is None
    callback = Records()
    model.learn(3 * ITER, callback=callback, log_interval=None)
    assert model.n_iterations == 3 and [r.iteration for r in callback.records] == [1, 2, 3]
    assert callback.records[-1] is model.last_iteration  # the last iteration is reported too
    record = model.last_iteration
    assert record.returns.shape == record.lengths.shape == (4, 4) and np.all(record.lengths == 200)
    assert record.r_tilde.shape == record.v_tilde.shape == (4,)
    # Without replicates' noise the posterior mean of the mean return lies within the returns' range.
    assert np.all(record.r_tilde <= record.returns.max(axis=1) + 1e-9)
    assert np.all(record.r_tilde >= record.returns.min(axis=1) - 1e-9)
    assert record.solution.weights.sum() == pytest.approx(1.0)
    assert (record.beta, record.c1, record.kl, record.ess, record.status) == (
        record.solution.beta,
        record.solution.c1,
        record.solution.kl,
        record.solution.ess,
        record.solution.status,
    )
    assert 1.0 <= record.ess <= 4.0 and record.n_reused == 0
    assert record.rollout_seconds > 0.0 and record.update_seconds > 0.0
    # The episode statistics are those of the same episodes.
    np.testing.assert_allclose(sorted(record.returns.ravel()), sorted(ep["r"] for ep in list(model.ep_info_buffer)[-16:]))


def test_record_is_frozen_and_read_only():
    model = VBPPE("MlpPolicy", make_vec_pendulum(16), **SMALL).learn(ITER, log_interval=None)
    record = model.last_iteration
    with pytest.raises(dataclasses.FrozenInstanceError):
        record.iteration = 5  # type: ignore[misc]
    for array in (record.returns, record.lengths, record.r_tilde, record.v_tilde):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 0


def test_returning_false_stops_after_the_iteration_and_keeps_it():
    model = VBPPE("MlpPolicy", make_vec_pendulum(16), **SMALL)
    callback = Records(stop_after=2)
    model.learn(10 * ITER, callback=callback, log_interval=None)
    assert model.n_iterations == 2 and model.num_timesteps == 2 * ITER and len(callback.records) == 2


def test_in_a_callback_list_with_sb3_callbacks(tmp_path):
    """Nested CallbackLists reach every IterationCallback; SB3's own callbacks run as before beside them."""
    first, second = Records(), Records()
    checkpoints = CheckpointCallback(save_freq=ITER // 16, save_path=str(tmp_path), name_prefix="m")
    callback = CallbackList([first, CallbackList([checkpoints, second])])
    model = VBPPE("MlpPolicy", make_vec_pendulum(16), **SMALL).learn(2 * ITER, callback=callback, log_interval=None)
    assert [r.iteration for r in first.records] == [r.iteration for r in second.records] == [1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"m_{ITER}_steps.zip", f"m_{2 * ITER}_steps.zip"]
    assert first.records[-1] is model.last_iteration


def test_a_stopped_iteration_is_not_reported_and_not_recorded():
    """StopTrainingOnMaxEpisodes stops inside iteration 2: the record stays iteration 1's, no hook call for 2."""
    records = Records()
    stop = StopTrainingOnMaxEpisodes(max_episodes=2)  # x 16 envs: 32 episodes, the last step of iteration 2
    model = VBPPE("MlpPolicy", make_vec_pendulum(16), **SMALL).learn(5 * ITER, callback=[records, stop], log_interval=None)
    assert model.n_iterations == 1 and [r.iteration for r in records.records] == [1]
    assert model.last_iteration is records.records[0] and model.num_timesteps == 2 * ITER


def test_plain_callbacks_never_see_the_hook():
    class Counting(BaseCallback):
        def _on_step(self) -> bool:
            return True

    callback = Counting()
    VBPPE("MlpPolicy", make_vec_pendulum(16), **SMALL).learn(ITER, callback=callback, log_interval=None)
    assert callback.n_calls == 200 and not hasattr(callback, "on_iteration_end")


def test_record_is_saved_and_loaded(tmp_path):
    model = VBPPE("MlpPolicy", make_vec_pendulum(16), **SMALL).learn(2 * ITER, log_interval=None)
    model.save(tmp_path / "model.zip")
    loaded = VBPPE.load(tmp_path / "model.zip", env=make_vec_pendulum(16))
    assert loaded.n_iterations == 2
    for name in ("returns", "lengths", "r_tilde", "v_tilde"):
        np.testing.assert_array_equal(getattr(loaded.last_iteration, name), getattr(model.last_iteration, name))
    assert loaded.last_iteration.solution.beta == model.last_iteration.solution.beta


def test_the_documented_iteration_callback_example(capsys):
    """The PrintEss class of ``examples/iteration_callback.py`` (the quick start shows it): it prints each iteration and
    stops at a population mean of -200."""
    import re

    source = (__import__("pathlib").Path(__file__).resolve().parents[1] / "examples" / "iteration_callback.py").read_text()
    example = re.search(r"^(class PrintEss\(IterationCallback\):\n.+?)\n\n\n", source, re.S | re.M)
    assert example is not None
    namespace: dict = {}
    exec("from sb3_vbppe import IterationCallback\n" + example.group(1), namespace)
    callback = namespace["PrintEss"]()
    model = VBPPE("MlpPolicy", make_vec_pendulum(16), **SMALL).learn(3 * ITER, callback=callback, log_interval=None)
    lines = capsys.readouterr().out.splitlines()
    assert [int(line.split()[0]) for line in lines] == list(range(1, model.n_iterations + 1))
    assert model.n_iterations == 3 or model.last_iteration.returns.mean() >= -200
