"""
Running a list of episode jobs on a worker's own envs (no Ray here: this is what a Ray actor calls).

A **job** is one episode of one candidate, started from ``reset(seed=job_seed)``. A worker owns ``n`` env **slots**
(:class:`GymSlots`: ``n`` gymnasium envs, or :class:`PendulumSlots`: ``n`` numpy pendulums stepped together) and runs
its jobs ``n`` at a time, handing the next job to a slot as soon as its episode ends, with one batched forward per
step over the busy slots, each with its own candidate's weights.

A job's return depends only on its candidate, its seed and the env, bit for bit. float32 matrix products round
differently for different shapes (a ``(1, in)`` row and a ``(K, in)`` block give different last bits), so the forward
always has one shape per job: it is the grouped ``(G, K, in) @ (G, in, out)`` product over the candidates that have a
busy slot, with episode ``k`` of a candidate always in row ``k`` of its group (rows without a busy slot are computed
and ignored). Neither the slot a job ran in, nor its worker, nor the other jobs there change its arithmetic; that is
what makes a run the same for any number of workers and envs per worker (``tests/test_distributed.py`` checks it bit
for bit), at the cost of some wasted rows when a worker holds only part of a candidate's episodes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_vbppe.common.obs_norm import RolloutInputs
from sb3_vbppe.common.policies import ParameterPolicy
from sb3_vbppe.envs import pendulum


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


class Slots(Protocol):
    """A worker's envs, seen as ``num_slots`` slots that are reset per slot with a seed and stepped together."""

    num_slots: int
    observation_space: spaces.Space
    action_space: spaces.Space

    def reset_slots(self, slots: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        """Reset ``slots`` with ``seeds``; return their observations (stacked)."""

    def step_slots(
        self, slots: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step ``slots`` with ``actions``; return ``(obs, rewards, dones, infos)`` for those slots."""

    def close(self) -> None:
        """Release the envs."""


class GymSlots:
    """``n`` gymnasium envs built by ``env_fn``; only busy slots are stepped (a finished episode is never stepped on)."""

    def __init__(self, env_fn: Callable[[], gym.Env], n: int) -> None:
        self.envs = [env_fn() for _ in range(n)]
        self.num_slots = n
        self.observation_space = self.envs[0].observation_space
        self.action_space = self.envs[0].action_space

    def reset_slots(self, slots: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        return np.stack([self.envs[i].reset(seed=int(seed))[0] for i, seed in zip(slots, seeds, strict=True)])

    def step_slots(
        self, slots: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        observations, rewards, dones, infos = [], np.zeros(len(slots)), np.zeros(len(slots), dtype=bool), []
        for row, i in enumerate(slots):
            obs, reward, terminated, truncated, info = self.envs[i].step(actions[row])
            observations.append(obs)
            rewards[row] = float(reward)
            dones[row] = terminated or truncated
            infos.append(info)
        return np.stack(observations), rewards, dones, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()


class PendulumSlots:
    """
    ``n`` numpy ``Pendulum-v1`` envs stepped together (the dynamics of :class:`~sb3_vbppe.envs.VecPendulum`); a slot
    reset with seed ``s`` draws its initial state exactly as gymnasium's ``Pendulum-v1.reset(seed=s)`` does. All slots
    step every time (one numpy pass); idle ones are ignored.
    """

    def __init__(self, n: int) -> None:
        self.vec = pendulum.VecPendulum(n)
        self.num_slots = n
        self.observation_space = self.vec.observation_space
        self.action_space = self.vec.action_space
        self._actions = np.zeros((n, 1), dtype=np.float32)
        #: the (empty) step infos of the pendulum: one shared dict, only read by :func:`run_jobs`
        self._no_infos: list[dict[str, Any]] = [{}] * n

    def reset_slots(self, slots: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        return self.vec.reset_envs(slots, seeds)

    def step_slots(
        self, slots: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        self._actions[slots] = actions.reshape(len(slots), 1)
        self.vec.step_async(self._actions)
        obs, rewards, dones = self.vec._step_arrays()  # no auto-reset: the next job's reset_slots starts each slot
        infos = self._no_infos[: slots.size]
        if slots.size == self.num_slots:  # all busy: slots is arange(n)
            return obs, rewards, dones, infos
        return obs[slots], rewards[slots], dones[slots], infos

    def close(self) -> None:
        self.vec.close()


#: Envs with a numpy batch implementation for the workers (``RayEvaluator(..., vectorized=True)``).
VECTORIZED_SLOTS: dict[str, Callable[[int], Slots]] = {"Pendulum-v1": PendulumSlots}


def check_vectorized(env: str | Callable[[], gym.Env], vectorized: bool) -> None:
    """Raise ``ValueError`` if ``vectorized`` is asked for an env without a numpy batch version."""
    if vectorized and (not isinstance(env, str) or env not in VECTORIZED_SLOTS):
        raise ValueError(f"vectorized=True needs an env id with a numpy batch version {sorted(VECTORIZED_SLOTS)}, got {env!r}")


def make_slots(env: str | Callable[[], gym.Env], n: int, vectorized: bool = False) -> Slots:
    """
    A worker's ``n`` env slots.

    :param env: a registered env id or a zero-argument callable returning a gymnasium ``Env``
    :param n: number of slots (envs per worker)
    :param vectorized: use the numpy batch implementation of ``env`` (:data:`VECTORIZED_SLOTS`)
    """
    check_vectorized(env, vectorized)
    if vectorized:
        assert isinstance(env, str)
        return VECTORIZED_SLOTS[env](n)
    if isinstance(env, str):
        env_id = env
        return GymSlots(lambda: gym.make(env_id), n)
    return GymSlots(env, n)


class _GroupLayout:
    """
    The grouped forward of the busy slots: one ``(K, in)`` block per candidate with a busy slot, each busy slot's
    observation in the row of its episode. Rebuilt only when the busy slots change (at episode ends).
    """

    def __init__(
        self, policy: ParameterPolicy, table: np.ndarray, n_episodes: int, candidates: np.ndarray, episodes: np.ndarray
    ) -> None:
        groups, group_of_slot = np.unique(candidates, return_inverse=True)
        self.rows = (group_of_slot.reshape(-1), np.asarray(episodes))
        self.network = policy.batched_network(table[groups])
        self.inputs = np.zeros((len(groups), n_episodes, policy.obs_dim), dtype=np.float32)
        # Whole candidates in slot order (slot i runs episode i % K of group i // K, as a vectorised worker's chunk
        # of equal-length episodes does): the blocks are a reshape of the slots, no scatter and gather needed.
        order = np.arange(len(self.rows[0]))
        self.in_slot_order = self.inputs.shape[0] * n_episodes == order.size and bool(
            np.array_equal(self.rows[0], order // n_episodes) and np.array_equal(self.rows[1], order % n_episodes)
        )

    def forward(self, features: np.ndarray) -> np.ndarray:
        """Network outputs ``(n_busy, action_dim)`` for the busy slots' features ``(n_busy, obs_dim)``."""
        if self.in_slot_order:
            outputs = self.network(features.reshape(self.inputs.shape))
            return outputs.reshape(features.shape[0], -1)
        self.inputs[self.rows] = features
        return self.network(self.inputs)[self.rows]


def run_jobs(
    policy: ParameterPolicy,
    slots: Slots,
    candidates: np.ndarray,
    jobs: np.ndarray,
    n_episodes: int,
    seeds: np.ndarray,
) -> ChunkResult:
    """
    Run complete episodes for ``jobs`` (job ``q``: candidate ``q // n_episodes``, reset with ``seeds[i]``) on
    ``slots``, at most ``slots.num_slots`` at a time.

    :param policy: the network (its architecture; its own buffers are not used)
    :param slots: the worker's envs
    :param candidates: all candidates of the iteration ``(J, D)``, float32
    :param jobs: this chunk's job indices
    :param n_episodes: ``K``
    :param seeds: one reset seed per job of ``jobs``
    :return: returns, lengths and episode infos of the chunk's jobs, in the order of ``jobs``
    """
    start = time.perf_counter()
    n_jobs = len(jobs)
    table = np.asarray(candidates, dtype=np.float32)
    returns = np.zeros(n_jobs)
    lengths = np.zeros(n_jobs, dtype=np.int64)
    infos: list[dict[str, Any]] = [{} for _ in range(n_jobs)]

    n_busy = min(slots.num_slots, n_jobs)
    busy = np.arange(n_busy)  # the slots running a job
    slot_task = np.arange(n_busy)  # the position in ``jobs`` each busy slot runs
    next_task = n_busy
    job_candidate, job_episode = np.divmod(np.asarray(jobs), n_episodes)
    obs = slots.reset_slots(busy, seeds[slot_task])
    layout = _GroupLayout(policy, table, n_episodes, job_candidate[slot_task], job_episode[slot_task])
    inputs = RolloutInputs(policy, n_jobs)
    while busy.size:
        actions = policy.to_env_actions(layout.forward(inputs(obs, slot_task)))
        obs, rewards, dones, step_infos = slots.step_slots(busy, actions)
        returns[slot_task] += rewards
        lengths[slot_task] += 1
        ended = np.flatnonzero(dones)
        if ended.size == 0:
            continue
        now = time.perf_counter() - start
        for row in ended:
            task = slot_task[row]
            info = {k: v for k, v in step_infos[row].items() if k not in ("episode", "terminal_observation")}
            info["episode"] = {"r": float(returns[task]), "l": int(lengths[task]), "t": round(now, 6)}
            infos[task] = info
        # Hand the next jobs to the slots that just finished; the rest go idle.
        n_new = min(ended.size, n_jobs - next_task)
        restarting = ended[:n_new]
        slot_task[restarting] = np.arange(next_task, next_task + n_new)
        next_task += n_new
        if n_new:
            obs = np.array(obs, copy=True)
            obs[restarting] = slots.reset_slots(busy[restarting], seeds[slot_task[restarting]])
        keep = np.ones(busy.size, dtype=bool)
        keep[ended[n_new:]] = False
        busy, slot_task, obs = busy[keep], slot_task[keep], obs[keep]
        if busy.size:
            layout = _GroupLayout(policy, table, n_episodes, job_candidate[slot_task], job_episode[slot_task])
    moments = inputs.moments
    return ChunkResult(
        jobs=np.asarray(jobs),
        returns=returns,
        lengths=lengths,
        infos=infos,
        seconds=time.perf_counter() - start,
        obs_sums=None if moments is None else (moments.counts, moments.sums, moments.squares),
    )
