"""
Gymnasium's ``Pendulum-v1`` as an SB3 ``VecEnv`` that steps ``N`` pendulums as numpy arrays.

Step for step it is ``DummyVecEnv([lambda: Monitor(gym.make("Pendulum-v1"))] * N)`` from the same states: the same
dynamics and float32/float64 arithmetic as ``gymnasium.envs.classic_control.PendulumEnv`` (with numpy >= 2's promotion
rules), float64 state, float32 observations, truncation after 200 steps with SB3's auto-reset
(``info["terminal_observation"]``, ``info["TimeLimit.truncated"]``) and Monitor-style ``info["episode"]`` at each
episode's end. Rewards are float64 (as the env returns them; ``DummyVecEnv`` rounds them to float32).

One difference on purpose: initial states come from one generator for the whole batch (seeded by ``seed(s)`` /
``VecPendulum(n, seed=s)``), not from one gymnasium generator per env, so a reset of 676 pendulums is one numpy call.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_vbppe.common.validation import check_int
from sb3_vbppe.envs.seeding import seeded_uniform

#: Physical constants of gymnasium's PendulumEnv (g is its default).
MAX_SPEED = 8.0
MAX_TORQUE = 2.0
DT = 0.05
GRAVITY = 10.0
MASS = 1.0
LENGTH = 1.0
#: Initial angle and angular velocity are uniform in ``[-INIT_HIGH, INIT_HIGH]`` (gymnasium's DEFAULT_X, DEFAULT_Y).
INIT_HIGH = np.array([np.pi, 1.0])
#: ``Pendulum-v1``'s ``max_episode_steps``.
MAX_EPISODE_STEPS = 200


def angle_normalize(x: np.ndarray) -> np.ndarray:
    """Wrap angles into ``[-pi, pi)`` as gymnasium does."""
    return ((x + np.pi) % (2 * np.pi)) - np.pi


class _ReusedInfo(dict):  # type: ignore[type-arg]
    """
    The empty info dict of a running episode, returned again at later steps while it stays empty: every method that
    writes sets the flag ``written`` (shared by one env's dicts), so :meth:`VecPendulum.step_wait` replaces written
    dicts without looking at all of them at every step.
    """

    __slots__ = ("_written",)

    def __init__(self, written: list[bool]) -> None:
        super().__init__()
        self._written = written

    def __setitem__(self, key: Any, value: Any) -> None:
        self._written[0] = True
        super().__setitem__(key, value)

    def __delitem__(self, key: Any) -> None:
        self._written[0] = True
        super().__delitem__(key)

    def __ior__(self, other: Any) -> _ReusedInfo:  # type: ignore[override,misc]
        self._written[0] = True
        return super().__ior__(other)  # type: ignore[return-value]

    def update(self, *args: Any, **kwargs: Any) -> None:
        self._written[0] = True
        super().update(*args, **kwargs)

    def setdefault(self, key: Any, default: Any = None) -> Any:
        self._written[0] = True
        return super().setdefault(key, default)

    def pop(self, *args: Any) -> Any:
        self._written[0] = True
        return super().pop(*args)

    def popitem(self) -> tuple[Any, Any]:
        self._written[0] = True
        return super().popitem()

    def clear(self) -> None:
        self._written[0] = True
        super().clear()


class VecPendulum(VecEnv):
    """
    ``N`` independent ``Pendulum-v1`` environments stepped together.

    :param n_envs: number of pendulums
    :param seed: seed of the batch generator of initial states; ``None``: fresh entropy
    :param max_episode_steps: truncation length (``Pendulum-v1``: 200)
    :param g: gravity (gymnasium's default 10.0)
    """

    def __init__(
        self, n_envs: int, seed: int | None = None, max_episode_steps: int = MAX_EPISODE_STEPS, g: float = GRAVITY
    ) -> None:
        n_envs = check_int("n_envs", n_envs, low=1)
        self.render_mode = None
        high = np.array([1.0, 1.0, MAX_SPEED], dtype=np.float32)
        super().__init__(
            n_envs,
            spaces.Box(low=-high, high=high, dtype=np.float32),
            spaces.Box(low=-MAX_TORQUE, high=MAX_TORQUE, shape=(1,), dtype=np.float32),
        )
        self.max_episode_steps = check_int("max_episode_steps", max_episode_steps, low=1)
        self.g = float(g)
        self._theta = np.zeros(n_envs)
        self._theta_dot = np.zeros(n_envs)
        self._sin_theta = np.zeros(n_envs)  # sin(theta) in float64, from the last observation, for the next step
        self.episode_steps = np.zeros(n_envs, dtype=np.int64)
        self.episode_return = np.zeros(n_envs)
        self._t_start = time.time()
        self._rng = np.random.default_rng()
        self._actions = np.zeros((n_envs, 1), dtype=np.float32)
        self._scratch = np.empty(n_envs)  # float64 work array of the in-place step
        #: set by any write into a reused info dict (see :meth:`step_wait`)
        self._infos_written = [False]
        #: the info dicts of the envs whose episode goes on, reused while they stay empty (see :meth:`step_wait`)
        self._empty_infos: list[dict[str, Any]] = [_ReusedInfo(self._infos_written) for _ in range(n_envs)]
        if seed is not None:
            self.seed(seed)

    @property
    def theta(self) -> np.ndarray:
        """Angles ``(n_envs,)`` (float64), read-only: states change only through resets and steps."""
        view = self._theta.view()
        view.flags.writeable = False
        return view

    @property
    def theta_dot(self) -> np.ndarray:
        """Angular velocities ``(n_envs,)`` (float64), read-only."""
        view = self._theta_dot.view()
        view.flags.writeable = False
        return view

    # --- dynamics ---------------------------------------------------------------------------------------------------

    def _observe(self, index: slice | np.ndarray = slice(None)) -> np.ndarray:
        """Observations of envs ``index``; also keeps their ``sin(theta)`` for the next step's dynamics."""
        theta = self._theta[index]
        if isinstance(index, slice):  # all envs: straight into the kept array
            sin_theta = np.sin(theta, out=self._sin_theta)
        else:
            sin_theta = np.sin(theta)
            self._sin_theta[index] = sin_theta
        obs = np.empty((theta.shape[0], 3), dtype=np.float32)
        # float64 results rounded to float32 on output, exactly as gymnasium's np.array(..., dtype=np.float32)
        np.cos(theta, out=obs[:, 0], casting="same_kind")
        obs[:, 1] = sin_theta
        obs[:, 2] = self._theta_dot[index]
        return obs

    def _set_states(self, indices: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Start new episodes in envs ``indices`` from ``states`` ``(len(indices), 2)``; return their observations."""
        self._theta[indices] = states[:, 0]
        self._theta_dot[indices] = states[:, 1]
        self.episode_steps[indices] = 0
        self.episode_return[indices] = 0.0
        return self._observe(indices)

    def seed_each(self, seeds: np.ndarray) -> None:
        """
        Seed the next :meth:`reset` env by env: env ``i`` starts from the state ``reset(seed=seeds[i])`` of gymnasium's
        Pendulum-v1 draws (as :meth:`reset_envs`); later resets go on with the shared generator.
        """
        seeds = np.asarray(seeds, dtype=np.int64)
        if seeds.shape != (self.num_envs,):
            raise ValueError(f"seeds must have one entry per env, shape ({self.num_envs},), got {seeds.shape}")
        self._seeds_each: np.ndarray | None = seeds

    def _reset_envs(self, indices: np.ndarray) -> np.ndarray:
        """New initial states for ``indices``, uniform in ``[-INIT_HIGH, INIT_HIGH]`` as in gymnasium."""
        seeds_each = getattr(self, "_seeds_each", None)
        if seeds_each is not None:
            self._seeds_each = None
            return self.reset_envs(indices, seeds_each[indices])
        if self._seeds[0] is not None:
            self._rng = np.random.default_rng(self._seeds[0])
            self._reset_seeds()
        return self._set_states(indices, self._rng.uniform(low=-INIT_HIGH, high=INIT_HIGH, size=(indices.shape[0], 2)))

    def reset_envs(self, indices: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        """
        Start new episodes in envs ``indices``, env ``indices[i]`` from the initial state that gymnasium's
        ``gym.make("Pendulum-v1").reset(seed=seeds[i])`` draws (``np.random.default_rng(seed)``, then one uniform
        pair, computed for all seeds at once by :func:`~sb3_vbppe.envs.seeding.seeded_uniform`); the other envs are
        untouched. Seeds must lie in ``[0, 2**32)``.

        :return: the observations of those envs, ``(len(indices), 3)``
        """
        states = seeded_uniform(np.asarray(seeds, dtype=np.int64), -INIT_HIGH, INIT_HIGH)  # all seeds in one pass
        return self._set_states(np.asarray(indices), states)

    def reset(self) -> VecEnvObs:
        obs = self._reset_envs(np.arange(self.num_envs))
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs, 1)

    def _advance(self) -> np.ndarray:
        """
        One step of the dynamics for all pendulums, in place; returns the rewards (a new float64 array).

        The same expressions, in the same dtypes and order of operations, as ``PendulumEnv.step`` (``u`` keeps the
        action's dtype, float32), so every value is bit for bit gymnasium's; only the temporaries are reused.
        """
        theta, theta_dot, tmp = self._theta, self._theta_dot, self._scratch
        # np.clip(x, low, high) is minimum(maximum(x, low), high), NaN included; the two ufuncs skip clip's Python wrapper
        u = np.maximum(self._actions[:, 0], -MAX_TORQUE)
        np.minimum(u, MAX_TORQUE, out=u)
        # costs = angle_normalize(theta) ** 2 + 0.1 * theta_dot**2 + 0.001 * (u**2)
        costs = np.add(theta, np.pi)
        np.remainder(costs, 2 * np.pi, out=costs)
        np.subtract(costs, np.pi, out=costs)
        np.square(costs, out=costs)
        np.square(theta_dot, out=tmp)
        np.multiply(tmp, 0.1, out=tmp)
        costs += tmp
        control = np.square(u)
        control *= 0.001
        costs += control
        # theta_dot += (3 g / (2 l) sin(theta) + 3 / (m l^2) u) dt, clipped; theta += theta_dot dt
        np.multiply(self._sin_theta, 3 * self.g / (2 * LENGTH), out=tmp)  # sin(theta), kept by _observe
        np.multiply(u, 3.0 / (MASS * LENGTH**2), out=u)
        tmp += u
        np.multiply(tmp, DT, out=tmp)
        theta_dot += tmp
        np.maximum(theta_dot, -MAX_SPEED, out=theta_dot)
        np.minimum(theta_dot, MAX_SPEED, out=theta_dot)
        np.multiply(theta_dot, DT, out=tmp)
        theta += tmp
        return np.negative(costs, out=costs)

    def _step_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step without auto-reset and infos: ``(obs, rewards, dones)``; ended envs wait for a reset."""
        rewards = self._advance()
        self.episode_steps += 1
        self.episode_return += rewards
        return self._observe(), rewards, self.episode_steps >= self.max_episode_steps

    def step_wait(self) -> VecEnvStepReturn:
        """
        Step all pendulums. ``infos`` is a new list each step; an env whose episode goes on gets an empty dict, and
        these empty dicts are reused from step to step (building 676 dicts was a fifth of the step's time). They are
        ``dict`` subclasses that record any write (a flag shared by this env's dicts, so no step has to look at all of
        them); any dict a consumer wrote into is replaced by a new empty one before the next step returns, so every
        info returned is empty but for the episode ends'.
        """
        obs, rewards, dones = self._step_arrays()
        empty = self._empty_infos
        written = self._infos_written
        if written[0]:
            empty[:] = [info if not info else _ReusedInfo(written) for info in empty]
            written[0] = False
        infos = empty.copy()
        if dones.any():
            ended = dones.nonzero()[0]
            elapsed = round(time.time() - self._t_start, 6)
            terminal = obs[ended]  # a new array: each info gets its own row of it
            returns, lengths = self.episode_return[ended].tolist(), self.episode_steps[ended].tolist()
            for k, i in enumerate(ended.tolist()):
                infos[i] = {
                    "TimeLimit.truncated": True,
                    "terminal_observation": terminal[k],
                    "episode": {"r": round(returns[k], 6), "l": lengths[k], "t": elapsed},
                }
            obs[ended] = self._reset_envs(ended)
        return obs, rewards, dones, infos

    # --- the rest of the VecEnv interface ---------------------------------------------------------------------------

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        # Episode statistics are reported as a Monitor would, so SB3's evaluate_policy may rely on them.
        from stable_baselines3.common.monitor import Monitor

        return [wrapper_class is Monitor for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]


def make_vec_pendulum(n_envs: int = 676, seed: int | None = None, **kwargs: Any) -> VecPendulum:
    """
    A vectorised ``Pendulum-v1`` (see :class:`VecPendulum`), e.g. ``VBPPE("MlpPolicy", make_vec_pendulum(676))``.

    :param n_envs: number of pendulums (default: the paper's ``J * K = 676``)
    :param seed: seed of the first reset
    :param kwargs: passed to :class:`VecPendulum`
    """
    return VecPendulum(n_envs, seed=seed, **kwargs)


def evaluate_pendulum(model: Any, n_episodes: int = 100, seed: int | None = None) -> np.ndarray:
    """
    Returns of ``n_episodes`` complete Pendulum-v1 episodes run at once on a :class:`VecPendulum`, acting with
    ``model.predict(obs, deterministic=True)`` (a model or a policy).

    :return: the episode returns, shape ``(n_episodes,)``
    """
    env = VecPendulum(n_episodes, seed=seed)
    obs = env.reset()
    returns = np.zeros(env.num_envs)
    for _ in range(env.max_episode_steps):
        action, _ = model.predict(obs, deterministic=True)
        obs, rewards, _, _ = env.step(action)
        returns += rewards
    return returns
