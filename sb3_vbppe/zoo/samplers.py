"""
Optuna search spaces of VBPPE and EPHE-RW for rl-baselines3-zoo's hyperparameter search (``-optimize``).

:func:`sample_vbppe_params` and :func:`sample_ephe_rw_params` have the signature of rl_zoo3's
``HYPERPARAMS_SAMPLER`` entries, ``(trial, n_actions, n_envs, additional_args) -> constructor kwargs``;
:func:`convert_params` is their ``HYPERPARAMS_CONVERTER`` entry, which turns a trial's raw parameters (as stored in
the study) into constructor kwargs when the zoo trains from a stored trial (``--storage``, ``--study-name``,
``--trial-id``). :func:`sb3_vbppe.zoo.register` puts them into those tables.

Every sampled value is a valid constructor argument by construction, so no trial fails or is pruned for its
hyperparameters:

* VBPPE's reward posterior needs ``prior.alpha0 + K/2 > 1``: ``n_eval_episodes`` starts at the smallest such ``K``
  for the default prior (:data:`VBPPE_MIN_EVAL_EPISODES`, 4 with the paper's ``alpha0 = -1/2``). A search with a
  ``prior`` of larger ``alpha0`` in the hyperparameter file is valid too (its minimum is lower); one with a smaller
  ``alpha0`` is not supported.
* The model runs at most ``J * K`` envs (``n_envs <= population_size * n_eval_episodes``): the lowest population
  size is raised to ``ceil(n_envs / K_min)``, so every ``(J, K)`` of the space satisfies it. The bound depends only
  on ``n_envs`` (fixed for a study), so the search space stays the same from trial to trial (multivariate TPE) and a
  stored trial's parameters are the constructor's. With ``n_envs <= 16`` (the shipped entries other than the paper's
  ``Pendulum-v1``, whose 676 envs should be overridden with ``-params n_envs:16``) the full space below is searched.

A trial trains for at least ``--n-timesteps`` steps in whole iterations of ``J * K`` episodes, so one iteration
(up to ``64 * 32`` episodes here) is the least a trial costs; the zoo's ``TrialEvalCallback`` counts VecEnv steps,
which the rollout reports one by one, and evaluates the model of the last completed iteration.
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING, Any

from torch import nn

from sb3_vbppe.common.normal_gamma import NormalGammaPrior, check_episodes_for_prior
from sb3_vbppe.common.reward_model import RewardModel, SampleMean
from sb3_vbppe.common.step_control import ClipUpStep, CumulativeStepSize, StepControl
from sb3_vbppe.vbppe.reward_models import DEFAULT_HISTORY, GaussianProcess, PooledNoise, Replicates, from_020_spelling

if TYPE_CHECKING:
    import optuna


def min_eval_episodes(prior: NormalGammaPrior) -> int:
    """
    The smallest ``n_eval_episodes`` that VBPPE accepts with ``prior`` (``alpha0 + K/2 > 1``).

    :param prior: the Normal-Gamma prior of the mean return
    :return: the smallest valid ``K`` (at least 1)
    """
    for n_episodes in itertools.count(1):
        try:
            check_episodes_for_prior(prior, n_episodes)
        except ValueError:
            continue
        return n_episodes
    raise AssertionError("unreachable")  # pragma: no cover


#: ``population_size`` ``J``, log-uniform integers (before the ``n_envs`` bound): from 16 (the shipped
#: MountainCar/MuJoCo entries; fewer candidates give the KL/ESS weighting too few points for hundreds of weights) to
#: 64 (about 2.5 times the paper's 26).
POPULATION_SIZE_RANGE = (16, 64)
#: Largest ``n_eval_episodes`` ``K``, log-uniform integers: 32 covers the paper's 26. More episodes per candidate
#: only sharpen each candidate's score on noisy (random-start) environments, at proportional cost.
MAX_EVAL_EPISODES = 32
#: Smallest ``K`` of VBPPE's search: the default (paper's) prior's minimum, 4.
VBPPE_MIN_EVAL_EPISODES = min_eval_episodes(NormalGammaPrior())
#: Smallest ``K`` of EPHE-RW's search: its score is the sample mean of the ``K`` returns, defined for one episode
#: (as in evolution strategies that score each candidate once).
EPHE_RW_MIN_EVAL_EPISODES = 1
#: ``kl_bound`` ``delta_KL``, log-uniform: around the paper's 0.5, a tenth of it to four times it. ``KL(w || uniform)``
#: cannot exceed ``log J`` (2.8 for ``J = 16``), so larger bounds would never bind.
KL_BOUND_RANGE = (0.05, 2.0)
#: ``ess_fraction`` (the ESS bound as a fraction of ``J``), uniform: around the paper's 0.5. At 1 only uniform weights
#: satisfy the bound and the distribution would not move; below 0.1 a couple of candidates decide each update.
ESS_FRACTION_RANGE = (0.1, 0.9)
#: ``init_std``, log-uniform: the paper's 1 and the shipped 0.5, down to 0.1 (a start close to the zero policy) and
#: up to 2 (tanh units saturate from the first iteration beyond that).
INIT_STD_RANGE = (0.1, 2.0)
#: EPHE-RW's ``min_std``, log-uniform: around the paper's 1e-3, which reproduces the paper's entropy; a floor keeps
#: the Gaussian from collapsing (EPHE-RW's entropy keeps falling without one).
MIN_STD_RANGE = (1e-4, 1e-1)
#: Hidden layers of the policy, a categorical choice by name: none (the linear policy of ARS, ``LinearPolicy``), one
#: layer of 16 (the shipped MountainCar entry), two of 32, and the paper's two of 40. The cost of an update grows with
#: the number of weights.
NET_ARCHS: dict[str, list[int]] = {"linear": [], "small": [16], "medium": [32, 32], "paper": [40, 40]}
#: Whether to normalise observations ARS-style (``normalize_observations``), a categorical choice: ARS's "V2" needs it
#: on MuJoCo's unscaled observations; the paper's Pendulum does without.
NORMALIZE_OBSERVATIONS = (False, True)
#: Whether to draw the candidates in mirrored pairs (``mirrored_sampling``; an odd ``population_size`` is rounded up).
MIRRORED_SAMPLING = (False, True)
#: VBPPE's reward models (``reward_model``, by name: :data:`REWARD_MODEL_NAMES`). All but ``"replicates"`` work from
#: one episode per candidate, so with them ``K`` is searched from 1 (parameter ``any_eval_episodes``).
REWARD_MODEL_NAMES = ("replicates", "sample_mean", "pooled_noise", "gaussian_process")
#: :class:`~sb3_vbppe.vbppe.reward_models.GaussianProcess`'s ``history``: this iteration alone up to it and the last 8.
REWARD_HISTORY_RANGE = (0, 8)
#: :class:`~sb3_vbppe.vbppe.reward_models.PooledNoise`'s options: the factor on the noise (``noise_scale``, log-uniform:
#: 3% of it did best on Pendulum, ``benchmarks/results/reward_model.md``, up to the honest 1), the iterations it is
#: pooled over (``noise_pool``; the Pendulum runs pooled 10), and at ``K = 1`` the probe episodes per iteration
#: (``noise_probes``; Pendulum's runs used 4).
NOISE_SCALE_RANGE = (0.01, 1.0)
NOISE_POOL_RANGE = (1, 10)
NOISE_PROBES = (2, 4, 8)
#: The step control after the update (``step_control``, :mod:`sb3_vbppe.common.step_control`): none (the paper),
#: cumulative step-size adaptation with its damping factor (``csa_damping``, log-uniform around Hansen's 1) and the
#: fraction of eq. (6)'s refit of the width it takes each iteration (``csa_scale_rate``, log-uniform: 1 is eq. (6)'s
#: own width, about 0.1 sep-CMA-ES's rate for the linear policies' D = 36-108
#: (:func:`~sb3_vbppe.common.step_control.sep_cma_scale_rate`), 0.01 a
#: width held nearly fixed apart from CSA's factor, as ARS holds its ``delta_std``), or ClipUp with its largest step
#: (``clipup_max_speed``, log-uniform, in parameter units: 0.02-0.05 took Hopper's linear policy past its plateau,
#: ``benchmarks/results/step_control.md``) and whether it holds the width at ``init_std`` (``clipup_hold_width``:
#: ``scale_rate=0``, as ARS holds its ``delta_std``) or takes eq. (6)'s (``scale_rate=1``).
STEP_CONTROL_NAMES = ("none", "csa", "clipup")
CSA_DAMPING_RANGE = (0.5, 8.0)
CSA_SCALE_RATE_RANGE = (0.01, 1.0)
CLIPUP_MAX_SPEED_RANGE = (0.003, 10.0)
CLIPUP_HOLD_WIDTH = (False, True)
#: ``common_random_numbers`` is not searched: in process it needs ``n_envs = J * K``, which the zoo's ``n_envs`` fixes
#: before the trial samples ``J`` and ``K``; set it in the hyperparameter file where it applies.
#: The activation of the hidden layers, not searched: tanh, as in the paper and the shipped entries.
ACTIVATION_FN: type[nn.Module] = nn.Tanh


def convert_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn a trial's raw parameters into constructor kwargs: ``net_arch`` (a name of :data:`NET_ARCHS`) becomes
    ``policy_kwargs`` with :data:`ACTIVATION_FN` and the ``policy`` (``"LinearPolicy"`` for ``"linear"``, else
    ``"MlpPolicy"``); the other parameters are constructor arguments already.

    :param sampled_params: the raw parameters (``trial.params``)
    :return: keyword arguments of :class:`~sb3_vbppe.VBPPE` or :class:`~sb3_vbppe.EPHERW`
    """
    params = dict(sampled_params)
    name = params.pop("net_arch")
    for key in ("any_eval_episodes", "regression_eval_episodes"):  # the second: trials stored by 0.2.0
        if key in params:
            params["n_eval_episodes"] = params.pop(key)
    if "reward_model" in params:
        params["reward_model"] = _reward_model(params)
    if "step_control" in params:
        params["step_control"] = _step_control(params)
    if params.get("mirrored_sampling") and params["population_size"] % 2:
        params["population_size"] += 1
    # The sampled network decides the policy too (it overrides the hyperparameter file's `policy`).
    params["policy"] = "LinearPolicy" if name == "linear" else "MlpPolicy"
    params["policy_kwargs"] = {"net_arch": list(NET_ARCHS[name]), "activation_fn": ACTIVATION_FN}
    return params


def _sample_common(trial: optuna.Trial, n_envs: int, min_episodes: int) -> dict[str, Any]:
    """The parameters both algorithms search, raw (before :func:`convert_params`)."""
    lowest_population = max(POPULATION_SIZE_RANGE[0], math.ceil(n_envs / min_episodes))
    params: dict[str, Any] = {
        "population_size": trial.suggest_int(
            "population_size", lowest_population, max(POPULATION_SIZE_RANGE[1], lowest_population), log=True
        ),
    }
    if min_episodes < MAX_EVAL_EPISODES:
        params["n_eval_episodes"] = trial.suggest_int("n_eval_episodes", min_episodes, MAX_EVAL_EPISODES, log=True)
    return (
        params
        | {
            "kl_bound": trial.suggest_float("kl_bound", *KL_BOUND_RANGE, log=True),
            "ess_fraction": trial.suggest_float("ess_fraction", *ESS_FRACTION_RANGE),
            "init_std": trial.suggest_float("init_std", *INIT_STD_RANGE, log=True),
            "net_arch": trial.suggest_categorical("net_arch", list(NET_ARCHS)),
            "normalize_observations": trial.suggest_categorical("normalize_observations", list(NORMALIZE_OBSERVATIONS)),
            "mirrored_sampling": trial.suggest_categorical("mirrored_sampling", list(MIRRORED_SAMPLING)),
        }
        | _sample_step_control(trial)
    )


def _sample_step_control(trial: optuna.Trial) -> dict[str, Any]:
    """The step control's raw parameters (:data:`STEP_CONTROL_NAMES` and its option)."""
    name = trial.suggest_categorical("step_control", list(STEP_CONTROL_NAMES))
    params: dict[str, Any] = {"step_control": name}
    if name == "csa":
        params["csa_damping"] = trial.suggest_float("csa_damping", *CSA_DAMPING_RANGE, log=True)
        params["csa_scale_rate"] = trial.suggest_float("csa_scale_rate", *CSA_SCALE_RATE_RANGE, log=True)
    if name == "clipup":
        params["clipup_max_speed"] = trial.suggest_float("clipup_max_speed", *CLIPUP_MAX_SPEED_RANGE, log=True)
        params["clipup_hold_width"] = trial.suggest_categorical("clipup_hold_width", list(CLIPUP_HOLD_WIDTH))
    return params


def _step_control(params: dict[str, Any]) -> StepControl | None:
    """The step control of a trial's raw parameters (its option popped from ``params``)."""
    name = params.pop("step_control")
    if name == "csa":
        # a trial stored before csa_scale_rate was searched (2026-12-24) took eq. (6)'s width in full: rate 1
        return CumulativeStepSize(damping_factor=params.pop("csa_damping", 1.0), scale_rate=params.pop("csa_scale_rate", 1.0))
    if name == "clipup":
        # a trial stored before clipup_hold_width was searched (2026-12-24) took eq. (6)'s width: rate 1
        hold = bool(params.pop("clipup_hold_width", False))
        return ClipUpStep(max_speed=params.pop("clipup_max_speed"), scale_rate=0.0 if hold else 1.0)
    return None


def sample_vbppe_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """
    Sample VBPPE's constructor kwargs (rl_zoo3's sampler signature).

    :param trial: the Optuna trial
    :param n_actions: action dimension (unused)
    :param n_envs: number of training envs of the trial; the space keeps ``population_size * n_eval_episodes >= n_envs``
    :param additional_args: the zoo's extra information (unused)
    :return: ``population_size``, ``n_eval_episodes``, ``kl_bound``, ``ess_fraction``, ``init_std``,
        ``normalize_observations``, ``mirrored_sampling``, ``step_control`` (``None`` or an object of
        :mod:`sb3_vbppe.common.step_control`), ``reward_model`` (an object of :mod:`sb3_vbppe.vbppe.reward_models`,
        with its options), ``policy_kwargs``
    """
    reward_model = trial.suggest_categorical("reward_model", list(REWARD_MODEL_NAMES))
    if reward_model == "replicates":
        return convert_params({"reward_model": reward_model, **_sample_common(trial, n_envs, VBPPE_MIN_EVAL_EPISODES)})
    # The other models work from one episode per candidate; their K has a parameter of its own (another range).
    params = _sample_common(trial, n_envs, MAX_EVAL_EPISODES)
    lowest = max(1, math.ceil(n_envs / params["population_size"]))
    params["any_eval_episodes"] = trial.suggest_int("any_eval_episodes", lowest, MAX_EVAL_EPISODES, log=True)
    if reward_model == "gaussian_process":
        params["reward_history"] = trial.suggest_int("reward_history", *REWARD_HISTORY_RANGE)
    if reward_model == "pooled_noise":
        params["noise_scale"] = trial.suggest_float("noise_scale", *NOISE_SCALE_RANGE, log=True)
        params["noise_pool"] = trial.suggest_int("noise_pool", *NOISE_POOL_RANGE)
        if params["any_eval_episodes"] == 1:
            params["noise_probes"] = trial.suggest_categorical("noise_probes", list(NOISE_PROBES))  # <= J (>= 16)
    return convert_params({"reward_model": reward_model, **params})


def _reward_model(params: dict[str, Any]) -> RewardModel:
    """The reward model of a trial's raw parameters (its options popped from ``params``)."""
    name = params.pop("reward_model")
    if "regression_kernel" in params:  # a trial stored by 0.2.0
        kwargs = {"kernel": params.pop("regression_kernel")}
        kwargs |= {key: params.pop(key) for key in ("noise_probes", "noise_scale", "noise_pool") if key in params}
        return from_020_spelling(name, params.pop("reward_history", None), kwargs)
    if name == "sample_mean":
        return SampleMean()
    if name == "pooled_noise":
        return PooledNoise(
            probes=params.pop("noise_probes", 0), pool=params.pop("noise_pool", 1), scale=params.pop("noise_scale", 1.0)
        )
    if name == "gaussian_process":
        return GaussianProcess(history=params.pop("reward_history", DEFAULT_HISTORY))
    return Replicates()


def sample_ephe_rw_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """
    Sample EPHE-RW's constructor kwargs (rl_zoo3's sampler signature).

    :param trial: the Optuna trial
    :param n_actions: action dimension (unused)
    :param n_envs: number of training envs of the trial; the space keeps ``population_size * n_eval_episodes >= n_envs``
    :param additional_args: the zoo's extra information (unused)
    :return: VBPPE's parameters (:func:`sample_vbppe_params`) and ``min_std``
    """
    params = _sample_common(trial, n_envs, EPHE_RW_MIN_EVAL_EPISODES)
    params["min_std"] = trial.suggest_float("min_std", *MIN_STD_RANGE, log=True)
    return convert_params(params)


#: The samplers under the zoo's algorithm names
SAMPLERS = {"vbppe": sample_vbppe_params, "ephe_rw": sample_ephe_rw_params}
#: The converters of stored trials under the zoo's algorithm names
CONVERTERS = {"vbppe": convert_params, "ephe_rw": convert_params}
