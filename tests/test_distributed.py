"""
The Ray evaluator: the same run for any layout of workers, faults that lose nothing, and the SB3 contract (callbacks,
evaluation, TensorBoard, checkpoints, exact resumption) fed per worker batch. One Ray instance serves the whole module
(a module that starts Ray costs seconds: keep Ray tests here, the two-node cluster in tests/test_ray_cluster.py).
"""

import os
import sys

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only (see docs/guide/ray.md)

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import CheckpointCallback, ConvertCallback, StopTrainingOnMaxEpisodes
from stable_baselines3.common.env_util import make_vec_env

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.common.policies import ParameterPolicy
from sb3_vbppe.rollout import job_seeds
from sb3_vbppe.vbppe import GaussianProcess, PooledNoise

ray = pytest.importorskip("ray")  # the `ray` extra; CI installs it

from sb3_vbppe.distributed import RayEvaluator, WorkerError  # noqa: E402
from tests._helpers import (  # noqa: E402
    ITER,
    SMALL,
    assert_equal_tensors,
    assert_same_state,
    assert_unchanged,
    reward_model_state,
    search_state,
)
from tests.recorded_runs import RAY_CASES, run_ray_case  # noqa: E402
from tests.test_recorded_runs import assert_matches_recording, skip_unless_recording_machine  # noqa: E402

# The envs defined here travel to the workers by value (the workers cannot import this test module).
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


@pytest.fixture(scope="module", autouse=True)
def ray_instance():
    # Logical CPUs: more actors than cores may exist at once (they mostly wait; the module keeps 7 alive in its shared
    # evaluators, and tests start up to 3 more); 2 real cores here.
    ray.init(num_cpus=16, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def two_workers():
    evaluator = RayEvaluator("Pendulum-v1", num_workers=2, envs_per_worker=2)
    yield evaluator
    evaluator.close()


@pytest.fixture(scope="module")
def other_layouts():
    """Pendulum evaluators of other layouts, shared by the module's determinism tests (each worker costs a start)."""
    layouts = dict(
        one=RayEvaluator("Pendulum-v1", num_workers=1),
        three_chunked=RayEvaluator("Pendulum-v1", num_workers=3, envs_per_worker=1, chunks_per_worker=2),
        vectorized=RayEvaluator("Pendulum-v1", num_workers=1, envs_per_worker=16, vectorized=True),
    )
    yield layouts
    for evaluator in layouts.values():
        evaluator.close()


# --- the worker side (what needs no Ray is in tests/test_engine.py) ----------------------------------------------


def test_a_chunk_needs_only_its_own_candidates_rows():
    """The worker given only rows first..last of the table (as RayEvaluator sends them) answers as with all of them."""
    from sb3_vbppe.distributed.ray_evaluator import RolloutWorker

    env = gym.make("Pendulum-v1")
    policy = ParameterPolicy(env.observation_space, env.action_space, net_arch=[16], ensemble_size=0)
    kwargs = policy._get_constructor_parameters()
    n_episodes = 4
    candidates = 0.5 * th.randn(6, policy.n_params, generator=th.Generator().manual_seed(2)).numpy().astype(np.float32)
    seeds = job_seeds(5, 24)
    jobs = np.arange(6, 19)  # candidates 1..4, the first and last only in part
    worker = RolloutWorker("Pendulum-v1", 3, vectorized=False)
    full = worker.run(ParameterPolicy, kwargs, candidates, jobs, n_episodes, seeds[jobs])
    rows = worker.run(ParameterPolicy, kwargs, candidates[1:5], jobs, n_episodes, seeds[jobs], None, 1)
    np.testing.assert_array_equal(rows.jobs, jobs)
    np.testing.assert_array_equal(rows.returns, full.returns)
    np.testing.assert_array_equal(rows.lengths, full.lengths)


# --- the seam -------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(num_workers=0), "num_workers"),
        (dict(num_workers=1, envs_per_worker=0), "envs_per_worker"),
        (dict(num_workers=1, chunks_per_worker=0), "chunks_per_worker"),
        (dict(num_workers=1, timeout=0.0), "timeout"),
        (dict(num_workers=1, max_restarts=-1), "max_restarts"),
        (dict(num_workers=1, vectorized=True, env="CartPole-v1"), "vectorized"),
        (dict(num_workers=17), "need 17 Ray CPUs; the cluster has 16"),
    ],
)
def test_ray_evaluator_rejects_bad_arguments(kwargs, match):
    kwargs = {"env": "Pendulum-v1", **kwargs}
    with pytest.raises(ValueError, match=match):
        RayEvaluator(**kwargs)


def test_env_that_cannot_be_built_on_a_worker():
    with pytest.raises(ValueError, match="could not be built on a worker"):
        RayEvaluator("NoSuchEnv-v0", num_workers=1, timeout=60)


def test_spaces_must_match_the_learners(two_workers):
    with pytest.raises(ValueError, match="spaces"):
        VBPPE("MlpPolicy", "CartPole-v1", evaluator=two_workers, **SMALL)


# --- determinism ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_same_run_for_any_layout(algo, two_workers, other_layouts):
    reference = algo("MlpPolicy", "Pendulum-v1", evaluator=two_workers, **SMALL).learn(2 * ITER, log_interval=None)
    assert reference.num_timesteps == 2 * ITER
    for layout in ("one", "three_chunked"):
        evaluator = other_layouts[layout]
        model = algo("MlpPolicy", "Pendulum-v1", evaluator=evaluator, **SMALL).learn(2 * ITER, log_interval=None)
        assert_same_state(reference, model)
    # The numpy batch of pendulums on the workers runs the same episodes, up to the last bit of the rewards.
    evaluator = other_layouts["vectorized"]
    model = algo("MlpPolicy", "Pendulum-v1", evaluator=evaluator, **SMALL).learn(2 * ITER, log_interval=None)
    np.testing.assert_allclose(model.last_iteration.returns, reference.last_iteration.returns, rtol=1e-9)


def test_gaussian_process_mirrored_and_common_random_numbers_same_for_any_layout(two_workers, other_layouts):
    """The Gaussian process's data, mirrored pairs and shared episode seeds: one run whatever the layout."""
    options = dict(SMALL, n_eval_episodes=2, mirrored_sampling=True, common_random_numbers=True)
    steps = 3 * ITER // 2  # K = 2 of SMALL's 4: three iterations
    # A reward model holds its algorithm's state: one each.
    reference = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=two_workers, reward_model=GaussianProcess(history=2), **options)
    reference.learn(steps, log_interval=None)
    assert reference.n_iterations == 3 and reference.last_iteration.reward_fallback is None
    returns = reference.last_iteration.returns
    assert len(set(returns[:, 0])) > 1  # the candidates differ, their episodes' initial states do not
    evaluator = other_layouts["three_chunked"]
    model = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=evaluator, reward_model=GaussianProcess(history=2), **options)
    model.learn(steps, log_interval=None)
    assert_same_state(reference, model)
    assert int(model.reward_model.reward_buffer.filled) == 2
    assert_equal_tensors(reward_model_state(reference), reward_model_state(model))


def test_noise_probes_same_for_any_layout(two_workers, other_layouts):
    """The probes are rows of the iteration's request with their own seeds: one run whatever the layout."""
    options = dict(SMALL, n_eval_episodes=1, common_random_numbers=True)
    steps = 3 * (4 + 2) * 200  # three iterations of J = 4 candidates and 2 probes
    noise = dict(probes=2, pool=2, scale=0.5)
    reference = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=two_workers, reward_model=PooledNoise(**noise), **options)
    reference.learn(steps, log_interval=None)
    assert reference.n_iterations == 3 and reference.num_timesteps == steps
    assert reference.last_iteration.v_tilde[0] > 0
    evaluator = other_layouts["three_chunked"]
    model = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=evaluator, reward_model=PooledNoise(**noise), **options)
    model.learn(steps, log_interval=None)
    assert_same_state(reference, model)
    assert int(model.reward_model.noise_buffer.filled) == 2
    assert_equal_tensors(reward_model_state(reference), reward_model_state(model))


@pytest.mark.parametrize(
    ("algo", "spelling"),
    [(VBPPE, "CumulativeStepSize()"), (EPHERW, "CumulativeStepSize()"), (VBPPE, "ClipUpStep(max_speed=0.5, scale_rate=0.0)")],
)
def test_step_control_same_for_any_layout(algo, spelling, two_workers, other_layouts):
    """The step control acts on the learner after the update: its state, hence the run, is one for any layout."""
    reference = algo("MlpPolicy", "Pendulum-v1", evaluator=two_workers, step_control=spelling, **SMALL)
    reference.learn(3 * ITER, log_interval=None)
    model = algo("MlpPolicy", "Pendulum-v1", evaluator=other_layouts["three_chunked"], step_control=spelling, **SMALL)
    model.learn(3 * ITER, log_interval=None)
    assert_same_state(reference, model)
    for name, module in reference.step_control_state.items():
        for key, value in module.state_dict().items():
            assert th.equal(value, model.step_control_state[name].state_dict()[key]), (name, key)
    assert reference.last_iteration.step_diagnostics == model.last_iteration.step_diagnostics


def test_observation_normalisation_same_for_any_layout():
    """Workers return per-job observation sums: the normaliser, hence the run, is the same for any layout."""
    models = []
    for layout in [dict(num_workers=1), dict(num_workers=3, envs_per_worker=2, chunks_per_worker=2)]:
        with RayEvaluator("CartPole-v1", **layout) as evaluator:
            model = VBPPE("MlpPolicy", "CartPole-v1", evaluator=evaluator, normalize_observations=True, **SMALL)
            model.learn(1000, log_interval=None)
        models.append(model)
    assert_same_state(*models)
    a, b = models[0].policy.obs_normalizer, models[1].policy.obs_normalizer
    assert float(a.count) == models[0].num_timesteps  # every observation the network saw, once
    for key, value in a.state_dict().items():
        assert th.equal(value, b.state_dict()[key]), key
    assert not th.equal(a.mean, th.zeros_like(a.mean))


def test_variable_length_episodes_any_layout():
    models = []
    for layout in [dict(num_workers=1, envs_per_worker=1), dict(num_workers=2, envs_per_worker=3, chunks_per_worker=3)]:
        with RayEvaluator("CartPole-v1", **layout) as evaluator:
            model = EPHERW("MlpPolicy", "CartPole-v1", evaluator=evaluator, stats_window_size=10_000, **SMALL)
            model.learn(3000, log_interval=None)
        assert model.num_timesteps == sum(ep["l"] for ep in model.ep_info_buffer)
        models.append(model)
    assert_same_state(*models)
    np.testing.assert_array_equal(models[0].last_iteration.returns, models[1].last_iteration.returns)


# --- faults ---------------------------------------------------------------------------------------------------------


class DieOnceEnv(gym.Wrapper):
    """Pendulum whose worker process exits (as if killed) at the start of its 3rd episode, once: a marker file guards."""

    def __init__(self, marker):
        super().__init__(gym.make("Pendulum-v1"))
        self.marker = marker
        self.episodes = 0

    def reset(self, **kwargs):
        self.episodes += 1
        if self.episodes == 3 and not os.path.exists(self.marker):
            open(self.marker, "w").close()
            os._exit(1)
        return self.env.reset(**kwargs)


class _MakeDieOnce:
    def __init__(self, marker):
        self.marker = marker

    def __call__(self):
        return DieOnceEnv(self.marker)


def test_worker_death_mid_iteration_is_survived(tmp_path, two_workers):
    undisturbed = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=two_workers, **SMALL).learn(2 * ITER, log_interval=None)
    marker = str(tmp_path / "died")
    with RayEvaluator(_MakeDieOnce(marker), num_workers=2, envs_per_worker=1) as evaluator:
        model = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=evaluator, **SMALL).learn(2 * ITER, log_interval=None)
    assert os.path.exists(marker)  # a worker did die
    assert_same_state(undisturbed, model)
    np.testing.assert_array_equal(undisturbed.last_iteration.returns, model.last_iteration.returns)


def test_no_worker_left_raises_and_keeps_the_model(tmp_path):
    evaluator = RayEvaluator("Pendulum-v1", num_workers=1, max_restarts=0, max_task_retries=0, timeout=60)
    model = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=evaluator, **SMALL).learn(ITER, log_interval=None)
    before = search_state(model)
    for worker in evaluator.workers:
        ray.kill(worker, no_restart=True)
    with pytest.raises(WorkerError, match="workers are gone"):
        model.learn(ITER, reset_num_timesteps=False, log_interval=None)
    assert_unchanged(before, model)
    assert model.n_iterations == 1
    model.save(tmp_path / "kept.zip")  # nothing lost
    evaluator.close()


class _Sleepy(gym.Wrapper):
    def __init__(self):
        super().__init__(gym.make("Pendulum-v1"))

    def step(self, action):
        import time

        time.sleep(0.05)
        return self.env.step(action)


def test_timeout_instead_of_a_hang():
    with RayEvaluator(_Sleepy, num_workers=1, timeout=1.0) as evaluator:
        model = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=evaluator, **SMALL)
        with pytest.raises(WorkerError, match="no worker answered within timeout"):
            model.learn(ITER, log_interval=None)
        assert model.n_iterations == 0


# --- the SB3 contract under the evaluator ---------------------------------------------------------------------------


def test_callbacks_are_fed_per_batch(two_workers):
    seen = []

    def record(local_vars, _globals):
        seen.append((int(local_vars["self"].num_timesteps), int(np.sum(local_vars["dones"]))))
        return True

    model = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=two_workers, **SMALL)
    model.learn(ITER, callback=record, log_interval=None)
    assert len(seen) == 2  # one result per worker (chunks_per_worker=1)
    assert seen[-1][0] == ITER == model.num_timesteps
    assert sum(n for _, n in seen) == 16 == len(model.ep_info_buffer)

    stop = StopTrainingOnMaxEpisodes(max_episodes=20)  # stops during the second iteration
    model = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=two_workers, **SMALL)
    model.learn(10 * ITER, callback=stop, log_interval=None)
    assert model.n_iterations == 1 and model.num_timesteps == ITER + 8 * 200


def test_eval_callback_and_tensorboard_under_the_evaluator(tmp_path, two_workers):
    from stable_baselines3.common.callbacks import EvalCallback

    evaluation = EvalCallback(
        make_vec_env("Pendulum-v1", n_envs=1, seed=5), eval_freq=2, n_eval_episodes=1, log_path=str(tmp_path)
    )
    model = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=two_workers, tensorboard_log=str(tmp_path / "tb"), **SMALL)
    model.learn(2 * ITER, callback=evaluation)
    # Two batches per iteration: an evaluation at the end of each iteration, at the true step counts
    assert list(np.load(tmp_path / "evaluations.npz")["timesteps"]) == [ITER, 2 * ITER]
    assert any((tmp_path / "tb").rglob("events.out.tfevents*"))


def test_save_load_with_evaluator_and_exact_resume(tmp_path, two_workers):
    straight = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=two_workers, **SMALL).learn(3 * ITER, log_interval=None)

    model = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=two_workers, **SMALL)
    checkpoint = CheckpointCallback(save_freq=3, save_path=str(tmp_path), name_prefix="c")  # every 3rd batch
    calls = []
    model.learn(
        3 * ITER, callback=[checkpoint, ConvertCallback(lambda _l, _g: calls.append(1) or len(calls) < 4)], log_interval=None
    )
    assert model.n_iterations == 1 and model.num_timesteps == ITER + 2 * 1600  # stopped after batch 4 of 6
    path = tmp_path / f"c_{ITER + 1600}_steps.zip"
    assert path.exists()
    assert VBPPE.load(path).evaluator is None  # models hold no evaluator

    resumed = VBPPE.load(path, evaluator=two_workers)  # no env: the evaluator runs the episodes
    resumed.learn(2 * ITER, reset_num_timesteps=False, log_interval=None)
    assert_same_state(straight, resumed, repeated_steps=1600)


@pytest.mark.parametrize("task", ["Hopper-v5"])  # short episodes at first (it falls): a cheap iteration
def test_mujoco_benchmark_run_is_the_same_on_1_and_2_workers(tmp_path, task):
    """``benchmarks.mujoco --ray-workers N``'s run of VBPPE (its smoke settings): the same evaluations for N = 1, 2."""
    pytest.importorskip("mujoco")
    pytest.importorskip("rl_zoo3")
    import csv

    from benchmarks.mujoco import run_one

    threads = th.get_num_threads()  # run_one sets one torch thread (as in its own process)
    columns = {}
    try:
        for n in (1, 2):
            run_one(("vbppe", task, 0, 2000, 1000, 1, tmp_path / f"ray{n}", n, None))  # this module's Ray instance
            with open(tmp_path / f"ray{n}" / "runs" / f"vbppe_{task}_seed0.csv") as file:
                rows = list(csv.DictReader(file))
            columns[n] = [(r["timesteps"], r["eval_return"], r["eval_mean_policy"]) for r in rows]
    finally:
        th.set_num_threads(threads)
    assert len(columns[1]) >= 2 and columns[1] == columns[2]


# --- runs recorded before the engine was merged (tests/recorded_runs.py) --------------------------------------------


@pytest.mark.parametrize("name", sorted(RAY_CASES))
def test_ray_run_is_as_recorded(name):
    skip_unless_recording_machine()
    assert_matches_recording(name, run_ray_case(name))


# --- a killed learner on Ray (in process: tests/test_killed_learner.py) ---------------------------------------------


@pytest.mark.slow  # 2 subprocesses, each starting 2 Ray workers: about 40 s on 2 idle cores, minutes on busy ones
def test_a_learner_on_ray_killed_resumes_bit_for_bit(tmp_path, two_workers):
    """
    A training subprocess on this module's Ray (2 workers) is SIGKILLed and resumed, and loses nothing. One kill here
    (each child pays for its Ray workers' start); kills of resumed runs: ``tests/test_killed_learner.py`` (in process)
    and ``python -m benchmarks.chaos learner --ray`` (20 kills, ``benchmarks/results/chaos.md``).
    """
    import random

    from benchmarks.chaos import NO_STEP_LIMIT, StopAfter, kill_and_resume, same_state

    address = ray.get_runtime_context().gcs_address
    report = kill_and_resume(tmp_path, kills=1, iterations=4, ray_address=address, max_delay=0.3, rng=random.Random(2))
    assert len(report["kills"]) == 1 and report["children"] == 2
    resumed = VBPPE.load(tmp_path / "final.zip")
    straight = VBPPE("MlpPolicy", "Pendulum-v1", evaluator=two_workers, **SMALL)  # the children's layout and model
    straight.learn(NO_STEP_LIMIT, callback=StopAfter(4), log_interval=None)
    assert same_state(straight, resumed) == [] and resumed.n_iterations == 4
