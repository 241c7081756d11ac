"""Deprecated: the evaluator seam moved to :mod:`sb3_vbppe.rollout.evaluator` (this name goes in the next release)."""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_vbppe.common._deprecated import moved

if TYPE_CHECKING:
    from sb3_vbppe.common.base import ParameterExplorationAlgorithm

__getattr__ = moved(
    __name__,
    dict.fromkeys(["Evaluator", "InProcessEvaluator", "PopulationRequest"], "sb3_vbppe.rollout.evaluator")
    | dict.fromkeys(["PopulationResult", "job_seeds", "JOB_SEED_MODULUS"], "sb3_vbppe.rollout.engine"),
)


def report_finished_episodes(
    algo: ParameterExplorationAlgorithm, callback: BaseCallback, n_steps: int, episode_infos: list[dict[str, Any]]
) -> bool:
    """Deprecated: feed a batch of finished episodes to ``algo`` and ``callback`` (evaluators now get a sink)."""
    from sb3_vbppe.common.base import _TrainingSink

    warnings.warn(
        "sb3_vbppe.common.evaluation.report_finished_episodes is deprecated: evaluators get a RolloutSink "
        "(sb3_vbppe.rollout.evaluator)",
        DeprecationWarning,
        stacklevel=2,
    )
    sink = _TrainingSink(algo, callback)
    dones = np.ones(len(episode_infos), dtype=bool)
    keep_going = sink.on_steps(n_steps, {"dones": dones, "infos": episode_infos, "n_steps": n_steps})
    sink.on_episodes(episode_infos, dones)
    return keep_going
