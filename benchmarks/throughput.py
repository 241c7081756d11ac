"""
Throughput of the rollout engine against sb3-contrib's ARS and against the bare physical loop, in one run.

Same policy everywhere (MLP 3-40-40-1, tanh), J = K = 26. Environment steps per second of

  (a) sb3-contrib ARS as shipped on Pendulum-v1 (one env, its own loop),
  (b) VBPPE on DummyVecEnv(gymnasium Pendulum-v1) with n_envs = J*K = 676,
  (c) VBPPE on the vectorised Pendulum (sb3_vbppe.envs.make_vec_pendulum(676)),
  (d) the bare ceiling: the vectorised Pendulum plus the grouped forward, no algorithm,
  (e) the DummyVecEnv env-only ceiling (676 gymnasium Pendulums, constant actions, no policy),

each measured ``--repeats`` times, interleaved (a, b, c, d, e, a, b, ...) so machine noise hits all alike; the table
shows medians. Then a per-iteration time breakdown of (c) (env, forward, bookkeeping, update), and an estimate of the
paper's full experiment (both algorithms, 10 seeds, 1000 iterations) from the measured per-iteration times.

    pip install -e ".[benchmarks]"
    python -m benchmarks.throughput --repeats 5 --write benchmarks/results/throughput.md
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import statistics
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

import sb3_vbppe.common.base as base_module
from benchmarks._runs import EachIteration
from sb3_vbppe import EPHERW, VBPPE
from sb3_vbppe.common.base import ParameterExplorationAlgorithm
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.rollout import BatchedNetwork, VecEnvLayout

J = K = 26
EPISODE = 200
ITERATION_STEPS = J * K * EPISODE
POLICY_KWARGS: dict[str, Any] = dict(net_arch=[40, 40], activation_fn=th.nn.Tanh)


def rate_ars(steps: int) -> float:
    from sb3_contrib import ARS

    model = ARS("MlpPolicy", "Pendulum-v1", policy_kwargs=POLICY_KWARGS, seed=0)
    start = time.perf_counter()
    model.learn(steps)
    return model.num_timesteps / (time.perf_counter() - start)


def rate_algo(make_env: Callable[[], Any], iterations: int, algo: type[ParameterExplorationAlgorithm] = VBPPE) -> float:
    model = algo("MlpPolicy", make_env(), policy_kwargs=POLICY_KWARGS, seed=0)
    model.learn(ITERATION_STEPS, log_interval=None)  # warm-up iteration, not timed
    start = time.perf_counter()
    model.learn(iterations * ITERATION_STEPS, log_interval=None)
    return model.num_timesteps / (time.perf_counter() - start)


def rate_bare_ceiling(rounds: int) -> float:
    """The vectorised Pendulum and the grouped forward of the same policy: J*K episodes of 200 steps per round."""
    model = VBPPE("MlpPolicy", make_vec_pendulum(J * K, seed=0), policy_kwargs=POLICY_KWARGS, seed=0)
    env, policy = model.env, model.policy
    assert env is not None
    candidates = model.search_distribution.sample(J, model.rng.generator).float()
    layout = VecEnvLayout(policy, candidates.numpy(), K, np.repeat(np.arange(J), K))
    obs = env.reset()
    start = time.perf_counter()
    for _ in range(rounds * EPISODE):
        actions = policy.to_env_actions(layout.forward(policy.obs_to_array(obs)))  # type: ignore[arg-type]
        obs, _, _, _ = env.step(actions)
    return rounds * ITERATION_STEPS / (time.perf_counter() - start)


def rate_plain_numpy(rounds: int) -> float:
    """
    (d') The plain numpy ceiling: Pendulum-v1's dynamics and the same 3-40-40-1 tanh MLP per candidate group
    (``(26, 26, 3) @ (26, 3, 40)`` and so on, float32, ``np.tanh``), one loop, no SB3, no VecEnv, no bookkeeping.
    """
    rng = np.random.default_rng(0)
    widths = [3, *POLICY_KWARGS["net_arch"], 1]
    layers = [
        (rng.normal(size=(J, n_in, n_out)).astype(np.float32), rng.normal(size=(J, 1, n_out)).astype(np.float32))
        for n_in, n_out in itertools.pairwise(widths)
    ]
    n = J * K
    start = time.perf_counter()
    for _ in range(rounds):
        theta, theta_dot = rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.0, 1.0, n)
        for _ in range(EPISODE):
            obs = np.empty((n, 3), dtype=np.float32)
            obs[:, 0], obs[:, 1], obs[:, 2] = np.cos(theta), np.sin(theta), theta_dot
            hidden = obs.reshape(J, K, 3)
            for weight, bias in layers:
                hidden = np.matmul(hidden, weight) + bias
                np.tanh(hidden, out=hidden)
            u = np.clip(2.0 * hidden.reshape(n), -2.0, 2.0)
            _costs = (((theta + np.pi) % (2 * np.pi)) - np.pi) ** 2 + 0.1 * theta_dot**2 + 0.001 * u**2
            theta_dot = np.clip(theta_dot + (15.0 * np.sin(theta) + 3.0 * u) * 0.05, -8.0, 8.0)
            theta = theta + theta_dot * 0.05
    return rounds * ITERATION_STEPS / (time.perf_counter() - start)


def rate_dummy_env_only(steps_per_env: int) -> float:
    env = make_vec_env("Pendulum-v1", n_envs=J * K, seed=0)
    env.reset()
    actions = np.zeros((J * K, 1), dtype=np.float32)
    start = time.perf_counter()
    for _ in range(steps_per_env):
        env.step(actions)
    return steps_per_env * J * K / (time.perf_counter() - start)


class _Timer:
    """Accumulates wall time per category of wrapped callables."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)

    def wrap(self, category: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.totals[category] += time.perf_counter() - start

        return timed

    def add(self, category: str, seconds: float) -> None:
        self.totals[category] += seconds


def breakdown(algo: type[ParameterExplorationAlgorithm], iterations: int) -> dict[str, float]:
    """Seconds per iteration spent in env stepping, the forward, the update and the rest (bookkeeping)."""
    model = algo("MlpPolicy", make_vec_pendulum(J * K, seed=0), policy_kwargs=POLICY_KWARGS, seed=0)
    model.learn(ITERATION_STEPS, log_interval=None)
    timer = _Timer()
    env = model.env
    assert env is not None
    env.step = timer.wrap("env", env.step)  # type: ignore[method-assign]
    env.reset = timer.wrap("env", env.reset)  # type: ignore[method-assign]
    policy = model.policy
    policy.obs_to_array = timer.wrap("forward", policy.obs_to_array)  # type: ignore[method-assign]
    original_call = BatchedNetwork.__call__
    BatchedNetwork.__call__ = timer.wrap("forward", original_call)  # type: ignore[method-assign]
    policy.to_env_actions = timer.wrap("forward", policy.to_env_actions)  # type: ignore[method-assign]
    original_solve = base_module.solve_temperature
    base_module.solve_temperature = timer.wrap("update: temperature solve", original_solve)  # type: ignore[assignment]
    dist = model.search_distribution
    dist.update = timer.wrap("update: distribution", dist.update)  # type: ignore[method-assign]
    dist.sample = timer.wrap("update: sampling", dist.sample)  # type: ignore[method-assign]
    dist.log_prob = timer.wrap("update: sampling", dist.log_prob)  # type: ignore[method-assign]
    reward_model = model.reward_model
    reward_model.estimate = timer.wrap("update: reward posterior", reward_model.estimate)  # type: ignore[method-assign]
    try:
        start = time.perf_counter()
        clock = EachIteration(lambda model: timer.add("rollout (all)", model.last_iteration.rollout_seconds))
        model.learn(iterations * ITERATION_STEPS, callback=clock, log_interval=None)
        total = time.perf_counter() - start
    finally:
        base_module.solve_temperature = original_solve
        BatchedNetwork.__call__ = original_call  # type: ignore[method-assign]
    t = {key: value / iterations for key, value in timer.totals.items()}
    update = sum(v for k, v in t.items() if k.startswith("update"))
    return {
        "env": t["env"],
        "forward": t["forward"],
        "bookkeeping": t["rollout (all)"] - t["env"] - t["forward"],
        **{k: v for k, v in t.items() if k.startswith("update")},
        "update (total)": update,
        "other (loop, logging)": total / iterations - t["rollout (all)"] - update,
        "iteration": total / iterations,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads for every measurement")
    parser.add_argument("--ars-steps", type=int, default=20_000)
    parser.add_argument("--write", type=Path, default=None, help="write the results as markdown here")
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    measurements: dict[str, Callable[[], float]] = {
        "(a) sb3-contrib ARS, 1 env": lambda: rate_ars(args.ars_steps),
        "(b) VBPPE, DummyVecEnv x676": lambda: rate_algo(lambda: make_vec_env("Pendulum-v1", n_envs=J * K, seed=0), 1),
        "(c) VBPPE, vectorised Pendulum": lambda: rate_algo(lambda: make_vec_pendulum(J * K, seed=0), 10),
        "(d) ceiling: vec Pendulum + grouped forward": lambda: rate_bare_ceiling(10),
        "(d') ceiling: plain numpy loop": lambda: rate_plain_numpy(10),
        "(e) ceiling: DummyVecEnv x676 env only": lambda: rate_dummy_env_only(EPISODE),
    }
    rates: dict[str, list[float]] = defaultdict(list)
    for repeat in range(args.repeats):
        for name, measure in measurements.items():
            rates[name].append(measure())
            print(f"repeat {repeat + 1}/{args.repeats}  {name:45s} {rates[name][-1]:12,.0f} steps/s", flush=True)
    median = {name: statistics.median(values) for name, values in rates.items()}
    a, b, c, d, d_plain, e = (median[name] for name in measurements)

    lines = [
        f"Machine: {platform.platform()}, {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), "
        f"Python {platform.python_version()}, torch {th.__version__}, torch threads {args.threads}",
        f"Date: {time.strftime('%Y-%m-%d')}. Command: `python -m benchmarks.throughput --repeats {args.repeats} "
        f"--threads {args.threads}`",
        "",
        "| measurement | env-steps/s (median) | all repeats |",
        "|---|---:|---|",
    ]
    for name, values in rates.items():
        lines.append(f"| {name} | {median[name]:,.0f} | {', '.join(f'{v:,.0f}' for v in values)} |")
    lines += [
        "",
        f"Ratios of medians: **c/a = {c / a:,.0f}** (target >= 300), **c/d = {c / d:.2f}** (target >= 0.7), "
        f"**c/d' = {c / d_plain:.2f}** (target >= 0.8), **b/e = {b / e:.2f}** (target >= 0.7).",
        "",
    ]
    per_iteration = {}
    for algo in (VBPPE, EPHERW):
        parts = breakdown(algo, 10)
        per_iteration[algo.__name__] = parts["iteration"]
        lines += [f"Per-iteration breakdown, {algo.__name__} on the vectorised Pendulum (mean of 10 iterations):", ""]
        lines += ["| part | ms / iteration | share |", "|---|---:|---:|"]
        for key, value in parts.items():
            lines.append(f"| {key} | {1e3 * value:.1f} | {100 * value / parts['iteration']:.0f}% |")
        lines.append("")
    full = (per_iteration["VBPPE"] + per_iteration["EPHERW"]) * 1000 * 10
    lines.append(
        f"Paper's full experiment (both algorithms, 10 seeds, 1000 iterations) from these per-iteration times: "
        f"{full / 60:.1f} min on one core, {full / 120:.1f} min with the seeds spread over 2 processes on 2 cores "
        f"(target <= 30 min; assumes the two processes do not slow each other down)."
    )
    text = "\n".join(lines)
    print()
    print(text)
    if args.write is not None:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text("# Throughput benchmark\n\n" + text + "\n")
        print(f"\nwritten to {args.write}")


if __name__ == "__main__":
    main()
