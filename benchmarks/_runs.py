"""
What the resumable benchmark scripts share: one CSV file per finished run (``curves/<run>_seed<s>.csv``), a process
pool over the runs, the reader of those files and the "last 100 iterations" metric.

A results folder under ``benchmarks/results`` keeps its per-run files in one archive, ``runs.tar.xz`` (the curves as
``curves/<run>_seed<s>.csv`` and the run logs), so that git holds one file instead of hundreds; :func:`load_curves`
reads the archive and ``curves/`` alike, and after a rerun ::

    python -m benchmarks._runs pack benchmarks/results/paper

moves the new curves and logs of a folder into its archive.
"""

from __future__ import annotations

import argparse
import csv
import io
import multiprocessing
import os
import socket
import tarfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

from sb3_vbppe import IterationCallback

#: The archive of a results folder's per-run files (curves and logs), beside its tables and figures.
ARCHIVE = "runs.tar.xz"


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
    if not jobs:  # nothing to spawn processes for
        print("all runs finished in 0 s wall-clock", flush=True)
        return
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        for summary in pool.imap_unordered(run_one, jobs):
            print(f"done: {summary}  [{time.time() - start:.0f} s]", flush=True)
    print(f"all runs finished in {time.time() - start:.0f} s wall-clock", flush=True)


def _alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, under another user
        return True
    return True


@contextmanager
def claim(path: Path) -> Iterator[bool]:
    """
    Claim the run whose result file is ``path`` for this process, so that two runner processes given one results
    folder (two shells, two machines on a shared disk) do not make the same run: yields ``True`` with the claim held
    (a file ``<path>.claim`` naming this host and process, created exclusively, removed at the end), ``False`` if
    another live process holds it. A claim left by a process of this host that has died (killed mid-run) is taken
    over; one from another host is left to that host (remove the file by hand if that machine is gone).
    """
    lock = path.with_name(path.name + ".claim")
    lock.parent.mkdir(parents=True, exist_ok=True)
    me = f"{socket.gethostname()} {os.getpid()}"
    for _ in range(2):  # the second try after removing a dead process's claim
        try:
            descriptor = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            host, _, pid = lock.read_text().partition(" ") if lock.exists() else ("", "", "")
            if host == socket.gethostname() and pid.strip().isdigit() and not _alive(int(pid)):
                lock.unlink(missing_ok=True)
                continue
            yield False
            return
        with os.fdopen(descriptor, "w") as file:
            file.write(me)
        try:
            yield True
        finally:
            lock.unlink(missing_ok=True)
        return
    yield False


class EachIteration(IterationCallback):
    """Calls ``record(model)`` after every completed iteration, the last one included (``model.last_iteration``)."""

    def __init__(self, record: Callable[[Any], None]) -> None:
        super().__init__()
        self.record = record

    def _on_iteration_end(self) -> bool:
        self.record(self.model)
        return True


def read_curve(file: IO[str] | Path) -> dict[str, np.ndarray]:
    """
    One run's curve CSV as one array per column: floats, with an empty cell (a quantity not measured at that iteration,
    e.g. an evaluation) as NaN; a column with any other text (``status``) is kept as strings.

    :param file: the CSV file, or an open text stream of it
    """
    if isinstance(file, Path):
        with open(file, newline="") as stream:
            return read_curve(stream)
    reader = csv.DictReader(file)
    rows = list(reader)
    data: dict[str, np.ndarray] = {}
    for column in reader.fieldnames or []:
        cells = [row[column] for row in rows]
        try:
            data[column] = np.array([float(cell) if cell != "" else np.nan for cell in cells], dtype=float)
        except ValueError:
            data[column] = np.array(cells)
    return data


def _split_name(name: str) -> tuple[str, int] | None:
    """``(run, seed)`` of a curve file's name ``<run>_seed<s>.csv``; ``None`` for any other file (``timing.csv``)."""
    run, _, seed = name.removesuffix(".csv").rpartition("_seed")
    return (run, int(seed)) if name.endswith(".csv") and run and seed.isdigit() else None


def archived_files(folder: Path, sub: str = "curves") -> dict[str, bytes]:
    """
    The per-run files ``<sub>/<run>_seed<s>.csv`` in ``folder``'s :data:`ARCHIVE`, by file name (none without an
    archive): the curves (``sub="curves"``) or the MuJoCo benchmark's runs (``sub="runs"``).
    """
    path = folder / ARCHIVE
    if not path.exists():
        return {}
    curves = {}
    with tarfile.open(path, "r:xz") as archive:
        for member in archive.getmembers():
            name = member.name.removeprefix(f"{sub}/")
            if member.isfile() and member.name.startswith(f"{sub}/") and _split_name(name):
                stream = archive.extractfile(member)
                assert stream is not None
                curves[name] = stream.read()
    return curves


def finished_runs(folder: Path) -> set[str]:
    """The ``<run>_seed<s>`` names with a curve in ``folder`` (in ``curves/`` or its archive): what a rerun skips."""
    names = set(archived_files(folder)) | {path.name for path in (folder / "curves").glob("*_seed*.csv")}
    return {name.removesuffix(".csv") for name in names if _split_name(name)}


def load_curves(folder: Path, runs: Iterable[str] | None = None) -> dict[str, list[dict[str, np.ndarray]]]:
    """
    Every curve of a results folder, by run, in the order of the seeds: the files ``curves/<run>_seed<s>.csv`` and
    those in its :data:`ARCHIVE` (a file in ``curves/`` replaces the archived one of the same name). Each curve is
    :func:`read_curve`'s, plus ``"seed"``: an array of the one seed.

    :param folder: the output folder of a benchmark (e.g. ``benchmarks/results/paper``)
    :param runs: only these runs, in this order (those without a curve are left out); default: all, sorted by name
    """
    texts = {name: data.decode() for name, data in archived_files(folder).items()}
    for path in (folder / "curves").glob("*_seed*.csv"):
        if _split_name(path.name):
            texts[path.name] = path.read_text()
    by_run: dict[str, list[tuple[int, str]]] = {}
    for name, text in texts.items():
        run_seed = _split_name(name)
        if run_seed is not None:
            by_run.setdefault(run_seed[0], []).append((run_seed[1], text))
    order = sorted(by_run) if runs is None else [run for run in runs if run in by_run]
    return {
        run: [read_curve(io.StringIO(text)) | {"seed": np.array([seed])} for seed, text in sorted(by_run[run])]
        for run in order
    }


def last_100(curve: dict[str, np.ndarray], column: str) -> float:
    """
    The mean of ``column`` over a run's last 100 iterations (the paper's metric, Tables I and II), ignoring the
    iterations where it was not measured (NaN, e.g. ``eval_ensemble`` between evaluations).
    """
    mask = curve["iteration"] > curve["iteration"].max() - 100
    return float(np.nanmean(curve[column][mask]))


def pack(folder: Path) -> list[str]:
    """
    Move ``folder``'s curve files (``curves/<run>_seed<s>.csv``), the MuJoCo benchmark's run files
    (``runs/<run>_seed<s>.csv``) and run logs (``*.log``) into its :data:`ARCHIVE`,
    replacing archived files of the same name (written to a temporary file, then renamed); ``curves/timing.csv``,
    tables and figures stay. Returns the names of the files moved.
    """
    loose = [p for sub in ("curves", "runs") for p in sorted((folder / sub).glob("*_seed*.csv")) if _split_name(p.name)]
    loose += sorted(folder.glob("*.log"))
    if not loose:
        return []
    path = folder / ARCHIVE
    files = _read_archive(path) if path.exists() else {}
    for file in loose:
        files[file.relative_to(folder).as_posix()] = file.read_bytes()
    _write_archive(path, files)
    for file in loose:
        file.unlink()
    return [file.relative_to(folder).as_posix() for file in loose]


def thin(folder: Path, column: str = "u_star") -> int:
    """
    Keep only the evaluation rows (a non-empty ``column``) of every curve in ``folder``'s :data:`ARCHIVE`, for folders
    whose pages cite only the evaluations (e.g. a hyperparameter search's hundreds of runs); returns the curves thinned.
    """
    path = folder / ARCHIVE
    files = _read_archive(path)
    thinned = 0
    for name, data in files.items():
        if not (name.startswith("curves/") and _split_name(Path(name).name)):
            continue
        rows = list(csv.DictReader(io.StringIO(data.decode())))
        if not rows or column not in rows[0]:
            continue
        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(row for row in rows if row[column] != "")
        files[name] = out.getvalue().encode()
        thinned += 1
    _write_archive(path, files)
    return thinned


def _read_archive(path: Path) -> dict[str, bytes]:
    """Every file of an archive, by name."""
    files: dict[str, bytes] = {}
    with tarfile.open(path, "r:xz") as archive:
        for member in archive.getmembers():
            stream = archive.extractfile(member)
            if stream is not None:
                files[member.name] = stream.read()
    return files


def _write_archive(path: Path, files: dict[str, bytes]) -> None:
    """Write ``files`` as the archive ``path`` (a temporary file, then a rename), in the order of their names."""
    tmp = path.with_name(path.name + ".tmp")
    with tarfile.open(tmp, "w:xz", preset=9) as archive:
        for name in sorted(files):
            info = tarfile.TarInfo(name)
            info.size, info.mode = len(files[name]), 0o644
            archive.addfile(info, io.BytesIO(files[name]))
    tmp.replace(path)


def main() -> None:
    parser = argparse.ArgumentParser(
        description="Move the per-run files of results folders into their runs.tar.xz (pack), or keep only the "
        "evaluation rows of the archived curves (thin)."
    )
    parser.add_argument("command", choices=["pack", "thin"])
    parser.add_argument("folders", nargs="+", type=Path)
    args = parser.parse_args()
    for folder in args.folders:
        if args.command == "thin":
            print(f"{folder / ARCHIVE}: {thin(folder)} curves thinned to their evaluation rows")
            continue
        moved = pack(folder)
        print(f"{folder / ARCHIVE}: {len(moved)} files added or replaced")


if __name__ == "__main__":
    main()
