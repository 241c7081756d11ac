"""
A research prototype, not a package option: the reward regression with a kernel on the policy's *actions* instead of
its weights. Measured on Pendulum by ``benchmarks/sample_efficiency.py`` (variant token ``Q<n>``;
``benchmarks/results/reward_model.md``, fifth round).

Why: the package's regression (:class:`~sb3_vbppe.vbppe.reward_models.GaussianProcess`) compares candidates by their
whitened weights, and in Pendulum's 1841 dimensions all pairs of draws are about equally far apart, so at ``K = 1``
its marginal likelihood cannot tell signal from noise (``docs/algorithm.md``, section 11). Two policies that act
alike earn alike whatever their weights, so here each candidate is described by what it does: its actions on ``n``
fixed Pendulum states (angle uniform in ``[-pi, pi]``, angular velocity uniform in ``[-8, 8]``, drawn once per run
from :data:`STATES_SEED`), a vector of ``n`` numbers in ``[-1, 1]``. The features are scaled so that the median
squared distance between the iteration's and the history's points, divided by ``n``, is 2 (what it is for two draws
in the whitened weights), and the regression is the package's own GP
(:func:`~sb3_vbppe.vbppe.gaussian_process.regression_estimate`, squared-exponential kernel, hyperparameters by
marginal likelihood, with ``iteration_offsets`` if the variant asks for them) on those features: the reward model
:class:`ActionKernelRegression`. The history is the features and mean fitness of the last ``history`` iterations
(plain Python state: these models are not for saving or resuming).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from stable_baselines3.common.type_aliases import GymEnv

from sb3_vbppe import VBPPE
from sb3_vbppe.common.policies import ParameterPolicy
from sb3_vbppe.common.reward_model import RewardEstimate, RewardModel, RewardModelContext, ScoredCandidates
from sb3_vbppe.vbppe.gaussian_process import regression_estimate
from sb3_vbppe.vbppe.reward_models import GaussianProcess
from sb3_vbppe.vbppe.vbppe import DEPRECATED_ARGUMENTS, reward_model_argument

#: Seed of the fixed states the actions are read on (the same in every run).
STATES_SEED = 12345
#: Pendulum-v1's largest angular velocity.
MAX_SPEED = 8.0


def pendulum_states(n: int, seed: int = STATES_SEED) -> np.ndarray:
    """``n`` Pendulum observations ``(cos a, sin a, a')``, ``a`` uniform in ``[-pi, pi]``, ``a'`` in ``[-8, 8]``."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(-math.pi, math.pi, n)
    speed = rng.uniform(-MAX_SPEED, MAX_SPEED, n)
    return np.stack([np.cos(angle), np.sin(angle), speed], axis=1).astype(np.float32)


class ActionKernelRegression(RewardModel):
    """
    The reward regression on the candidates' actions at fixed states (the module docstring). Its policy is set by
    :class:`ActionKernelVBPPE` once the algorithm has built it; its history is plain Python state (not saved).

    :param history: ``N`` >= 0, the earlier iterations it also fits on
    :param states: the fixed observations ``(n, 3)``
    :param iteration_offsets: give each iteration its own fixed offset (as
        :class:`~sb3_vbppe.experimental.ExperimentalGaussianProcess`'s option)
    """

    def __init__(self, history: int, states: np.ndarray, iteration_offsets: bool = False) -> None:
        self.history = int(history)
        self.states = states
        self.iteration_offsets = iteration_offsets
        self.policy: ParameterPolicy | None = None
        self.feature_history: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=max(self.history, 1))

    def bind(self, context: RewardModelContext) -> None:
        super().bind(context)
        self.feature_history.clear()

    def _arguments(self) -> dict[str, Any]:
        return {"history": self.history, "states": len(self.states), "iteration_offsets": self.iteration_offsets}

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state["policy"] = None  # the algorithm's own, set again by ActionKernelVBPPE
        state["feature_history"] = deque(maxlen=max(self.history, 1))
        return state

    def features(self, theta: np.ndarray) -> np.ndarray:
        """The actions in ``[-1, 1]`` of each candidate ``(G, D)`` on the fixed states: ``(G, n * action_dim)``."""
        if self.policy is None:
            raise RuntimeError(f"{self!r} has no policy yet (ActionKernelVBPPE sets it)")
        network = self.policy.batched_network(np.asarray(theta, dtype=np.float32))
        inputs = np.ascontiguousarray(np.broadcast_to(self.states, (theta.shape[0], *self.states.shape)))
        return np.asarray(network(inputs), dtype=np.float64).reshape(theta.shape[0], -1)

    def estimate(self, scored: ScoredCandidates) -> RewardEstimate:
        theta, fitness = scored.theta, scored.fitness
        current = self.features(theta)
        kept = list(self.feature_history) if self.history else []
        old = np.concatenate([f for f, _ in kept]) if kept else np.zeros((0, current.shape[1]))
        old_fitness = np.concatenate([y for _, y in kept]) if kept else np.zeros(0)
        points = np.concatenate([current, old])
        sq = np.sum((points[:, None, :] - points[None, :, :]) ** 2, axis=-1)
        median = float(np.median(sq[np.triu_indices(points.shape[0], 1)])) if points.shape[0] > 1 else 0.0
        factor = math.sqrt(2.0 * points.shape[1] / median) if median > 0.0 else 1.0
        z = points * factor
        ones = np.ones(points.shape[1])
        estimate = regression_estimate(
            z[: theta.shape[0]],
            fitness,
            np.zeros(points.shape[1]),
            ones,
            (z[theta.shape[0] :], old_fitness),
            "rbf",
            iteration_offsets=self.iteration_offsets,
        )
        if self.history:
            self.feature_history.append((current, np.asarray(fitness, dtype=np.float64).mean(axis=1)))
        return estimate


class ActionKernelVBPPE(VBPPE):
    """
    VBPPE whose reward regression compares candidates by their actions on fixed states (the module docstring).

    :param action_states: ``n``, the number of fixed states
    :param kwargs: :class:`~sb3_vbppe.VBPPE`'s, with a :class:`~sb3_vbppe.vbppe.reward_models.GaussianProcess`
        reward model (or its 0.2.0 spelling, ``reward_model="regression"``), whose ``history`` (and
        ``iteration_offsets``) the action kernel takes
    """

    def __init__(
        self, policy: str | type[ParameterPolicy], env: GymEnv | str | None, action_states: int = 32, **kwargs: Any
    ) -> None:
        deprecated = {key: kwargs.pop(key) for key in DEPRECATED_ARGUMENTS if key in kwargs}
        regression = reward_model_argument(kwargs.pop("reward_model", None), deprecated)
        if not isinstance(regression, GaussianProcess):
            raise ValueError(f"ActionKernelVBPPE needs a GaussianProcess reward model, got {regression!r}")
        model = ActionKernelRegression(
            regression.history, pendulum_states(int(action_states)), iteration_offsets=regression._iteration_offsets
        )
        super().__init__(policy, env, reward_model=model, **kwargs)
        self.reward_model.policy = self.policy  # type: ignore[attr-defined]  # the model holds its own copy
