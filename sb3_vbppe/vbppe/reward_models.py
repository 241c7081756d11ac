"""
VBPPE's reward models (Algorithm 1, line 8): ``VBPPE(reward_model=...)`` takes one of these objects (the seam:
:mod:`sb3_vbppe.common.reward_model`).

* :class:`Replicates` (the default, the paper's Algorithm 1): eqs. (7, 8), a Normal-Gamma posterior of each
  candidate's own ``K`` returns. Needs ``K >= 4`` with the paper's prior.
* :class:`~sb3_vbppe.common.reward_model.SampleMean`: each candidate's own mean fitness, ``v_tilde = 0`` (any ``K``;
  EPHE-RW's estimate, and the no-uncertainty ablation).
* :class:`PooledNoise`: each candidate's own mean fitness with ``v_tilde`` its variance under one noise level pooled
  over the population, at ``K >= 2`` from the replicates, at ``K = 1`` from probe episodes
  (:mod:`sb3_vbppe.vbppe.noise`).
* :class:`GaussianProcess`: the paper's section V.A reward regression over this and the last ``history`` iterations
  (:mod:`sb3_vbppe.vbppe.gaussian_process`); any ``K``.

Which to take, with the evidence: the sample-efficiency guide (``docs/guide/sample_efficiency.md``). The 0.2.0
spelling (``reward_model="regression"``, ``reward_history``, ``reward_model_kwargs``) still works in 0.3.0, with a
``DeprecationWarning`` that shows the new one (:func:`from_020_spelling`).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from torch import nn

from sb3_vbppe.common.normal_gamma import check_episodes_for_prior, mean_reward_posterior
from sb3_vbppe.common.reward_model import (
    ExtraEpisodes,
    RewardEstimate,
    RewardModel,
    RewardModelContext,
    SampleMean,
    ScoredCandidates,
)
from sb3_vbppe.common.ring import IterationRing
from sb3_vbppe.common.spelling import parse_spelling
from sb3_vbppe.common.validation import check_int, check_real
from sb3_vbppe.vbppe.gaussian_process import KERNELS, Kernel, regression_estimate
from sb3_vbppe.vbppe.noise import NoiseHistory, noise_dof, noise_sums, pooled_noise_variance

#: :class:`GaussianProcess`'s ``history`` when not given: this iteration and the last 4.
DEFAULT_HISTORY = 4


class Replicates(RewardModel):
    """
    The paper's reward posterior (eqs. 7, 8): each candidate's ``r_tilde`` and ``v_tilde`` are the Normal-Gamma
    posterior mean and variance of its mean fitness over its own ``K`` episodes, under the algorithm's ``prior``.
    Needs ``alpha0 + K/2 > 1`` for a finite variance (``K >= 4`` with the paper's prior).
    """

    def bind(self, context: RewardModelContext) -> None:
        if context.prior is None:
            raise ValueError("Replicates needs an algorithm with a Normal-Gamma prior (VBPPE)")
        try:
            check_episodes_for_prior(context.prior, context.n_eval_episodes, name="n_eval_episodes")
        except ValueError as error:
            raise ValueError(
                f"{error}; or a reward model that works with fewer episodes: SampleMean(), PooledNoise(probes=...) "
                "or GaussianProcess()"
            ) from error
        super().bind(context)

    def estimate(self, scored: ScoredCandidates) -> RewardEstimate:
        prior = self._bound().prior
        assert prior is not None
        r_tilde, v_tilde = mean_reward_posterior(scored.fitness, prior)
        return RewardEstimate(r_tilde, v_tilde)


class PooledNoise(RewardModel):
    """
    Each candidate scored by its own mean fitness, with ``v_tilde = scale * sigma**2 / K``, ``sigma**2`` one noise
    variance of a single episode pooled over the population (:mod:`sb3_vbppe.vbppe.noise`): no smoothing across
    candidates, and an honest noise where eqs. (7, 8) need ``K >= 4``.

    Measured (``benchmarks/results/reward_model.md``): on Pendulum at ``K = 1`` with ``probes=4, pool=10,
    scale=0.03``, ``J = 52`` and common random numbers, the best setting over 1e7 steps; the honest noise
    (``scale=1``) brakes the search there.

    :param probes: ``m``, 0 or >= 2, at ``n_eval_episodes=1`` only: the first ``m`` candidates run one more episode
        each (from a second shared initial state under common random numbers) to measure the noise; their steps
        count. In process with common random numbers, ``n_envs = J + m``. 0 (default): the noise comes from the
        replicates (``n_eval_episodes >= 2``)
    :param pool: iterations the noise is pooled over, >= 1 (default 1: this one)
    :param scale: > 0, the factor on the noise in ``v_tilde`` (default 1: the honest noise)
    """

    #: the pooled noise sums of the last ``pool`` iterations (``pool > 1``; built by :meth:`bind`)
    noise_buffer: NoiseHistory | None = None

    def __init__(self, probes: int = 0, pool: int = 1, scale: float = 1.0) -> None:
        self.probes = check_int("probes", probes, low=0)
        if self.probes == 1:
            raise ValueError("probes must be 0 or >= 2 (a noise variance needs two probes)")
        self.pool = check_int("pool", pool, low=1)
        self.scale = check_real("scale", scale, low=0.0, low_inclusive=False)
        #: the pooled noise sums of the last ``pool`` iterations (``pool > 1``; built by :meth:`bind`)
        self.noise_buffer: NoiseHistory | None = None

    def bind(self, context: RewardModelContext) -> None:
        if self.probes and context.n_eval_episodes != 1:
            raise ValueError(
                f"PooledNoise(probes={self.probes}) needs n_eval_episodes=1 (with n_eval_episodes >= 2 the replicates "
                f"give the noise: use probes=0), got n_eval_episodes={context.n_eval_episodes}"
            )
        if self.probes > context.population_size:
            raise ValueError(
                f"PooledNoise(probes={self.probes}): probes must be in [2, population_size={context.population_size}]"
            )
        if not self.probes and context.n_eval_episodes < 2:
            raise ValueError(
                "PooledNoise() at n_eval_episodes=1 has no replicates to measure the noise: give it probes >= 2 "
                "(e.g. PooledNoise(probes=4, pool=10)), or use n_eval_episodes >= 2"
            )
        super().bind(context)
        self.noise_buffer = NoiseHistory(self.pool) if self.pool > 1 else None

    def extra_episodes(self) -> ExtraEpisodes | None:
        return ExtraEpisodes(np.arange(self.probes)) if self.probes else None

    def state_modules(self) -> dict[str, nn.Module]:
        return {} if self.noise_buffer is None else {"noise_buffer": self.noise_buffer}

    def state_layout(self) -> tuple[Any, ...]:
        return (type(self).__name__, self.pool)

    def _arguments(self) -> dict[str, Any]:
        defaults = dict(probes=0, pool=1, scale=1.0)
        return {key: getattr(self, key) for key, default in defaults.items() if getattr(self, key) != default}

    def estimate(self, scored: ScoredCandidates) -> RewardEstimate:
        crn = self._bound().common_random_numbers
        fitness = np.asarray(scored.fitness, dtype=np.float64)
        mean_fitness = fitness.mean(axis=1)
        n_candidates, replicates = fitness.shape
        if self.probes:
            assert scored.extra_fitness is not None
            # The probes' table: each probed candidate's main and probe fitness (K = 1).
            table = np.column_stack([fitness[: self.probes, 0], scored.extra_fitness[:, 0]])
        else:
            table = fitness
        if self.noise_buffer is None:
            variance, dof = pooled_noise_variance(table, crn), noise_dof(table.shape, crn)
        else:
            self.noise_buffer.add(*noise_sums(table, crn))
            variance, dof = self.noise_buffer.pooled()
        if not math.isfinite(variance):
            return RewardEstimate(
                mean_fitness.copy(), np.zeros_like(mean_fitness), "non_finite", {"n_points": float(n_candidates)}
            )
        return RewardEstimate(
            mean_fitness.copy(),
            np.full_like(mean_fitness, self.scale * variance / replicates),
            None,
            {"n_points": float(n_candidates), "noise_std": math.sqrt(variance), "noise_dof": float(dof)},
        )


class RewardHistory(IterationRing):
    """
    :class:`GaussianProcess`'s data: a ring of the last ``n_iterations`` iterations' candidates ``theta`` and their
    mean ``fitness``. Its state lives in buffers, so it is saved, loaded and rolled back with the model.

    :param n_iterations: ``N`` >= 1
    :param population_size: ``J``
    :param n_params: ``D``
    """

    theta: Any
    fitness: Any

    def __init__(self, n_iterations: int, population_size: int, n_params: int) -> None:
        super().__init__(n_iterations, population_size, dict(theta=(n_params,), fitness=()))

    def add(self, theta: np.ndarray, fitness: np.ndarray) -> None:  # type: ignore[override]
        """Keep one iteration's candidates ``(J, D)`` and mean fitness ``(J,)`` (the oldest iteration drops out)."""
        super().add(theta=theta, fitness=fitness)

    def data(self) -> tuple[np.ndarray, np.ndarray]:
        """All kept candidates ``(n, D)`` and mean fitness ``(n,)``, newest iteration first."""
        slots = self.slots_newest_first()
        if not slots:
            return np.zeros((0, self.theta.shape[-1])), np.zeros(0)
        return self.rows("theta", slots).numpy(), self.rows("fitness", slots).numpy()


class GaussianProcess(RewardModel):
    """
    The paper's section V.A reward regression ("first way"): a Gaussian process of the fitness on the whitened
    parameters (squared-exponential kernel, hyperparameters by marginal likelihood) over this iteration's candidates
    and the last ``history`` iterations' (:mod:`sb3_vbppe.vbppe.gaussian_process`). Works at any ``K >= 1``.

    Measured to lose on Pendulum (``benchmarks/results/reward_model.md`` and its appendix, tuning seeds): at
    ``K = 1`` the few points in many dimensions are about equally far apart, the marginal likelihood reads their
    differences as noise, and the search's entropy grows without bound (-1294 at 2e6 steps, three seeds); the settings
    that do best there use :class:`PooledNoise` or :class:`~sb3_vbppe.common.reward_model.SampleMean`. It stays
    because the paper proposes it.

    :param history: ``N`` >= 0, the earlier iterations it also fits on (default :data:`DEFAULT_HISTORY`)
    """

    _kernel: Kernel = "rbf"
    _iteration_offsets: bool = False
    #: the last ``history`` iterations' candidates and mean fitness (``history > 0``; built by :meth:`bind`)
    reward_buffer: RewardHistory | None = None

    def __init__(self, history: int = DEFAULT_HISTORY) -> None:
        self.history = check_int("history", history, low=0)
        #: the last ``history`` iterations' candidates and mean fitness (``history > 0``; built by :meth:`bind`)
        self.reward_buffer: RewardHistory | None = None

    def bind(self, context: RewardModelContext) -> None:
        super().bind(context)
        self.reward_buffer = RewardHistory(self.history, context.population_size, context.n_params) if self.history else None
        if self.history and context.normalize_observations:
            warnings.warn(
                f"{self!r} with normalize_observations: an earlier candidate's fitness was measured under the "
                "observation statistics of its own iteration, so it is stale once they move (as with reuse_iterations)",
                stacklevel=2,
            )

    def state_modules(self) -> dict[str, nn.Module]:
        return {} if self.reward_buffer is None else {"reward_buffer": self.reward_buffer}

    def state_layout(self) -> tuple[Any, ...]:
        return ("GaussianProcess", self.history)

    def _arguments(self) -> dict[str, Any]:
        return {} if self.history == DEFAULT_HISTORY else {"history": self.history}

    def estimate(self, scored: ScoredCandidates) -> RewardEstimate:
        buffer = self.reward_buffer
        estimate = regression_estimate(
            scored.theta,
            scored.fitness,
            scored.loc,
            scored.scale,
            None if buffer is None else buffer.data(),
            self._kernel,
            iteration_offsets=self._iteration_offsets,
        )
        if buffer is not None:
            buffer.add(theta=scored.theta, fitness=np.asarray(scored.fitness, dtype=np.float64).mean(axis=1))
        return estimate


class ExperimentalGaussianProcess(GaussianProcess):
    """
    :class:`GaussianProcess` with the options that measured as losing; public as
    :class:`sb3_vbppe.experimental.ExperimentalGaussianProcess` only (see :mod:`sb3_vbppe.experimental`).

    :param history: ``N`` >= 0, the earlier iterations it also fits on
    :param kernel: ``"rbf"`` (squared exponential, the package's) or ``"linear"`` (Bayesian linear regression on the
        whitened parameters)
    :param iteration_offsets: give each iteration its own fixed offset: every iteration's mean fitness is taken out
        before the fit, so only the comparisons within an iteration inform it (what common random numbers would call
        for)
    """

    def __init__(self, history: int = DEFAULT_HISTORY, kernel: Kernel = "rbf", iteration_offsets: bool = False) -> None:
        super().__init__(history)
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
        if not isinstance(iteration_offsets, bool):
            raise TypeError(f"iteration_offsets must be a bool, got {iteration_offsets!r}")
        self._kernel = kernel
        self._iteration_offsets = iteration_offsets

    def _arguments(self) -> dict[str, Any]:
        arguments = super()._arguments()
        if self._kernel != "rbf":
            arguments["kernel"] = self._kernel
        if self._iteration_offsets:
            arguments["iteration_offsets"] = True
        return arguments


#: The 0.2.0 reward models (``reward_model=<str>``) and the keys of their ``reward_model_kwargs``.
REWARD_MODELS_020 = ("replicates", "regression")
_KERNELS_020 = ("rbf", "linear", "independent", "none")
_OPTIONS_020 = ("kernel", "iteration_offsets", "noise_probes", "noise_scale", "noise_pool")


def from_020_spelling(
    reward_model: str, reward_history: int | None = None, reward_model_kwargs: dict[str, Any] | None = None
) -> RewardModel:
    """
    The reward model that the 0.2.0 arguments ``reward_model=<str>``, ``reward_history`` and ``reward_model_kwargs``
    meant (each run the same, bit for bit). ``"regression"`` with ``kernel="none"`` is :class:`SampleMean`,
    ``"independent"`` :class:`PooledNoise`, ``"rbf"`` :class:`GaussianProcess`, and the options that measured as losing
    (``kernel="linear"``, ``iteration_offsets``) the experimental
    :class:`~sb3_vbppe.experimental.ExperimentalGaussianProcess`.

    :raises ValueError: for the combinations 0.2.0 refused (the messages name the argument)
    """
    if reward_model not in REWARD_MODELS_020:
        raise ValueError(
            f"reward_model must be a RewardModel (e.g. Replicates(), PooledNoise(), GaussianProcess()) or one of the "
            f"0.2.0 names {REWARD_MODELS_020}, got {reward_model!r}"
        )
    kwargs = dict(reward_model_kwargs or {})
    if reward_model == "replicates":
        if reward_history is not None or kwargs:
            raise ValueError('reward_history and reward_model_kwargs apply to reward_model="regression" only')
        return Replicates()
    unknown = set(kwargs) - set(_OPTIONS_020)
    if unknown:
        raise ValueError(f"reward_model_kwargs has unknown keys {sorted(unknown)}; allowed: {sorted(_OPTIONS_020)}")
    kernel = kwargs.get("kernel", "rbf")
    if kernel not in _KERNELS_020:
        raise ValueError(f"reward_model_kwargs['kernel'] must be one of {_KERNELS_020}, got {kernel!r}")
    offsets = kwargs.get("iteration_offsets", False)
    if not isinstance(offsets, bool):
        raise TypeError(f"reward_model_kwargs['iteration_offsets'] must be a bool, got {offsets!r}")
    noise_keys = sorted({"noise_probes", "noise_scale", "noise_pool"} & set(kwargs))
    if noise_keys and kernel != "independent":
        raise ValueError(f"reward_model_kwargs {noise_keys} apply to kernel='independent' only, got kernel={kernel!r}")
    if reward_history is not None:
        check_int("reward_history", reward_history, low=0)
    if kernel == "none":
        return SampleMean()
    if kernel == "independent":
        return PooledNoise(
            probes=kwargs.get("noise_probes", 0), pool=kwargs.get("noise_pool", 1), scale=kwargs.get("noise_scale", 1.0)
        )
    history = DEFAULT_HISTORY if reward_history is None else reward_history
    if kernel == "linear" or offsets:
        return ExperimentalGaussianProcess(history=history, kernel=kernel, iteration_offsets=offsets)
    return GaussianProcess(history=history)


def reward_model_classes() -> dict[str, type[RewardModel]]:
    """The reward models by class name (the experimental one included), for :func:`parse_reward_model`."""
    classes: list[type[RewardModel]] = [Replicates, SampleMean, PooledNoise, GaussianProcess, ExperimentalGaussianProcess]
    return {cls.__name__: cls for cls in classes}


def parse_reward_model(text: str) -> RewardModel:
    """
    A reward model from its ``repr``, e.g. ``"PooledNoise(probes=4, pool=10, scale=0.03)"``: how a hyperparameter file
    (the RL Zoo's yml) writes one. Only the classes of :func:`reward_model_classes` with literal keyword arguments are
    accepted; nothing is evaluated.

    :raises ValueError: if ``text`` is not such a call
    """
    allowed = reward_model_classes()
    try:
        return parse_spelling(text, allowed, "reward_model", "PooledNoise(probes=4)")
    except ValueError as error:
        if isinstance(error.__cause__, TypeError):  # the class refused its arguments: that message says which
            raise
        raise ValueError(
            f"reward_model={text!r} is neither a reward model's spelling (one of {sorted(allowed)} called with literal "
            f"keyword arguments, e.g. 'PooledNoise(probes=4)') nor a 0.2.0 name {REWARD_MODELS_020}"
        ) from error


def spelling_of(model: RewardModel) -> str:
    """How to construct ``model``: its ``repr`` with the import it needs, for messages."""
    module = "sb3_vbppe.experimental" if isinstance(model, ExperimentalGaussianProcess) else "sb3_vbppe.vbppe"
    return f"reward_model={model!r} (from {module} import {type(model).__name__})"
