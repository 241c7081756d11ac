"""
The evaluator seam: who runs an iteration's ``J * K`` episodes (Algorithm 1, lines 5-7).

An :class:`Evaluator` receives a :class:`PopulationRequest` (the policy's network, the candidates ``(J, D)``, ``K``,
the iteration's env seed drawn from the model's own generator, and the learner's VecEnv) and a
:class:`~sb3_vbppe.rollout.protocols.RolloutSink`, which it feeds with the env steps taken and the episodes finished
as it goes. It returns one :class:`~sb3_vbppe.rollout.engine.PopulationResult` (the raw returns and lengths ``(J, K)``),
or ``None`` when the sink's callback stops training. It never sees the algorithm.

* :class:`InProcessEvaluator` (the default) is :func:`~sb3_vbppe.rollout.engine.run_vec_env` on the learner's VecEnv,
  seeded once per iteration, reporting every VecEnv step.
* :class:`~sb3_vbppe.distributed.RayEvaluator` runs the jobs on Ray actors
  (:func:`~sb3_vbppe.rollout.engine.run_jobs`), each from its own seed, reporting once per batch of finished jobs.

Models hold no evaluator when saved, as they hold no env: ``load(path, evaluator=...)`` attaches one.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from sb3_vbppe.rollout.engine import PopulationResult, job_seeds, run_vec_env
from sb3_vbppe.rollout.protocols import RolloutPolicy, RolloutSink


@dataclass(frozen=True)
class PopulationRequest:
    """One iteration's evaluation, as the algorithm asks for it."""

    #: the network the candidates parameterise (its architecture and frozen observation normalisation)
    policy: RolloutPolicy
    #: parameter vectors ``(J, D)``, float32
    candidates: np.ndarray
    #: ``K``, episodes per candidate
    n_episodes: int
    #: the iteration's env seed, drawn from the model's generator
    env_seed: int
    #: the learner's VecEnv (``None`` when the model has none)
    env: VecEnv | None = None
    #: all candidates share the same ``K`` initial-state seeds (:func:`~sb3_vbppe.rollout.engine.job_seeds`)
    common_random_numbers: bool = False
    #: with common random numbers, per candidate, the shift of its ``K`` seeds (``None``: all 0; candidates with
    #: offset ``K`` meet a second set of ``K`` shared states: a reward model's extra episodes,
    #: :meth:`with_extra_rows`). An evaluator that seeds each job must take the seeds from :meth:`job_seeds`, which
    #: applies it; ignoring it would start a probe from its own candidate's state, and the measured noise would be 0
    state_offsets: np.ndarray | None = None

    def with_extra_rows(self, rows: np.ndarray) -> PopulationRequest:
        """
        This request with the candidates ``rows`` appended, to run ``K`` more episodes each (the reward model's extra
        episodes, :class:`~sb3_vbppe.common.reward_model.ExtraEpisodes`). Under common random numbers the new rows get
        the seed shift ``K``: they start from a second set of ``K`` shared states (:attr:`state_offsets`).

        :param rows: indices of the candidates to run again, ``(m,)``
        """
        rows = np.asarray(rows, dtype=np.int64)
        if rows.ndim != 1 or (rows.size and (rows.min() < 0 or rows.max() >= self.n_candidates)):
            raise ValueError(f"rows must be a 1-D array of candidate indices in [0, {self.n_candidates}), got {rows!r}")
        offsets = None
        if self.common_random_numbers:
            current = np.zeros(self.n_candidates, dtype=np.int64) if self.state_offsets is None else self.state_offsets
            offsets = np.r_[current, np.full(rows.size, self.n_episodes, dtype=np.int64)]
        return dataclasses.replace(
            self, candidates=np.concatenate([self.candidates, self.candidates[rows]]), state_offsets=offsets
        )

    def job_seeds(self) -> np.ndarray:
        """The reset seed of every job, for evaluators that seed each job."""
        if not self.common_random_numbers:
            return job_seeds(self.env_seed, self.n_jobs, None, self.state_offsets)
        return job_seeds(self.env_seed, self.n_jobs, self.n_episodes, self.state_offsets)

    @property
    def n_candidates(self) -> int:
        """``J``."""
        return int(self.candidates.shape[0])

    @property
    def n_jobs(self) -> int:
        """``J * K``, the iteration's episodes."""
        return self.n_candidates * int(self.n_episodes)


class Evaluator(ABC):
    """Runs the ``J * K`` episodes of one iteration (see the module docstring)."""

    @abstractmethod
    def evaluate(self, request: PopulationRequest, sink: RolloutSink) -> PopulationResult | None:
        """
        Run ``K`` complete episodes with each of the ``J`` candidates.

        :param request: the candidates, ``K``, the env seed, the policy and the learner's env
        :param sink: fed with the env steps and finished episodes as they come in
        :return: the returns and lengths, or ``None`` if the sink's callback stopped training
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
    """The batched rollout of :func:`~sb3_vbppe.rollout.engine.run_vec_env` on the learner's VecEnv."""

    @property
    def needs_learner_env(self) -> bool:
        return True

    def evaluate(self, request: PopulationRequest, sink: RolloutSink) -> PopulationResult | None:
        if request.env is None:
            raise ValueError("the in-process evaluator runs the episodes on the model's env, and this model has none")
        return run_vec_env(
            request.policy,
            request.env,
            request.candidates,
            request.n_episodes,
            request.env_seed,
            sink,
            request.common_random_numbers,
            request.state_offsets,
        )
