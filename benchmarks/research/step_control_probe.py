"""
Side measurements of ``results/step_control.md``: the step control's cost per iteration, CSA's width factor and
path length over one Pendulum run, and the MuJoCo ablation's traces (read from the runs' trace columns).

    python -m benchmarks.research.step_control_probe cost
    python -m benchmarks.research.step_control_probe cost-in-training --variant vbppe_ars_clipup_s02 --task Hopper-v5
    python -m benchmarks.research.step_control_probe trace --variant vbppe_pooled_noise_j52_csa_d4 --seed 0
    python -m benchmarks.research.step_control_probe mujoco-traces benchmarks/results/mujoco_issue33 \
        benchmarks/results/mujoco_issue23 --tasks Hopper-v5 Walker2d-v5
    python -m benchmarks.research.step_control_probe anchor-offset --variant sepcma --task Walker2d-v5 \
        --seed 100 --budget 1000000
"""

from __future__ import annotations

import argparse
import timeit
from functools import partial
from pathlib import Path
from typing import Any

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


def cost_in_training(variant: str, task: str, seed: int, budget: int) -> str:
    """
    In one training run of a MuJoCo benchmark variant (``benchmarks.mujoco``, one torch thread): the median wall time
    of the step control's ``step`` per iteration against the median time of a whole iteration (its rollouts, the
    reward model, eq. (6) and the step), and their ratio.
    """
    import time

    import torch as th

    from benchmarks.mujoco import build
    from sb3_vbppe import IterationCallback

    th.set_num_threads(1)
    model, _ = build(variant, task, seed)
    control = model.step_control
    if control is None:
        raise ValueError(f"variant {variant!r} has no step control")
    step_seconds: list[float] = []
    original = control.step

    def timed(update: Any) -> Any:
        start = time.perf_counter()
        result = original(update)
        step_seconds.append(time.perf_counter() - start)
        return result

    control.step = timed  # type: ignore[method-assign]
    ends: list[float] = [time.perf_counter()]

    class Clock(IterationCallback):
        def _on_iteration_end(self) -> bool:
            ends.append(time.perf_counter())
            return True

    model.learn(budget, callback=Clock(), log_interval=None)
    iteration = float(np.median(np.diff(ends)))
    step = float(np.median(step_seconds))
    return (
        f"{variant} on {task}, seed {seed}, {model.num_timesteps} steps, {len(step_seconds)} iterations: "
        f"step control {step * 1e6:.1f} us per iteration (median), a whole iteration {iteration * 1e3:.1f} ms "
        f"(median): {step / iteration:.2e} of it"
    )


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


#: The fractions of a run's budget at which :func:`mujoco_traces` reads the traces
TRACE_MARKS = (0.1, 0.33, 0.67, 1.0)


def mujoco_traces(folders: list[Path], tasks: list[str]) -> str:
    """
    Per (variant, task) of the MuJoCo runs in ``folders`` (the first folder holding a variant's runs of a task wins):
    the seeds, the median final score, and the medians over seeds of the search distribution's entropy per weight and
    of CSA's width factor and path length at :data:`TRACE_MARKS` of the run (runs made before 0.3.0 have no traces).
    """
    import csv
    import io

    from benchmarks.mujoco import ALGOS, run_files

    runs: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    for folder in folders:
        found: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
        for name, text in sorted(run_files(folder).items()):
            algo = name.removesuffix(".csv").rpartition("_seed")[0]
            for task in tasks:
                if algo.endswith(f"_{task}") and algo.removesuffix(f"_{task}") in ALGOS:
                    rows = list(csv.DictReader(io.StringIO(text)))
                    columns = rows[0].keys()
                    data = {c: np.array([float(r[c]) if r[c] not in ("", None) else np.nan for r in rows]) for c in columns}
                    found.setdefault((algo.removesuffix(f"_{task}"), task), []).append(data)
        for key, seeds in found.items():
            runs.setdefault(key, seeds)
    header = "| variant | task | seeds | final (median) | " + " | ".join(
        f"entropy / factor / path at {m:.0%}" for m in TRACE_MARKS
    )
    lines = [header + " |", "|---|---|---:|---:|" + "---:|" * len(TRACE_MARKS)]
    for (algo, task), seeds in sorted(runs.items(), key=lambda item: (item[0][1], item[0][0])):
        cells = []
        for mark in TRACE_MARKS:
            values = []
            for column in ("entropy_per_param", "step_global_factor", "step_path_length"):
                at = []
                for d in seeds:
                    if column not in d:
                        continue
                    i = min(int(np.searchsorted(d["timesteps"], mark * d["timesteps"][-1])), len(d["timesteps"]) - 1)
                    at.append(d[column][i])
                values.append(f"{np.nanmedian(at):.2f}" if at and not np.isnan(at).all() else "-")
            cells.append(" / ".join(values))
        final = np.median([d["eval_return"][-1] for d in seeds])
        lines.append(f"| {algo} | {task} | {len(seeds)} | {final:.0f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def anchor_offset(algo: str, task: str, seed: int, budget: int) -> str:
    """
    An anchor of ``benchmarks.anchors`` (``sepcma``, ``pgpe``) on ``task`` twice from the same seed: with its ARS
    entry's ``alive_bonus_offset`` in the fitness (as the benchmark runs it) and with none; one line per run: its
    final score as the benchmark's (10 fresh deterministic episodes of the centre), its env steps and iterations.
    """
    import torch as th

    from benchmarks.mujoco import LINEAR_SEARCHES, evaluate

    th.set_num_threads(1)
    lines = []
    for offset in (None, 0.0):
        search = LINEAR_SEARCHES[algo](task, seed)
        used = search.alive_bonus_offset if offset is None else offset
        search.alive_bonus_offset = used
        iterations = [0]

        def count(counter: list[int] = iterations) -> None:
            counter[0] += 1

        search.learn(budget, count)
        score, spread = evaluate(search, task, seed, search.env)
        lines.append(
            f"{algo} {task} seed {seed}, {budget} steps, alive_bonus_offset {used:g}: final {score:.1f} (std {spread:.1f});"
            f" {search.num_timesteps} steps in {iterations[0]} iterations"
        )
        print(lines[-1], flush=True)
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["cost", "cost-in-training", "trace", "mujoco-traces", "anchor-offset"])
    parser.add_argument("folders", nargs="*", type=Path, help="mujoco-traces: the MuJoCo results folders to read")
    parser.add_argument("--tasks", nargs="*", default=["Hopper-v5", "Walker2d-v5"])
    parser.add_argument("--variant", default="vbppe_pooled_noise_j52_csa_d4")
    parser.add_argument("--task", default="Hopper-v5", help="cost-in-training: the MuJoCo task")
    parser.add_argument("--steps", type=int, default=200_000, help="cost-in-training: the run's env steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget", type=int, default=2_000_000)
    args = parser.parse_args()
    if args.what == "cost":
        cost()
    elif args.what == "cost-in-training":
        print(cost_in_training(args.variant, args.task, args.seed, args.steps))
    elif args.what == "anchor-offset":
        anchor_offset(args.variant, args.task, args.seed, args.budget)
    elif args.what == "mujoco-traces":
        print(mujoco_traces(args.folders, args.tasks))
    else:
        trace(args.variant, args.seed, args.budget)


if __name__ == "__main__":
    main()
