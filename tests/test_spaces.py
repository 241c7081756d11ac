"""Observation and action spaces: what the policies accept (Box and Discrete) and the clear refusal of the others."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_vbppe import EPHERW, VBPPE
from tests._helpers import SMALL


class _SpaceEnv(gym.Env):
    def __init__(self, observation_space, action_space):
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, True, False, {}


@pytest.mark.parametrize(
    "observation_space, action_space, match",
    [
        (spaces.Box(-1, 1, (3,)), spaces.MultiDiscrete([2, 3]), "action space"),
        (spaces.Box(-1, 1, (3,)), spaces.MultiBinary(2), "action space"),
        (spaces.Box(-1, 1, (3,)), spaces.Dict({"a": spaces.Discrete(2)}), "action space"),
        (spaces.Box(-1, 1, (3,)), spaces.Box(-np.inf, np.inf, (2,)), "finite bounds"),
        (spaces.Box(0, 255, (32, 32, 3), dtype=np.uint8), spaces.Discrete(2), "image"),
        (spaces.Dict({"x": spaces.Box(-1, 1, (3,))}), spaces.Discrete(2), "Dict"),
    ],
)
def test_invalid_spaces(observation_space, action_space, match):
    with pytest.raises(ValueError, match=match):
        VBPPE("MlpPolicy", _SpaceEnv(observation_space, action_space), **SMALL)


def test_discrete_observations():
    model = VBPPE("MlpPolicy", gym.make("FrozenLake-v1"), **SMALL)
    assert model.policy.obs_dim == 16  # one-hot, as SB3 preprocesses Discrete observations
    model.learn(1, log_interval=None)
    assert model.predict(np.int64(3))[0].shape == ()


@pytest.mark.parametrize("algo", [VBPPE, EPHERW])
def test_supported_action_spaces_and_cpu_default_device(algo, monkeypatch):
    """The spaces go to SB3's BaseAlgorithm as SB3's algorithms pass them; the policy lives on the CPU by default."""
    from stable_baselines3.common.base_class import BaseAlgorithm

    passed = {}
    original = BaseAlgorithm.__init__

    def spy(self, *args, **kwargs):
        passed.update(kwargs)
        original(self, *args, **kwargs)

    monkeypatch.setattr(BaseAlgorithm, "__init__", spy)
    model = algo("MlpPolicy", "Pendulum-v1", **SMALL)
    assert passed["supported_action_spaces"] == (spaces.Box, spaces.Discrete)
    assert passed["device"] == "cpu"
    assert model.device.type == "cpu"
