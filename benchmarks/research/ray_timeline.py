"""
Where one iteration's time goes with ``RayEvaluator``: a timeline of the vectorised Pendulum on 2 workers, against the
same chunk of jobs run in plain Python processes.

The learner runs VBPPE (3-40-40-1 tanh, J = ``--population`` candidates of K = 26 episodes) on ``--workers`` Ray
workers of ``J * 26 / workers`` numpy pendulums each, one chunk per worker. Per iteration it records, on one clock
(``time.perf_counter`` is system-wide on Linux): the learner's time before the evaluation (sampling) and after it
(the update), the submission of each chunk, when each worker starts and ends its episodes, when the learner has each
answer back; and, inside each worker, the chunk's thread CPU time and involuntary context switches (preemptions).
Medians over ``--iterations`` iterations after one warm-up.

Then the same chunk (the same network and table shape, ``J * 26 / workers`` pendulums of whole candidates) is timed in
plain processes: one alone, then ``--workers`` at once, ``--rounds`` chunks each. This is the speed a worker would have
without Ray.

The workers are ``RolloutWorker`` subclasses that time themselves; they replace the evaluator's own workers (a probe,
not an API).

    RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 python -m benchmarks.research.ray_timeline --write benchmarks/results/ray_timeline.md
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from benchmarks.scaling import PENDULUM
from sb3_vbppe import VBPPE
from sb3_vbppe.distributed.ray_evaluator import RolloutWorker
from sb3_vbppe.rollout import ChunkResult, PendulumSlots, run_jobs

N_EPISODES = 26
POLICY_KWARGS: dict[str, Any] = PENDULUM["policy_kwargs"]


class RolloutClock(BaseCallback):
    """Notes when each iteration's evaluation starts and ends (``on_rollout_start`` / ``_end``), on the probe's clock."""

    start = end = 0.0

    def _on_rollout_start(self) -> None:
        self.start = time.perf_counter()

    def _on_rollout_end(self) -> None:
        self.end = time.perf_counter()

    def _on_step(self) -> bool:
        return True


class TimedWorker(RolloutWorker):
    """A rollout worker that adds its clock readings, thread CPU time and preemptions to each answer."""

    def run(self, *args: Any, **kwargs: Any) -> ChunkResult:
        start, cpu = time.perf_counter(), time.thread_time()
        switches = resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw
        result = super().run(*args, **kwargs)
        result.probe = dict(  # type: ignore[attr-defined]
            start=start,
            end=time.perf_counter(),
            cpu=time.thread_time() - cpu,
            preemptions=resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw - switches,
        )
        return result


def plain_chunk_seconds(n_slots: int, population: int, rounds: int) -> list[float]:
    """Seconds per chunk of ``n_slots`` whole-candidate jobs, run ``rounds`` times in this process (no Ray)."""
    th.set_num_threads(1)
    model = VBPPE("MlpPolicy", "Pendulum-v1", population_size=population, policy_kwargs=POLICY_KWARGS, seed=0)
    policy = model.policy
    table = (0.3 * th.randn(population, policy.n_params, generator=th.Generator().manual_seed(0))).numpy()
    rows = table[: n_slots // N_EPISODES]
    slots, jobs = PendulumSlots(n_slots), np.arange(n_slots)
    return [run_jobs(policy, slots, rows, jobs, N_EPISODES, jobs).seconds for _ in range(rounds)]


def _plain_worker(args: tuple[int, int, int]) -> float:
    return statistics.median(plain_chunk_seconds(*args))


def timeline(args: argparse.Namespace) -> dict[str, float]:
    """Medians per iteration of the learner's, Ray's and the workers' phases (ms), from one training run."""
    import ray

    from sb3_vbppe.distributed import RayEvaluator

    n_slots = args.population * N_EPISODES // args.workers
    evaluator = RayEvaluator("Pendulum-v1", args.workers, envs_per_worker=n_slots, vectorized=True)
    for worker in evaluator.workers:
        ray.kill(worker)
    actor = ray.remote(TimedWorker).options(num_cpus=1)
    # Ray's handles (Ray's types give their methods no ``.remote``, nor ``options().remote()`` a plain handle)
    actors: list[Any] = [actor.remote("Pendulum-v1", n_slots, True) for _ in range(args.workers)]
    ray.get([w.spaces.remote() for w in actors])

    marks: dict[str, Any] = {}
    real_run = [w.run for w in actors]

    class _Submit:  # records when each chunk is handed over
        def __init__(self, index: int) -> None:
            self.index = index

        def remote(self, *call: Any, **kwargs: Any) -> Any:
            begin = time.perf_counter()
            ref = real_run[self.index].remote(*call, **kwargs)
            marks.setdefault("submits", []).append((begin, time.perf_counter()))
            return ref

    class _Worker:
        def __init__(self, index: int) -> None:
            self.run = _Submit(index)

    evaluator.workers = [_Worker(i) for i in range(args.workers)]
    real_get = ray.get

    def get(ref: Any, *call: Any, **kwargs: Any) -> Any:
        value = real_get(ref, *call, **kwargs)
        if isinstance(value, ChunkResult):
            marks.setdefault("answers", []).append((value.probe, time.perf_counter()))  # type: ignore[attr-defined]
        return value

    class _Ray:  # the evaluator's handle on Ray, with ray.get recorded
        def __getattr__(self, name: str) -> Any:
            return get if name == "get" else getattr(ray, name)

    evaluator._ray = _Ray()  # type: ignore[assignment]  # a stand-in for the ray module, with ray.get recorded
    clock = RolloutClock()

    model = VBPPE(
        "MlpPolicy", "Pendulum-v1", evaluator=evaluator, population_size=args.population, policy_kwargs=POLICY_KWARGS, seed=0
    )
    model.learn(1, log_interval=None)
    rows: list[dict[str, float]] = []
    for _ in range(args.iterations):
        marks.clear()
        begin = time.perf_counter()
        model.learn(1, callback=clock, reset_num_timesteps=False, log_interval=None)
        end = time.perf_counter()
        t0 = clock.start
        probes = [probe for probe, _ in marks["answers"]]
        rows.append(
            {
                "learner before the evaluation": t0 - begin,
                "chunks submitted": marks["submits"][-1][1] - t0,
                "first worker starts": min(p["start"] for p in probes) - t0,
                "last worker starts": max(p["start"] for p in probes) - t0,
                "busiest worker's episodes": max(p["end"] - p["start"] for p in probes),
                "busiest worker's thread CPU": max(p["cpu"] for p in probes),
                "preemptions per chunk (count)": statistics.median(p["preemptions"] for p in probes),
                "last worker ends": max(p["end"] for p in probes) - t0,
                "last answer back": max(back for _, back in marks["answers"]) - t0,
                "evaluation ends": clock.end - t0,
                "learner after the evaluation": end - clock.end,
                "whole iteration": end - begin,
            }
        )
    for worker in actors:
        ray.kill(worker)
    scale = {key: 1.0 if key.endswith("(count)") else 1e3 for key in rows[0]}  # seconds to ms
    return {key: statistics.median(row[key] for row in rows) * scale[key] for key in rows[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--population", type=int, default=104)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=40, help="chunks per plain process")
    parser.add_argument("--write", type=Path, default=None)
    args = parser.parse_args()
    if (args.population * N_EPISODES) % args.workers:
        parser.error("--population * 26 must be a multiple of --workers")
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    th.set_num_threads(1)
    import ray

    # The probe's worker class travels by value (the workers need not import this module).
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=args.workers, include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False)
    phases = timeline(args)
    ray.shutdown()
    n_slots = args.population * N_EPISODES // args.workers
    alone = statistics.median(plain_chunk_seconds(n_slots, args.population, args.rounds)) * 1e3
    context = multiprocessing.get_context("spawn")
    with context.Pool(args.workers) as pool:
        together = pool.map(_plain_worker, [(n_slots, args.population, args.rounds)] * args.workers)
    lines = [
        f"`python -m benchmarks.research.ray_timeline --workers {args.workers} --population {args.population} --iterations "
        f"{args.iterations} --rounds {args.rounds}` on {platform.machine()} ({os.cpu_count()} cores), torch "
        f"{th.__version__}, ray {ray.__version__}, {time.strftime('%Y-%m-%d %H:%M')}; {n_slots} pendulums per worker.",
        "",
        "| phase (ms from the evaluation's start, or duration; medians per iteration) | ms |",
        "|---|---:|",
    ]
    for key, value in phases.items():
        shown = f"{value:.0f}" if key.endswith("(count)") else f"{value:.1f}"
        lines.append(f"| {key.replace(' (count)', '')} | {shown} |")
    lines.append(f"| the same chunk in a plain process, alone | {alone:.1f} |")
    together_ms = ", ".join(f"{seconds * 1e3:.1f}" for seconds in together)
    lines.append(f"| the same chunk in {args.workers} plain processes at once | {together_ms} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.write is not None:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text(text)


if __name__ == "__main__":
    main()
