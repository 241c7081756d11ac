"""
What several test modules share: the small models, the step counts of their iterations, state comparisons, and an
evaluator that records what it ran.
"""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.rollout import InProcessEvaluator

ALGOS = [VBPPE, EPHERW]
# A small model: J = 4 candidates of K = 4 episodes, 3 acting members, one hidden layer of 8
SMALL: dict[str, Any] = dict(population_size=4, n_eval_episodes=4, ensemble_size=3, policy_kwargs=dict(net_arch=[8]), seed=0)
ITER = 4 * 4 * 200  # the environment steps of one iteration of SMALL on Pendulum (J * K * episode length)


def make(algo, env="Pendulum-v1", **kwargs):
    """``algo("MlpPolicy", env, **SMALL)``, with ``kwargs`` overriding SMALL's entries."""
    return algo("MlpPolicy", env, **dict(SMALL, **kwargs))


def pendulums(n_envs: int, seed: int = 0, env_id: str = "Pendulum-v1"):
    """SB3's ``make_vec_env`` (a DummyVecEnv of Monitor-wrapped gymnasium envs)."""
    return make_vec_env(env_id, n_envs=n_envs, seed=seed)


def monitor_steps(vec_env) -> int:
    """Steps recorded by the Monitors of a ``make_vec_env`` VecEnv (every step they saw, finished episodes or not)."""
    return sum(vec_env.env_method("get_total_steps"))


def search_state(model, policy: bool = True) -> dict[str, th.Tensor]:
    """
    Copies of the search distribution, the generator (the saved state and the live one) and, with ``policy``, the
    policy's buffers (acting ensemble, mean parameters, observation normaliser). ``policy=False`` leaves a deferred
    ensemble draw pending (reading the policy's state makes the draw).
    """
    state = {f"search_distribution.{k}": v.clone() for k, v in model.search_distribution.state_dict().items()}
    state["rng.state"] = model.rng.state.clone()
    state["rng.live"] = model.rng.generator.get_state()
    if policy:
        state |= {f"policy.{k}": v.clone() for k, v in model.policy.state_dict().items()}
    return state


def assert_same_state(a, b, repeated_steps: int = 0, policy: bool = True) -> None:
    """
    Bit for bit the same search state (:func:`search_state`) and iteration count; ``b``'s step counter is ahead by the
    ``repeated_steps`` of a partial iteration that it took and then repeated.
    """
    sa, sb = search_state(a, policy), search_state(b, policy)
    assert sa.keys() == sb.keys()
    for name in sa:
        assert th.equal(sa[name], sb[name]), f"{name} differs"
    assert a.num_timesteps + repeated_steps == b.num_timesteps
    assert a.n_iterations == b.n_iterations


def assert_unchanged(before: dict[str, th.Tensor], model, policy: bool = True) -> None:
    """The model's :func:`search_state` is still ``before``."""
    after = search_state(model, policy)
    assert before.keys() == after.keys()
    for name in before:
        assert th.equal(before[name], after[name]), f"{name} changed"


def reward_model_state(model) -> dict[str, th.Tensor]:
    """Copies of the reward model's state (the buffers of ``model.reward_model_state``, by ``<module>.<buffer>``)."""
    return {
        f"{name}.{key}": value.clone()
        for name, module in model.reward_model_state.items()
        for key, value in module.state_dict().items()
    }


def assert_equal_tensors(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> None:
    """The same keys and, under each, bit for bit the same tensor."""
    assert a.keys() == b.keys()
    for name in a:
        assert th.equal(a[name], b[name]), f"{name} differs"


class Recording(InProcessEvaluator):
    """The in-process engine, keeping every request and its result (``calls``)."""

    def __init__(self):
        self.calls = []

    def evaluate(self, request, sink):
        result = super().evaluate(request, sink)
        self.calls.append((request, result))
        return result
