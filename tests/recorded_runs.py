"""
Runs recorded before a refactor, replayed after it: the guard that a change to the engine leaves every seed's run bit
for bit as it was.

:func:`record` runs each case of :data:`CASES` through the public API only (construction, ``learn``, the state dicts),
so the same file records on an old commit and replays on a new one::

    python -m tests.recorded_runs --out tests/data/recorded_runs_<commit>.npz   # on the commit before the change

Each file carries a fingerprint of the machine (processor flags, numpy and torch versions): float32 rounding differs
between processors, so runs repeat bit for bit only on the machine that recorded them (docs/guide/reproducibility.md).
``tests/test_recorded_runs.py`` replays the recording whose fingerprint matches this machine (:data:`RECORDINGS`) and
says why it skips where none does.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pathlib
import platform
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.experimental import ExperimentalGaussianProcess
from sb3_vbppe.vbppe import GaussianProcess, PooledNoise, SampleMean

DATA = pathlib.Path(__file__).parent / "data" / "recorded_runs.npz"
#: Every recording kept (``recorded_runs*.npz``): each machine replays the one made on it. ``recorded_runs.npz`` was
#: recorded at commit 139a05f on the first machine, ``recorded_runs_c65a234.npz`` at commit c65a234 on a second one,
#: before the 0.3.0 redesign, with the reward models' cases added; ``recorded_runs_c65a234_m3.npz`` at commit c65a234
#: on a third (2026-12-24, in a worktree of that commit: its own recorder for its in-process and Ray cases, and its
#: ``_in_process`` for the reward models' cases in their 0.2.0 spelling, :data:`SPELLING_020`).
RECORDINGS = sorted(DATA.parent.glob("recorded_runs*.npz"))
SMALL = dict(population_size=5, n_eval_episodes=4, ensemble_size=3, policy_kwargs=dict(net_arch=[8]), seed=3)


class StepTrace(BaseCallback):
    """Records what the callbacks are fed: ``num_timesteps`` and the finished episodes at each ``on_step``."""

    def __init__(self) -> None:
        super().__init__()
        self.timesteps: list[int] = []
        self.dones: list[int] = []

    def _on_step(self) -> bool:
        self.timesteps.append(self.num_timesteps)
        self.dones.append(int(np.sum(self.locals["dones"])))
        return True


def machine_fingerprint() -> str:
    """What float32 rounding depends on: the processor's flags, numpy's and torch's versions, the architecture."""
    flags = ""
    cpuinfo = pathlib.Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("flags"):
                flags = " ".join(sorted(line.split(":", 1)[1].split()))
                break
    text = json.dumps([platform.machine(), flags, np.__version__, th.__version__])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _outcome(model: Any, trace: StepTrace | None) -> dict[str, np.ndarray]:
    out = {f"dist.{k}": v.numpy().copy() for k, v in model.search_distribution.state_dict().items()}
    out["rng"] = model.rng.state.numpy().copy()
    out["ensemble"] = model.policy.ensemble.numpy().copy()
    for key, value in model.policy.state_dict().items():
        if key.startswith("obs_normalizer"):
            out[f"policy.{key}"] = value.numpy().copy()
    out["num_timesteps"] = np.array([model.num_timesteps])
    out["ep_r"] = np.sort(np.array([ep["r"] for ep in model.ep_info_buffer]))
    out["ep_l"] = np.sort(np.array([ep["l"] for ep in model.ep_info_buffer]))
    if trace is not None:
        out["trace.timesteps"] = np.array(trace.timesteps)
        out["trace.dones"] = np.array(trace.dones)
    return out


def _in_process(algo: type, env_fn: Callable[[], Any], timesteps: int, **kwargs: Any) -> dict[str, np.ndarray]:
    th.set_num_threads(1)
    model = algo("MlpPolicy", env_fn(), **(SMALL | kwargs))
    trace = StepTrace()
    model.learn(timesteps, callback=trace)
    return _outcome(model, trace)


def _pendulum(n_envs: int) -> Callable[[], Any]:
    return lambda: make_vec_pendulum(n_envs)


def _gym(env_id: str, n_envs: int) -> Callable[[], Any]:
    return lambda: make_vec_env(env_id, n_envs=n_envs)


ITERATION = 5 * 4 * 200  # Pendulum steps of one iteration of SMALL

#: name -> zero-argument function returning the recorded arrays (in-process cases)
CASES: dict[str, Callable[[], dict[str, np.ndarray]]] = {
    # Equal-length episodes: grouped forward (n_envs a multiple of K) and per-slot forward (not a multiple).
    "vbppe_vecpendulum_20": lambda: _in_process(VBPPE, _pendulum(20), 3 * ITERATION),
    "vbppe_vecpendulum_7": lambda: _in_process(VBPPE, _pendulum(7), 3 * ITERATION),
    "vbppe_vecpendulum_8_norm": lambda: _in_process(VBPPE, _pendulum(8), 3 * ITERATION, normalize_observations=True),
    "vbppe_gympendulum_3": lambda: _in_process(VBPPE, _gym("Pendulum-v1", 3), 2 * ITERATION),
    "ephe_vecpendulum_4": lambda: _in_process(EPHERW, _pendulum(4), 3 * ITERATION),
    "vbppe_reuse_vecpendulum_10": lambda: _in_process(VBPPE, _pendulum(10), 4 * ITERATION, reuse_iterations=2),
    # Episodes of different lengths (slots switch between grouped and per-slot layouts), Discrete actions.
    "vbppe_cartpole_4": lambda: _in_process(VBPPE, _gym("CartPole-v1", 4), 2000),
    "vbppe_cartpole_6_norm": lambda: _in_process(VBPPE, _gym("CartPole-v1", 6), 2000, normalize_observations=True),
    "ephe_cartpole_1": lambda: _in_process(EPHERW, _gym("CartPole-v1", 1), 1500, alive_bonus_offset=-0.5),
}

#: The reward models' cases, recorded at commit c65a234 in their 0.2.0 spelling (:data:`SPELLING_020`) and replayed in
#: the 0.3.0 one: name -> (n_envs, iterations, constructor arguments)
REWARD_MODEL_CASES: dict[str, tuple[int, int, dict[str, Any]]] = {
    "vbppe_gp_k4_vecpendulum_10": (10, 6, dict(reward_model=GaussianProcess())),
    "vbppe_gp_k1_vecpendulum_5": (5, 6, dict(n_eval_episodes=1, reward_model=GaussianProcess(history=2))),
    "vbppe_own_mean_k1_crn_vecpendulum_5": (
        5,
        4,
        dict(n_eval_episodes=1, reward_model=SampleMean(), common_random_numbers=True),
    ),
    "vbppe_pooled_k4_vecpendulum_20": (20, 4, dict(reward_model=PooledNoise())),
    "vbppe_pooled_probes_crn_mirrored_vecpendulum_8": (
        8,
        5,
        dict(
            population_size=6,
            n_eval_episodes=1,
            mirrored_sampling=True,
            common_random_numbers=True,
            ess_fraction=0.3,
            kl_bound=1.0,
            reward_model=PooledNoise(probes=2, pool=3, scale=0.03),
        ),
    ),
    "vbppe_pooled_probes_vecpendulum_3": (3, 4, dict(n_eval_episodes=1, reward_model=PooledNoise(probes=3))),
    "vbppe_linear_offsets_crn_vecpendulum_10": (
        10,
        4,
        dict(
            n_eval_episodes=2,
            common_random_numbers=True,
            reward_model=ExperimentalGaussianProcess(history=2, kernel="linear", iteration_offsets=True),
        ),
    ),
}

#: The same cases' reward models as 0.2.0 spelled them (how they were recorded; still accepted, deprecated)
SPELLING_020: dict[str, dict[str, Any]] = {
    "vbppe_gp_k4_vecpendulum_10": dict(reward_model="regression"),
    "vbppe_gp_k1_vecpendulum_5": dict(reward_model="regression", reward_history=2),
    "vbppe_own_mean_k1_crn_vecpendulum_5": dict(
        reward_model="regression", reward_history=0, reward_model_kwargs=dict(kernel="none")
    ),
    "vbppe_pooled_k4_vecpendulum_20": dict(reward_model="regression", reward_model_kwargs=dict(kernel="independent")),
    "vbppe_pooled_probes_crn_mirrored_vecpendulum_8": dict(
        reward_model="regression",
        reward_history=0,
        reward_model_kwargs=dict(kernel="independent", noise_probes=2, noise_pool=3, noise_scale=0.03),
    ),
    "vbppe_pooled_probes_vecpendulum_3": dict(
        reward_model="regression", reward_model_kwargs=dict(kernel="independent", noise_probes=3)
    ),
    "vbppe_linear_offsets_crn_vecpendulum_10": dict(
        reward_model="regression", reward_history=2, reward_model_kwargs=dict(kernel="linear", iteration_offsets=True)
    ),
}


def _reward_model_case(name: str, spelling_020: bool = False) -> dict[str, np.ndarray]:
    """One case of :data:`REWARD_MODEL_CASES`, in the 0.3.0 spelling or (``spelling_020``) in the 0.2.0 one."""
    n_envs, iterations, kwargs = REWARD_MODEL_CASES[name]
    if spelling_020:
        kwargs = {key: value for key, value in kwargs.items() if key != "reward_model"} | SPELLING_020[name]
    n_steps = 200 * iterations * int(kwargs.get("population_size", 5)) * int(kwargs.get("n_eval_episodes", 4))
    return _in_process(VBPPE, _pendulum(n_envs), n_steps, **kwargs)


CASES |= {name: (lambda name=name: _reward_model_case(name)) for name in REWARD_MODEL_CASES}  # type: ignore[misc]

#: (evaluator arguments, algorithm, extra kwargs, timesteps) of the Ray cases; each runs on a fresh evaluator
RAY_CASES: dict[str, tuple[dict[str, Any], type, dict[str, Any], int]] = {
    "ray_pendulum_1x1": (dict(env="Pendulum-v1", num_workers=1), VBPPE, {}, 2 * ITERATION),
    "ray_pendulum_2x3_c2": (
        dict(env="Pendulum-v1", num_workers=2, envs_per_worker=3, chunks_per_worker=2),
        VBPPE,
        {},
        2 * ITERATION,
    ),
    "ray_pendulum_vec_2x8": (
        dict(env="Pendulum-v1", num_workers=2, envs_per_worker=8, vectorized=True),
        EPHERW,
        {},
        2 * ITERATION,
    ),
    "ray_cartpole_2x2_norm": (
        dict(env="CartPole-v1", num_workers=2, envs_per_worker=2),
        VBPPE,
        dict(normalize_observations=True),
        2000,
    ),
}


def run_ray_case(name: str) -> dict[str, np.ndarray]:
    """One Ray case on its own evaluator (Ray must be initialised)."""
    from sb3_vbppe.distributed import RayEvaluator

    evaluator_kwargs, algo, kwargs, timesteps = RAY_CASES[name]
    env_id = evaluator_kwargs["env"]
    th.set_num_threads(1)
    with RayEvaluator(**evaluator_kwargs) as evaluator:
        model = algo("MlpPolicy", gym.make(env_id), evaluator=evaluator, **(SMALL | kwargs))
        model.learn(timesteps)
    return _outcome(model, None)


def record(names: list[str] | None = None, ray_cases: bool = True) -> dict[str, np.ndarray]:
    """All cases' arrays, keyed ``case/array``, plus the machine fingerprint under ``fingerprint``."""
    out: dict[str, np.ndarray] = {"fingerprint": np.array(machine_fingerprint())}
    for name, case in CASES.items():
        if names is None or name in names:
            out |= {f"{name}/{k}": v for k, v in case().items()}
    if ray_cases:
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        import ray

        ray.init(num_cpus=4, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
        try:
            for name in RAY_CASES:
                if names is None or name in names:
                    out |= {f"{name}/{k}": v for k, v in run_ray_case(name).items()}
        finally:
            ray.shutdown()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=pathlib.Path, default=DATA)
    args = parser.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **record())
    print(f"recorded {args.out} on machine {machine_fingerprint()}")


if __name__ == "__main__":
    main()
