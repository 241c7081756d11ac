"""What the resumable benchmark scripts share: one CSV file per finished run, and a process pool over the runs."""

from __future__ import annotations

import csv
import multiprocessing
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback


def write_rows(path: Path, columns: Sequence[str], rows: list[dict[str, Any]]) -> None:
    """Write a run's rows to ``path`` atomically (a temporary file, then a rename), so a file is always complete."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(columns))
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(path)


def run_all(jobs: Sequence[Any], run_one: Callable[[Any], str], workers: int) -> None:
    """Run ``run_one(job)`` for every job in ``workers`` spawned processes, printing each one-line summary."""
    print(f"{len(jobs)} runs to do with {workers} workers", flush=True)
    start = time.time()
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        for summary in pool.imap_unordered(run_one, jobs):
            print(f"done: {summary}  [{time.time() - start:.0f} s]", flush=True)
    print(f"all runs finished in {time.time() - start:.0f} s wall-clock", flush=True)


class IterationEnd(BaseCallback):
    """Calls ``record()`` once after every completed iteration (at the next rollout's start; the last one is left to
    the caller, after ``learn``)."""

    def __init__(self, record: Callable[[], None]) -> None:
        super().__init__()
        self.record = record
        self.seen = 0

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        completed = int(self.model._n_updates)  # type: ignore[attr-defined]
        if completed > self.seen:
            self.seen = completed
            self.record()
