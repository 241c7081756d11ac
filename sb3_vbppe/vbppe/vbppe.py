"""VBPPE: Variational Bayesian Parameter-Based Policy Exploration (Hosino, IJCNN 2020)."""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, TensorDict

from sb3_vbppe.common.base import ParameterExplorationAlgorithm
from sb3_vbppe.common.distributions import DiagonalStudentT, SearchDistribution
from sb3_vbppe.common.normal_gamma import EQ6_SCALES, Eq6Scale, NormalGammaPrior
from sb3_vbppe.common.policies import DEFAULT_ENSEMBLE_SIZE, LinearPolicy, MlpPolicy, ParameterPolicy
from sb3_vbppe.common.reward_model import RewardModel, RewardModelContext
from sb3_vbppe.common.step_control import StepControl
from sb3_vbppe.rollout.evaluator import Evaluator
from sb3_vbppe.vbppe.reward_models import (
    REWARD_MODELS_020,
    Replicates,
    from_020_spelling,
    parse_reward_model,
    spelling_of,
)

SelfVBPPE = TypeVar("SelfVBPPE", bound="VBPPE")

#: The 0.2.0 arguments that ``reward_model=<RewardModel>`` replaces (accepted in 0.3.0 with a ``DeprecationWarning``)
DEPRECATED_ARGUMENTS = ("reward_history", "reward_model_kwargs")
#: The reward models' torch state in files saved by 0.2.0: one module per name at the top level (now the modules of
#: ``reward_model_state`` of these names)
_STATE_NAMES_020 = ("reward_buffer", "noise_buffer")


def reward_model_argument(
    reward_model: RewardModel | str | None, deprecated: dict[str, Any], stacklevel: int = 3
) -> RewardModel:
    """
    ``VBPPE(reward_model=...)`` as an object: ``None`` is :class:`~sb3_vbppe.vbppe.reward_models.Replicates` (the
    paper), a :class:`~sb3_vbppe.common.reward_model.RewardModel` itself, and the 0.2.0 spelling (a name, with
    ``reward_history`` and ``reward_model_kwargs``) its equivalent, with a ``DeprecationWarning`` that shows the new
    spelling.

    :raises TypeError: for an unknown keyword argument or a ``reward_model`` of another type
    :raises ValueError: for 0.2.0 arguments beside a ``RewardModel``, or a combination 0.2.0 refused
    """
    unknown = sorted(set(deprecated) - set(DEPRECATED_ARGUMENTS))
    if unknown:
        raise TypeError(f"VBPPE got unexpected keyword arguments {unknown}")
    if isinstance(reward_model, RewardModel):
        if deprecated:
            raise ValueError(
                f"{sorted(deprecated)} are the 0.2.0 spelling of the reward model's options; with "
                f"reward_model={reward_model!r} give them to the reward model's constructor"
            )
        # A copy of the configuration: one object given to two models must not share (and corrupt) their state.
        return copy.deepcopy(reward_model)
    if reward_model is None and not deprecated:
        return Replicates()
    if isinstance(reward_model, str) and reward_model not in REWARD_MODELS_020 and not deprecated:
        return parse_reward_model(reward_model)  # a model's repr, as a hyperparameter file writes it
    if reward_model is not None and not isinstance(reward_model, str):
        raise TypeError(
            f"reward_model must be a RewardModel (e.g. Replicates(), PooledNoise(), GaussianProcess()), "
            f"got {type(reward_model).__name__}"
        )
    model = from_020_spelling(
        reward_model or "replicates", deprecated.get("reward_history"), deprecated.get("reward_model_kwargs")
    )
    spelled = ", ".join(f"{key}={value!r}" for key, value in [("reward_model", reward_model), *deprecated.items()])
    warnings.warn(
        f"{spelled} is the 0.2.0 spelling of the reward model, which goes in 0.4.0; write {spelling_of(model)}",
        DeprecationWarning,
        stacklevel=stacklevel,
    )
    return model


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
    :param reward_model: how each candidate's mean fitness is estimated (Algorithm 1, line 8), a
        :class:`~sb3_vbppe.common.reward_model.RewardModel` of :mod:`sb3_vbppe.vbppe.reward_models`:
        :class:`~sb3_vbppe.vbppe.reward_models.Replicates` (``None``, the default: the paper's eqs. 7, 8 from each
        candidate's own ``K`` returns; ``K >= 4``), :class:`~sb3_vbppe.common.reward_model.SampleMean` (its own mean,
        ``v_tilde = 0``), :class:`~sb3_vbppe.vbppe.reward_models.PooledNoise` (its own mean with a pooled noise, probe
        episodes at ``K = 1``) or :class:`~sb3_vbppe.vbppe.reward_models.GaussianProcess` (the paper's section V.A
        regression). The 0.2.0 spelling (a name, with ``reward_history`` and ``reward_model_kwargs`` as keyword
        arguments) still works, with a ``DeprecationWarning`` that shows the new one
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
    :param step_control: ``None`` (default, the paper) or what sets the location's step and the width after the
        update: :class:`~sb3_vbppe.common.step_control.CumulativeStepSize` or
        :class:`~sb3_vbppe.common.step_control.ClipUpStep` (a departure from the paper; not saved state of the paper's
        runs, which stay bit for bit), or its ``repr``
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
        reward_model: RewardModel | str | None = None,
        init_std: float = 1.0,
        ensemble_size: int = DEFAULT_ENSEMBLE_SIZE,
        reuse_iterations: int = 0,
        normalize_observations: bool = False,
        alive_bonus_offset: float = 0.0,
        mirrored_sampling: bool = False,
        common_random_numbers: bool = False,
        step_control: StepControl | str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        seed: int | None = None,
        verbose: int = 0,
        device: th.device | str = "cpu",
        evaluator: Evaluator | None = None,
        _init_setup_model: bool = True,
        **deprecated: Any,
    ) -> None:
        self.prior = prior
        self.eq6_scale = eq6_scale
        self.reward_model = reward_model_argument(reward_model, deprecated)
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
            step_control=step_control,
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
        # A file saved by 0.2.0 has its spelling: converted without a warning (the user did not write it).
        legacy = {name: self.__dict__.pop(name, None) for name in DEPRECATED_ARGUMENTS}
        if isinstance(self.reward_model, str):
            self.reward_model = from_020_spelling(self.reward_model, legacy["reward_history"], legacy["reward_model_kwargs"])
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
        if self.prior.alpha0 + 0.5 * self.population_size <= 0.0:
            raise ValueError(f"population_size={self.population_size} is too small for the prior: alpha0 + J/2 must be > 0")

    def _min_degrees_of_freedom(self) -> float:
        # Eq. (6) gives df = 2 alpha_J = 2 alpha0 + sum(w), and sum(w) = J (the reused samples' weights included).
        assert isinstance(self.prior, NormalGammaPrior)
        return 2.0 * self.prior.alpha0 + float(self.population_size)

    def _reward_model_context(self, n_params: int) -> RewardModelContext:
        assert isinstance(self.prior, NormalGammaPrior)
        return dataclasses.replace(super()._reward_model_context(n_params), prior=self.prior)

    @classmethod
    def _check_load_overrides(cls, data: dict[str, Any], kwargs: dict[str, Any]) -> None:
        """Take the 0.2.0 spelling at load time too, and refuse a reward model whose saved state would not fit."""
        super()._check_load_overrides(data, kwargs)
        deprecated = {name: kwargs.pop(name) for name in DEPRECATED_ARGUMENTS if name in kwargs}
        if deprecated or isinstance(kwargs.get("reward_model"), str):
            kwargs["reward_model"] = reward_model_argument(kwargs.get("reward_model", "regression"), deprecated, stacklevel=4)
        if "reward_model" not in kwargs:
            return
        asked = reward_model_argument(kwargs["reward_model"], {})
        saved = data.get("reward_model")
        if isinstance(saved, str):
            saved = from_020_spelling(saved, data.get("reward_history"), data.get("reward_model_kwargs"))
        saved = Replicates() if saved is None else saved
        if isinstance(saved, RewardModel) and asked.state_layout() != saved.state_layout():
            raise ValueError(
                f"reward_model cannot change at load time to one that keeps other state (saved: {saved!r}, asked: "
                f"{asked!r}): its state is part of the saved search state"
            )

    def set_parameters(
        self,
        load_path_or_dict: str | TensorDict,
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        # Files saved by 0.2.0 keep the reward model's state at the top level, one module per name.
        if isinstance(load_path_or_dict, dict) and set(_STATE_NAMES_020) & set(load_path_or_dict):
            params = dict(load_path_or_dict)
            kept = set(self.reward_model.state_modules())
            state = {
                f"{name}.{key}": value
                for name in _STATE_NAMES_020
                if name in kept
                for key, value in params.get(name, {}).items()  # type: ignore[union-attr]
            }
            params = {name: value for name, value in params.items() if name not in _STATE_NAMES_020}
            if state:
                params["reward_model_state"] = state  # type: ignore[assignment]
            load_path_or_dict = params
        super().set_parameters(load_path_or_dict, exact_match, device)

    def _make_search_distribution(self, n_params: int) -> SearchDistribution:
        assert isinstance(self.prior, NormalGammaPrior)
        return DiagonalStudentT(
            math.inf, np.zeros(n_params), np.full(n_params, float(self.init_std)), prior=self.prior, eq6_scale=self.eq6_scale
        )

    def learn(
        self: SelfVBPPE,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 1,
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
