"""
What a MuJoCo benchmark entry's iterations look like early on: per iteration, the mean episode length, return and
fitness (the return plus ``alive_bonus_offset`` per step, what the candidates are weighted by) of the population, and
the search distribution's entropy per parameter. It shows, for example, a run that learns to end its episodes at once
(``benchmarks/results/mujoco_issue23.md``, Walker2d-v5).

    python -m benchmarks.research.episode_lengths --algo vbppe_k2 --task Walker2d-v5 --steps 150000
    python -m benchmarks.research.episode_lengths --algo vbppe --task Walker2d-v5 --steps 150000
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from benchmarks._runs import EachIteration
from benchmarks.mujoco import ALGOS, TASKS, build


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="vbppe", choices=[a for a in ALGOS if a != "ars"])
    parser.add_argument("--task", default="Walker2d-v5", choices=list(TASKS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=150_000)
    parser.add_argument("--rows", type=int, default=15, help="print about this many evenly spaced iterations")
    args = parser.parse_args()
    model, _ = build(args.algo, args.task, args.seed)
    offset = float(getattr(model, "alive_bonus_offset", 0.0))
    rows: list[tuple[int, int, float, float, float, float]] = []

    def record(model: object) -> None:
        last = model.last_iteration  # type: ignore[attr-defined]
        fitness = last.returns + offset * last.lengths
        entropy = model.search_distribution.entropy_per_param()  # type: ignore[attr-defined]
        rows.append((last.iteration, model.num_timesteps, last.lengths.mean(), last.returns.mean(), fitness.mean(), entropy))  # type: ignore[attr-defined]

    model.learn(args.steps, callback=EachIteration(record))
    print(f"{args.algo} on {args.task}, seed {args.seed} (alive_bonus_offset {offset:g})")
    print("| iteration | env steps | mean episode length | mean return | mean fitness | entropy / param |")
    print("|---:|---:|---:|---:|---:|---:|")
    for row in rows[:: max(1, len(rows) // args.rows)] + rows[-1:]:
        iteration, steps, length, ret, fitness, entropy = row
        print(f"| {iteration} | {steps} | {length:.1f} | {ret:.1f} | {fitness:.1f} | {entropy:.2f} |")


if __name__ == "__main__":
    main()
