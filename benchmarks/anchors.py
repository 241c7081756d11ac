"""
The UNTUNED anchors of the MuJoCo protocol (issue 33, ``benchmarks/mujoco.py``): distribution-based searches whose
step is set apart from their width, on ARS's policy and with what ARS gets from its zoo entry.

* :class:`SepCMA`: sep-CMA-ES (Ros & Hansen 2008) from pycma, the reference implementation of CMA-ES
  (``--algos sepcma``, :data:`SEPCMA`).
* :class:`PGPEClipUp`: PGPE (Sehnke et al. 2010) with the ClipUp optimiser (Toklu et al. 2020) from evotorch's
  functional API (``--algos pgpe``, :data:`PGPE`).

Both are a :class:`LinearSearch`: each iteration's candidates are the weights ``W`` of :class:`ClippedLinearPolicy`
(``clip(W x, low, high)``, no bias, as sb3-contrib's ARS), their episodes run through the rollout engine VBPPE uses
in process (:func:`~sb3_vbppe.rollout.run_vec_env`, one batched forward per step, the VecEnv seeded once per iteration
from the run's generator), the fitness is the mean raw return plus the ARS entry's ``alive_bonus_offset`` per step,
the observation statistics (where ARS's entry normalises) are frozen during an iteration and updated from all its
candidates' observations after it, and every env step of every candidate episode counts towards the budget. They act
(``predict``, for :func:`benchmarks.mujoco.evaluate`) with their distribution's centre. Deterministic for a seed.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs

from sb3_vbppe.common.policies import LinearPolicy

#: sep-CMA-ES (:class:`SepCMA`): an UNTUNED anchor, set once and never searched. pycma with ``CMA_diagonal=True``:
#: sep-CMA-ES (Ros & Hansen 2008), a diagonal covariance with its faster learning rates. ``popsize`` candidates per
#: iteration, each scored by ``episodes`` episode(s), search started at ``x0 = 0`` (ARS's start) with step size
#: ``sigma0``; every other option is pycma's default (but its termination criteria are not used: a run ends at its
#: budget; pycma writes no files and prints nothing).
#: ``n_envs``: the in-process VecEnv the candidates' episodes run on, one after another on one env: with one env per
#: candidate, the envs whose episode has ended keep stepping (idle) until the iteration's longest one ends, 3.5 times
#: the counted steps on Hopper-v5 at the start (2026-12-22, 3e4 steps, 1,470 counted steps/s against 2,650 with one
#: env); with one env every step the VecEnv takes is a counted step of a candidate's episode.
SEPCMA: dict[str, Any] = dict(popsize=16, episodes=1, sigma0=0.1, n_envs=1)

#: PGPE with ClipUp (:class:`PGPEClipUp`): an UNTUNED anchor, set once and never searched. The settings of the ClipUp
#: paper's Walker2d experiment, its one MuJoCo setting with a linear policy (Toklu et al. 2020, as evotorch's
#: reproduction script ``examples/scripts/rl_clipup.py`` configures it): ClipUp's ``max_speed`` 0.015, its step size
#: (the centre's learning rate) ``center_lr_fraction`` = 0.75 of the max speed (the script's choice; the paper's 0.5,
#: with 0.75 doing better on Humanoid in its section 5.4), momentum 0.9 (ClipUp's), an initial radius ``||sigma||``
#: of ``radius_fraction`` = 15 max speeds, the width's learning rate 0.1 and at most 20% change of it per iteration
#: (``stdev_max_change``), PGPE's symmetric (mirrored) sampling and centred ranks. One departure: ``popsize`` 16
#: (8 mirrored pairs, as sep-CMA-ES's 16 and ARS's 8 directions) instead of the paper's 100 growing to 800, which at
#: this protocol's budgets of 1e6-3e6 steps would leave a few dozen iterations. ``episodes``, ``n_envs``: as
#: :data:`SEPCMA`'s.
PGPE: dict[str, Any] = dict(
    popsize=16,
    episodes=1,
    max_speed=0.015,
    center_lr_fraction=0.75,
    momentum=0.9,
    radius_fraction=15.0,
    stdev_learning_rate=0.1,
    stdev_max_change=0.2,
    n_envs=1,
)


class ClippedLinearPolicy(LinearPolicy):
    """
    ARS's linear policy (sb3-contrib's ``LinearPolicy``: ``clip(W x, low, high)``, no bias, no tanh) on the package's
    flat-parameter forward, for :class:`LinearSearch`: the package's :class:`~sb3_vbppe.common.policies.LinearPolicy`
    with its output left unsquashed and clipped to the bounds, acting with its mean parameters (no ensemble), its
    inputs normalised by its :class:`~sb3_vbppe.common.obs_norm.ObservationNormalizer` when it has one. ``theta`` is
    ``W`` (``(action_dim, obs_dim)`` row-major, as ARS's ``load_from_vector`` reads it) then the bias, which
    :meth:`LinearSearch.thetas` keeps at 0. ``Box`` actions only.
    """

    def __init__(self, observation_space: Any, action_space: Any, **kwargs: Any) -> None:
        super().__init__(observation_space, action_space, ensemble_size=0, **kwargs)
        if self._box_shape is None:
            raise ValueError(f"ClippedLinearPolicy needs Box actions, got {action_space}")
        self._squash_output = False  # the rollouts' BatchedNetwork and SB3's predict then clip instead of squashing

    def to_env_actions(self, outputs: th.Tensor | np.ndarray) -> np.ndarray:
        """The outputs ``W x + b``, clipped to the action bounds (as SB3's ``predict`` clips ARS's)."""
        if isinstance(outputs, th.Tensor):
            outputs = outputs.cpu().numpy()
        assert self._box_shape is not None
        space = self.action_space
        actions = np.clip(outputs.reshape(self._box_shape), space.low, space.high)  # type: ignore[attr-defined]
        return actions.astype(self._action_dtype, copy=False)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        """``W x + b`` with the mean parameters (SB3's ``predict`` clips it to the bounds)."""
        del deterministic
        features = self.extract_features(observation, self.features_extractor).float()
        if self.obs_normalizer is not None:
            features = self.obs_normalizer.normalize_tensor(features)
        return self.forward_batched(self.mean_params.unsqueeze(0), features.unsqueeze(0))[0]


class _Uncounted:
    """The rollout engine's sink for :class:`LinearSearch`, which counts its steps from the episodes' lengths instead."""

    def on_steps(self, n_steps: int, local_vars: dict[str, Any]) -> bool:
        return True

    def on_episodes(self, infos: list[dict[str, Any]], dones: np.ndarray) -> None:
        pass


class LinearSearch(ABC):
    """
    An ask/tell search over the weights of :class:`ClippedLinearPolicy` on ``task`` (the module docstring says how it
    runs); a subclass supplies :meth:`_ask`, :meth:`_tell` and :meth:`_center`.

    :param task: the gymnasium id
    :param seed: the run's seed (the env seeds and the search's samples, two streams spawned from it)
    :param settings: the subclass's defaults, updated by the caller's
    """

    def __init__(self, task: str, seed: int, settings: dict[str, Any]) -> None:
        from stable_baselines3.common.env_util import make_vec_env

        from benchmarks.mujoco import zoo_entry

        self.settings = settings
        ars = zoo_entry("ars", task)
        self.alive_bonus_offset = float(ars.get("alive_bonus_offset", 0.0))
        normalize = eval(ars["normalize"], {"dict": dict}) if ars.get("normalize") else {}
        self.env = make_vec_env(task, n_envs=int(self.settings["n_envs"]), seed=seed)
        self.policy = ClippedLinearPolicy(
            self.env.observation_space,
            self.env.action_space,
            normalize_observations=bool(normalize.get("norm_obs", True)) if normalize else False,
        )
        (n_in, n_out), *_ = self.policy.layer_sizes
        self.n_weights = n_in * n_out
        env_stream, sample_stream = np.random.SeedSequence(seed).spawn(2)
        self.rng = np.random.default_rng(env_stream)
        #: the search's own generator (its samples), apart from the envs'
        self.sampler = np.random.default_rng(sample_stream)
        self.num_timesteps = 0
        #: a termination report of the search (pycma's) and the steps at which it came, if any; the run goes on
        self.stopped: tuple[dict[str, Any], int] | None = None

    @abstractmethod
    def _ask(self) -> np.ndarray:
        """This iteration's candidate weights, ``(popsize, n_weights)``."""

    @abstractmethod
    def _tell(self, fitness: np.ndarray) -> None:
        """The fitness (to maximise) of the candidates of the last :meth:`_ask`, in their order."""

    @abstractmethod
    def _center(self) -> np.ndarray:
        """The search distribution's centre, the weights the policy acts with."""

    def _after_iteration(self) -> None:
        """A hook after each iteration's update (and the policy's move to the new centre); nothing by default."""
        return None

    def thetas(self, weights: np.ndarray) -> np.ndarray:
        """The policy's parameter vectors ``(n, D)`` (float32) for weight vectors ``(n, n_weights)``: the bias 0."""
        weights = np.atleast_2d(np.asarray(weights, dtype=np.float32))
        bias = np.zeros((weights.shape[0], self.policy.n_params - self.n_weights), dtype=np.float32)
        return np.concatenate([weights, bias], axis=1)

    def _act_with(self, weights: np.ndarray) -> None:
        theta = th.as_tensor(self.thetas(weights)[0])
        self.policy.set_acting_params(theta, th.zeros(0, self.policy.n_params))

    def predict(self, observation: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The centre policy's (clipped) actions, as SB3's ``predict``."""
        return self.policy.predict(observation, deterministic=deterministic)

    def learn(self, total_timesteps: int, on_iteration_start: Any = None) -> LinearSearch:
        """Iterate until ``num_timesteps >= total_timesteps``, calling ``on_iteration_start()`` before each iteration."""
        from sb3_vbppe.rollout import JOB_SEED_MODULUS, run_vec_env

        episodes = int(self.settings["episodes"])
        while self.num_timesteps < total_timesteps:
            if on_iteration_start is not None:
                on_iteration_start()
            candidates = self._ask()
            env_seed = int(self.rng.integers(JOB_SEED_MODULUS))
            result = run_vec_env(self.policy, self.env, self.thetas(candidates), episodes, env_seed, _Uncounted())
            assert result is not None  # the sink never stops
            self.num_timesteps += int(result.lengths.sum())
            if self.policy.obs_normalizer is not None and result.obs_moments is not None:
                self.policy.obs_normalizer.update(result.obs_moments)
            fitness = (result.returns + self.alive_bonus_offset * result.lengths).mean(axis=1)
            self._tell(fitness)
            self._act_with(self._center())
            self._after_iteration()
        return self


class SepCMA(LinearSearch):
    """
    sep-CMA-ES (:data:`SEPCMA`), driven by pycma's ask/tell, minimising the negative fitness. pycma samples from the
    run's own generator (option ``randn``), not numpy's global one.

    :param task: the gymnasium id
    :param seed: the run's seed
    :param settings: :data:`SEPCMA`'s keys
    """

    def __init__(self, task: str, seed: int, settings: dict[str, Any] | None = None) -> None:
        import cma

        super().__init__(task, seed, {**SEPCMA, **(settings or {})})
        sampler = self.sampler
        options = {
            "popsize": int(self.settings["popsize"]),
            "CMA_diagonal": True,
            "randn": lambda *shape: sampler.standard_normal(shape),
            "seed": np.nan,  # pycma's numpy-global seeding is off: it samples from `randn`
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
        }
        self.es = cma.CMAEvolutionStrategy(np.zeros(self.n_weights), float(self.settings["sigma0"]), options)
        self._asked: list[np.ndarray] = []
        self._act_with(self.es.mean)

    def _ask(self) -> np.ndarray:
        self._asked = self.es.ask()
        return np.array(self._asked)

    def _tell(self, fitness: np.ndarray) -> None:
        self.es.tell(self._asked, (-fitness).tolist())

    def _center(self) -> np.ndarray:
        return np.asarray(self.es.mean)

    def _after_iteration(self) -> None:
        if self.stopped is None and self.es.stop():
            self.stopped = (dict(self.es.stop()), self.num_timesteps)


class PGPEClipUp(LinearSearch):
    """
    PGPE with ClipUp (:data:`PGPE`), evotorch's functional ``pgpe`` / ``pgpe_ask`` / ``pgpe_tell``, maximising the
    fitness, started at ``W = 0`` (ARS's start). evotorch samples from torch's global generator: each iteration's
    sample runs inside ``torch.random.fork_rng`` seeded from the run's own generator, so that nothing else in the
    process moves it and it moves nothing else.

    :param task: the gymnasium id
    :param seed: the run's seed
    :param settings: :data:`PGPE`'s keys
    """

    def __init__(self, task: str, seed: int, settings: dict[str, Any] | None = None) -> None:
        from evotorch.algorithms.functional import pgpe

        super().__init__(task, seed, {**PGPE, **(settings or {})})
        max_speed = float(self.settings["max_speed"])
        self.state = pgpe(
            center_init=th.zeros(self.n_weights, dtype=th.float32),
            center_learning_rate=float(self.settings["center_lr_fraction"]) * max_speed,
            stdev_learning_rate=float(self.settings["stdev_learning_rate"]),
            objective_sense="max",
            ranking_method="centered",
            optimizer="clipup",
            optimizer_config={"max_speed": max_speed, "momentum": float(self.settings["momentum"])},
            radius_init=float(self.settings["radius_fraction"]) * max_speed,
            stdev_max_change=float(self.settings["stdev_max_change"]),
            symmetric=True,
        )
        self._asked = th.zeros(0, self.n_weights)
        self._act_with(self._center())

    def _ask(self) -> np.ndarray:
        from evotorch.algorithms.functional import pgpe_ask

        with th.random.fork_rng(devices=[]):
            th.manual_seed(int(self.sampler.integers(2**62)))
            self._asked = pgpe_ask(self.state, popsize=int(self.settings["popsize"]))
        return self._asked.numpy().astype(np.float64)

    def _tell(self, fitness: np.ndarray) -> None:
        from evotorch.algorithms.functional import pgpe_tell

        evals = th.as_tensor(fitness, dtype=self._asked.dtype)
        self.state = pgpe_tell(self.state, self._asked, evals)

    def _center(self) -> np.ndarray:
        return self.state.optimizer_state.center.numpy().astype(np.float64)

    @property
    def stdev(self) -> np.ndarray:
        """The search distribution's standard deviations (per weight)."""
        return self.state.stdev.numpy().astype(np.float64)
