"""
How VBPPE's update (eqs. 10-14 and 6, ``v_tilde = 0`` as at ``K = 1`` with no smoothing) moves the search distribution
on three synthetic fitness functions of ``D`` parameters, with independent and with mirrored candidates
(``mirrored_sampling``): pure noise, a noiseless linear slope in coordinate 0, and a noisy quadratic in the first 10
coordinates (optimum 3). Reported per case, as means over seeds: the mean log-scale of the coordinates the fitness
does not depend on (coordinates 1.. for noise and linear, 10.. for the quadratic) after ``iterations / 3`` and after
``iterations`` updates, and coordinate 0's log-scale and location at the end. Settings are the paper's (J = 26,
KL bound 0.5, ESS bound 13, alpha = 1 - 1/D, the reference prior, the ``"results"`` scale).

It isolates the update from any environment: it shows (i) that with a fitness that carries no signal the update
narrows every coordinate at a steady rate (the collapse of K = 1 runs), and (ii) whether mirrored pairs bias the
update, and (iii) what a known noise variance (``v_tilde`` = the noise's variance, as ``kernel="independent"``
estimates it) does to (i) (``benchmarks/results/reward_model.md`` reports all three).

    python -m benchmarks.research.update_drift                      # D = 200, 150 iterations, 4 seeds
    python -m benchmarks.research.update_drift --iterations 15 --seeds 1
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

import numpy as np
import torch as th

from sb3_vbppe.common.distributions import DiagonalStudentT
from sb3_vbppe.common.normal_gamma import NormalGammaPrior
from sb3_vbppe.common.temperature import solve_temperature

POPULATION = 26
KL_BOUND = 0.5
ESS_BOUND = 13.0
Fitness = Callable[[np.ndarray, np.random.Generator], np.ndarray]
#: name -> (fitness, the first coordinate it does not depend on)
CASES: dict[str, tuple[Fitness, int]] = {
    "noise": (lambda t, rng: rng.normal(size=(t.shape[0],)), 0),
    "linear": (lambda t, rng: t[:, 0], 1),
    "quadratic10+noise": (lambda t, rng: -((t[:, :10] - 3.0) ** 2).sum(axis=1) + 5.0 * rng.normal(size=(t.shape[0],)), 10),
}


def run(
    mirrored: bool, fitness: Fitness, irrelevant: int, dim: int, iterations: int, seed: int, v_tilde: float = 0.0
) -> np.ndarray:
    """
    Per iteration: mean log-scale of the irrelevant coordinates, coordinate 0's log-scale and its location.

    :param v_tilde: every candidate's ``v_tilde`` (0: the fitness taken as exact)
    """
    generator = th.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    dist = DiagonalStudentT(math.inf, np.zeros(dim), np.ones(dim), prior=NormalGammaPrior(), eq6_scale="results")
    trace = []
    for _ in range(iterations):
        theta = dist.sample(POPULATION, generator, mirrored=mirrored)
        log_prob = dist.log_prob(theta).numpy()
        samples = theta.numpy()
        solution = solve_temperature(
            fitness(samples, rng), np.full(POPULATION, v_tilde), log_prob, 1.0 - 1.0 / dim, KL_BOUND, ESS_BOUND
        )
        dist.update(samples, POPULATION * solution.weights)
        log_scale = np.log(dist.scale.numpy())
        trace.append((log_scale[irrelevant:].mean(), log_scale[0], float(dist.loc[0])))
    return np.array(trace)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dim", type=int, default=200)
    parser.add_argument("--iterations", type=int, default=150)
    parser.add_argument("--seeds", type=int, default=4)
    args = parser.parse_args()
    third = max(args.iterations // 3, 1) - 1
    print(
        f"| fitness | mirrored | irrelevant log-scale at {third + 1} | at {args.iterations} | "
        f"coordinate 0 log-scale at {args.iterations} | coordinate 0 location |"
    )
    print("|---|---|---:|---:|---:|---:|")
    for name, (fitness, irrelevant) in CASES.items():
        for mirrored in (False, True):
            traces = [run(mirrored, fitness, irrelevant, args.dim, args.iterations, s) for s in range(args.seeds)]
            mean = np.mean([t[[third, -1]] for t in traces], axis=0)
            print(f"| {name} | {mirrored} | {mean[0, 0]:+.3f} | {mean[1, 0]:+.3f} | {mean[1, 1]:+.3f} | {mean[1, 2]:+.2f} |")
    # The noise-only fitness again, with its variance known (v_tilde = 1, as kernel="independent" estimates it).
    traces = [run(False, CASES["noise"][0], 0, args.dim, args.iterations, s, v_tilde=1.0) for s in range(args.seeds)]
    mean = np.mean([t[[third, -1]] for t in traces], axis=0)
    print(f"| noise, v_tilde = 1 | False | {mean[0, 0]:+.3f} | {mean[1, 0]:+.3f} | {mean[1, 1]:+.3f} | {mean[1, 2]:+.2f} |")


if __name__ == "__main__":
    main()
