"""
Shared machinery of VBPPE and EPHE-RW: one iteration of Algorithm 1 as an SB3 ``BaseAlgorithm``.

Per iteration (Algorithm 1, lines 2-13): sample ``J`` candidates from the search distribution, evaluate each for ``K``
episodes (an :class:`~sb3_vbppe.rollout.evaluator.Evaluator` of the rollout engine), estimate each candidate's mean return
(a :class:`~sb3_vbppe.common.reward_model.RewardModel`, the one place the two algorithms differ besides the
distribution), solve for ``beta`` and ``c1`` (:func:`~sb3_vbppe.common.temperature.solve_temperature`), update the
search distribution with weights ``w = J * w_tilde`` and draw a new acting ensemble. What the iteration did is then
public as ``model.last_iteration`` (an :class:`~sb3_vbppe.common.record.IterationRecord`), and callbacks derived from
:class:`~sb3_vbppe.common.record.IterationCallback` hear of it.

An iteration is atomic for the search (:class:`~sb3_vbppe.common.transaction.IterationTransaction`): a callback that
stops training, a KeyboardInterrupt or an error during it leaves the search state (distribution, generator, acting
ensemble, iteration count, the reward model's and the step control's state) exactly as it was after the last
completed iteration, and a save made during it (e.g. by ``CheckpointCallback``) stores that state, so resuming from it
repeats the interrupted iteration exactly. ``num_timesteps`` is SB3's: the number of environment steps taken, stopped
iterations included (as SB3's on-policy algorithms keep the steps of a discarded rollout). The repeated iteration's
steps are taken again and counted again, so a resumed run's counter is ahead of an uninterrupted one's by the steps
of the partial iteration.
"""

from __future__ import annotations

import copy
import inspect
import io
import math
import pathlib
import sys
import time
import warnings
from abc import abstractmethod
from collections import deque
from collections.abc import Iterable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common import utils
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from sb3_vbppe.common.atomic import atomic_write
from sb3_vbppe.common.distributions import DeferredSample, SearchDistribution
from sb3_vbppe.common.model_file import (
    VERSION,
    ModelFileError,
    check_model_file,
    describe,
    resolve_load_path,
    resolve_save_path,
)
from sb3_vbppe.common.policies import (
    DEFAULT_ENSEMBLE_SIZE,
    SUPPORTED_ACTION_SPACES,
    LinearPolicy,
    MlpPolicy,
    ParameterPolicy,
    check_spaces,
)
from sb3_vbppe.common.record import IterationRecord, notify_iteration_end
from sb3_vbppe.common.reuse import ReuseBuffer, WeightedSamples, weigh_samples
from sb3_vbppe.common.reward_model import ExtraEpisodes, RewardModel, RewardModelContext, ScoredCandidates
from sb3_vbppe.common.step_control import StepControl, StepInput, parse_step_control
from sb3_vbppe.common.temperature import solve_temperature
from sb3_vbppe.common.transaction import GeneratorState, IterationTransaction
from sb3_vbppe.common.validation import check_int, check_real
from sb3_vbppe.rollout.engine import PopulationResult
from sb3_vbppe.rollout.evaluator import Evaluator, InProcessEvaluator, PopulationRequest

SelfParameterExplorationAlgorithm = TypeVar("SelfParameterExplorationAlgorithm", bound="ParameterExplorationAlgorithm")

#: Env seeds drawn from the algorithm's generator lie in ``[0, ENV_SEED_HIGH)`` (VecEnvs add the env index).
ENV_SEED_HIGH = 2**31 - 2**20
#: Seeds of the acting ensembles' draws lie in ``[0, ENSEMBLE_SEED_HIGH)``.
ENSEMBLE_SEED_HIGH = 2**62


#: The default evaluator (stateless): the batched rollout engine on the model's own VecEnv.
_IN_PROCESS = InProcessEvaluator()

#: Attributes of files saved before the public iteration record (0.2.0 and earlier); dropped at load time.
_LEGACY_ATTRIBUTES = ("_last_solution", "_last_reward_estimate", "_last_returns", "_last_n_reused")


class _TrainingSink:
    """
    The rollout engine's :class:`~sb3_vbppe.rollout.protocols.RolloutSink` for one iteration of ``learn``: the steps
    go to ``num_timesteps`` and the callback, the finished episodes to the episode statistics.
    """

    def __init__(self, model: ParameterExplorationAlgorithm, callback: BaseCallback) -> None:
        self.model = model
        self.callback = callback

    def on_steps(self, n_steps: int, local_vars: dict[str, Any]) -> bool:
        self.model.num_timesteps += int(n_steps)
        self.callback.update_locals(local_vars)
        return bool(self.callback.on_step())

    def on_episodes(self, infos: list[dict[str, Any]], dones: np.ndarray) -> None:
        self.model._update_info_buffer(infos, dones)


class ParameterExplorationAlgorithm(BaseAlgorithm):
    """
    Base class of parameter-based policy exploration with a population evaluated in batches (Algorithm 1).

    :param policy: the policy (``"MlpPolicy"`` or a :class:`~sb3_vbppe.common.policies.ParameterPolicy` subclass)
    :param env: the environment (a Gym env, a VecEnv with ``1 <= n_envs <= J * K``, or a registered env id)
    :param population_size: ``J``, candidates per iteration, >= 2 (the paper: 26)
    :param n_eval_episodes: ``K``, episodes per candidate, >= 1 (the paper: 26)
    :param kl_bound: ``delta_KL`` > 0, the bound on ``c1`` (the paper: 0.5)
    :param ess_fraction: the ESS bound as a fraction of ``J``, in ``(0, 1]`` (the paper: 0.5, i.e. 13 of 26); the
        bound itself is ``max(1, ess_fraction * J)``
    :param alpha: entropy coefficient in ``[0, 1]``; ``None`` means the paper's ``1 - 1/D``
    :param init_std: standard deviation of the initial ``N(0, init_std**2)`` per parameter, > 0 (the paper: 1)
    :param ensemble_size: ``M``, parameter vectors averaged when acting, >= 0; 0 acts with the mean parameters
    :param reuse_iterations: ``L`` >= 0: also weight the samples of the last ``L`` iterations, importance-weighted
        (paper section V.A, :mod:`sb3_vbppe.common.reuse`); 0 (default) is the paper's Algorithm 1
    :param normalize_observations: normalise observations with running statistics that are part of the policy,
        frozen during an iteration and updated after it from all its observations (ARS "V2",
        :mod:`sb3_vbppe.common.obs_norm`); off by default (the paper has none)
    :param alive_bonus_offset: added to every step's reward in the fitness the candidates are weighted by (not in the
        logged returns): a candidate's fitness is ``return + alive_bonus_offset * episode_length``, as sb3-contrib's
        ARS does; ``-1`` cancels the per-step alive bonus of Hopper and Walker2d (ARS, Mania et al. 2018, section 4).
        0 (default): the raw return, the paper's fitness
    :param mirrored_sampling: draw the candidates in antithetic pairs ``loc +- scale * t`` (Brockhoff et al. 2010);
        needs an even ``population_size``; off by default (the paper draws them independently)
    :param common_random_numbers: all candidates of an iteration start their ``K`` episodes from the same ``K``
        initial-state seeds, so their returns differ by their parameters, not by their luck; in process it needs
        ``n_envs = J * K`` (every episode starts at the iteration's seeded reset); off by default
    :param step_control: what moves the location and sets the width after the update (eq. 6 / EPHE-RW's), a departure
        from the paper (:mod:`sb3_vbppe.common.step_control`): ``None`` (default, the paper: the update alone),
        :class:`~sb3_vbppe.common.step_control.CumulativeStepSize` (CMA-ES's cumulative step-size adaptation of the
        width) or :class:`~sb3_vbppe.common.step_control.ClipUpStep` (a location step of bounded speed); also as its
        ``repr`` (``"CumulativeStepSize()"``)
    :param policy_kwargs: passed to the policy (``net_arch``, ``activation_fn``)
    :param stats_window_size: episodes averaged for ``rollout/ep_rew_mean`` and ``rollout/ep_len_mean``
    :param tensorboard_log: TensorBoard log folder (``None``: no TensorBoard)
    :param seed: seed of the algorithm's generator (candidates, ensembles, env seeds) and of the global RNGs
    :param verbose: 0 silent, 1 training information, 2 debug
    :param device: device of the policy's torch network, which only :meth:`predict` and the exported network use
        (default ``"cpu"``, as sb3-contrib's ARS: the rollouts run in numpy on the CPU and the search distribution's
        float64 maths stay on the CPU, whatever this says; a small MLP's ``predict`` is fastest on the CPU)
    :param evaluator: who runs the episodes (:mod:`sb3_vbppe.rollout.evaluator`): ``None`` (default) steps the
        model's own VecEnv in this process; e.g. :class:`~sb3_vbppe.distributed.RayEvaluator` runs them on Ray workers
        (the env then only gives the spaces and serves ``predict``/evaluation). Not saved with the model.
    :param supported_action_spaces: the action spaces the algorithm accepts, passed to SB3's ``BaseAlgorithm`` (as
        SB3's algorithms pass theirs): ``Box`` with finite bounds and ``Discrete``
    :param _init_setup_model: whether to build the model at construction (SB3 convention)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy, "LinearPolicy": LinearPolicy}
    #: Hyperparameters that size saved search state (with their value in files that lack them): ``load`` refuses to
    #: change them.
    _fixed_at_load: ClassVar[dict[str, Any]] = {"reuse_iterations": 0}
    policy: ParameterPolicy
    search_distribution: SearchDistribution
    rng: GeneratorState
    #: how each candidate's mean fitness is estimated (Algorithm 1, line 8; :mod:`sb3_vbppe.common.reward_model`):
    #: set by the subclass before this class's ``__init__``
    reward_model: RewardModel

    def __init__(
        self,
        policy: str | type[ParameterPolicy],
        env: GymEnv | str | None,
        population_size: int = 26,
        n_eval_episodes: int = 26,
        kl_bound: float = 0.5,
        ess_fraction: float = 0.5,
        alpha: float | None = None,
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
        supported_action_spaces: tuple[type[spaces.Space], ...] = SUPPORTED_ACTION_SPACES,
        _init_setup_model: bool = True,
    ) -> None:
        self.population_size = population_size
        self.n_eval_episodes = n_eval_episodes
        self.kl_bound = kl_bound
        self.ess_fraction = ess_fraction
        self.alpha = alpha
        self.init_std = init_std
        self.ensemble_size = ensemble_size
        self.reuse_iterations = reuse_iterations
        self.normalize_observations = normalize_observations
        self.alive_bonus_offset = alive_bonus_offset
        self.mirrored_sampling = mirrored_sampling
        self.common_random_numbers = common_random_numbers
        # A copy of the configuration: one object given to two models must not share (and corrupt) their state.
        self.step_control = parse_step_control(step_control) if isinstance(step_control, str) else copy.deepcopy(step_control)
        self._validate_hyperparameters()
        if reuse_iterations and normalize_observations:
            warnings.warn(
                "reuse_iterations with normalize_observations: a reused candidate's returns were measured under the "
                "observation statistics of its own iteration, so its score is stale once they move "
                "(the algorithm notes, section 10: reuse with observation normalisation)",
                stacklevel=2,
            )
        if seed is not None:
            check_int("seed", seed, low=0)
        if env is not None:
            env = maybe_make_env(env, verbose)
            check_spaces(env.observation_space, env.action_space)
        super().__init__(
            policy=policy,
            env=env,
            learning_rate=0.0,  # no gradient step anywhere
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            supported_action_spaces=supported_action_spaces,
        )
        #: which class saved a file (checked by :meth:`load`)
        self._algorithm = type(self).__name__
        #: iterations completed (one per update of the search distribution); public as :attr:`n_iterations`
        self._n_updates = 0
        #: what the last completed iteration did; public as :attr:`last_iteration`
        self._last_iteration: IterationRecord | None = None
        self.evaluator: Evaluator | None = None
        if _init_setup_model:
            self._setup_model()
        self.set_evaluator(evaluator)

    # --- construction -----------------------------------------------------------------------------------------------

    def _validate_hyperparameters(self) -> None:
        """Check every hyperparameter (at construction, and again at load time when kwargs override saved values)."""
        check_int("population_size", self.population_size, low=2)
        check_int("n_eval_episodes", self.n_eval_episodes, low=1)
        check_real("kl_bound", self.kl_bound, low=0.0, low_inclusive=False)
        check_real("ess_fraction", self.ess_fraction, 0.0, 1.0, low_inclusive=False)
        if self.alpha is not None:
            check_real("alpha", self.alpha, 0.0, 1.0)
        check_real("init_std", self.init_std, low=0.0, low_inclusive=False)
        check_int("ensemble_size", self.ensemble_size, low=0)
        check_int("reuse_iterations", self.reuse_iterations, low=0)
        for name in ("normalize_observations", "mirrored_sampling", "common_random_numbers"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"{name} must be a bool, got {getattr(self, name)!r}")
        check_real("alive_bonus_offset", self.alive_bonus_offset)
        if self.step_control is not None and not isinstance(self.step_control, StepControl):
            raise TypeError(
                "step_control must be None, a StepControl (CumulativeStepSize(), ClipUpStep(max_speed=...)) or its "
                f"repr, got {type(self.step_control).__name__}"
            )
        if not isinstance(self.reward_model, RewardModel):
            raise TypeError(
                f"reward_model must be a RewardModel (sb3_vbppe.common.reward_model), got {type(self.reward_model).__name__}"
            )
        if self.mirrored_sampling and self.population_size % 2:
            raise ValueError(
                f"mirrored_sampling draws the candidates in pairs: population_size must be even, got {self.population_size}"
            )

    def _episodes_per_iteration(self) -> tuple[int, str]:
        """The episodes an iteration runs, and how they are counted (for the messages about ``n_envs``)."""
        n_jobs = int(self.population_size) * int(self.n_eval_episodes)
        extra = self.reward_model.extra_episodes()
        if extra is None:
            return n_jobs, "population_size * n_eval_episodes"
        counted = f"population_size * n_eval_episodes + the extra episodes of {self.reward_model!r}"
        return n_jobs + len(extra.rows) * int(self.n_eval_episodes), counted

    def _check_n_envs(self, env: VecEnv) -> None:
        n_jobs, counted = self._episodes_per_iteration()
        if env.num_envs > n_jobs:
            raise ValueError(
                f"the VecEnv has {env.num_envs} envs but an iteration runs only {counted} = "
                f"{n_jobs} episodes; use n_envs <= {n_jobs}"
            )

    def _setup_model(self) -> None:
        self._validate_hyperparameters()
        self.set_random_seed(self.seed)
        for name in ("ensemble_size", "normalize_observations"):
            if name in self.policy_kwargs and self.policy_kwargs[name] != getattr(self, name):
                raise ValueError(f"set {name} on the algorithm, not in policy_kwargs")
        self._make_policy()
        n_params = self.policy.n_params
        self.reward_model.bind(self._reward_model_context(n_params))
        #: the reward model's state modules, under one name for SB3's state-dict path (the model itself is pickled)
        self.reward_model_state = nn.ModuleDict(self.reward_model.state_modules())
        if self.step_control is not None:
            self.step_control.bind(n_params, int(self.population_size), self._min_degrees_of_freedom())
        #: the step control's state modules, under one name for SB3's state-dict path
        self.step_control_state = nn.ModuleDict({} if self.step_control is None else self.step_control.state_modules())
        if self.env is not None:
            self._check_n_envs(self.env)
        #: the entropy coefficient actually used
        self.alpha_ = 1.0 - 1.0 / n_params if self.alpha is None else float(self.alpha)
        #: the ESS bound actually used, ``max(1, ess_fraction * J)``
        self.ess_bound = max(1.0, float(self.ess_fraction) * self.population_size)
        self.rng = GeneratorState(self.seed)
        self.search_distribution = self._make_search_distribution(n_params)
        #: the last ``reuse_iterations`` iterations' samples (``None`` without reuse)
        self.reuse_buffer = (
            ReuseBuffer(self.reuse_iterations, self.population_size, n_params) if self.reuse_iterations > 0 else None
        )
        self._draw_acting_ensemble(self.rng.generator)
        self.rng.commit()

    def _make_policy(self) -> None:
        """Build the policy (``policy_kwargs`` plus this algorithm's ``ensemble_size``) on ``self.device``."""
        policy_kwargs: dict[str, Any] = dict(
            self.policy_kwargs, ensemble_size=self.ensemble_size, normalize_observations=self.normalize_observations
        )
        self.policy = self.policy_class(self.observation_space, self.action_space, **policy_kwargs).to(self.device)  # type: ignore[assignment]

    @abstractmethod
    def _make_search_distribution(self, n_params: int) -> SearchDistribution:
        """The initial search distribution over ``n_params`` parameters (the paper: ``N(0, init_std**2)``)."""

    def _reward_model_context(self, n_params: int) -> RewardModelContext:
        """What the reward model is told of this algorithm's settings (:meth:`RewardModel.bind`)."""
        return RewardModelContext(
            population_size=int(self.population_size),
            n_eval_episodes=int(self.n_eval_episodes),
            n_params=n_params,
            common_random_numbers=bool(self.common_random_numbers),
            normalize_observations=bool(self.normalize_observations),
        )

    def _search_state_modules(self) -> dict[str, nn.Module]:
        """
        The modules besides the distribution and the generator that belong to the search state (saved, rolled back),
        by attribute name: the reuse buffer, the reward model's state (:attr:`reward_model_state`) and the step
        control's (:attr:`step_control_state`).
        """
        modules: dict[str, nn.Module] = {} if self.reuse_buffer is None else {"reuse_buffer": self.reuse_buffer}
        if len(self.reward_model_state):
            modules["reward_model_state"] = self.reward_model_state
        if len(self.step_control_state):
            modules["step_control_state"] = self.step_control_state
        return modules

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "search_distribution", "rng", *self._search_state_modules()], []

    def _excluded_save_params(self) -> list[str]:
        # Models hold no evaluator, as they hold no env: load(path, evaluator=...) attaches one. The reuse buffer goes
        # with the torch state dicts.
        return [*super()._excluded_save_params(), "evaluator", "reuse_buffer"]

    def set_evaluator(self, evaluator: Evaluator | None) -> None:
        """
        Attach the evaluator that runs the episodes (``None``: the in-process engine on the model's VecEnv).

        :raises TypeError: if ``evaluator`` is not an :class:`~sb3_vbppe.rollout.evaluator.Evaluator`
        :raises ValueError: if its envs' spaces differ from the model's
        """
        if evaluator is not None:
            if not isinstance(evaluator, Evaluator):
                raise TypeError(
                    f"evaluator must be an sb3_vbppe.rollout.Evaluator (e.g. RayEvaluator) or None, "
                    f"got {type(evaluator).__name__}"
                )
            if list(inspect.signature(evaluator.evaluate).parameters)[:1] == ["algo"]:
                raise TypeError(
                    f"{type(evaluator).__name__}.evaluate has the 0.2.0 signature (algo, candidates, n_episodes, "
                    "callback, env_seed), removed in 0.3.0: evaluators take (request, sink), see sb3_vbppe.rollout.evaluator"
                )
            evaluator.check_spaces(self.observation_space, self.action_space)
        self.evaluator = evaluator
        self._check_common_random_numbers()

    def _check_common_random_numbers(self) -> None:
        """In process, common random numbers need every episode to start at the iteration's seeded reset."""
        if not self.common_random_numbers:
            return
        if self.env is None or self.evaluator is not None:
            return
        n_jobs, counted = self._episodes_per_iteration()
        if self.env.num_envs != n_jobs:
            raise ValueError(
                f"common_random_numbers in process needs n_envs = {counted} = {n_jobs} (every "
                f"episode from the iteration's seeded reset), got n_envs={self.env.num_envs}; or use a RayEvaluator"
            )

    @property
    def n_iterations(self) -> int:
        """Iterations completed: updates of the search distribution (a stopped iteration does not count)."""
        return self._n_updates

    @property
    def last_iteration(self) -> IterationRecord | None:
        """What the last completed iteration did (``None`` before the first); saved and loaded with the model."""
        return self._last_iteration

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """
        Set the training env. Unlike SB3's on-policy algorithms, the number of envs may change (nothing in the model
        depends on it), within ``1 <= n_envs <= J * K``.
        """
        env = maybe_make_env(env, self.verbose)
        check_spaces(env.observation_space, env.action_space)
        env = self._wrap_env(env, self.verbose)
        self._check_n_envs(env)
        self.n_envs = env.num_envs
        super().set_env(env, force_reset)
        self._check_common_random_numbers()

    # --- one iteration ----------------------------------------------------------------------------------------------

    def _draw_acting_ensemble(self, generator: th.Generator) -> None:
        """
        Store the distribution's location and a new acting ensemble in the policy. The ensemble is ``ensemble_size``
        draws from the current distribution with a generator seeded by one draw from ``generator``, deferred until
        something acts (:class:`~sb3_vbppe.common.distributions.DeferredSample`): the training stream advances by one
        number whether or not the ensemble is ever used.
        """
        seed = int(th.randint(0, ENSEMBLE_SEED_HIGH, (1,), generator=generator))
        ensemble = DeferredSample(self.search_distribution, self.ensemble_size, seed)
        self.policy.set_acting_params(self.search_distribution.mean.float(), ensemble)

    def _run_iteration(self, callback: BaseCallback) -> bool:
        """One iteration of Algorithm 1 as a transaction; returns False (the model unchanged) if a callback stopped it."""
        modules = {"search_distribution": self.search_distribution, **self._search_state_modules()}
        transaction = IterationTransaction(self, modules, self.policy, self.rng, ("_n_updates", "_last_iteration"))
        return transaction.run(lambda: self._iterate(callback))

    def _iterate(self, callback: BaseCallback) -> bool:
        start = time.perf_counter()
        generator = self.rng.generator
        distribution = self.search_distribution
        # Lines 2-4: sample theta_1..theta_J and keep log p(theta_j).
        theta = distribution.sample(self.population_size, generator, mirrored=self.mirrored_sampling)
        log_prob = distribution.log_prob(theta).numpy()
        env_seed = int(th.randint(0, ENV_SEED_HIGH, (1,), generator=generator))

        # Lines 5-7: K episodes per candidate (raw returns), and any the reward model asks for besides, in one request.
        callback.on_rollout_start()
        rollout_start = time.perf_counter()
        extra = self.reward_model.extra_episodes()
        result = self._evaluate(theta, env_seed, callback, extra)
        if result is None:
            return False
        rollout_seconds = time.perf_counter() - rollout_start
        callback.on_rollout_end()
        n = self.population_size
        returns, lengths = result.returns[:n], result.lengths[:n]
        self._check_returns(returns)
        self._check_returns(result.returns[n:], extra=True)

        # Line 8: the reward model's posterior of each candidate's mean fitness (the returns, or the offset fitness).
        fitness = self._fitness(result.returns, result.lengths)
        scored = ScoredCandidates(
            theta=theta.numpy(),
            fitness=fitness[:n],
            loc=distribution.loc.numpy(),
            scale=distribution.coordinate_scale.numpy(),
            extra_fitness=None if extra is None else fitness[n:],
        )
        estimate = self.reward_model.estimate(scored)
        r_tilde, v_tilde = estimate.r_tilde, estimate.v_tilde
        # Lines 10-12: c2, beta, c1 and the weights (eqs. 10-14), with any reused samples (section V.A).
        weighted = weigh_samples(
            self.reuse_buffer,
            distribution,
            theta.numpy(),
            log_prob,
            r_tilde,
            v_tilde,
            lambda r, v, logp, rho: solve_temperature(r, v, logp, self.alpha_, self.kl_bound, self.ess_bound, rho),
        )
        solution = weighted.solution
        # Line 13: update p(theta) with w = J * w_tilde (eq. 6), then draw the acting ensemble.
        step_diagnostics = self._update_search_distribution(weighted)
        self._draw_acting_ensemble(generator)
        # After the iteration, not during it: all its candidates saw the same normalisation.
        if self.policy.obs_normalizer is not None and result.obs_moments is not None:
            self.policy.obs_normalizer.update(result.obs_moments)

        self._n_updates += 1
        self._last_iteration = IterationRecord(
            iteration=self._n_updates,
            num_timesteps=self.num_timesteps,
            theta=theta.numpy(),
            returns=returns,
            lengths=lengths,
            r_tilde=r_tilde,
            v_tilde=v_tilde,
            solution=solution,
            n_reused=weighted.n_reused,
            reward_fallback=estimate.fallback,
            reward_diagnostics=dict(estimate.diagnostics),
            step_diagnostics=step_diagnostics,
            rollout_seconds=rollout_seconds,
            update_seconds=time.perf_counter() - start - rollout_seconds,
        )
        return True

    def _min_degrees_of_freedom(self) -> float:
        """The smallest degrees of freedom the search distribution takes after an update (``inf``: Gaussian)."""
        return math.inf

    def _update_search_distribution(self, weighted: WeightedSamples) -> dict[str, float]:
        """
        Algorithm 1, line 13: refit the search distribution to the weighted samples, ``w = J * w_tilde`` (eq. 6), then
        the step control's location and width (if any); returns what the step control logs.
        """
        distribution = self.search_distribution
        if self.step_control is None:
            distribution.update(weighted.theta, self.population_size * weighted.solution.weights)
            return {}
        old_loc, old_scale = distribution.loc.numpy().copy(), distribution.coordinate_scale.numpy().copy()
        old_df = distribution.degrees_of_freedom
        distribution.update(weighted.theta, self.population_size * weighted.solution.weights)
        update = StepInput(
            old_loc=old_loc,
            old_scale=old_scale,
            old_df=old_df,
            new_loc=distribution.loc.numpy().copy(),
            new_scale=distribution.coordinate_scale.numpy().copy(),
            weights=np.asarray(weighted.solution.weights, dtype=np.float64),
        )
        loc, scale, diagnostics = self.step_control.step(update)
        if not (np.all(np.isfinite(loc)) and np.all(np.isfinite(scale)) and np.all(scale > 0.0)):
            raise ValueError(
                f"the step control {self.step_control!r} gave a non-finite location or a scale that is not finite and "
                f"> 0 in iteration {self._n_updates + 1}. The model is left as after iteration {self._n_updates} and "
                "can be saved"
            )
        distribution.set_location_scale(loc, scale)
        return diagnostics

    def _evaluate(
        self, theta: th.Tensor, env_seed: int, callback: BaseCallback, extra: ExtraEpisodes | None = None
    ) -> PopulationResult | None:
        """
        The iteration's episodes on the attached evaluator (default: the in-process engine on the model's env): the
        ``J`` candidates' ``K`` each, then those of ``extra`` (rows ``J`` on of the result).
        """
        evaluator = _IN_PROCESS if self.evaluator is None else self.evaluator
        request = PopulationRequest(
            policy=self.policy,
            candidates=theta.to(dtype=th.float32).numpy(),
            n_episodes=self.n_eval_episodes,
            env_seed=env_seed,
            env=self.env,
            common_random_numbers=self.common_random_numbers,
        )
        if extra is not None:
            request = request.with_extra_rows(extra.rows)
        return evaluator.evaluate(request, _TrainingSink(self, callback))

    def _fitness(self, returns: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        """What the candidates are scored by: the returns, plus ``alive_bonus_offset`` per step taken (ARS's offset)."""
        offset = float(self.alive_bonus_offset)
        return returns if offset == 0.0 else returns + offset * lengths

    def _check_returns(self, returns: np.ndarray, extra: bool = False) -> None:
        """
        Stop with a clear error (the model left as after the last completed iteration) on a NaN or infinite return.

        :param extra: whether these are the reward model's extra episodes (rows in the order of its request)
        """
        bad = np.argwhere(~np.isfinite(returns))
        if bad.size:
            candidate, episode = (int(i) for i in bad[0])
            which = (
                f"extra episode {episode} (for the reward model) of row {candidate}"
                if extra
                else (f"episode {episode} of candidate {candidate}")
            )
            raise ValueError(
                f"{which} in iteration {self._n_updates + 1} returned "
                f"{returns[candidate, episode]} ({bad.shape[0]} non-finite returns in all): such returns cannot be weighted. "
                f"The model is left as after iteration {self._n_updates} and can be saved; make the environment's rewards "
                f"finite (e.g. clip them in a wrapper) before training on."
            )

    # --- warm start -----------------------------------------------------------------------------------------------

    def warm_start(self, source: ParameterExplorationAlgorithm | ParameterPolicy | np.ndarray | th.Tensor) -> None:
        """
        Start the search from given weights: the search distribution's location becomes ``source``'s flat parameter
        vector (a trained model's location, a policy's mean parameters, or an array of ``D`` weights) and its scale
        stays as it is (``init_std`` for a new model), so the next iteration samples around those weights. The acting
        ensemble is redrawn around them as :meth:`set_ensemble_size` draws it (the training stream does not advance).
        Call it before :meth:`learn`; a model that has trained keeps its iteration count and reward-model state.

        :param source: a VBPPE / EPHE-RW model (its search distribution's location, float64), a
            :class:`~sb3_vbppe.common.policies.ParameterPolicy` (its mean parameters, float32) or ``D`` weights
        :raises TypeError: for another kind of ``source``
        :raises ValueError: if the weights are not ``D`` finite numbers or a policy's architecture differs
        """
        if isinstance(source, ParameterExplorationAlgorithm):
            weights = source.search_distribution.loc.numpy()
        elif isinstance(source, ParameterPolicy):
            weights = source.mean_params.detach().cpu().numpy()
        elif isinstance(source, (np.ndarray, th.Tensor)):
            weights = source.detach().cpu().numpy() if isinstance(source, th.Tensor) else source
        else:
            raise TypeError(
                f"source must be a VBPPE / EPHERW model, a ParameterPolicy or an array of weights, got {type(source).__name__}"
            )
        weights = np.asarray(weights, dtype=np.float64)
        n_params = self.policy.n_params
        if weights.shape != (n_params,):
            raise ValueError(
                f"source has {weights.shape} weights where this model's policy has ({n_params},): the same policy class, "
                "spaces and net_arch are needed"
            )
        if not np.all(np.isfinite(weights)):
            raise ValueError("source's weights must be finite")
        self.search_distribution.set_location_scale(weights, self.search_distribution.coordinate_scale.numpy())
        self.set_ensemble_size(self.ensemble_size)  # the mean and a new acting ensemble around the new location

    # --- acting ensemble ------------------------------------------------------------------------------------------

    def set_ensemble_size(self, ensemble_size: int) -> None:
        """
        Change the number ``M`` of parameter vectors :meth:`predict` averages and redraw them from the current search
        distribution. The draw uses a generator derived from (but not advancing) the training generator, so training
        continues exactly as it would have; ``ensemble_size=0`` acts with the mean parameters.
        """
        self.ensemble_size = check_int("ensemble_size", ensemble_size, low=0)
        normalizer = self.policy.obs_normalizer
        self._make_policy()
        if normalizer is not None and self.policy.obs_normalizer is not None:  # keep the observation statistics
            self.policy.obs_normalizer.load_state_dict(normalizer.state_dict())
        side = th.Generator()
        side.set_state(self.rng.generator.get_state())
        self._draw_acting_ensemble(th.Generator().manual_seed(int(th.randint(0, 2**62, (1,), generator=side))))

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """
        Save the model to a zip file (``BaseAlgorithm.save``; ``.zip`` is appended to a name without a suffix),
        atomically: the file is written beside its final name, flushed to disk and renamed into place
        (:func:`~sb3_vbppe.common.atomic.atomic_write`), so a save interrupted at any moment (an error, Ctrl-C, a
        kill) leaves the previous file at ``path`` whole. A file object is written to directly.

        :param path: the file (or a binary file object)
        :param exclude: attributes not to save, besides the default ones
        :param include: attributes to save that are excluded by default
        :raises IsADirectoryError: if ``path`` is an existing folder
        """
        self._sb3_vbppe_version = VERSION
        if isinstance(path, io.BufferedIOBase):
            super().save(path, exclude, include)
            return
        with atomic_write(resolve_save_path(path)) as file:
            super().save(file, exclude, include)  # type: ignore[arg-type]

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfParameterExplorationAlgorithm],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "cpu",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfParameterExplorationAlgorithm:
        """
        Load a model saved by :meth:`save` (see ``BaseAlgorithm.load``). Keyword arguments override saved
        hyperparameters (validated as at construction); ``ensemble_size=M`` redraws the acting ensemble with ``M``
        members (:meth:`set_ensemble_size`); ``evaluator=`` attaches an evaluator (:meth:`set_evaluator`).

        The whole file is read and checked first (:func:`~sb3_vbppe.common.model_file.check_model_file`). Loading
        unpickles parts of the file (the spaces, the policy class, the prior, the iteration record), which can run
        arbitrary code: only load files you trust.

        :raises FileNotFoundError: if there is no file at ``path`` (nor at ``path + ".zip"`` for a name without a
            suffix)
        :raises ~sb3_vbppe.common.model_file.ModelFileError: (a ``ValueError``) if the file is empty, truncated,
            damaged, not a model of this class, or saved by a newer sb3-vbppe; the message names the file and the
            problem
        """
        name = describe(path)
        if isinstance(path, io.BufferedIOBase):
            raw = path.read()
        else:
            found = resolve_load_path(path)
            name = describe(found)
            raw = found.read_bytes()
        data = check_model_file(raw, name, cls.__name__, VERSION, custom_objects)
        ensemble_size = kwargs.pop("ensemble_size", None)
        evaluator = kwargs.pop("evaluator", None)
        cls._check_load_overrides(data, kwargs)
        try:
            model = super().load(io.BytesIO(raw), env, device, custom_objects, print_system_info, force_reset, **kwargs)
        except (KeyError, AttributeError, RuntimeError, AssertionError) as error:  # checked above: rarely reached
            raise ModelFileError(name, f"cannot be restored as a {cls.__name__} ({type(error).__name__}: {error})") from error
        for legacy in _LEGACY_ATTRIBUTES:
            model.__dict__.pop(legacy, None)
        if ensemble_size is not None and ensemble_size != model.ensemble_size:
            model.set_ensemble_size(ensemble_size)
        model.set_evaluator(evaluator)
        return model

    @classmethod
    def _check_load_overrides(cls, data: dict[str, Any], kwargs: dict[str, Any]) -> None:
        """Refuse to change at load time what sizes the saved search state (:attr:`_fixed_at_load`)."""
        for key, default in cls._fixed_at_load.items():
            saved = data.get(key, default)
            if key in kwargs and kwargs[key] != saved:
                raise ValueError(
                    f"{key} cannot change at load time (saved: {saved!r}, asked: {kwargs[key]!r}): the data it keeps "
                    "is part of the saved search state"
                )

    # --- the SB3 training loop --------------------------------------------------------------------------------------

    def learn(
        self: SelfParameterExplorationAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = 1,
        tb_log_name: str = "ParameterExploration",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfParameterExplorationAlgorithm:
        """
        Train for at least ``total_timesteps`` environment steps: whole iterations of ``J * K`` episodes each, so the
        last iteration may run past the budget (as SB3's on-policy algorithms run whole rollouts).

        :param total_timesteps: environment steps to train for
        :param callback: callback(s) called at every VecEnv step
        :param log_interval: log every ``log_interval`` iterations (``None``: never)
        :param tb_log_name: name of the TensorBoard run
        :param reset_num_timesteps: whether to reset the timestep counter (``False`` continues a previous run)
        :param progress_bar: show a progress bar (tqdm and rich)
        :return: the trained model
        """
        if self.env is None and (self.evaluator is None or self.evaluator.needs_learner_env):
            raise ValueError(
                "this model has no env to learn from: pass one at construction, to load(path, env=...), or to set_env(env)"
                " (or attach an evaluator that runs its own envs, e.g. load(path, evaluator=RayEvaluator(...)))"
            )
        if log_interval is not None:
            check_int("log_interval", log_interval, low=1)
        check_int("total_timesteps", total_timesteps, low=0)
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())

        while self.num_timesteps < total_timesteps:
            if not self._run_iteration(callback):
                break
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            keep_going = notify_iteration_end(callback)
            if log_interval is not None and self._n_updates % log_interval == 0:
                self.dump_logs()
            if not keep_going:
                break

        callback.on_training_end()
        return self

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        """
        SB3's set-up of ``learn`` (timers, episode buffers, counters, logger, callbacks) without its reset of the env:
        every iteration seeds and resets the env itself, and an extra reset would only feed ``VecNormalize`` one more
        batch of observations, so that a reloaded run would not continue exactly.
        """
        self.start_time = time.time_ns()
        if self.ep_info_buffer is None or reset_num_timesteps:
            self.ep_info_buffer = deque(maxlen=self._stats_window_size)
            self.ep_success_buffer = deque(maxlen=self._stats_window_size)
        if reset_num_timesteps:
            self.num_timesteps = 0
            self._episode_num = 0
        else:
            total_timesteps += self.num_timesteps
        self._total_timesteps = total_timesteps
        self._num_timesteps_at_start = self.num_timesteps
        if not self._custom_logger:
            self._logger = utils.configure_logger(self.verbose, self.tensorboard_log, tb_log_name, reset_num_timesteps)
        return total_timesteps, self._init_callback(callback, progress_bar)

    def dump_logs(self) -> None:
        """Write the statistics of the last iteration to the logger."""
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed)
        if self.ep_info_buffer is not None and len(self.ep_info_buffer) > 0:
            self.logger.record("rollout/ep_rew_mean", safe_mean([ep_info["r"] for ep_info in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([ep_info["l"] for ep_info in self.ep_info_buffer]))
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.record("train/iterations", self._n_updates)
        self.logger.record("train/entropy_per_param", self.search_distribution.entropy_per_param())
        record = self._last_iteration
        if record is not None:
            self.logger.record("train/beta", record.beta)
            self.logger.record("train/c1", record.c1)
            self.logger.record("train/kl", record.kl)
            self.logger.record("train/ess", record.ess)
            if self.reuse_iterations:
                self.logger.record("train/reused_samples", record.n_reused)
            self.logger.record("train/solve_status", record.status, exclude="tensorboard")
            self.logger.record("train/reward_mean", float(np.mean(record.r_tilde)))
            self.logger.record("train/reward_var_mean", float(np.mean(record.v_tilde)))
            for key, value in record.reward_diagnostics.items():
                self.logger.record(f"train/reward_model/{key}", value)
            for key, value in getattr(record, "step_diagnostics", {}).items():  # records saved before 0.3.0 lack it
                self.logger.record(f"train/step_control/{key}", value)
            if record.reward_fallback is not None:
                self.logger.record("train/reward_model/fallback", record.reward_fallback, exclude="tensorboard")
        histograms = ("stdout", "log", "json", "csv")
        log_scale = self.search_distribution.log_scale()
        self.logger.record("train/log_scale_min", float(log_scale.min()))
        self.logger.record("train/log_scale_max", float(log_scale.max()))
        self.logger.record("train/param_mean", self.search_distribution.mean.float(), exclude=histograms)
        self.logger.record("train/param_log_scale", log_scale.float(), exclude=histograms)
        self.logger.dump(step=self.num_timesteps)
