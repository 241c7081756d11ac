"""
Two side measurements of ``results/step_control.md``: the step control's cost per iteration, and CSA's width factor
and path length over one Pendulum run.

    python -m benchmarks.research.step_control_probe cost
    python -m benchmarks.research.step_control_probe trace --variant vbppe_pooled_noise_j52_csa_d4 --seed 0
"""

from __future__ import annotations

import argparse
import timeit
from functools import partial

import numpy as np


def cost(repeats: int = 2000) -> None:
    """Microseconds per ``step`` of each step control at ``D = 36`` (Hopper's linear policy) and 1841 (Pendulum's MLP)."""
    from sb3_vbppe.common.step_control import ClipUpStep, CumulativeStepSize, StepInput

    for dim in (36, 1841):
        for control in (CumulativeStepSize(damping_factor=4.0), ClipUpStep(max_speed=0.3)):
            control.bind(dim, 52, 51.0)
            rng = np.random.default_rng(0)
            update = StepInput(
                np.zeros(dim), np.ones(dim), 51.0, 0.01 * rng.standard_normal(dim), np.ones(dim), np.full(52, 1 / 52)
            )
            seconds = timeit.timeit(partial(control.step, update), number=repeats) / repeats
            print(f"D = {dim}, {control!r}: {seconds * 1e6:.1f} us per step")


def trace(variant: str, seed: int, budget: int) -> None:
    """CSA's width factor and path length after 2.5e5, 5e5, 1e6, 1.5e6 and 2e6 steps of one run of a named setting."""
    import torch as th

    from benchmarks.sample_efficiency import n_envs_of, population_and_episodes, settings
    from sb3_vbppe import IterationCallback
    from sb3_vbppe.envs import make_vec_pendulum

    th.set_num_threads(1)
    _, algo, kwargs = settings(variant)
    population, episodes = population_and_episodes(variant)
    model = algo("MlpPolicy", make_vec_pendulum(n_envs_of(kwargs, population, episodes), seed=seed), seed=seed, **kwargs)
    rows: list[tuple[int, float, float]] = []

    class Record(IterationCallback):
        def _on_iteration_end(self) -> bool:
            d = self.model.last_iteration.step_diagnostics  # type: ignore[attr-defined]
            rows.append((self.model.num_timesteps, d["global_factor"], d["path_length"]))
            return True

    model.learn(budget, callback=Record(), log_interval=None)
    table = np.array(rows)
    for mark in (2.5e5, 5e5, 1e6, 1.5e6, 2e6):
        i = min(int(np.searchsorted(table[:, 0], mark)), len(table) - 1)
        print(f"{int(table[i, 0])} steps: width factor {table[i, 1]:.3f}, path length {table[i, 2]:.3f}")
    print(f"path length over the run: {table[:, 2].min():.3f} to {table[:, 2].max():.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["cost", "trace"])
    parser.add_argument("--variant", default="vbppe_pooled_noise_j52_csa_d4")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget", type=int, default=2_000_000)
    args = parser.parse_args()
    if args.what == "cost":
        cost()
    else:
        trace(args.variant, args.seed, args.budget)


if __name__ == "__main__":
    main()
