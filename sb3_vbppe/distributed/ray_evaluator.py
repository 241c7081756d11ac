"""
:class:`RayEvaluator`: an iteration's episodes on Ray actors, one message each way per chunk of jobs.

Each worker is a Ray actor that builds its envs once (:func:`~sb3_vbppe.rollout.slots.make_slots`). Per iteration
the learner splits the ``J * K`` jobs into contiguous chunks (``chunks_per_worker`` per worker; 1 = one round trip per
worker per iteration) and hands a chunk to each worker, the next chunk to whichever worker answers first. A chunk
carries only the rows of the candidates ``(J, D)`` its jobs use, so each row travels once, to the worker that runs it
(not the whole table to every node), and a small chunk's rows go inline with the call instead of through Ray's object
store. A worker runs its chunk with the batched forward (:func:`~sb3_vbppe.rollout.engine.run_jobs`) and answers with
one :class:`~sb3_vbppe.rollout.engine.ChunkResult`.

Faults are Ray's business: actors are created with ``max_restarts`` and ``max_task_retries``, so a worker process
that dies mid-chunk is restarted and the chunk re-run; since every job carries its own seed, the re-run returns the
same results. A worker that cannot be restarted any more is dropped and its chunk goes to another worker; with no
worker left, or no answer within ``timeout`` seconds, :meth:`RayEvaluator.evaluate` raises :class:`WorkerError` and
the model stays as after its last completed iteration.
"""

from __future__ import annotations

import contextlib
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_vbppe.common.validation import check_int, check_real
from sb3_vbppe.rollout.engine import ChunkResult, PopulationResult, run_jobs
from sb3_vbppe.rollout.evaluator import Evaluator, PopulationRequest
from sb3_vbppe.rollout.moments import moments_from_sums
from sb3_vbppe.rollout.protocols import RolloutSink
from sb3_vbppe.rollout.slots import check_vectorized, make_slots

#: Default seconds to wait for any worker's answer before giving up (a chunk of long MuJoCo episodes takes seconds).
DEFAULT_TIMEOUT = 600.0
#: Default seconds for the workers to start (a Python process importing torch and building its envs: seconds).
DEFAULT_START_TIMEOUT = 120.0


class WorkerError(RuntimeError):
    """No worker could run the jobs (all dead beyond their restarts, the cluster gone, or no answer in time)."""


class RolloutWorker:
    """
    The Ray actor (wrapped by ``ray.remote`` in :class:`RayEvaluator`): owns ``envs_per_worker`` envs and runs chunks.

    :param env: env id or zero-argument callable returning a gymnasium ``Env``
    :param envs_per_worker: env slots
    :param vectorized: use the numpy batch implementation of ``env``
    """

    def __init__(self, env: str | Callable[[], gym.Env], envs_per_worker: int, vectorized: bool) -> None:
        th.set_num_threads(1)
        self.slots = make_slots(env, envs_per_worker, vectorized)
        self._policy_key: Any = None
        self._policy: Any = None

    def spaces(self) -> tuple[spaces.Space, spaces.Space]:
        """The worker's observation and action spaces."""
        return self.slots.observation_space, self.slots.action_space

    def node_id(self) -> str:
        """The Ray node the worker runs on."""
        import ray

        return str(ray.get_runtime_context().get_node_id())

    def run(
        self,
        policy_class: type,
        policy_kwargs: dict[str, Any],
        candidates: np.ndarray,
        jobs: np.ndarray,
        n_episodes: int,
        seeds: np.ndarray,
        normalizer_state: dict[str, Any] | None = None,
        first_candidate: int = 0,
    ) -> ChunkResult:
        """
        Run one chunk of jobs; the network is rebuilt only when its architecture changes, and its observation
        normaliser (if any) is set to the learner's frozen state of this iteration.

        :param candidates: the rows of the candidates the chunk's jobs use, starting with candidate ``first_candidate``
        :param jobs: the chunk's job indices in the iteration (job ``q``: candidate ``q // n_episodes``)
        :param first_candidate: the iteration index of ``candidates[0]``
        """
        key = (policy_class, repr(sorted(policy_kwargs.items(), key=lambda item: item[0])))
        if key != self._policy_key:
            self._policy = policy_class(**dict(policy_kwargs, ensemble_size=0))
            self._policy_key = key
        if normalizer_state is not None:
            self._policy.obs_normalizer.load_state_dict(normalizer_state)
        offset = first_candidate * n_episodes
        result = run_jobs(self._policy, self.slots, candidates, jobs - offset, n_episodes, seeds)
        result.jobs = result.jobs + offset
        return result


class RayEvaluator(Evaluator):
    """
    Evaluate the population on ``num_workers`` Ray actors (``VBPPE(..., evaluator=RayEvaluator("Hopper-v5", 8))``).

    For a given model seed the run is bit-identical for any ``num_workers``, ``envs_per_worker`` and
    ``chunks_per_worker``, and across worker restarts: job ``q`` of an iteration starts from
    ``reset(seed=env_seed + q)`` with ``env_seed`` drawn from the model's generator, and its return does not depend on
    where it ran. (The in-process engine seeds a VecEnv once per iteration instead, so the two engines give different,
    equally valid, runs.)

    Callbacks are fed once per chunk result, not per env step: ``num_timesteps`` advances by the chunk's env steps,
    ``update_locals`` gets ``dones``/``infos`` of its finished episodes, and a callback returning ``False`` stops
    training after that chunk (workers finish the chunks they hold; their results are dropped).

    :param env: a registered env id or a picklable zero-argument callable returning a gymnasium ``Env``
    :param num_workers: Ray actors, >= 1
    :param envs_per_worker: envs (slots) per actor, >= 1; they step together with one batched forward
    :param vectorized: build each worker's envs as one numpy batch (only envs in
        :data:`~sb3_vbppe.rollout.slots.VECTORIZED_SLOTS`, e.g. ``"Pendulum-v1"``)
    :param chunks_per_worker: chunks of jobs per worker per iteration, >= 1 (more: better load balancing when episode
        lengths vary, one more round trip each)
    :param address: Ray cluster address (e.g. ``"auto"``); ``None`` uses the current Ray connection or starts a local
        instance
    :param max_restarts: restarts of a dead worker process (Ray's ``max_restarts``), >= 0
    :param max_task_retries: retries of a chunk whose worker died (Ray's ``max_task_retries``), >= 0
    :param timeout: seconds to wait for any worker's answer during an iteration, > 0
    :param start_timeout: seconds to wait for the workers to start and build their envs, > 0
    :param num_cpus_per_worker: Ray CPUs reserved per actor, > 0
    :param init_kwargs: passed to ``ray.init`` when this evaluator starts Ray
    :raises ImportError: if Ray is not installed (``pip install "sb3-vbppe[ray]"``)
    :raises ValueError: on a bad argument, or if ``env`` cannot be built on a worker
    """

    def __init__(
        self,
        env: str | Callable[[], gym.Env],
        num_workers: int,
        envs_per_worker: int = 1,
        vectorized: bool = False,
        chunks_per_worker: int = 1,
        address: str | None = None,
        max_restarts: int = 3,
        max_task_retries: int = 3,
        timeout: float = DEFAULT_TIMEOUT,
        start_timeout: float = DEFAULT_START_TIMEOUT,
        num_cpus_per_worker: float = 1.0,
        init_kwargs: dict[str, Any] | None = None,
    ) -> None:
        if not (isinstance(env, str) or callable(env)):
            raise TypeError(f"env must be a registered env id or a zero-argument callable returning an Env, got {env!r}")
        self.num_workers = check_int("num_workers", num_workers, low=1)
        self.envs_per_worker = check_int("envs_per_worker", envs_per_worker, low=1)
        self.chunks_per_worker = check_int("chunks_per_worker", chunks_per_worker, low=1)
        self.max_restarts = check_int("max_restarts", max_restarts, low=0)
        self.max_task_retries = check_int("max_task_retries", max_task_retries, low=0)
        self.timeout = check_real("timeout", timeout, low=0.0, low_inclusive=False)
        self.start_timeout = check_real("start_timeout", start_timeout, low=0.0, low_inclusive=False)
        num_cpus_per_worker = check_real("num_cpus_per_worker", num_cpus_per_worker, low=0.0, low_inclusive=False)
        check_vectorized(env, vectorized)
        try:
            import ray
        except ImportError as error:  # pragma: no cover - depends on the extra
            raise ImportError('RayEvaluator needs Ray: pip install "sb3-vbppe[ray]"') from error
        self._ray = ray
        self.env = env
        self.vectorized = bool(vectorized)
        if not ray.is_initialized():
            ray.init(address=address, **(init_kwargs or {}))
        elif address is not None and init_kwargs:
            raise ValueError("Ray is already initialised here: address and init_kwargs would be ignored; pass neither")
        cluster_cpus = float(ray.cluster_resources().get("CPU", 0.0))
        if self.num_workers * num_cpus_per_worker > cluster_cpus:
            raise ValueError(
                f"num_workers={self.num_workers} workers of num_cpus_per_worker={num_cpus_per_worker} need "
                f"{self.num_workers * num_cpus_per_worker:g} Ray CPUs; the cluster has {cluster_cpus:g}"
            )
        actor = ray.remote(RolloutWorker).options(
            num_cpus=num_cpus_per_worker, max_restarts=self.max_restarts, max_task_retries=self.max_task_retries
        )
        self.workers: list[Any] = [actor.remote(env, self.envs_per_worker, self.vectorized) for _ in range(self.num_workers)]
        #: indices of the workers still usable
        self._alive = list(range(self.num_workers))
        try:
            worker_spaces = ray.get([w.spaces.remote() for w in self.workers], timeout=self.start_timeout)
        except ray.exceptions.GetTimeoutError as error:
            self.close()
            raise WorkerError(
                f"the {self.num_workers} workers did not start within start_timeout={self.start_timeout} s"
            ) from error
        except (ray.exceptions.RayActorError, ray.exceptions.RayTaskError) as error:
            self.close()
            raise ValueError(f"env {env!r} could not be built on a worker: {error}") from error
        self.observation_space, self.action_space = worker_spaces[0]
        #: timing of the last completed :meth:`evaluate`: ``wall`` seconds, per-chunk ``worker_seconds`` (the time
        #: the workers spent running episodes) and ``chunks``; wall minus the busiest worker's share is Ray's overhead
        self.last_timing: dict[str, Any] = {}

    # --- the Evaluator interface ------------------------------------------------------------------------------------

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        if observation_space != self.observation_space or action_space != self.action_space:
            raise ValueError(
                f"the workers' env {self.env!r} has spaces {self.observation_space}, {self.action_space}; the model's "
                f"are {observation_space}, {action_space}: evaluate the population on the env the model acts in"
            )

    def evaluate(self, request: PopulationRequest, sink: RolloutSink) -> PopulationResult | None:
        ray = self._ray
        start = time.perf_counter()
        worker_seconds: list[tuple[int, float]] = []
        n_candidates, n_episodes, n_jobs = request.n_candidates, request.n_episodes, request.n_jobs
        seeds = request.job_seeds()
        n_chunks = min(n_jobs, self.num_workers * self.chunks_per_worker)
        chunks = deque(np.array_split(np.arange(n_jobs), n_chunks))
        table = np.asarray(request.candidates, dtype=np.float32)
        policy = request.policy
        policy_kwargs = policy._get_constructor_parameters()
        returns = np.zeros((n_candidates, n_episodes))
        lengths = np.zeros((n_candidates, n_episodes), dtype=np.int64)
        pending: dict[Any, tuple[np.ndarray, int]] = {}
        normalizer = policy.obs_normalizer
        normalizer_state = (
            None if normalizer is None else {k: v.detach().cpu().clone() for k, v in normalizer.state_dict().items()}
        )
        job_counts, job_sums, job_squares = self._moment_arrays(n_jobs, policy.obs_dim)

        def submit(worker: int) -> None:
            if chunks:
                jobs = chunks.popleft()
                # The chunk carries only its own candidates' rows: each row travels once, to the worker that runs it.
                first, last = int(jobs[0]) // n_episodes, int(jobs[-1]) // n_episodes
                rows = table[first : last + 1]
                ref = self.workers[worker].run.remote(
                    type(policy), policy_kwargs, rows, jobs, n_episodes, seeds[jobs], normalizer_state, first
                )
                pending[ref] = (jobs, worker)

        for worker in self._alive:
            submit(worker)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=self.timeout)
            if not ready:
                raise WorkerError(
                    f"no worker answered within timeout={self.timeout} s ({len(pending)} chunks outstanding); "
                    f"the model is left as after its last completed iteration"
                )
            jobs, worker = pending.pop(ready[0])
            try:
                result: ChunkResult = ray.get(ready[0])
            except ray.exceptions.RayActorError as error:
                # Dead beyond its restarts (or its node is gone): drop it and give its chunk to another worker.
                if worker in self._alive:
                    self._alive.remove(worker)
                chunks.appendleft(jobs)
                if not self._alive:
                    raise WorkerError(
                        f"all {self.num_workers} workers are gone (last error: {error}); the model is left as after its "
                        f"last completed iteration and can be saved"
                    ) from error
                busy = {w for _, w in pending.values()}
                for other in self._alive:
                    if other not in busy:
                        submit(other)
                continue
            candidate, episode = np.divmod(result.jobs, n_episodes)
            returns[candidate, episode] = result.returns
            lengths[candidate, episode] = result.lengths
            if result.obs_sums is not None:
                counts, sums, squares = result.obs_sums
                job_counts[result.jobs], job_sums[result.jobs], job_squares[result.jobs] = counts, sums, squares
            worker_seconds.append((worker, result.seconds))
            # One batch of finished jobs is fed as collect_rollouts feeds one VecEnv step: one True per episode.
            dones = np.ones(len(result.infos), dtype=bool)
            keep_going = sink.on_steps(result.n_steps, {"dones": dones, "infos": result.infos, "n_steps": result.n_steps})
            sink.on_episodes(result.infos, dones)
            if not keep_going:
                return None
            submit(worker)
        per_worker = np.zeros(self.num_workers)
        for worker, seconds in worker_seconds:
            per_worker[worker] += seconds
        self.last_timing = dict(
            wall=time.perf_counter() - start,
            worker_seconds=[seconds for _, seconds in worker_seconds],
            busiest_worker=float(per_worker.max()),
            chunks=n_chunks,
        )
        moments = None
        if normalizer is not None:
            moments = moments_from_sums(job_counts, job_sums, job_squares, normalizer.mean_array())
        return PopulationResult(returns=returns, lengths=lengths, obs_moments=moments)

    @staticmethod
    def _moment_arrays(n_jobs: int, obs_dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-job observation sums of the whole iteration, filled in by job index as chunks come back."""
        return np.zeros(n_jobs), np.zeros((n_jobs, obs_dim)), np.zeros((n_jobs, obs_dim))

    def close(self) -> None:
        """Release the actors (Ray itself stays up)."""
        for worker in getattr(self, "workers", []):
            with contextlib.suppress(Exception):  # already gone
                self._ray.kill(worker)
        self.workers = []
        self._alive = []

    def __enter__(self) -> RayEvaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
