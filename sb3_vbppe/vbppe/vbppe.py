"""VBPPE: Variational Bayesian Parameter-Based Policy Exploration (Hosino, IJCNN 2020)."""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from torch import nn

from sb3_vbppe.common.base import ParameterExplorationAlgorithm
from sb3_vbppe.common.distributions import DiagonalStudentT, SearchDistribution
from sb3_vbppe.common.noise_probes import NoiseHistory, noise_sums, probe_state_offsets
from sb3_vbppe.common.normal_gamma import (
    EQ6_SCALES,
    Eq6Scale,
    NormalGammaPrior,
    check_episodes_for_prior,
    mean_reward_posterior,
)
from sb3_vbppe.common.policies import DEFAULT_ENSEMBLE_SIZE, LinearPolicy, MlpPolicy, ParameterPolicy
from sb3_vbppe.common.reward_models import (
    DEFAULT_REWARD_HISTORY,
    KERNELS,
    REWARD_MODELS,
    RewardEstimate,
    RewardHistory,
    noise_dof,
    pooled_noise_variance,
    regression_estimate,
)
from sb3_vbppe.common.validation import check_int, check_real
from sb3_vbppe.rollout.engine import PopulationResult
from sb3_vbppe.rollout.evaluator import Evaluator

SelfVBPPE = TypeVar("SelfVBPPE", bound="VBPPE")

#: The keys of ``reward_model_kwargs`` and their defaults (``noise_*``: ``kernel="independent"`` only,
#: :mod:`sb3_vbppe.common.noise_probes`).
REWARD_MODEL_OPTIONS: dict[str, Any] = dict(
    kernel="rbf", iteration_offsets=False, noise_probes=0, noise_scale=1.0, noise_pool=1
)


class VBPPE(ParameterExplorationAlgorithm):
    """
    Variational Bayesian Parameter-Based Policy Exploration.

    Paper: T. Hosino, "Variational Bayesian Parameter-Based Policy Exploration", IJCNN 2020. The reading of the paper
    (its typos, gaps and the one deviation from the printed eq. 6) is ``docs/algorithm.md`` in the repository.

    Each iteration samples ``J`` weight vectors from a diagonal Student-t, scores each by the Normal-Gamma posterior
    mean and variance of its mean return over ``K`` episodes (eqs. 7, 8), weights them by the KL- and ESS-constrained
    temperature solve (eqs. 10-14) and refits the Student-t by a weighted Normal-Gamma posterior (eq. 6) with the prior
    applied afresh. The first distribution is ``N(0, init_std**2)``.

    :param policy: the policy (``"MlpPolicy"``, ``"LinearPolicy"`` or a ``ParameterPolicy`` subclass)
    :param env: the environment to learn from (Gym env, VecEnv with ``n_envs <= J * K``, or env id)
    :param population_size: ``J``, candidates per iteration (the paper: 26)
    :param n_eval_episodes: ``K``, episodes per candidate; needs ``prior.alpha0 + K/2 > 1`` (``K >= 4`` with the
        paper's prior) for a finite variance of the mean (the paper: 26)
    :param kl_bound: ``delta_KL``, bound on ``c1`` (the paper: 0.5)
    :param ess_fraction: ESS bound as a fraction of ``J`` (the paper: 0.5)
    :param alpha: entropy coefficient in ``[0, 1]``; ``None``: ``1 - 1/D`` (the paper)
    :param prior: Normal-Gamma prior, shared by the reward posterior (eqs. 7, 8) and the parameter update (eq. 6); a
        :class:`~sb3_vbppe.common.normal_gamma.NormalGammaPrior` or a dict of its fields (default: the paper's)
    :param eq6_scale: scale reading of eq. (6): ``"results"`` (default, ``beta_J / alpha_J``, reproduces the paper's
        results) or ``"printed"`` (``beta_J (kappa_J + 1) / (alpha_J kappa_J)`` as printed)
    :param reward_model: how each candidate's mean fitness is estimated (Algorithm 1, line 8,
        :mod:`sb3_vbppe.common.reward_models`): ``"replicates"`` (default, the paper's eqs. 7, 8 from its own ``K``
        returns; ``K >= 4``) or ``"regression"`` (the paper's section V.A: a Bayesian regression of the fitness on the
        parameters over this iteration and the last ``reward_history`` ones; works at ``K = 1``)
    :param reward_history: ``N`` >= 0, the earlier iterations the regression also fits on (default
        :data:`~sb3_vbppe.common.reward_models.DEFAULT_REWARD_HISTORY` for the ``"rbf"`` and ``"linear"`` kernels, 0 for
        ``"independent"`` and ``"none"``, which use no earlier iterations); only with ``reward_model="regression"``
    :param reward_model_kwargs: options of the regression: ``kernel`` (``"rbf"``, default, ``"linear"``,
        ``"independent"``: each candidate's own mean fitness with ``v_tilde`` from one noise variance pooled over the
        population, ``K >= 2``, or ``"none"``: each candidate's own mean fitness with ``v_tilde = 0``, the no-smoothing
        ablation) and ``iteration_offsets`` (default ``False``; ``True``: each iteration's fitness gets its own fixed
        offset, so only comparisons within an iteration inform the ``"rbf"`` / ``"linear"`` fit, as common random
        numbers call for); with ``kernel="independent"`` also ``noise_probes`` (``m``, 0 or >= 2, ``K = 1`` only: the
        first ``m`` candidates run one more episode each, from a second shared initial state under common random
        numbers, to measure the noise at ``K = 1``; their steps count; in process ``n_envs = J * K + m`` with common
        random numbers), ``noise_pool`` (iterations the noise is pooled over, >= 1, default 1: this one) and
        ``noise_scale`` (``> 0``, default 1: ``v_tilde = noise_scale * sigma**2 / K``), see
        :mod:`sb3_vbppe.common.noise_probes`
    :param init_std: standard deviation of the initial Gaussian (the paper: 1)
    :param ensemble_size: ``M``, parameter vectors averaged when acting (``u*``); 0: act with the mean parameters
    :param reuse_iterations: ``L``: also weight the last ``L`` iterations' samples by importance sampling (paper
        section V.A, ``docs/algorithm.md`` section 10); 0 (default): the paper's algorithm
    :param normalize_observations: ARS-style observation normalisation inside the policy, frozen during an iteration
        and updated after it (:mod:`sb3_vbppe.common.obs_norm`); off by default (the paper has none)
    :param alive_bonus_offset: added to each step's reward in the fitness (``return + offset * length``, as ARS's
        ``alive_bonus_offset``; ``-1`` cancels Hopper's and Walker2d's alive bonus); logged returns stay raw; 0
        (default): the paper's fitness
    :param mirrored_sampling: antithetic pairs of candidates ``loc +- scale * t`` (even ``population_size``); off by
        default
    :param common_random_numbers: all candidates of an iteration share the ``K`` initial-state seeds (in process:
        ``n_envs = J * K``); off by default
    :param policy_kwargs: ``net_arch`` (default ``[40, 40]``) and ``activation_fn`` (default ``th.nn.Tanh``)
    :param stats_window_size: window of the episode statistics in the logs
    :param tensorboard_log: TensorBoard log folder
    :param seed: seed for the algorithm's generator and the global RNGs
    :param verbose: 0 silent, 1 training information, 2 debug
    :param device: device of the policy's torch network, used by ``predict`` only (default ``"cpu"``: the rollouts
        run in numpy on the CPU; see :class:`~sb3_vbppe.common.base.ParameterExplorationAlgorithm`)
    :param evaluator: who runs the episodes: ``None`` (default) the in-process engine on ``env``;
        :class:`~sb3_vbppe.distributed.RayEvaluator` for Ray workers (not saved; ``load(path, evaluator=...)``)
    :param _init_setup_model: whether to build the model at construction
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy, "LinearPolicy": LinearPolicy}
    search_distribution: DiagonalStudentT
    _fixed_at_load: ClassVar[dict[str, Any]] = {"reuse_iterations": 0, "reward_model": "replicates", "reward_history": None}

    def __init__(
        self,
        policy: str | type[ParameterPolicy],
        env: GymEnv | str | None,
        population_size: int = 26,
        n_eval_episodes: int = 26,
        kl_bound: float = 0.5,
        ess_fraction: float = 0.5,
        alpha: float | None = None,
        prior: NormalGammaPrior | dict[str, float] | None = None,
        eq6_scale: Eq6Scale = "results",
        reward_model: str = "replicates",
        reward_history: int | None = None,
        reward_model_kwargs: dict[str, Any] | None = None,
        init_std: float = 1.0,
        ensemble_size: int = DEFAULT_ENSEMBLE_SIZE,
        reuse_iterations: int = 0,
        normalize_observations: bool = False,
        alive_bonus_offset: float = 0.0,
        mirrored_sampling: bool = False,
        common_random_numbers: bool = False,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        seed: int | None = None,
        verbose: int = 0,
        device: th.device | str = "cpu",
        evaluator: Evaluator | None = None,
        _init_setup_model: bool = True,
    ) -> None:
        self.prior = prior
        self.eq6_scale = eq6_scale
        self.reward_model = reward_model
        self.reward_history = reward_history
        self.reward_model_kwargs = reward_model_kwargs
        super().__init__(
            policy,
            env,
            population_size=population_size,
            n_eval_episodes=n_eval_episodes,
            kl_bound=kl_bound,
            ess_fraction=ess_fraction,
            alpha=alpha,
            init_std=init_std,
            ensemble_size=ensemble_size,
            reuse_iterations=reuse_iterations,
            normalize_observations=normalize_observations,
            alive_bonus_offset=alive_bonus_offset,
            mirrored_sampling=mirrored_sampling,
            common_random_numbers=common_random_numbers,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            seed=seed,
            verbose=verbose,
            device=device,
            evaluator=evaluator,
            supported_action_spaces=(spaces.Box, spaces.Discrete),
            _init_setup_model=_init_setup_model,
        )

    def _validate_hyperparameters(self) -> None:
        super()._validate_hyperparameters()
        if self.prior is None:
            self.prior = NormalGammaPrior()
        elif isinstance(self.prior, dict):
            names = {field.name for field in dataclasses.fields(NormalGammaPrior)}
            unknown = set(self.prior) - names
            if unknown:
                raise ValueError(f"prior has unknown fields {sorted(unknown)}; allowed: {sorted(names)}")
            self.prior = NormalGammaPrior(**self.prior)
        elif not isinstance(self.prior, NormalGammaPrior):
            raise TypeError(f"prior must be a NormalGammaPrior, a dict of its fields or None, got {type(self.prior).__name__}")
        if self.eq6_scale not in EQ6_SCALES:
            raise ValueError(f"eq6_scale must be one of {EQ6_SCALES}, got {self.eq6_scale!r}")
        self._validate_reward_model()
        if self.prior.alpha0 + 0.5 * self.population_size <= 0.0:
            raise ValueError(f"population_size={self.population_size} is too small for the prior: alpha0 + J/2 must be > 0")

    def _validate_reward_model(self) -> None:
        if self.reward_model not in REWARD_MODELS:
            raise ValueError(f"reward_model must be one of {REWARD_MODELS}, got {self.reward_model!r}")
        if self.reward_model == "replicates":
            if self.reward_history is not None or self.reward_model_kwargs:
                raise ValueError('reward_history and reward_model_kwargs apply to reward_model="regression" only')
            try:
                check_episodes_for_prior(self.prior, self.n_eval_episodes, name="n_eval_episodes")  # type: ignore[arg-type]
            except ValueError as error:
                raise ValueError(f'{error}; or reward_model="regression", which works with any K >= 1') from error
            return
        kwargs = dict(self.reward_model_kwargs or {})
        if self.reward_history is None:
            # The kernels that do not smooth across candidates ("independent", "none") use no earlier iterations.
            smooths = kwargs.get("kernel", "rbf") in ("rbf", "linear")
            self.reward_history = DEFAULT_REWARD_HISTORY if smooths else 0
        check_int("reward_history", self.reward_history, low=0)
        unknown = set(kwargs) - set(REWARD_MODEL_OPTIONS)
        if unknown:
            raise ValueError(
                f"reward_model_kwargs has unknown keys {sorted(unknown)}; allowed: {sorted(REWARD_MODEL_OPTIONS)}"
            )
        kernel = kwargs.get("kernel", "rbf")
        if kernel not in KERNELS:
            raise ValueError(f"reward_model_kwargs['kernel'] must be one of {KERNELS}, got {kwargs['kernel']!r}")
        if not isinstance(kwargs.get("iteration_offsets", False), bool):
            raise TypeError(f"reward_model_kwargs['iteration_offsets'] must be a bool, got {kwargs['iteration_offsets']!r}")
        noise_keys = sorted({"noise_probes", "noise_scale", "noise_pool"} & set(kwargs))
        if noise_keys and kernel != "independent":
            raise ValueError(f"reward_model_kwargs {noise_keys} apply to kernel='independent' only, got kernel={kernel!r}")
        probes = kwargs.get("noise_probes", 0)
        check_int("reward_model_kwargs['noise_probes']", probes, low=0)
        if probes == 1:
            raise ValueError("reward_model_kwargs['noise_probes'] must be 0 or >= 2 (a noise variance needs two probes)")
        if probes and self.n_eval_episodes != 1:
            raise ValueError(
                f"reward_model_kwargs['noise_probes'] needs n_eval_episodes=1 (with K >= 2 the replicates give the "
                f"noise), got n_eval_episodes={self.n_eval_episodes}"
            )
        if probes and probes > self.population_size:
            raise ValueError(
                f"reward_model_kwargs['noise_probes'] must be in [2, population_size={self.population_size}], got {probes}"
            )
        check_real("reward_model_kwargs['noise_scale']", kwargs.get("noise_scale", 1.0), low=0.0, low_inclusive=False)
        check_int("reward_model_kwargs['noise_pool']", kwargs.get("noise_pool", 1), low=1)
        self.reward_model_kwargs = kwargs

    @classmethod
    def _check_load_overrides(cls, data: dict[str, Any], kwargs: dict[str, Any]) -> None:
        super()._check_load_overrides(data, kwargs)
        if "reward_model_kwargs" in kwargs:
            pool = REWARD_MODEL_OPTIONS["noise_pool"]
            saved = (data.get("reward_model_kwargs") or {}).get("noise_pool", pool)
            asked = (kwargs["reward_model_kwargs"] or {}).get("noise_pool", pool)
            if asked != saved:
                raise ValueError(
                    f"reward_model_kwargs['noise_pool'] cannot change at load time (saved: {saved!r}, asked: {asked!r}): "
                    "the noise it pools is part of the saved search state"
                )

    def _option(self, key: str) -> Any:
        """A ``reward_model_kwargs`` option, or its default (:data:`REWARD_MODEL_OPTIONS`)."""
        return (self.reward_model_kwargs or {}).get(key, REWARD_MODEL_OPTIONS[key])

    @property
    def _probe_count(self) -> int:
        """``m``, the probe episodes per iteration (``reward_model_kwargs['noise_probes']``; 0 without)."""
        return int(self._option("noise_probes")) if self.reward_model == "regression" else 0

    def _episodes_per_iteration(self) -> tuple[int, str]:
        n_jobs, counted = super()._episodes_per_iteration()
        if self._probe_count:
            return n_jobs + self._probe_count, f"{counted} + noise_probes"
        return n_jobs, counted

    def _setup_model(self) -> None:
        super()._setup_model()
        #: the regression's data: the last ``reward_history`` iterations' candidates and mean fitness
        self.reward_buffer: RewardHistory | None = (
            RewardHistory(int(self.reward_history), self.population_size, self.policy.n_params)
            if self.reward_model == "regression" and self.reward_history
            else None
        )
        #: the pooled noise sums of ``kernel="independent"`` with ``noise_pool > 1``
        self.noise_buffer: NoiseHistory | None = None
        if self.reward_model == "regression" and int(self._option("noise_pool")) > 1:
            self.noise_buffer = NoiseHistory(int(self._option("noise_pool")))
        #: the probes' ``(m, 2)`` fitness table of the iteration being run (between its evaluation and its estimate)
        self._probe_table: np.ndarray | None = None
        if self.reward_buffer is not None and self.normalize_observations:
            warnings.warn(
                "reward_model='regression' with reward_history and normalize_observations: an earlier candidate's "
                "fitness was measured under the observation statistics of its own iteration, so it is stale once they "
                "move (as with reuse_iterations)",
                stacklevel=2,
            )

    def _excluded_save_params(self) -> list[str]:
        # The buffers are saved with the torch state dicts; the probe table lives within one iteration.
        return [*super()._excluded_save_params(), "reward_buffer", "noise_buffer", "_probe_table"]

    def _search_state_modules(self) -> dict[str, nn.Module]:
        modules = super()._search_state_modules()
        buffer = getattr(self, "reward_buffer", None)
        if buffer is not None:
            modules["reward_buffer"] = buffer
        noise = getattr(self, "noise_buffer", None)
        if noise is not None:
            modules["noise_buffer"] = noise
        return modules

    def _evaluate(
        self, theta: th.Tensor, env_seed: int, callback: BaseCallback, state_offsets: np.ndarray | None = None
    ) -> PopulationResult | None:
        """The iteration's episodes; with ``noise_probes = m`` also the first ``m`` candidates' probes, in one request."""
        probes = self._probe_count
        self._probe_table = None
        if not probes:
            return super()._evaluate(theta, env_seed, callback, state_offsets)
        rows = th.cat([theta, theta[:probes]])
        offsets = probe_state_offsets(self.population_size, probes, 1) if self.common_random_numbers else None
        result = super()._evaluate(rows, env_seed, callback, offsets)
        if result is None:
            return None
        n = self.population_size
        bad = np.flatnonzero(~np.isfinite(result.returns[n:, 0]))
        if bad.size:
            raise ValueError(
                f"the noise probe of candidate {int(bad[0])} in iteration {self._n_updates + 1} returned "
                f"{float(result.returns[n + bad[0], 0])} ({bad.size} non-finite probe returns in all): such returns "
                f"cannot be weighted. The model is left as after iteration {self._n_updates} and can be saved; make the "
                "environment's rewards finite (e.g. clip them in a wrapper) before training on."
            )
        fitness = self._fitness(result.returns, result.lengths)[:, 0]
        self._probe_table = np.column_stack([fitness[:probes], fitness[n:]])
        return PopulationResult(result.returns[:n], result.lengths[:n], result.obs_moments)

    def _estimate_rewards(self, theta: np.ndarray, fitness: np.ndarray) -> RewardEstimate:
        if self.reward_model == "replicates":
            return super()._estimate_rewards(theta, fitness)
        distribution = self.search_distribution
        buffer = self.reward_buffer
        kernel = self._option("kernel")
        estimate = regression_estimate(
            theta,
            fitness,
            distribution.loc.numpy(),
            distribution.scale.numpy(),
            None if buffer is None else buffer.data(),
            kernel,
            common_episodes=self.common_random_numbers,
            iteration_offsets=bool(self._option("iteration_offsets")),
            noise=self._noise(fitness) if kernel == "independent" else None,
            noise_scale=float(self._option("noise_scale")),
        )
        if buffer is not None:
            buffer.add(theta=theta, fitness=np.asarray(fitness, dtype=np.float64).mean(axis=1))
        return estimate

    def _noise(self, fitness: np.ndarray) -> tuple[float, int] | None:
        """
        ``kernel="independent"``'s noise variance and degrees of freedom when the noise options
        (:mod:`sb3_vbppe.common.noise_probes`) ask for more than this iteration's replicates: from the probes' table
        at ``K = 1``, pooled over ``noise_pool`` iterations. ``None``: the replicates alone (or the named fallback).
        """
        crn = self.common_random_numbers
        table = self._probe_table if self._probe_count else np.asarray(fitness, dtype=np.float64)
        if table is None or table.shape[1] < 2 or (crn and table.shape[0] < 2):
            return None
        if self.noise_buffer is None:
            return (pooled_noise_variance(table, crn), noise_dof(table.shape, crn)) if self._probe_count else None
        self.noise_buffer.add(*noise_sums(table, crn))
        return self.noise_buffer.pooled()

    def _make_search_distribution(self, n_params: int) -> SearchDistribution:
        assert isinstance(self.prior, NormalGammaPrior)
        return DiagonalStudentT(
            math.inf, np.zeros(n_params), np.full(n_params, float(self.init_std)), prior=self.prior, eq6_scale=self.eq6_scale
        )

    def _reward_estimate(self, returns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        assert isinstance(self.prior, NormalGammaPrior)
        return mean_reward_posterior(returns, self.prior)

    def learn(
        self: SelfVBPPE,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "VBPPE",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfVBPPE:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
