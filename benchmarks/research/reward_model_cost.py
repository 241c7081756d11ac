"""
What the reward regression costs per iteration, against the rollouts, at the MuJoCo settings and on Pendulum.

For each case VBPPE trains a few iterations with ``reward_model=GaussianProcess(history=--history)`` and the
iteration record's times are read: ``rollout_seconds`` (the episodes) and ``update_seconds`` (sampling, the reward
model, the solve and the update), with the regression itself timed inside the update. Medians over the iterations
after the first ``--history`` (when the regression has all its points).

    python -m benchmarks.research.reward_model_cost --write benchmarks/results/reward_model_cost.md
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import torch as th

import sb3_vbppe.vbppe.reward_models as reward_models_module
from benchmarks.mujoco import zoo_entry
from sb3_vbppe import VBPPE, IterationCallback
from sb3_vbppe.common.base import ParameterExplorationAlgorithm
from sb3_vbppe.vbppe import GaussianProcess

#: (name, env id, zoo entry's env, overrides, iterations)
CASES: list[tuple[str, str, dict[str, Any], int]] = [
    ("Hopper-v5, the zoo entry, K = 1", "Hopper-v5", dict(n_eval_episodes=1), 8),
    ("Hopper-v5, the zoo entry (K = 4)", "Hopper-v5", {}, 8),
    ("HalfCheetah-v5, the zoo entry, K = 1", "HalfCheetah-v5", dict(n_eval_episodes=1), 8),
    ("Pendulum-v1, [40, 40], J = 26, K = 2", "Pendulum-v1", dict(population_size=26, n_eval_episodes=2), 12),
]


class _Times(IterationCallback):
    """Keeps each iteration's rollout and update seconds; stops after ``iterations``."""

    def __init__(self, rows: list[tuple[float, float]], iterations: int) -> None:
        super().__init__()
        self.rows = rows
        self.iterations = iterations

    def _on_iteration_end(self) -> bool:
        assert isinstance(self.model, ParameterExplorationAlgorithm) and self.model.last_iteration is not None
        record = self.model.last_iteration
        self.rows.append((record.rollout_seconds, record.update_seconds))
        return len(self.rows) < self.iterations


def measure(env_id: str, overrides: dict[str, Any], iterations: int, history: int) -> dict[str, float]:
    if env_id == "Pendulum-v1":
        from sb3_vbppe.envs import make_vec_pendulum

        kwargs: dict[str, Any] = {}
        env: Any = make_vec_pendulum(overrides["population_size"] * overrides["n_eval_episodes"], seed=0)
    else:
        entry = zoo_entry("vbppe", env_id)  # the entry its recorded measurements used (0.3.0 on Hopper, HalfCheetah)
        kwargs = {k: v for k, v in entry.items() if k not in ("n_timesteps", "policy", "n_envs", "normalize")}
        env = env_id
    kwargs |= overrides | dict(reward_model=GaussianProcess(history=history), seed=0)
    regression_seconds: list[float] = []
    original = reward_models_module.regression_estimate  # what GaussianProcess.estimate calls

    def timed(*args: Any, **kw: Any) -> Any:
        start = time.perf_counter()
        try:
            return original(*args, **kw)
        finally:
            regression_seconds.append(time.perf_counter() - start)

    reward_models_module.regression_estimate = timed  # type: ignore[assignment]  # the same call, timed
    rows: list[tuple[float, float]] = []
    try:
        policy = "MlpPolicy" if env_id == "Pendulum-v1" else zoo_entry("vbppe", env_id).get("policy", "MlpPolicy")
        model = VBPPE(policy, env, **kwargs)
        model.learn(10**12, callback=_Times(rows, iterations), log_interval=None)
    finally:
        reward_models_module.regression_estimate = original
    rows, regressions = rows[history:iterations], regression_seconds[history:iterations]
    rollout = statistics.median(r for r, _ in rows)
    return dict(
        rollout=rollout,
        update=statistics.median(u for _, u in rows),
        regression=statistics.median(regressions),
        share=statistics.median(g / (r + u) for g, (r, u) in zip(regressions, rows, strict=False)),
        points=float(kwargs.get("population_size", 26) * (history + 1)),
        iterations=float(len(rows)),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--history", type=int, default=4)
    parser.add_argument("--write", type=Path, default=None)
    args = parser.parse_args()
    th.set_num_threads(1)
    lines = [
        "# Cost of the reward regression per iteration",
        "",
        f"Command: `python -m benchmarks.research.reward_model_cost --history {args.history}`. Machine: {platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}, torch {th.__version__}, one torch and one BLAS "
        f"thread. Date: {time.strftime('%Y-%m-%d %H:%M')}. Medians over the iterations after the first "
        f"{args.history} (the regression then has all its points).",
        "",
        "| case | points | iterations | rollout (s) | update (s) | regression (s) | regression / iteration |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, env_id, overrides, iterations in CASES:
        result = measure(env_id, overrides, iterations + args.history, args.history)
        lines.append(
            f"| {name} | {result['points']:.0f} | {result['iterations']:.0f} | {result['rollout']:.3f} | "
            f"{result['update']:.4f} | {result['regression']:.4f} | {100 * result['share']:.1f}% |"
        )
        print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.write:
        args.write.write_text(text)


if __name__ == "__main__":
    main()
