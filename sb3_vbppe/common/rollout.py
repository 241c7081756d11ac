"""
The rollout engine: evaluate a population of ``J`` parameter vectors for ``K`` complete episodes each on any VecEnv.

A scheduler hands ``(candidate, episode)`` jobs to env slots as they free up, so ``n_envs`` can be anything from 1 to
``J * K`` and episodes may have different lengths. Every VecEnv step makes **one** batched forward in which each slot
uses its own candidate's weights (the numpy :class:`~sb3_vbppe.common.batched.BatchedNetwork`, one row per group of
``K`` slots or per slot, rewritten only for the slots whose episode just ended).
The SB3 contract of ``collect_rollouts`` is kept step by step: ``num_timesteps += n_envs``,
``callback.update_locals(locals())``, ``callback.on_step()`` (stop at once on False), ``_update_info_buffer``.

Fitness is the raw, undiscounted episode return: under ``VecNormalize`` the original rewards, never normalised ones.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_vbppe.common.obs_norm import RolloutInputs

if TYPE_CHECKING:
    from sb3_vbppe.common.base import ParameterExplorationAlgorithm
    from sb3_vbppe.common.policies import ParameterPolicy

#: Use the grouped ``(G, K, in)`` forward whenever the slots allow it (see :class:`_ParameterLayout`).
GROUPED_FORWARD = True
#: The empty result of :meth:`EpisodeScheduler.step` (no episode ended); read-only, shared.
_NO_SLOTS = np.zeros(0, dtype=np.int64)
_NO_SLOTS.flags.writeable = False
#: Marks an env slot with no job (all jobs handed out): it keeps stepping with its last candidate, unused.
IDLE = -1


class EpisodeScheduler:
    """
    Bookkeeping of the ``J * K`` episode jobs over ``n_envs`` slots; job ``q`` is episode ``q % K`` of candidate
    ``q // K``. All per-step work is vectorised over the slots.

    :param n_candidates: ``J``
    :param n_episodes: ``K``
    :param n_envs: number of env slots, ``1 <= n_envs <= J * K``
    """

    def __init__(self, n_candidates: int, n_episodes: int, n_envs: int) -> None:
        self.n_episodes = n_episodes
        self.n_jobs = n_candidates * n_episodes
        if not 1 <= n_envs <= self.n_jobs:
            raise ValueError(f"n_envs must be in [1, J*K] = [1, {self.n_jobs}], got {n_envs}")
        #: episode returns ``(J, K)`` (float64)
        self.returns = np.zeros((n_candidates, n_episodes))
        #: episode lengths ``(J, K)``
        self.lengths = np.zeros((n_candidates, n_episodes), dtype=np.int64)
        #: the job each slot runs, or :data:`IDLE`
        self.slot_job = np.arange(n_envs, dtype=np.int64)
        self.slot_return = np.zeros(n_envs)
        self.slot_length = np.zeros(n_envs, dtype=np.int64)
        self.next_job = n_envs
        self.n_done = 0
        #: number of slots without a job
        self.n_idle = 0

    @property
    def finished(self) -> bool:
        """Whether all ``J * K`` episodes are complete."""
        return self.n_done == self.n_jobs

    def slot_candidates(self) -> np.ndarray:
        """Candidate index of every slot (idle slots: ``IDLE``)."""
        return np.where(self.slot_job >= 0, self.slot_job // self.n_episodes, IDLE)

    def step(self, rewards: np.ndarray, dones: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Account one VecEnv step.

        :param rewards: raw rewards of the step, shape ``(n_envs,)``
        :param dones: episode ends (terminated or truncated), shape ``(n_envs,)``
        :return: ``(slots, candidates)``: the slots that start a new job and the candidate each now runs
        """
        if self.n_idle == 0:
            # Every slot is busy (always, until the first slot runs out of jobs): no masking.
            self.slot_return += rewards
            self.slot_length += 1
            if not dones.any():
                return _NO_SLOTS, _NO_SLOTS
            ended = dones.nonzero()[0]
        else:
            active = self.slot_job >= 0
            self.slot_return += np.where(active, rewards, 0.0)
            self.slot_length += active
            ended = np.flatnonzero(dones & active)
        if ended.size == 0:
            return ended, ended
        jobs = self.slot_job[ended]
        candidates, episodes = np.divmod(jobs, self.n_episodes)
        self.returns[candidates, episodes] = self.slot_return[ended]
        self.lengths[candidates, episodes] = self.slot_length[ended]
        self.slot_return[ended] = 0.0
        self.slot_length[ended] = 0
        self.n_done += ended.size
        n_new = min(ended.size, self.n_jobs - self.next_job)
        starting = ended[:n_new]
        new_jobs = np.arange(self.next_job, self.next_job + n_new)
        self.slot_job[starting] = new_jobs
        self.slot_job[ended[n_new:]] = IDLE
        self.n_idle += ended.size - n_new
        self.next_job += n_new
        return starting, new_jobs // self.n_episodes


class _ParameterLayout:
    """
    Which parameters each env slot uses, in the cheapest layout for the batched forward.

    * **grouped**: when ``n_envs`` is a multiple of ``K`` and every block of ``K`` consecutive slots runs one candidate
      (always the case for equal-length episodes), the forward is ``(G, K, in) @ (G, in, out)`` with one weight matrix
      per group (``G = n_envs / K``), which reads ``K`` times less weight memory;
    * **per slot**: otherwise ``(n_envs, 1, in) @ (n_envs, in, out)``, one parameter row per slot.

    The layout is rebuilt only when some slot changes candidate (at episode ends), never per step.
    """

    def __init__(
        self, policy: ParameterPolicy, candidates: th.Tensor | np.ndarray, n_episodes: int, slot_candidates: np.ndarray
    ) -> None:
        self.policy = policy
        self.candidates = candidates.detach().cpu().numpy() if isinstance(candidates, th.Tensor) else candidates
        self.group = n_episodes if GROUPED_FORWARD and slot_candidates.shape[0] % n_episodes == 0 else 0
        #: the candidate whose parameters each slot uses (idle slots keep their last one)
        self.slot_source = slot_candidates.copy()
        self._rebuild()

    def _groupable(self) -> bool:
        if self.group <= 1:
            return False
        blocks = self.slot_source.reshape(-1, self.group)
        return bool(np.all(blocks == blocks[:, :1]))

    def _rebuild(self) -> None:
        self.grouped = self._groupable()
        index = self.slot_source[:: self.group] if self.grouped else self.slot_source
        self.network = self.policy.batched_network(self.candidates[index])

    def assign(self, slots: np.ndarray, new_candidates: np.ndarray) -> None:
        """Slots ``slots`` now run ``new_candidates``."""
        self.slot_source[slots] = new_candidates
        if self.grouped or self._groupable():
            self._rebuild()  # G rows (or the switch between layouts)
        else:
            self.network.set_rows(slots, self.candidates[new_candidates])  # per slot: just these rows

    def forward(self, features: np.ndarray) -> np.ndarray:
        """Network outputs ``(n_envs, action_dim)`` for flat float32 observations ``(n_envs, obs_dim)``."""
        n_envs, obs_dim = features.shape
        if self.grouped:
            outputs = self.network(features.reshape(-1, self.group, obs_dim))
        else:
            outputs = self.network(features.reshape(n_envs, 1, obs_dim))
        return outputs.reshape(n_envs, -1)


def evaluate_population(
    algo: ParameterExplorationAlgorithm,
    env: VecEnv,
    candidates: th.Tensor,
    n_episodes: int,
    callback: BaseCallback,
    env_seed: int,
    inputs: RolloutInputs | None = None,
) -> EpisodeScheduler | None:
    """
    Run ``K = n_episodes`` complete episodes, each from a reset, with each of the ``J`` candidates.

    The VecEnv is seeded with ``env_seed`` and reset first, so the iteration is reproducible from the algorithm's own
    generator. Counters and callbacks are fed as in SB3's ``collect_rollouts``.

    :param algo: the algorithm (its ``policy``, ``num_timesteps``, ``_update_info_buffer`` and ``_vec_normalize_env``)
    :param env: the training VecEnv
    :param candidates: parameter vectors ``(J, D)`` (float32, on the policy's device)
    :param n_episodes: ``K``
    :param callback: the training callback
    :param env_seed: seed for the VecEnv's next reset
    :param inputs: observations to network inputs (:class:`~sb3_vbppe.common.obs_norm.RolloutInputs`; default: the
        policy's, a fresh one)
    :return: the finished scheduler (``returns``, ``lengths``), or ``None`` if a callback stopped training
    """
    policy = algo.policy
    n_envs = env.num_envs
    scheduler = EpisodeScheduler(candidates.shape[0], n_episodes, n_envs)
    layout = _ParameterLayout(policy, candidates, n_episodes, scheduler.slot_candidates())
    if inputs is None:
        inputs = RolloutInputs(policy, scheduler.n_jobs)
    vec_normalize = algo.get_vec_normalize_env()

    env.seed(env_seed)
    obs = env.reset()
    while not scheduler.finished:
        actions = policy.to_env_actions(layout.forward(inputs(obs, scheduler.slot_job)))  # type: ignore[arg-type]

        new_obs, rewards, dones, infos = env.step(actions)
        algo.num_timesteps += n_envs
        callback.update_locals(locals())
        if not callback.on_step():
            return None
        # Episode statistics only appear in the infos of finished episodes: pass just those (O(1) per step).
        if dones.any():
            ended = np.flatnonzero(dones)
            algo._update_info_buffer([infos[i] for i in ended], dones[ended])

        raw_rewards = rewards if vec_normalize is None else vec_normalize.get_original_reward()
        slots, new_candidates = scheduler.step(np.asarray(raw_rewards, dtype=np.float64), np.asarray(dones, dtype=bool))
        if slots.size:
            layout.assign(slots, new_candidates)
        obs = new_obs
    return scheduler
