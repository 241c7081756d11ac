"""
Smoke run of the VBPPE / EPHE-RW mathematics on a noisy quadratic (no environment, a few seconds on one core).

Each "episode return" of a candidate ``theta`` is ``-||theta - target||**2 + noise``; the script runs Algorithm 1's
update (eqs. 6-14) and prints the mean return of the search distribution's location and the entropy per parameter.

    python -m benchmarks.research.smoke_math --iterations 200
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch as th

from sb3_vbppe.common import (
    DiagonalGaussian,
    DiagonalStudentT,
    SearchDistribution,
    mean_reward_posterior,
    solve_temperature,
)


def run(algo: str, dim: int, iterations: int, population: int, episodes: int, seed: int) -> None:
    generator = th.Generator().manual_seed(seed)
    noise_rng = np.random.default_rng(seed)
    target = np.linspace(-1.0, 1.0, dim)
    dist: SearchDistribution
    if algo == "vbppe":
        dist = DiagonalStudentT(math.inf, np.zeros(dim), np.ones(dim))
    else:
        dist = DiagonalGaussian(np.zeros(dim), np.ones(dim), min_std=1e-3)
    alpha = 1.0 - 1.0 / dim
    for it in range(1, iterations + 1):
        theta = dist.sample(population, generator)
        log_prob = dist.log_prob(theta).numpy()
        theta_np = theta.numpy()
        quality = -np.sum((theta_np - target) ** 2, axis=1, keepdims=True)
        returns = quality + noise_rng.normal(0.0, 1.0, size=(population, episodes))
        if algo == "vbppe":
            r_tilde, v_tilde = mean_reward_posterior(returns)
        else:
            r_tilde, v_tilde = returns.mean(axis=1), np.zeros(population)
        sol = solve_temperature(r_tilde, v_tilde, log_prob, alpha=alpha, kl_bound=0.5, ess_bound=0.5 * population)
        dist.update(theta_np, population * sol.weights)
        if it % max(1, iterations // 10) == 0 or it == 1:
            loc_return = -float(np.sum((dist.mean.numpy() - target) ** 2))
            print(
                f"{algo:6s} it {it:4d}  return(loc) {loc_return:9.4f}  entropy/param {dist.entropy_per_param():7.3f}  "
                f"beta {sol.beta:9.3g}  c1 {sol.c1:5.3f}  ess {sol.ess:5.2f}  [{sol.status}]"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dim", type=int, default=20)
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--population", type=int, default=26)
    parser.add_argument("--episodes", type=int, default=26)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for algo in ("vbppe", "ephe_rw"):
        run(algo, args.dim, args.iterations, args.population, args.episodes, args.seed)


if __name__ == "__main__":
    main()
