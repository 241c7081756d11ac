"""
The reward model's seam (Algorithm 1, line 8): each candidate's ``(r_tilde, v_tilde)``, the posterior mean and
variance of its mean fitness, between the evaluation and the temperature solve.

A reward model is a small object the algorithm holds (``VBPPE(reward_model=Replicates())``, in the manner of SB3's
``action_noise=NormalActionNoise(...)``). The algorithm calls nothing else of it than this protocol:

1. :meth:`RewardModel.bind` once the algorithm is built (and again after ``load``): the model checks itself against
   the algorithm's settings (:class:`RewardModelContext`), raising a ``ValueError`` that names the argument, and builds
   its state;
2. :meth:`RewardModel.extra_episodes` each iteration: any episodes it needs besides the candidates' ``K`` each
   (:class:`ExtraEpisodes`, e.g. the noise probes), which the algorithm adds to the iteration's one evaluator request
   (:meth:`~sb3_vbppe.rollout.evaluator.PopulationRequest.with_extra_rows`);
3. :meth:`RewardModel.estimate` with what the iteration measured (:class:`ScoredCandidates`);
4. :meth:`RewardModel.state_modules`: its state as torch modules, which the algorithm saves, loads and rolls back
   with the search state (an iteration stopped half-way leaves it as it was).

The models themselves: :class:`SampleMean` here (EPHE-RW's, and VBPPE's ablation), VBPPE's in
:mod:`sb3_vbppe.vbppe.reward_models`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sb3_vbppe.common.spelling import Spelled

if TYPE_CHECKING:
    from sb3_vbppe.common.normal_gamma import NormalGammaPrior


@dataclass(frozen=True)
class RewardEstimate:
    """Each candidate's ``(r_tilde, v_tilde)`` and what the model reports about the fit."""

    r_tilde: np.ndarray
    v_tilde: np.ndarray
    #: the named fallback taken (``None``: the model's own estimate)
    fallback: str | None = None
    #: numbers to log (``train/reward_model/<key>``)
    diagnostics: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class RewardModelContext:
    """The algorithm's settings a reward model may depend on (given to :meth:`RewardModel.bind`)."""

    #: ``J``, candidates per iteration
    population_size: int
    #: ``K``, episodes per candidate
    n_eval_episodes: int
    #: ``D``, parameters per candidate
    n_params: int
    #: whether all candidates of an iteration share their episodes' initial states
    common_random_numbers: bool = False
    #: whether the policy normalises its observations (statistics that move between iterations)
    normalize_observations: bool = False
    #: the Normal-Gamma prior of the algorithm (VBPPE's; ``None`` for an algorithm without one)
    prior: NormalGammaPrior | None = None


@dataclass(frozen=True)
class ExtraEpisodes:
    """
    Episodes a reward model asks for besides the candidates' own: the candidates ``rows`` run ``K`` more episodes
    each, in the same evaluator request. Under common random numbers they start from a second set of shared initial
    states (their seeds shifted by ``K``), so that the extra episodes are common to them and differ from the main ones.
    Their steps count like any other; their returns reach only :meth:`RewardModel.estimate` (as
    :attr:`ScoredCandidates.extra_fitness`), never the iteration record.
    """

    #: indices of the candidates that run again, ``(m,)``
    rows: np.ndarray


@dataclass(frozen=True)
class ScoredCandidates:
    """What one iteration measured, as the reward model gets it."""

    #: the candidates ``(J, D)`` (float64)
    theta: np.ndarray
    #: their fitness ``(J, K)``: the returns, plus the algorithm's ``alive_bonus_offset`` per step
    fitness: np.ndarray
    #: location of the distribution they were drawn from ``(D,)``
    loc: np.ndarray
    #: its scale ``(D,)``
    scale: np.ndarray
    #: the fitness of the extra episodes ``(m, K)`` (:class:`ExtraEpisodes`), in the order of their rows; ``None``
    #: when the model asked for none
    extra_fitness: np.ndarray | None = None


class RewardModel(Spelled, ABC):
    """
    How each candidate's mean fitness is estimated (see the module docstring for the protocol).

    A model's constructor arguments are its configuration (pickled with the saved model); its state is built by
    :meth:`bind` and lives in the torch modules of :meth:`state_modules`, saved with the model's state dicts, not
    pickled. ``repr`` gives the spelling that constructs it.
    """

    #: the algorithm's settings, once bound
    context: RewardModelContext | None = None
    _bound_attributes = ("context",)

    def bind(self, context: RewardModelContext) -> None:
        """
        Check this model against the algorithm's settings and build its state (empty): called at the algorithm's
        set-up, and again after ``load``, before the saved state is loaded into :meth:`state_modules`.

        :raises ValueError: if the model does not work with these settings (the message names the argument)
        """
        self.context = context

    def extra_episodes(self) -> ExtraEpisodes | None:
        """The episodes this model needs each iteration besides the candidates' ``K`` each (``None``: none)."""
        return None

    @abstractmethod
    def estimate(self, scored: ScoredCandidates) -> RewardEstimate:
        """``(r_tilde, v_tilde)`` of the iteration's candidates, each ``(J,)``; it may update the model's state."""

    def state_layout(self) -> tuple[Any, ...]:
        """What sizes the saved state: a model whose layout differs cannot take over a saved model's state."""
        return (type(self).__name__,)

    def _bound(self) -> RewardModelContext:
        if self.context is None:
            raise RuntimeError(f"{self!r} is not bound to an algorithm yet (the algorithm calls bind at set-up)")
        return self.context


class SampleMean(RewardModel):
    """
    Each candidate's own sample mean fitness with ``v_tilde = 0``: EPHE-RW's estimate (paper section IV), and for
    VBPPE the ablation of its reward posterior (no uncertainty in the comparison). Works at any ``K >= 1``.
    """

    def estimate(self, scored: ScoredCandidates) -> RewardEstimate:
        mean_fitness = np.asarray(scored.fitness, dtype=np.float64).mean(axis=1)
        return RewardEstimate(mean_fitness, np.zeros_like(mean_fitness))
