"""
Compare the per-seed results of two or more ``benchmarks/paper.py`` output folders: for each run and metric (last 100
iterations), the seeds' median, range, mean ± std, and two-sample tests (Mann-Whitney U, Kolmogorov-Smirnov) of each
folder against the first.

    python -m benchmarks.compare_paper benchmarks/results/paper benchmarks/results/paper_second_machine \\
        benchmarks/results/paper_hot_path
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy import stats

from benchmarks._runs import last_100, load_curves
from benchmarks.paper import RUNS

METRICS = {"eval_ensemble": "u* (ensemble policy)", "entropy_per_param": "entropy per parameter"}


def compare(folders: list[Path]) -> str:
    data = {folder: load_curves(folder, RUNS) for folder in folders}
    lines = [
        "| run | metric | folder | seeds | median | min | max | mean ± std | Mann-Whitney p | KS p |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for run in ("vbppe", "ephe_rw", "vbppe_printed"):
        for column, label in METRICS.items():
            reference = None
            for folder in folders:
                if run not in data[folder]:
                    continue
                values = np.array([last_100(curve, column) for curve in data[folder][run]])
                tests = "-", "-"
                if reference is None:
                    reference = values
                else:
                    tests = (
                        f"{stats.mannwhitneyu(values, reference).pvalue:.2f}",
                        f"{stats.ks_2samp(values, reference).pvalue:.2f}",
                    )
                lines.append(
                    f"| {run} | {label} | {folder.name} | {len(values)} | {np.median(values):.3f} | {values.min():.3f} | "
                    f"{values.max():.3f} | {values.mean():.3f} ± {values.std():.3f} | {tests[0]} | {tests[1]} |"
                )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folders", nargs="+", type=Path, help="the first is the reference of the tests")
    print(compare(parser.parse_args().folders))


if __name__ == "__main__":
    main()
