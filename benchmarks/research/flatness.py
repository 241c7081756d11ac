"""
Long runs stay flat: the learner's memory over many iterations of the vectorised Pendulum at the paper's settings.

VBPPE's defaults (J = K = 26, MLP 3-40-40-1, the paper's section IV) on ``make_vec_pendulum(676)``, logging every
iteration to CSV and JSON files (so the SB3 logger is exercised each iteration). Every ``--every`` iterations it
writes one CSV row: the process's resident memory (RSS, from ``/proc/self/statm``), Python's live objects after a
garbage collection, and the sizes of everything that could grow (the episode buffers, the logger's pending values,
the reuse buffer, the reward model's state, the observation statistics' tensors). The summary compares the RSS
at iteration ``--compare-at`` (1,000) with the last one (the target: within 5%)::

    python -m benchmarks.research.flatness --iterations 10000 --output benchmarks/results/flatness
    python -m benchmarks.research.flatness --iterations 300 --compare-at 100 --every 50   # a quick look (a minute)

``--reuse-iterations`` and ``--normalize-observations`` switch on the two bounded structures the paper's settings
leave off. Linux only (``/proc``); one torch thread.
"""

from __future__ import annotations

import argparse
import csv
import gc
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3.common.logger import configure

from sb3_vbppe import VBPPE, IterationCallback
from sb3_vbppe.common.base import ParameterExplorationAlgorithm
from sb3_vbppe.envs import make_vec_pendulum

ITERATION_STEPS = 26 * 26 * 200


def rss_mib() -> float:
    """This process's resident set size in MiB (``/proc/self/statm``)."""
    with open("/proc/self/statm") as file:
        resident = int(file.read().split()[1])
    return resident * os.sysconf("SC_PAGE_SIZE") / 2**20


def tensor_elements(module: th.nn.Module | None) -> int:
    """Elements in all the state tensors of ``module`` (0 for ``None``)."""
    if module is None:
        return 0
    return sum(int(t.numel()) for t in module.state_dict().values())


def sizes(model: ParameterExplorationAlgorithm) -> dict[str, int]:
    """The sizes of everything in the model that could grow with the iterations."""
    return dict(
        ep_info_buffer=len(model.ep_info_buffer or ()),
        ep_success_buffer=len(model.ep_success_buffer or ()),
        logger_values=len(model.logger.name_to_value),
        reuse_buffer_elements=tensor_elements(getattr(model, "reuse_buffer", None)),
        reward_buffer_elements=tensor_elements(model.reward_model_state),  # the reward model's (its history)
        obs_statistics_elements=tensor_elements(model.policy.obs_normalizer),
        policy_elements=tensor_elements(model.policy),
    )


class Probe(IterationCallback):
    """Every ``every`` iterations (and at ``compare_at``), one row: RSS, live objects, sizes."""

    def __init__(self, every: int, compare_at: int, writer: Any, file: Any) -> None:
        super().__init__()
        self.every, self.compare_at, self.writer, self.file = every, compare_at, writer, file
        self.start = time.time()
        self.rows: list[dict[str, Any]] = []

    def _on_iteration_end(self) -> bool:
        model = self.model
        assert isinstance(model, ParameterExplorationAlgorithm)
        n = model.n_iterations
        if n % self.every and n != self.compare_at and n != 1:
            return True
        gc.collect()
        row: dict[str, Any] = dict(
            iteration=n, seconds=round(time.time() - self.start, 1), rss_mib=round(rss_mib(), 2), objects=len(gc.get_objects())
        )
        row |= sizes(model)
        self.rows.append(row)
        if self.writer is None:
            self.writer = csv.DictWriter(self.file, fieldnames=list(row))
            self.writer.writeheader()
        self.writer.writerow(row)
        self.file.flush()
        print(", ".join(f"{k}={v}" for k, v in row.items()), flush=True)
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=10_000)
    parser.add_argument("--compare-at", type=int, default=1_000, help="the iteration whose RSS the last one is compared with")
    parser.add_argument("--every", type=int, default=250, help="iterations between rows")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reuse-iterations", type=int, default=0)
    parser.add_argument("--normalize-observations", action="store_true")
    parser.add_argument("--output", type=Path, default=Path("runs/flatness"))
    args = parser.parse_args()
    th.set_num_threads(1)
    args.output.mkdir(parents=True, exist_ok=True)
    logs = tempfile.mkdtemp(prefix="flatness_logs_")
    model = VBPPE(
        "MlpPolicy",
        make_vec_pendulum(26 * 26, seed=args.seed),
        seed=args.seed,
        reuse_iterations=args.reuse_iterations,
        normalize_observations=args.normalize_observations,
    )
    model.set_logger(configure(logs, ["csv", "json"]))
    name = (
        f"flatness_seed{args.seed}"
        + ("_reuse" if args.reuse_iterations else "")
        + ("_norm" if args.normalize_observations else "")
    )
    print(
        f"{platform.platform()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, torch {th.__version__}; "
        f"{args.iterations} iterations; logs in {logs}",
        flush=True,
    )
    with open(args.output / f"{name}.csv", "w", newline="") as file:
        probe = Probe(args.every, args.compare_at, None, file)
        start = time.time()
        model.learn(args.iterations * ITERATION_STEPS, callback=probe, log_interval=1)
    rows = {row["iteration"]: row for row in probe.rows}
    last = probe.rows[-1]
    print(f"{model.n_iterations} iterations in {time.time() - start:.0f} s")
    if args.compare_at in rows and last["iteration"] > args.compare_at:
        first = rows[args.compare_at]
        change = 100.0 * (last["rss_mib"] - first["rss_mib"]) / first["rss_mib"]
        print(
            f"RSS at iteration {args.compare_at}: {first['rss_mib']:.1f} MiB; "
            f"at {last['iteration']}: {last['rss_mib']:.1f} MiB "
            f"({change:+.2f}%, target within 5%); live objects {first['objects']} -> {last['objects']}"
        )


if __name__ == "__main__":
    main()
