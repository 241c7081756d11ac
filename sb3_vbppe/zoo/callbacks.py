"""
The zoo's trial evaluation (``-optimize``) fitted to whole iterations.

rl_zoo3's ``TrialEvalCallback`` evaluates the model every ``n_timesteps / n_evaluations`` steps and reports the mean
return to the Optuna trial, which may prune it. VBPPE and EPHE-RW change the model only at the end of an iteration of
``J * K`` episodes, which can be longer than that interval (and than the whole budget of a short trial): every
evaluation inside one iteration would evaluate the same model again, and the value of the trial would be that of the
model before the last update. :class:`IterationTrialEvalCallback` keeps the zoo's
schedule of reports and pruning decisions but evaluates each model once, and evaluates the final model when training
ends, so a trial's value is that of the model ``learn`` returns. Other algorithms get rl_zoo3's behaviour unchanged.
"""

from __future__ import annotations

from typing import Any

from rl_zoo3.callbacks import TrialEvalCallback
from stable_baselines3.common.callbacks import EvalCallback

from sb3_vbppe.common.base import ParameterExplorationAlgorithm


class IterationTrialEvalCallback(TrialEvalCallback):
    """
    rl_zoo3's ``TrialEvalCallback`` (same arguments) that evaluates a VBPPE/EPHE-RW model once per iteration.

    At each of the zoo's evaluation points (every ``eval_freq`` calls) the trial gets a report as in rl_zoo3: a fresh
    evaluation if an iteration has completed since the last one, else the last evaluation's mean return again (the
    model is the same). At the end of training (not pruned), a model not yet evaluated is evaluated, so that
    ``last_mean_reward``, which the zoo returns as the trial's value, is the final model's.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        #: the iteration count of the model evaluated last (``None``: no evaluation yet)
        self.evaluated_iteration: int | None = None

    def _iteration(self) -> int | None:
        """The model's completed iterations, or ``None`` for a model of another algorithm."""
        if isinstance(self.model, ParameterExplorationAlgorithm):
            return int(self.model.n_iterations)
        return None

    def _on_step(self) -> bool:
        iteration = self._iteration()
        if iteration is None or not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
            return super()._on_step()
        if iteration != self.evaluated_iteration:
            self.evaluated_iteration = iteration
            return super()._on_step()
        # The model has not changed since it was evaluated: report that evaluation again, at this point's index.
        self.eval_idx += 1
        self.trial.report(self.last_mean_reward, self.eval_idx)
        if self.trial.should_prune():
            self.is_pruned = True
            return False
        return True

    def _on_training_end(self) -> None:
        super()._on_training_end()
        iteration = self._iteration()
        if iteration is None or self.eval_freq <= 0 or self.is_pruned or iteration == self.evaluated_iteration:
            return
        self.evaluated_iteration = iteration
        # EvalCallback evaluates when n_calls % eval_freq == 0: with eval_freq = 1 it evaluates now.
        eval_freq, self.eval_freq = self.eval_freq, 1
        try:
            EvalCallback._on_step(self)
        finally:
            self.eval_freq = eval_freq
