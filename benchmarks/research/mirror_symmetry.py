"""
Why mirrored sampling loses on Pendulum: how much a mirrored pair ``loc +- scale * t`` tells apart.

A mirrored pair informs the location only through the difference of its two returns: with equal returns the pair
gets equal weights (eq. 12) and its two members' pull on the weighted mean (eq. 6) cancels exactly. This measures, on
Pendulum-v1 with the paper's MLP, the rank correlation between the returns of ``loc + scale * t`` and
``loc - scale * t`` started from the same initial state (as common random numbers do), against the same for two
independent draws, and the mean absolute difference of the two returns in each case. It does so at the initial
``N(0, 1)`` (``loc = 0``) and after ``--train-steps`` of VBPPE at ``K = 1`` (each candidate's own return, common
random numbers, ``ess_fraction=0.2``: ``vbppe_J26_K1_R0_Gnone_C_E0.2`` of ``benchmarks/sample_efficiency.py``).
``benchmarks/results/reward_model.md`` (fifth round) reports it.

    python -m benchmarks.research.mirror_symmetry                     # 3 seeds, 64 pairs x 8 initial states per stage
    python -m benchmarks.research.mirror_symmetry --seeds 1 --pairs 4 --states 2 --train-steps 2000
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import torch as th

from sb3_vbppe import VBPPE
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.rollout.engine import run_vec_env
from sb3_vbppe.vbppe import SampleMean
from sb3_vbppe.vbppe.gaussian_process import rank_correlation

#: Seeds of the initial states: far from the training seeds' streams.
STATE_SEED_OFFSET = 7_000_000


class _Steps:
    """A rollout sink that only counts (nothing here trains)."""

    def on_steps(self, n_steps: int, local_vars: dict) -> bool:
        return True

    def on_episodes(self, infos: list, dones: np.ndarray) -> None:
        return None


def pair_statistics(model: VBPPE, pairs: int, states: int, seed: int) -> dict[str, float]:
    """Median over initial states of the pairs' rank correlation and mean absolute return difference."""
    generator = th.Generator().manual_seed(seed)
    distribution = model.search_distribution
    env = make_vec_pendulum(2 * pairs, seed=0)
    out: dict[str, list[float]] = {"corr_mirrored": [], "corr_independent": [], "diff_mirrored": [], "diff_independent": []}
    for state in range(states):
        for kind, mirrored in (("mirrored", True), ("independent", False)):
            theta = distribution.sample(2 * pairs, generator, mirrored=mirrored).to(th.float32).numpy()
            result = run_vec_env(model.policy, env, theta, 1, STATE_SEED_OFFSET + 1000 * seed + state, _Steps(), True)
            assert result is not None
            first, second = result.returns[0::2, 0], result.returns[1::2, 0]
            out[f"corr_{kind}"].append(rank_correlation(first, second))
            out[f"diff_{kind}"].append(float(np.mean(np.abs(first - second))))
    return {key: float(np.nanmedian(values)) for key, values in out.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--pairs", type=int, default=64)
    parser.add_argument("--states", type=int, default=8)
    parser.add_argument("--train-steps", type=int, default=400_000)
    args = parser.parse_args()
    th.set_num_threads(1)
    print(
        "| stage | seed | rank corr., mirrored pair | rank corr., independent pair | mean abs. difference, mirrored "
        "| mean abs. difference, independent |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        model = VBPPE(
            "MlpPolicy",
            make_vec_pendulum(26, seed=seed),
            population_size=26,
            n_eval_episodes=1,
            ess_fraction=0.2,
            reward_model=SampleMean(),
            common_random_numbers=True,
            seed=seed,
        )
        for stage in ("initial N(0, 1)", f"after {args.train_steps:.2g} steps"):
            if stage != "initial N(0, 1)":
                model.learn(args.train_steps)
            s = pair_statistics(model, args.pairs, args.states, seed)
            print(
                f"| {stage} | {seed} | {s['corr_mirrored']:.2f} | {s['corr_independent']:.2f} | "
                f"{s['diff_mirrored']:.1f} | {s['diff_independent']:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
