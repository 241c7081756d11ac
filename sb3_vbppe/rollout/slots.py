"""
A worker's envs as **slots**: ``n`` envs reset one by one with a seed each and stepped together
(:func:`~sb3_vbppe.rollout.engine.run_jobs` runs a chunk of jobs on them).

* :class:`GymSlots`: ``n`` gymnasium envs; only busy slots are stepped.
* :class:`PendulumSlots`: ``n`` numpy pendulums stepped in one pass (:class:`~sb3_vbppe.envs.VecPendulum`'s dynamics).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_vbppe.envs import pendulum


class Slots(Protocol):
    """A worker's envs, seen as ``num_slots`` slots that are reset per slot with a seed and stepped together."""

    num_slots: int
    observation_space: spaces.Space
    action_space: spaces.Space

    def reset_slots(self, slots: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        """Reset ``slots`` with ``seeds``; return their observations (stacked)."""

    def step_slots(
        self, slots: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step ``slots`` with ``actions``; return ``(obs, rewards, dones, infos)`` for those slots."""

    def close(self) -> None:
        """Release the envs."""


class GymSlots:
    """``n`` gymnasium envs built by ``env_fn``; only busy slots are stepped (a finished episode is never stepped on)."""

    def __init__(self, env_fn: Callable[[], gym.Env], n: int) -> None:
        self.envs = [env_fn() for _ in range(n)]
        self.num_slots = n
        self.observation_space = self.envs[0].observation_space
        self.action_space = self.envs[0].action_space

    def reset_slots(self, slots: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        return np.stack([self.envs[i].reset(seed=int(seed))[0] for i, seed in zip(slots, seeds, strict=True)])

    def step_slots(
        self, slots: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        observations, rewards, dones, infos = [], np.zeros(len(slots)), np.zeros(len(slots), dtype=bool), []
        for row, i in enumerate(slots):
            obs, reward, terminated, truncated, info = self.envs[i].step(actions[row])
            observations.append(obs)
            rewards[row] = float(reward)
            dones[row] = terminated or truncated
            infos.append(info)
        return np.stack(observations), rewards, dones, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()


class PendulumSlots:
    """
    ``n`` numpy ``Pendulum-v1`` envs stepped together (the dynamics of :class:`~sb3_vbppe.envs.VecPendulum`); a slot
    reset with seed ``s`` draws its initial state exactly as gymnasium's ``Pendulum-v1.reset(seed=s)`` does. All slots
    step every time (one numpy pass); idle ones are ignored.
    """

    def __init__(self, n: int) -> None:
        self.vec = pendulum.VecPendulum(n)
        self.num_slots = n
        self.observation_space = self.vec.observation_space
        self.action_space = self.vec.action_space
        self._actions = np.zeros((n, 1), dtype=np.float32)
        #: the (empty) step infos of the pendulum: one shared dict, only read by :func:`run_jobs`
        self._no_infos: list[dict[str, Any]] = [{}] * n

    def reset_slots(self, slots: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        return self.vec.reset_envs(slots, seeds)

    def step_slots(
        self, slots: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        self._actions[slots] = actions.reshape(len(slots), 1)
        self.vec.step_async(self._actions)
        obs, rewards, dones = self.vec._step_arrays()  # no auto-reset: the next job's reset_slots starts each slot
        infos = self._no_infos[: slots.size]
        if slots.size == self.num_slots:  # all busy: slots is arange(n)
            return obs, rewards, dones, infos
        return obs[slots], rewards[slots], dones[slots], infos

    def close(self) -> None:
        self.vec.close()


#: Envs with a numpy batch implementation for the workers (``RayEvaluator(..., vectorized=True)``).
VECTORIZED_SLOTS: dict[str, Callable[[int], Slots]] = {"Pendulum-v1": PendulumSlots}


def check_vectorized(env: str | Callable[[], gym.Env], vectorized: bool) -> None:
    """Raise ``ValueError`` if ``vectorized`` is asked for an env without a numpy batch version."""
    if vectorized and (not isinstance(env, str) or env not in VECTORIZED_SLOTS):
        raise ValueError(f"vectorized=True needs an env id with a numpy batch version {sorted(VECTORIZED_SLOTS)}, got {env!r}")


def make_slots(env: str | Callable[[], gym.Env], n: int, vectorized: bool = False) -> Slots:
    """
    A worker's ``n`` env slots.

    :param env: a registered env id or a zero-argument callable returning a gymnasium ``Env``
    :param n: number of slots (envs per worker)
    :param vectorized: use the numpy batch implementation of ``env`` (:data:`VECTORIZED_SLOTS`)
    """
    check_vectorized(env, vectorized)
    if vectorized:
        assert isinstance(env, str)
        return VECTORIZED_SLOTS[env](n)
    if isinstance(env, str):
        env_id = env
        return GymSlots(lambda: gym.make(env_id), n)
    return GymSlots(env, n)
