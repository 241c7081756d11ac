"""
What the rollout engine needs of the rest of the package, as protocols: the engine imports nothing of the algorithms.

* :class:`RolloutPolicy`: the policy's network and its observation/action conversions
  (:class:`~sb3_vbppe.common.policies.ParameterPolicy` is one).
* :class:`RolloutSink`: where an evaluation reports the env steps it took and the episodes that finished (the
  algorithm's counters, info buffer and callback, :class:`~sb3_vbppe.common.base.ParameterExplorationAlgorithm`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

if TYPE_CHECKING:
    from sb3_vbppe.rollout.batched import BatchedNetwork


class ObservationNormalizerLike(Protocol):
    """The frozen observation normalisation of an iteration (:class:`~sb3_vbppe.common.obs_norm.ObservationNormalizer`)."""

    def mean_array(self) -> np.ndarray: ...

    def normalize(self, features: np.ndarray) -> np.ndarray: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state_dict: dict[str, Any]) -> Any: ...


class RolloutPolicy(Protocol):
    """The network of a parameter-space policy as the engine runs it: ``G`` parameter vectors at once, in numpy."""

    observation_space: spaces.Space
    obs_dim: int
    layer_sizes: list[tuple[int, int]]
    activation_fn: type[nn.Module]

    @property
    def squash_output(self) -> bool: ...

    @property
    def obs_normalizer(self) -> ObservationNormalizerLike | None: ...

    def obs_to_array(self, observation: np.ndarray) -> np.ndarray:
        """Batched raw observations to flat float32 features ``(n, obs_dim)``."""

    def batched_network(self, params: th.Tensor | np.ndarray) -> BatchedNetwork:
        """The numpy forward for a ``(G, D)`` parameter table."""

    def to_env_actions(self, outputs: np.ndarray) -> np.ndarray:
        """Network outputs ``(n, action_dim)`` to env actions."""

    def _get_constructor_parameters(self) -> dict[str, Any]:
        """The arguments that rebuild the policy (a Ray worker builds its own copy from them)."""


class RolloutSink(Protocol):
    """
    Where an evaluation reports its progress, as SB3's ``collect_rollouts`` feeds an algorithm: per VecEnv step (or per
    batch of finished jobs on Ray) :meth:`on_steps`, then :meth:`on_episodes` for the episodes that ended.
    """

    def on_steps(self, n_steps: int, local_vars: dict[str, Any]) -> bool:
        """
        ``n_steps`` env steps were taken: count them (``num_timesteps``), hand ``local_vars`` to the callback
        (``update_locals``: at least ``dones`` and ``infos``) and call its ``on_step``.

        :return: ``False`` to stop training
        """

    def on_episodes(self, infos: list[dict[str, Any]], dones: np.ndarray) -> None:
        """Episodes ended: ``infos`` (each with Monitor's ``info["episode"]``) enter the episode statistics."""
