"""
The evaluator seam: who runs an iteration's ``J * K`` episodes (Algorithm 1, lines 5-7).

An :class:`Evaluator` receives the iteration's candidates ``(J, D)``, ``K`` and the iteration's env seed (drawn from
the model's own generator) and returns one :class:`PopulationResult`: the raw returns and lengths ``(J, K)``. It
feeds the model's counters and callbacks as it goes, and returns ``None`` when a callback stops training.

* :class:`InProcessEvaluator` (the default) is the batched rollout engine of :mod:`sb3_vbppe.common.rollout` on the
  model's own VecEnv, seeded once per iteration with the env seed, fed to callbacks at every VecEnv step.
* :class:`~sb3_vbppe.distributed.RayEvaluator` runs the jobs on Ray actors. Job ``q`` (episode ``q % K`` of candidate
  ``q // K``) starts from ``reset(seed=job_seeds(env_seed, J * K)[q])``, so its return depends on the job alone, not
  on which worker ran it; callbacks are fed once per batch of finished jobs (:func:`report_finished_episodes`).

Models hold no evaluator when saved, as they hold no env: ``load(path, evaluator=...)`` attaches one.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

from sb3_vbppe.common.obs_norm import ObservationMoments, RolloutInputs
from sb3_vbppe.common.rollout import evaluate_population

if TYPE_CHECKING:
    from sb3_vbppe.common.base import ParameterExplorationAlgorithm

#: Job seeds are taken modulo this (gymnasium accepts any seed >= 0; 2**31 keeps them valid for every VecEnv too).
JOB_SEED_MODULUS = 2**31


@dataclass
class PopulationResult:
    """What one evaluation of the population produced, whatever produced it."""

    #: raw, undiscounted episode returns ``(J, K)`` (float64)
    returns: np.ndarray
    #: episode lengths ``(J, K)``
    lengths: np.ndarray
    #: moments of all observations the network saw (with ``normalize_observations``; else ``None``)
    obs_moments: ObservationMoments | None = None


def job_seeds(env_seed: int, n_jobs: int) -> np.ndarray:
    """
    The reset seed of every job of an iteration: ``(env_seed + q) mod 2**31`` for job ``q``, as SB3's VecEnvs seed env
    ``i`` with ``seed + i``. The iteration's ``env_seed`` is drawn from the model's generator, so the seeds are too.
    """
    return (int(env_seed) + np.arange(n_jobs, dtype=np.int64)) % JOB_SEED_MODULUS


def report_finished_episodes(
    algo: ParameterExplorationAlgorithm, callback: BaseCallback, n_steps: int, episode_infos: list[dict[str, Any]]
) -> bool:
    """
    Feed SB3's counters and callbacks with one batch of finished episodes, as ``collect_rollouts`` feeds them one
    VecEnv step: ``num_timesteps`` advances by the batch's env steps, ``update_locals`` receives ``dones`` (one
    ``True`` per finished episode) and ``infos`` (each with Monitor's ``info["episode"]``), then ``on_step``; the
    episodes enter ``ep_info_buffer``.

    :return: what ``callback.on_step()`` returned (``False``: stop training)
    """
    algo.num_timesteps += int(n_steps)
    dones = np.ones(len(episode_infos), dtype=bool)
    infos = episode_infos
    callback.update_locals({"dones": dones, "infos": infos, "n_steps": n_steps})
    keep_going = bool(callback.on_step())
    algo._update_info_buffer(infos, dones)
    return keep_going


class Evaluator(ABC):
    """Runs the ``J * K`` episodes of one iteration (see the module docstring)."""

    @abstractmethod
    def evaluate(
        self,
        algo: ParameterExplorationAlgorithm,
        candidates: th.Tensor,
        n_episodes: int,
        callback: BaseCallback,
        env_seed: int,
    ) -> PopulationResult | None:
        """
        Run ``K = n_episodes`` complete episodes with each of the ``J`` candidates.

        :param algo: the algorithm: its policy (architecture), counters, info buffer and env
        :param candidates: parameter vectors ``(J, D)``, float32
        :param n_episodes: ``K``
        :param callback: the training callback, fed as the episodes come in
        :param env_seed: the iteration's env seed, drawn from the model's generator
        :return: the returns and lengths, or ``None`` if a callback stopped training
        """

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:  # noqa: B027
        """Raise ``ValueError`` if this evaluator's envs do not have these (the learner's) spaces."""

    @property
    def needs_learner_env(self) -> bool:
        """Whether the episodes run on the model's own env (then ``learn`` needs one)."""
        return False

    def close(self) -> None:  # noqa: B027
        """Release what the evaluator holds (workers, envs)."""


class InProcessEvaluator(Evaluator):
    """Today's engine: the batched rollout of :func:`~sb3_vbppe.common.rollout.evaluate_population` on ``algo.env``."""

    @property
    def needs_learner_env(self) -> bool:
        return True

    def evaluate(
        self,
        algo: ParameterExplorationAlgorithm,
        candidates: th.Tensor,
        n_episodes: int,
        callback: BaseCallback,
        env_seed: int,
    ) -> PopulationResult | None:
        assert algo.env is not None
        inputs = RolloutInputs(algo.policy, candidates.shape[0] * n_episodes)
        scheduler = evaluate_population(algo, algo.env, candidates, n_episodes, callback, env_seed, inputs)
        if scheduler is None:
            return None
        moments = None if inputs.moments is None else inputs.moments.moments()
        return PopulationResult(returns=scheduler.returns, lengths=scheduler.lengths, obs_moments=moments)
