"""
Train VBPPE (or EPHE-RW) on Pendulum-v1 with the paper's settings, then evaluate the learnt distribution.

The paper's settings (section IV) are the classes' defaults: MLP 3-40-40-1 with tanh, J = K = 26, KL bound 0.5,
ESS bound 13, alpha = 1 - 1/D, the reference prior, initial N(0, 1). Episodes run on the vectorised Pendulum
(``sb3_vbppe.envs.make_vec_pendulum``, J*K = 676 pendulums). One iteration is 135,200 environment steps.

    python -m benchmarks.train                      # VBPPE, 1000 iterations (the paper's run), a few minutes
    python -m benchmarks.train --algo ephe_rw --iterations 200 --seed 1

With the default ``--threads 1`` a seed's run is the same, bit for bit, as that seed's VBPPE run of
``benchmarks/paper.py`` on the same machine (another processor rounds float32 differently and gives another run of
the seed: only the statistics over seeds compare across machines, docs/guide/reproducibility.md). At the end it
evaluates, on 100 fresh episodes each, the ensemble policy u* (the paper's evaluation, section II.A) and the
mean-parameter policy, and saves the model.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch as th

from sb3_vbppe import EPHERW, VBPPE, IterationCallback
from sb3_vbppe.common.base import ParameterExplorationAlgorithm
from sb3_vbppe.envs import evaluate_pendulum, make_vec_pendulum

ITERATION_STEPS = 26 * 26 * 200


class PrintProgress(IterationCallback):
    """Print one line every ``every`` iterations: population mean return, entropy per parameter, beta, ESS."""

    def __init__(self, every: int, iterations: int) -> None:
        super().__init__()
        self.every = every
        self.iterations = iterations
        self.start = time.time()

    def _on_iteration_end(self) -> bool:
        model = self.model
        assert isinstance(model, ParameterExplorationAlgorithm)
        last = model.last_iteration
        if last is not None and last.iteration % self.every == 0:
            print(
                f"iteration {last.iteration:5d}/{self.iterations}  population return {last.returns.mean():8.1f}  "
                f"entropy/param {model.search_distribution.entropy_per_param():7.3f}  beta {last.beta:9.3g}  "
                f"ESS {last.ess:5.1f}  [{time.time() - self.start:6.1f} s]",
                flush=True,
            )
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=["vbppe", "ephe_rw"], default="vbppe")
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--print-every", type=int, default=50)
    parser.add_argument("--output", type=Path, default=Path("runs"))
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads (1, as benchmarks/paper.py: the same seed gives the same run)"
    )
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    env = make_vec_pendulum(26 * 26, seed=args.seed)
    model: ParameterExplorationAlgorithm
    if args.algo == "vbppe":
        model = VBPPE("MlpPolicy", env, seed=args.seed, tensorboard_log=str(args.output))
    else:
        model = EPHERW("MlpPolicy", env, min_std=1e-3, seed=args.seed, tensorboard_log=str(args.output))
    print(f"{args.algo}: D = {model.policy.n_params} parameters, {args.iterations} iterations of {ITERATION_STEPS} steps")
    start = time.time()
    model.learn(args.iterations * ITERATION_STEPS, callback=PrintProgress(args.print_every, args.iterations), log_interval=1)
    elapsed = time.time() - start
    print(f"trained {model.n_iterations} iterations ({model.num_timesteps:.3g} steps) in {elapsed:.0f} s")

    u_star = evaluate_pendulum(model, 100, seed=10_000 + args.seed)
    with model.policy.mean_parameters():
        mean_policy = evaluate_pendulum(model, 100, seed=10_000 + args.seed)
    print(f"final entropy per parameter: {model.search_distribution.entropy_per_param():.3f}")
    ensemble_size = model.policy.ensemble_size
    print(f"evaluation over 100 episodes: ensemble policy u* (M={ensemble_size}) {u_star.mean():.1f} +- {u_star.std():.1f}")
    print(f"                              mean-parameter policy      {mean_policy.mean():.1f} +- {mean_policy.std():.1f}")
    path = args.output / f"{args.algo}_pendulum_seed{args.seed}.zip"
    model.save(path)
    print(f"saved {path}")


if __name__ == "__main__":
    main()
