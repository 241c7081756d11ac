"""
Scale-out on Ray: the in-process engine against ``RayEvaluator`` with ``--workers`` workers, side by side in one run.

Four cases, each measured ``--repeats`` times, interleaved (in-process, Ray, in-process, Ray, ...), medians reported:

  * Hopper-v5 (``gymnasium[mujoco]``): VBPPE with J = 32, K = 4, MLP 11-32-32-3 tanh, init_std 0.5; in-process on a
    ``DummyVecEnv`` of ``--hopper-envs`` Hoppers, Ray with ``--workers`` actors of ``--hopper-envs`` envs each (as
    many as the in-process engine steps together) and ``--chunks-per-worker`` chunks per worker (load balancing:
    episode lengths vary);
    from the initial distribution, whose episodes last about 14 steps;
  * the same after ``--hopper-pretrain-steps`` steps of in-process training (seed 0, saved once and loaded by both
    engines, so both run the same iterations: longer episodes, as in most of a real run);
  * the vectorised Pendulum, the paper's settings (J = K = 26, 3-40-40-1): in-process on ``make_vec_pendulum(676)``,
    Ray with ``--workers`` actors each stepping ``676 / --workers`` numpy pendulums (``vectorized=True``);
  * ``pendulum-large``: the same with ``--pendulum-large-population`` candidates (default 104, 4x the paper's J) of
    K = 26 episodes, all stepped together (2704 pendulums in-process): how the cheap env scales once an iteration
    holds enough work to pay for a second process.

Env steps per second count every step of ``--iterations`` timed iterations (after one untimed warm-up iteration),
update included. Each iteration is split into the evaluation of the population (in-process: all its episodes; on
Ray: the busiest worker's time running episodes, plus Ray's overhead, the evaluation's wall time minus that:
serialisation, scheduling, transfers, result collection) and the learner's time (everything else: sampling, the
update, ``learn()`` itself), medians per iteration. Beside the measured ratio stands the ratio of a perfect split of
the in-process episodes with the learner left serial (``ideal_ratio``). Then the efficiency expected at 8, 64 and 512
workers, from the measured per-iteration costs (see ``expected_efficiency``).

    pip install -e ".[ray,mujoco]"
    RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 python -m benchmarks.scaling --write benchmarks/results/scaling.md
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_vbppe import VBPPE
from sb3_vbppe.envs import make_vec_pendulum

HOPPER: dict[str, Any] = dict(population_size=32, n_eval_episodes=4, init_std=0.5, policy_kwargs=dict(net_arch=[32, 32]))
PENDULUM: dict[str, Any] = dict(policy_kwargs=dict(net_arch=[40, 40], activation_fn=th.nn.Tanh))


def timed_learn(model: VBPPE, iterations: int, evaluator: Any = None) -> dict[str, float]:
    """
    Steps/s over ``iterations`` iterations after a warm-up one, and medians per iteration of the evaluation's time
    (``rollout``: all episodes, in-process or on the workers, as the learner waits for them) and of the learner's
    (everything else: sampling, the update, ``learn()`` itself); with a Ray evaluator also its overhead (the
    evaluation's wall time minus the busiest worker's time running episodes) and the busiest worker's time.
    """
    model.learn(1, log_interval=None)  # warm-up: one iteration
    overheads, busiest, rollouts, learner = [], [], [], []
    steps = model.num_timesteps
    start = time.perf_counter()
    for _ in range(iterations):
        begin = time.perf_counter()
        model.learn(1, reset_num_timesteps=False, log_interval=None)
        assert model.last_iteration is not None
        rollouts.append(model.last_iteration.rollout_seconds)
        learner.append(time.perf_counter() - begin - model.last_iteration.rollout_seconds)
        if evaluator is not None:
            timing = evaluator.last_timing
            overheads.append(timing["wall"] - timing["busiest_worker"])
            busiest.append(timing["busiest_worker"])
    elapsed = time.perf_counter() - start
    result = dict(rate=(model.num_timesteps - steps) / elapsed, seconds_per_iteration=elapsed / iterations)
    result["steps_per_iteration"] = (model.num_timesteps - steps) / iterations
    result["rollout"] = statistics.median(rollouts)
    result["learner"] = statistics.median(learner)
    if evaluator is not None:
        result["ray_overhead"] = statistics.median(overheads)
        result["busiest_worker"] = statistics.median(busiest)
    return result


def ideal_ratio(rollout: float, learner: float, workers: int) -> float:
    """
    The speed-up of a perfect split at ``workers`` workers, from the in-process iteration's rollout and learner times:
    ``(learner + rollout) / (learner + rollout / workers)`` (Amdahl's law with the learner serial; no Ray overhead,
    workers as fast per env as the single loop).
    """
    return (learner + rollout) / (learner + rollout / workers)


def measure(case: str, args: argparse.Namespace, repeats: int) -> dict[str, list[dict[str, float]]]:
    from sb3_vbppe.distributed import RayEvaluator

    results: dict[str, list[dict[str, float]]] = {"in-process": [], "ray": []}
    if case == "hopper":

        def in_process() -> VBPPE:
            return VBPPE("MlpPolicy", make_vec_env("Hopper-v5", n_envs=args.hopper_envs, seed=0), seed=0, **HOPPER)

        evaluator = RayEvaluator(
            "Hopper-v5", args.workers, envs_per_worker=args.hopper_envs, chunks_per_worker=args.chunks_per_worker
        )

        def on_ray() -> VBPPE:
            return VBPPE("MlpPolicy", "Hopper-v5", evaluator=evaluator, seed=0, **HOPPER)

        iterations = args.hopper_iterations
    elif case == "hopper-trained":
        saved = pretrained_hopper(args)

        def in_process() -> VBPPE:
            return VBPPE.load(saved, env=make_vec_env("Hopper-v5", n_envs=args.hopper_envs, seed=0))

        evaluator = RayEvaluator(
            "Hopper-v5", args.workers, envs_per_worker=args.hopper_envs, chunks_per_worker=args.chunks_per_worker
        )

        def on_ray() -> VBPPE:
            return VBPPE.load(saved, env=make_vec_env("Hopper-v5", n_envs=1, seed=0), evaluator=evaluator)

        iterations = args.hopper_iterations
    else:
        population = 26 if case == "pendulum" else args.pendulum_large_population
        n_envs = population * 26
        evaluator = RayEvaluator("Pendulum-v1", args.workers, envs_per_worker=n_envs // args.workers, vectorized=True)
        settings: dict[str, Any] = dict(PENDULUM, population_size=population)

        def in_process() -> VBPPE:
            return VBPPE("MlpPolicy", make_vec_pendulum(n_envs, seed=0), seed=0, **settings)

        def on_ray() -> VBPPE:
            return VBPPE("MlpPolicy", "Pendulum-v1", evaluator=evaluator, seed=0, **settings)

        iterations = args.pendulum_iterations
    makers: dict[str, Callable[[], VBPPE]] = {"in-process": in_process, "ray": on_ray}
    for _ in range(repeats):
        for name, make in makers.items():
            results[name].append(timed_learn(make(), iterations, evaluator if name == "ray" else None))
    evaluator.close()
    return results


def pretrained_hopper(args: argparse.Namespace) -> Path:
    """Train the Hopper case in-process for ``--hopper-pretrain-steps`` steps (seed 0) and save it to a temporary file."""
    import tempfile

    model = VBPPE("MlpPolicy", make_vec_env("Hopper-v5", n_envs=args.hopper_envs, seed=0), seed=0, **HOPPER)
    model.learn(args.hopper_pretrain_steps, log_interval=None)
    path = Path(tempfile.mkdtemp()) / "hopper_pretrained.zip"
    model.save(path)
    return path


def expected_efficiency(seconds_per_episode: float, overhead: float, update: float, episodes: int, workers: int) -> float:
    """
    Parallel efficiency at ``workers`` workers of one iteration of ``episodes`` episodes: the ideal time
    ``episodes * seconds_per_episode / workers`` over the modelled time ``ceil(episodes / workers) *
    seconds_per_episode + overhead + update`` (whole episodes per worker, Ray's per-iteration overhead assumed
    constant, as measured at 2 workers, and the learner's update serial). The ES paper's near-linear scaling needed
    episodes >> workers for the same reason.
    """
    ideal = episodes * seconds_per_episode / workers
    modelled = np.ceil(episodes / workers) * seconds_per_episode + overhead + update
    return float(ideal / modelled)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--hopper-envs", type=int, default=8)
    parser.add_argument("--hopper-iterations", type=int, default=3)
    parser.add_argument("--pendulum-iterations", type=int, default=5)
    parser.add_argument("--hopper-pretrain-steps", type=int, default=300_000)
    parser.add_argument("--chunks-per-worker", type=int, default=4, help="RayEvaluator's chunks_per_worker for Hopper")
    parser.add_argument("--pendulum-large-population", type=int, default=104, help="J of the pendulum-large case")
    cases = ["hopper", "hopper-trained", "pendulum", "pendulum-large"]
    parser.add_argument("--cases", nargs="+", default=cases, choices=cases)
    parser.add_argument("--write", type=Path, default=None)
    args = parser.parse_args()
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    th.set_num_threads(1)
    import ray

    ray.init(num_cpus=args.workers, include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False)
    lines = [
        "# Scale-out on Ray: in-process engine against RayEvaluator",
        "",
        f"`python -m benchmarks.scaling --workers {args.workers} --repeats {args.repeats} --chunks-per-worker "
        f"{args.chunks_per_worker} --hopper-iterations {args.hopper_iterations} --hopper-pretrain-steps "
        f"{args.hopper_pretrain_steps} --pendulum-iterations {args.pendulum_iterations} --pendulum-large-population "
        f"{args.pendulum_large_population} --cases {' '.join(args.cases)}` on {platform.machine()} "
        f"({os.cpu_count()} cores), torch {th.__version__}, ray {ray.__version__}, {time.strftime('%Y-%m-%d %H:%M')}; "
        "1 torch thread in the learner and in each worker; medians over the repeats (interleaved).",
        "",
        "| case | engine | env-steps/s | s per iteration | steps per iteration | episodes per iteration (in-process: "
        "all; Ray: busiest worker) | Ray overhead per iteration | learner per iteration | ratio | perfect split |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def ms(runs: list[dict[str, float]], key: str) -> float:
        return statistics.median(r[key] for r in runs) * 1e3

    summary: dict[tuple[str, str], dict[str, Any]] = {}
    for case in args.cases:
        results = measure(case, args, args.repeats)
        base = statistics.median(r["rate"] for r in results["in-process"])
        in_process = results["in-process"]
        for name, runs in results.items():
            rate = statistics.median(r["rate"] for r in runs)
            seconds = statistics.median(r["seconds_per_iteration"] for r in runs)
            steps = statistics.median(r["steps_per_iteration"] for r in runs)
            learner = f"{ms(runs, 'learner'):.1f} ms"
            if name == "ray":
                engine = f"RayEvaluator, {args.workers} workers"
                episodes, overhead = f"{ms(runs, 'busiest_worker'):.1f} ms", f"{ms(runs, 'ray_overhead'):.1f} ms"
                ideal = ideal_ratio(ms(in_process, "rollout"), ms(in_process, "learner"), args.workers)
                perfect = f"{ideal:.2f}"
            else:
                engine, episodes, overhead, perfect = name, f"{ms(runs, 'rollout'):.1f} ms", "", ""
            cells = f"{rate:.3g} | {seconds:.3f} | {steps:.0f} | {episodes} | {overhead} | {learner} | {rate / base:.2f}"
            lines.append(f"| {case} | {engine} | {cells} | {perfect} |")
            summary[(case, name)] = dict(rate=rate, seconds=seconds, steps=steps, runs=runs)
        print("\n".join(lines[-2:]), flush=True)
    lines += [
        "",
        "`perfect split`: the ratio if the in-process iteration's episodes were split evenly over the workers at no cost "
        "and the learner stayed serial (`ideal_ratio`: Amdahl's law, `(learner + rollout) / (learner + rollout / "
        "workers)`, from the in-process row's times).",
    ]
    for case in ("hopper", "hopper-trained"):
        if (case, "ray") not in summary:
            continue
        ray_runs = summary[(case, "ray")]["runs"]
        overhead = statistics.median(r["ray_overhead"] for r in ray_runs)
        update = statistics.median(r["learner"] for r in ray_runs)
        episodes = HOPPER["population_size"] * HOPPER["n_eval_episodes"]
        # One worker's time per episode: the busiest worker ran episodes/workers of them.
        per_episode = statistics.median(r["busiest_worker"] for r in ray_runs) * args.workers / episodes
        lines += [
            "",
            f"Expected efficiency for `{case}` (`expected_efficiency`: measured {per_episode * 1e3:.1f} ms per episode at "
            f"this stage of training, Ray overhead {overhead * 1e3:.1f} ms and learner update {update * 1e3:.1f} ms per "
            "iteration, taken as constant):",
            "",
            "| episodes per iteration (J*K) | 8 workers | 64 workers | 512 workers |",
            "|---:|---:|---:|---:|",
        ]
        for n_episodes in (64, 128, 256, 1024):
            efficiencies = [f"{expected_efficiency(per_episode, overhead, update, n_episodes, w):.2f}" for w in (8, 64, 512)]
            lines.append(f"| {n_episodes} | " + " | ".join(efficiencies) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.write is not None:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        args.write.write_text(text)
    ray.shutdown()


if __name__ == "__main__":
    main()
