"""
The rollout engine: run a population's episodes and return each one's raw, undiscounted return and length.

A **job** is one episode of one candidate: job ``q`` is episode ``q % K`` of candidate ``q // K``. The
:class:`~sb3_vbppe.rollout.scheduler.EpisodeScheduler` hands jobs to env slots as they free up, and every step makes
**one** batched forward in which each slot uses its own candidate's weights (:mod:`sb3_vbppe.rollout.layout`). Two
drivers, one per way of seeding:

* :func:`run_vec_env` (in process) runs all ``J * K`` jobs on a VecEnv with ``1 <= n_envs <= J * K``, seeded once per
  iteration with the iteration's env seed, and reports every VecEnv step to a
  :class:`~sb3_vbppe.rollout.protocols.RolloutSink` as SB3's ``collect_rollouts`` does: ``num_timesteps += n_envs``,
  ``update_locals(locals())``, ``on_step()`` (stop at once on ``False``), then the finished episodes' infos.
* :func:`run_jobs` (a Ray worker) runs a chunk of jobs on its own env slots, each job from
  ``reset(seed=job_seeds(env_seed, J * K)[q])``, so a job's return depends only on its candidate, its seed and the
  env, bit for bit, wherever it runs.

Fitness is the raw episode return: under ``VecNormalize`` the original rewards, never normalised ones.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_vbppe.rollout.layout import JobLayout, VecEnvLayout
from sb3_vbppe.rollout.moments import ObservationMoments, RolloutInputs
from sb3_vbppe.rollout.protocols import RolloutPolicy, RolloutSink
from sb3_vbppe.rollout.scheduler import EpisodeScheduler
from sb3_vbppe.rollout.slots import Slots

#: Job seeds are taken modulo this (gymnasium accepts any seed >= 0; 2**31 keeps them valid for every VecEnv too).
JOB_SEED_MODULUS = 2**31


@dataclass
class PopulationResult:
    """What one evaluation of the population produced, whatever produced it."""

    #: raw, undiscounted episode returns ``(J, K)`` (float64)
    returns: np.ndarray
    #: episode lengths ``(J, K)``
    lengths: np.ndarray
    #: moments of all observations the network saw (with observation normalisation; else ``None``)
    obs_moments: ObservationMoments | None = None


def job_seeds(
    env_seed: int, n_jobs: int, common_episodes: int | None = None, state_offsets: np.ndarray | None = None
) -> np.ndarray:
    """
    The reset seed of every job of an iteration: ``(env_seed + q) mod 2**31`` for job ``q``, as SB3's VecEnvs seed env
    ``i`` with ``seed + i``. The iteration's ``env_seed`` is drawn from the model's generator, so the seeds are too.

    With common random numbers (``common_episodes=K``) every candidate gets the same ``K`` seeds: job ``q`` (episode
    ``q % K``) starts from ``(env_seed + q % K) mod 2**31``. ``state_offsets`` (one per candidate, common random
    numbers only) shifts a candidate's ``K`` seeds: candidates with offset ``K`` start from a second set of ``K``
    shared states, ``env_seed + K + q % K`` (VBPPE's noise probes).
    """
    jobs = np.arange(n_jobs, dtype=np.int64)
    if common_episodes is not None:
        episodes = int(common_episodes)
        jobs %= episodes
        if state_offsets is not None:
            offsets = np.asarray(state_offsets, dtype=np.int64)
            if offsets.shape != (n_jobs // episodes,):
                raise ValueError(
                    f"state_offsets must have one entry per candidate ({n_jobs // episodes}), got {offsets.shape}"
                )
            jobs += np.repeat(offsets, episodes)
    elif state_offsets is not None:
        raise ValueError("state_offsets apply to common random numbers only (common_episodes=K)")
    return (int(env_seed) + jobs) % JOB_SEED_MODULUS


def seed_each_env(env: VecEnv, seeds: np.ndarray) -> None:
    """
    Seed the next ``reset`` of ``env`` env by env (through any ``VecEnvWrapper``): SB3's VecEnvs take per-env seeds in
    their ``_seeds`` (what ``VecEnv.seed`` sets), :class:`~sb3_vbppe.envs.VecPendulum` by ``seed_each``.

    :raises ValueError: for a VecEnv that takes neither
    """
    inner = env
    while hasattr(inner, "venv"):
        inner = inner.venv
    if hasattr(inner, "seed_each"):
        inner.seed_each(seeds)
    elif isinstance(getattr(inner, "_seeds", None), list) and len(inner._seeds) == len(seeds):
        inner._seeds = [int(seed) for seed in seeds]
    else:
        raise ValueError(f"common_random_numbers cannot seed the envs of {type(inner).__name__} one by one")


def run_vec_env(
    policy: RolloutPolicy,
    env: VecEnv,
    candidates: np.ndarray,
    n_episodes: int,
    env_seed: int,
    sink: RolloutSink,
    common_random_numbers: bool = False,
    state_offsets: np.ndarray | None = None,
) -> PopulationResult | None:
    """
    Run ``K = n_episodes`` complete episodes, each from a reset, with each of the ``J`` candidates on ``env``.

    The VecEnv is seeded with ``env_seed`` and reset first, so the iteration is reproducible from the algorithm's own
    generator. With ``common_random_numbers`` (which needs ``n_envs = J * K``: every episode starts at that reset) env
    ``i`` runs job ``i`` from seed ``env_seed + i % K``, so all candidates meet the same ``K`` initial states.

    :param policy: the network
    :param env: the training VecEnv, ``1 <= n_envs <= J * K``
    :param candidates: parameter vectors ``(J, D)``, float32
    :param n_episodes: ``K``
    :param env_seed: seed for the VecEnv's next reset
    :param sink: fed at every VecEnv step
    :param common_random_numbers: all candidates share the ``K`` initial-state seeds
    :param state_offsets: with ``common_random_numbers``, per candidate, the shift of its ``K`` seeds
        (:func:`job_seeds`)
    :return: the returns, lengths and observation moments, or ``None`` if the sink's callback stopped training
    """
    n_candidates = candidates.shape[0]
    n_envs = env.num_envs
    n_jobs = n_candidates * n_episodes
    if not 1 <= n_envs <= n_jobs:
        raise ValueError(f"n_envs must be in [1, J*K] = [1, {n_jobs}], got {n_envs}")
    scheduler = EpisodeScheduler(n_jobs, n_envs)
    layout = VecEnvLayout(policy, candidates, n_episodes, np.arange(n_envs) // n_episodes)
    inputs = RolloutInputs(policy, n_jobs)
    vec_normalize = unwrap_vec_normalize(env)

    env.seed(env_seed)
    if common_random_numbers:
        if n_envs != n_jobs:
            raise ValueError(
                f"common_random_numbers in process needs n_envs = J*K = {n_jobs} (every episode from the iteration's "
                f"seeded reset), got n_envs={n_envs}; or use an evaluator that seeds each job (RayEvaluator)"
            )
        seed_each_env(env, job_seeds(env_seed, n_jobs, n_episodes, state_offsets))
    elif state_offsets is not None:
        raise ValueError("state_offsets apply to common random numbers only")
    obs = env.reset()
    while not scheduler.finished:
        actions = policy.to_env_actions(layout.forward(inputs(obs, scheduler.slot_task)))  # type: ignore[arg-type]

        new_obs, rewards, dones, infos = env.step(actions)
        if not sink.on_steps(n_envs, locals()):
            return None
        # Episode statistics only appear in the infos of finished episodes: pass just those (O(1) per step).
        if dones.any():
            ended = np.flatnonzero(dones)
            sink.on_episodes([infos[i] for i in ended], dones[ended])

        raw_rewards = rewards if vec_normalize is None else vec_normalize.get_original_reward()
        handover = scheduler.step(np.asarray(raw_rewards, dtype=np.float64), np.asarray(dones, dtype=bool))
        if handover.started.size:
            layout.assign(handover.started, handover.started_tasks // n_episodes)
        obs = new_obs
    moments = None if inputs.moments is None else inputs.moments.moments()
    shape = (n_candidates, n_episodes)
    return PopulationResult(scheduler.returns.reshape(shape), scheduler.lengths.reshape(shape), moments)


@dataclass
class ChunkResult:
    """One worker's answer for one chunk of jobs: everything in one message."""

    #: the job indices (``q = candidate * K + episode``) in the order of the arrays below
    jobs: np.ndarray
    #: raw episode returns (float64)
    returns: np.ndarray
    #: episode lengths
    lengths: np.ndarray
    #: per job, Monitor-style ``{"episode": {"r", "l", "t"}}`` plus the last step's info
    infos: list[dict[str, Any]] = field(default_factory=list)
    #: wall-clock seconds the worker spent on the chunk (for the scaling benchmark)
    seconds: float = 0.0
    #: with observation normalisation: per job, the count, sum and sum of squares of its observations around the
    #: frozen mean (``(n,)``, ``(n, d)``, ``(n, d)``), in the order of ``jobs``
    obs_sums: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def n_steps(self) -> int:
        """Env steps taken for the chunk's episodes."""
        return int(self.lengths.sum())


def run_jobs(
    policy: RolloutPolicy,
    slots: Slots,
    candidates: np.ndarray,
    jobs: np.ndarray,
    n_episodes: int,
    seeds: np.ndarray,
) -> ChunkResult:
    """
    Run complete episodes for ``jobs`` (job ``q``: candidate ``q // n_episodes``, reset with ``seeds[i]``) on
    ``slots``, at most ``slots.num_slots`` at a time; only busy slots step, and a finished episode is never stepped on.

    :param policy: the network (its architecture; its own buffers are not used)
    :param slots: the worker's envs
    :param candidates: the candidates ``(J, D)`` the jobs index, float32
    :param jobs: this chunk's job indices
    :param n_episodes: ``K``
    :param seeds: one reset seed per job of ``jobs``
    :return: returns, lengths and episode infos of the chunk's jobs, in the order of ``jobs``
    """
    start = time.perf_counter()
    n_jobs = len(jobs)
    table = np.asarray(candidates, dtype=np.float32)
    infos: list[dict[str, Any]] = [{} for _ in range(n_jobs)]
    # Task i of the scheduler is jobs[i].
    scheduler = EpisodeScheduler(n_jobs, min(slots.num_slots, n_jobs))
    busy = scheduler.busy_slots()
    job_candidate, job_episode = np.divmod(np.asarray(jobs), n_episodes)
    slot_task = scheduler.slot_task[busy]
    obs = slots.reset_slots(busy, seeds[slot_task])
    layout = JobLayout(policy, table, n_episodes, job_candidate[slot_task], job_episode[slot_task])
    inputs = RolloutInputs(policy, n_jobs)
    while busy.size:
        actions = policy.to_env_actions(layout.forward(inputs(obs, slot_task)))
        obs, rewards, dones, step_infos = slots.step_slots(busy, actions)
        handover = scheduler.step(rewards, np.asarray(dones, dtype=bool), busy)
        if handover.ended.size == 0:
            continue
        now = time.perf_counter() - start
        for row, task in zip(np.searchsorted(busy, handover.ended), handover.ended_tasks, strict=True):
            info = {k: v for k, v in step_infos[row].items() if k not in ("episode", "terminal_observation")}
            info["episode"] = {"r": float(scheduler.returns[task]), "l": int(scheduler.lengths[task]), "t": round(now, 6)}
            infos[task] = info
        # The slots that just finished start the next jobs; the rest go idle and stop stepping.
        if handover.started.size:
            obs = np.array(obs, copy=True)
            obs[np.searchsorted(busy, handover.started)] = slots.reset_slots(handover.started, seeds[handover.started_tasks])
        keep = scheduler.slot_task[busy] >= 0
        busy, obs = busy[keep], obs[keep]
        slot_task = scheduler.slot_task[busy]
        if busy.size:
            layout = JobLayout(policy, table, n_episodes, job_candidate[slot_task], job_episode[slot_task])
    moments = inputs.moments
    return ChunkResult(
        jobs=np.asarray(jobs),
        returns=scheduler.returns,
        lengths=scheduler.lengths,
        infos=infos,
        seconds=time.perf_counter() - start,
        obs_sums=None if moments is None else (moments.counts, moments.sums, moments.squares),
    )
