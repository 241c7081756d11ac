"""
Does the torch thread count change a run? Trains the same seed of VBPPE (paper settings, vectorised Pendulum) with
1 and with 2 torch threads, in two processes, and reports the first iteration whose population return differs.

    python -m benchmarks.research.thread_determinism --iterations 1000
"""

from __future__ import annotations

import argparse
import multiprocessing

import numpy as np

ITERATION_STEPS = 26 * 26 * 200


def population_returns(job: tuple[int, int, int]) -> np.ndarray:
    threads, seed, iterations = job
    import torch as th

    from sb3_vbppe import VBPPE
    from sb3_vbppe.envs import make_vec_pendulum

    th.set_num_threads(threads)
    model = VBPPE("MlpPolicy", make_vec_pendulum(26 * 26, seed=seed), seed=seed)
    returns = []
    for _ in range(iterations):
        model.learn(ITERATION_STEPS, reset_num_timesteps=False, log_interval=None)
        assert model.last_iteration is not None
        returns.append(float(model.last_iteration.returns.mean()))
    return np.array(returns)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        one, two = pool.map(population_returns, [(1, args.seed, args.iterations), (2, args.seed, args.iterations)])
    differ = np.flatnonzero(one != two)
    if differ.size == 0:
        print(f"1 and 2 torch threads agree bit for bit for all {args.iterations} iterations")
    else:
        print(f"1 and 2 torch threads agree bit for bit for {differ[0]} iterations; iteration {differ[0] + 1} differs")
    print(f"final population return: 1 thread {one[-1]:.1f}, 2 threads {two[-1]:.1f}")


if __name__ == "__main__":
    main()
