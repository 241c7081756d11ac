"""
Which constraint of the temperature solve (eq. 14) sets VBPPE's step, per stretch of a Pendulum run.

The solve takes the largest step the KL bound allows unless the ESS bound binds first
(:data:`sb3_vbppe.common.temperature.SolveStatus`: ``"kl"`` the KL bound, ``"ess"`` the ESS bound, ``"cap"`` the
temperature's cap, ``"ess_at_zero"`` no step). For each variant (a :mod:`benchmarks.sample_efficiency` name) and seed
this trains on the vectorised Pendulum and reports, for the first, second and last third of the iterations, how often
each constraint decided, and the median KL and ESS of the solutions. ``benchmarks/results/reward_model.md`` (fourth
round) uses it to show why a smaller ``ess_fraction`` speeds up ``K = 1``.

    python -m benchmarks.research.temperature_binding --variants vbppe_J26_K1_R0_Gnone_C vbppe_J26_K1_R0_Gnone_C_E0.2 \\
        --seeds 100 --budget 2000000
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np
import torch as th

from benchmarks.sample_efficiency import n_envs_of, population_and_episodes, settings

STATUSES = ("kl", "ess", "cap", "ess_at_zero")


def trace(variant: str, seed: int, budget: int) -> list[tuple[str, float, float]]:
    """``(status, kl, ess)`` of every iteration of one run (VBPPE variants only)."""
    from sb3_vbppe.envs import make_vec_pendulum

    algo, cls, kwargs = settings(variant)
    if algo != "vbppe":
        raise ValueError(f"variant must be a VBPPE variant (vbppe_...), got {variant!r}")
    population, episodes = population_and_episodes(variant)
    env = make_vec_pendulum(n_envs_of(kwargs, population, episodes), seed=seed)
    model = cls("MlpPolicy", env, seed=seed, **kwargs)
    rows = []
    while model.num_timesteps < budget:
        model.learn(1, reset_num_timesteps=False)  # one iteration: learn runs whole iterations
        solution = model.last_iteration.solution  # type: ignore[union-attr]
        rows.append((str(solution.status), float(solution.kl), float(solution.ess)))
    return rows


def report(variant: str, seed: int, rows: list[tuple[str, float, float]], kl_bound: float) -> list[str]:
    lines = []
    thirds = np.array_split(np.arange(len(rows)), 3)
    for part, index in zip(("first", "second", "last"), thirds, strict=True):
        chunk = [rows[i] for i in index]
        counts = Counter(status for status, _, _ in chunk)
        kl = np.median([k for _, k, _ in chunk])
        ess = np.median([e for _, _, e in chunk])
        shares = " | ".join(f"{counts.get(s, 0) / len(chunk):.2f}" for s in STATUSES)
        lines.append(
            f"| {variant} | {seed} | {part} ({index[0] + 1}-{index[-1] + 1}) | {shares} | {kl:.3f} (bound {kl_bound}) "
            f"| {ess:.1f} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", nargs="+", required=True)
    parser.add_argument("--seeds", nargs="+", type=int, default=[100])
    parser.add_argument("--budget", type=int, default=2_000_000, help="env steps of every run")
    args = parser.parse_args()
    th.set_num_threads(1)
    header = " | ".join(f"share '{s}'" for s in STATUSES)
    print(f"| variant | seed | iterations | {header} | median KL | median ESS |")
    print("|---|---:|---|" + "---:|" * (len(STATUSES) + 2))
    for variant in args.variants:
        kl_bound = float(settings(variant)[2].get("kl_bound", 0.5))
        for seed in args.seeds:
            for line in report(variant, seed, trace(variant, seed, args.budget), kl_bound):
                print(line, flush=True)


if __name__ == "__main__":
    main()
