"""
What an iteration did, in public: :class:`IterationRecord` (``model.last_iteration``) and :class:`IterationCallback`,
the SB3-style callback hook that runs after each update of the search distribution.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from sb3_vbppe.common.temperature import SolveStatus, TemperatureSolution


def _frozen(array: np.ndarray) -> np.ndarray:
    copy = np.array(array, copy=True)
    copy.flags.writeable = False
    return copy


@dataclass(frozen=True)
class IterationRecord:
    """
    One completed iteration of Algorithm 1 (its arrays are read-only copies).

    :ivar iteration: its number, 1 for the first (``model.n_iterations`` right after it)
    :ivar num_timesteps: the model's env-step counter when it completed
    :ivar theta: the candidates ``(J, D)`` (float64), in the order of the rows below
    :ivar returns: raw, undiscounted episode returns ``(J, K)``
    :ivar lengths: episode lengths ``(J, K)``
    :ivar r_tilde: the posterior mean of each candidate's mean fitness ``(J,)`` (Algorithm 1, line 8)
    :ivar v_tilde: its posterior variance ``(J,)``
    :ivar solution: the temperature solve (eqs. 10-14): ``beta``, ``c1``, ``kl``, ``ess``, ``status`` and the weights
        of all weighted samples (this iteration's candidates first, then any reused ones)
    :ivar n_reused: samples of earlier iterations weighted in this update (``reuse_iterations``)
    :ivar reward_fallback: the reward model's named fallback, if it took one (``None``: its own estimate)
    :ivar reward_diagnostics: what the reward model reports of its fit (e.g. the regression's number of points,
        hyperparameters and fit quality), also logged as ``train/reward_model/<key>``
    :ivar step_diagnostics: what the step control reports (its global factor, path length or speed, the step's norm),
        also logged as ``train/step_control/<key>``; empty without one
    :ivar rollout_seconds: wall-clock time of the evaluation (the episodes)
    :ivar update_seconds: wall-clock time of the rest: sampling, the reward estimate, the solve and the update
    """

    iteration: int
    num_timesteps: int
    theta: np.ndarray
    returns: np.ndarray
    lengths: np.ndarray
    r_tilde: np.ndarray
    v_tilde: np.ndarray
    solution: TemperatureSolution
    n_reused: int
    rollout_seconds: float
    update_seconds: float
    reward_fallback: str | None = None
    reward_diagnostics: Mapping[str, float] = field(default_factory=dict)
    step_diagnostics: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("theta", "returns", "lengths", "r_tilde", "v_tilde"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    @property
    def beta(self) -> float:
        """The inverse temperature of the solve."""
        return self.solution.beta

    @property
    def c1(self) -> float:
        """The KL budget used."""
        return self.solution.c1

    @property
    def kl(self) -> float:
        """The sample KL of the weights."""
        return self.solution.kl

    @property
    def ess(self) -> float:
        """The effective sample size of the weights."""
        return self.solution.ess

    @property
    def status(self) -> SolveStatus:
        """Which constraint decided the solve."""
        return self.solution.status


class IterationCallback(BaseCallback):
    """
    A callback with one more event: :meth:`on_iteration_end`, after each completed iteration (the search distribution
    updated, ``model.last_iteration`` and ``model.n_iterations`` current, before the iteration's logs are dumped, so
    values recorded with ``self.logger.record`` land in its row). Subclass it and override :meth:`_on_iteration_end`;
    it works alone or in a ``CallbackList`` with SB3's own callbacks.

    Returning ``False`` from :meth:`_on_iteration_end` stops training after this iteration, which is kept (unlike a
    ``False`` from ``on_step``, which stops inside an iteration and discards it).
    """

    def _on_step(self) -> bool:
        return True

    def on_iteration_end(self) -> bool:
        """Called by the algorithm after each update; returns whether to continue training."""
        return bool(self._on_iteration_end())

    def _on_iteration_end(self) -> bool:
        """Override: what to do after each iteration (``False``: stop training)."""
        return True


def notify_iteration_end(callback: BaseCallback) -> bool:
    """
    Call :meth:`IterationCallback.on_iteration_end` on ``callback`` and on every callback inside it through
    ``CallbackList`` (all of them, even after one asks to stop); return whether all want to continue.
    """
    if isinstance(callback, CallbackList):
        results = [notify_iteration_end(child) for child in callback.callbacks]
        return all(results)
    if isinstance(callback, IterationCallback):
        return callback.on_iteration_end()
    return True
