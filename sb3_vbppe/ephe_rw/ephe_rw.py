"""EPHE-RW: EM-based policy hyperparameter exploration with the REPS weighting scheme, the paper's baseline."""

from __future__ import annotations

from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback

from sb3_vbppe.common.base import ParameterExplorationAlgorithm
from sb3_vbppe.common.distributions import DiagonalGaussian, SearchDistribution
from sb3_vbppe.common.policies import DEFAULT_ENSEMBLE_SIZE, LinearPolicy, MlpPolicy, ParameterPolicy
from sb3_vbppe.common.reward_model import SampleMean
from sb3_vbppe.common.step_control import StepControl
from sb3_vbppe.common.validation import check_real
from sb3_vbppe.rollout.evaluator import Evaluator

SelfEPHERW = TypeVar("SelfEPHERW", bound="EPHERW")


class EPHERW(ParameterExplorationAlgorithm):
    """
    EPHE-RW, "the non-Bayesian version" of VBPPE (paper section IV; Wang et al.'s EM-based policy hyperparameter
    exploration with REPS weights): the same weighting procedure as VBPPE with ``v_tilde = 0`` and the sample mean of
    the ``K`` returns as ``r_tilde``, and a weighted maximum-likelihood diagonal Gaussian as the update.

    The paper's baseline corresponds to ``min_std=1e-3``: with that floor the paper's EPHE-RW entropy (-5.344 per
    parameter) is reproduced; without it the entropy keeps falling (``docs/algorithm.md``, section "EPHE-RW and its std
    floor").

    :param policy: the policy (``"MlpPolicy"``, ``"LinearPolicy"`` or a ``ParameterPolicy`` subclass)
    :param env: the environment to learn from
    :param population_size: ``J`` (the paper: 26)
    :param n_eval_episodes: ``K`` (the paper: 26)
    :param kl_bound: ``delta_KL`` (the paper: 0.5)
    :param ess_fraction: ESS bound as a fraction of ``J`` (the paper: 0.5)
    :param alpha: entropy coefficient in ``[0, 1]``; ``None``: ``1 - 1/D``
    :param min_std: floor on the per-parameter standard deviation, >= 0 (the paper's baseline: 1e-3)
    :param init_std: standard deviation of the initial Gaussian (the paper: 1)
    :param ensemble_size: ``M``, parameter vectors averaged when acting; 0: act with the mean parameters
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
    :param policy_kwargs: ``net_arch`` and ``activation_fn``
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
    search_distribution: DiagonalGaussian

    def __init__(
        self,
        policy: str | type[ParameterPolicy],
        env: GymEnv | str | None,
        population_size: int = 26,
        n_eval_episodes: int = 26,
        kl_bound: float = 0.5,
        ess_fraction: float = 0.5,
        alpha: float | None = None,
        min_std: float = 0.0,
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
    ) -> None:
        self.min_std = min_std
        #: the paper's EPHE-RW: each candidate's sample mean, ``v_tilde = 0``
        self.reward_model = SampleMean()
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
        super()._validate_hyperparameters()
        check_real("min_std", self.min_std, low=0.0)

    def _make_search_distribution(self, n_params: int) -> SearchDistribution:
        return DiagonalGaussian(np.zeros(n_params), np.full(n_params, float(self.init_std)), min_std=float(self.min_std))

    def learn(
        self: SelfEPHERW,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 1,
        tb_log_name: str = "EPHERW",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfEPHERW:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
