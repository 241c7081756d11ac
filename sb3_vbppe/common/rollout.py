"""Deprecated: the rollout engine moved to :mod:`sb3_vbppe.rollout` (this name goes in the next release)."""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_vbppe.common._deprecated import moved
from sb3_vbppe.rollout.engine import PopulationResult, run_vec_env

if TYPE_CHECKING:
    from sb3_vbppe.common.base import ParameterExplorationAlgorithm

__getattr__ = moved(__name__, {"IDLE": "sb3_vbppe.rollout.scheduler", "EpisodeScheduler": "sb3_vbppe.rollout.scheduler"})


def evaluate_population(
    algo: ParameterExplorationAlgorithm,
    env: VecEnv,
    candidates: th.Tensor,
    n_episodes: int,
    callback: BaseCallback,
    env_seed: int,
) -> PopulationResult | None:
    """Deprecated: :func:`sb3_vbppe.rollout.run_vec_env` (with a sink, not the algorithm)."""
    from sb3_vbppe.common.base import _TrainingSink

    warnings.warn(
        "sb3_vbppe.common.rollout.evaluate_population is deprecated: use sb3_vbppe.rollout.run_vec_env",
        DeprecationWarning,
        stacklevel=2,
    )
    table = candidates.detach().cpu().numpy()
    return run_vec_env(algo.policy, env, table, n_episodes, env_seed, _TrainingSink(algo, callback))
