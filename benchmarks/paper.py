"""
Reproduce the paper's experiment (section IV): Tables I and II, Figures 1 and 2.

Pendulum-v1 on the vectorised Pendulum, MLP 3-40-40-1 tanh (D = 1841), J = K = 26, 1000 iterations, alpha = 1 - 1/D,
KL bound 0.5, ESS bound 13, the paper's Normal-Gamma prior, initial N(0, 1): all of these are the classes' defaults.
Runs:

* ``vbppe``: VBPPE with the default scale reading of eq. (6) (``eq6_scale="results"``), 10 seeds;
* ``ephe_rw``: EPHE-RW with ``min_std=1e-3`` (the paper's baseline, docs/algorithm.md, "EPHE-RW and its std floor"),
  10 seeds;
* ``vbppe_printed``: VBPPE with the printed eq. (6) (``eq6_scale="printed"``), 3 seeds, as an ablation.

Every ``--eval-every`` iterations the distribution is evaluated on 100 fresh episodes with the ensemble policy u*
(``ensemble_size=32`` parameter vectors averaged, the paper's evaluation, section II.A) and with the mean-parameter
policy. Each run writes ``curves/<run>_seed<s>.csv`` (one row per iteration) as soon as it finishes, so an interrupted
experiment keeps what finished and a rerun skips it (also the runs in the folder's ``runs.tar.xz``, where the committed
results keep their curves: :func:`benchmarks._runs.load_curves`). Seeds run in parallel processes (one torch thread
each).

    pip install -e ".[benchmarks]"
    python -m benchmarks.paper --workers 2          # everything, then tables and figures
    python -m benchmarks.paper --report-only        # tables and figures from the curves already there
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._runs import EachIteration, finished_runs, last_100, load_curves, run_all, write_rows

RESULTS = Path(__file__).resolve().parent / "results" / "paper"
ITERATION_STEPS = 26 * 26 * 200
EVAL_EPISODES = 100
#: Seeds of the evaluation episodes: fixed per (seed, iteration), disjoint from the training seeds.
EVAL_SEED_OFFSET = 1_000_000
#: run name -> (algorithm, keyword arguments, number of seeds)
RUNS: dict[str, tuple[str, dict[str, Any], int]] = {
    "vbppe": ("VBPPE", {}, 10),
    "ephe_rw": ("EPHERW", {"min_std": 1e-3}, 10),
    "vbppe_printed": ("VBPPE", {"eq6_scale": "printed"}, 3),
}
COLUMNS = [
    "iteration",
    "timesteps",
    "population_return",
    "entropy_per_param",
    "beta",
    "c1",
    "kl",
    "ess",
    "status",
    "eval_ensemble",
    "eval_mean_policy",
]
#: The paper's numbers (Tables I and II): mean, std over 10 seeds, last 100 iterations.
PAPER = {
    "vbppe": {"reward": (-159.330, 14.269), "entropy": (-0.620, 0.333)},
    "ephe_rw": {"reward": (-306.554, 193.666), "entropy": (-5.344, 0.006)},
}
LABELS = {"vbppe": "VBPPE (default eq. 6 scale)", "ephe_rw": "EPHE-RW (min_std 1e-3)", "vbppe_printed": "VBPPE, printed eq. 6"}


def run_one(job: tuple[str, int, int, int, Path]) -> str:
    """Train one seed of one run and write its curve; returns a one-line summary."""
    run, seed, iterations, eval_every, out = job
    import torch as th

    from sb3_vbppe import EPHERW, VBPPE
    from sb3_vbppe.envs import evaluate_pendulum, make_vec_pendulum

    th.set_num_threads(1)
    algo_name, kwargs, _ = RUNS[run]
    algo = {"VBPPE": VBPPE, "EPHERW": EPHERW}[algo_name]
    model = algo(
        "MlpPolicy",
        make_vec_pendulum(26 * 26, seed=seed),
        seed=seed,
        tensorboard_log=str(out / "tensorboard"),
        **kwargs,
    )
    rows: list[dict[str, Any]] = []

    def record(model: Any) -> None:
        last = model.last_iteration
        solution, iteration = last.solution, last.iteration
        row: dict[str, Any] = dict(
            iteration=iteration,
            timesteps=last.num_timesteps,
            population_return=float(last.returns.mean()),
            entropy_per_param=model.search_distribution.entropy_per_param(),
            beta=solution.beta,
            c1=solution.c1,
            kl=solution.kl,
            ess=solution.ess,
            status=solution.status,
            eval_ensemble="",
            eval_mean_policy="",
        )
        if iteration % eval_every == 0:
            eval_seed = EVAL_SEED_OFFSET + 1000 * seed + iteration
            row["eval_ensemble"] = float(evaluate_pendulum(model, EVAL_EPISODES, eval_seed).mean())
            with model.policy.mean_parameters():
                row["eval_mean_policy"] = float(evaluate_pendulum(model, EVAL_EPISODES, eval_seed).mean())
        rows.append(row)
        if iteration % 100 == 0:
            print(
                f"  {run} seed {seed}: iteration {iteration}/{iterations}, population {row['population_return']:.1f}, "
                f"entropy {row['entropy_per_param']:.3f}",
                flush=True,
            )

    start = time.time()
    model.learn(iterations * ITERATION_STEPS, callback=EachIteration(record), log_interval=10, tb_log_name=f"{run}_seed{seed}")
    elapsed = time.time() - start
    curves = out / "curves"
    curves.mkdir(parents=True, exist_ok=True)
    path = curves / f"{run}_seed{seed}.csv"
    write_rows(path, COLUMNS, rows)
    with open(curves / "timing.csv", "a") as file:
        file.write(f"{run},{seed},{iterations},{elapsed:.1f}\n")
    return f"{run} seed {seed}: {elapsed:.0f} s, final entropy {rows[-1]['entropy_per_param']:.3f}"


def report(out: Path) -> str:
    curves = load_curves(out, RUNS)
    lines = []
    fmt = "{:.1f} ± {:.1f}"
    lines += [
        "### Table I: reward over the last 100 iterations (mean ± std over seeds)",
        "",
        "| run | seeds | ensemble policy u* (paper's metric) | mean-parameter policy | population mean return | paper |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for run, runs in curves.items():
        cells = []
        for column in ("eval_ensemble", "eval_mean_policy", "population_return"):
            values = [last_100(d, column) for d in runs]
            cells.append(fmt.format(np.mean(values), np.std(values)))
        paper = PAPER.get(run, {}).get("reward")
        lines.append(f"| {LABELS[run]} | {len(runs)} | {' | '.join(cells)} | {fmt.format(*paper) if paper else '-'} |")
    lines += [
        "",
        "### Table II: entropy per parameter over the last 100 iterations (mean ± std over seeds)",
        "",
        "| run | seeds | entropy per parameter | minimum (mean ± std) | iteration of the minimum | paper |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for run, runs in curves.items():
        values = [last_100(d, "entropy_per_param") for d in runs]
        minima = [float(np.min(d["entropy_per_param"])) for d in runs]
        argmin = [float(d["iteration"][np.argmin(d["entropy_per_param"])]) for d in runs]
        paper = PAPER.get(run, {}).get("entropy")
        lines.append(
            f"| {LABELS[run]} | {len(runs)} | {np.mean(values):.3f} ± {np.std(values):.3f} | "
            f"{np.mean(minima):.3f} ± {np.std(minima):.3f} | {np.mean(argmin):.0f} ± {np.std(argmin):.0f} | "
            f"{f'{paper[0]:.3f} ± {paper[1]:.3f}' if paper else '-'} |"
        )
    lines += ["", "Per seed (last 100 iterations): u* / mean policy / population / entropy", ""]
    for run, runs in curves.items():
        for seed, d in enumerate(runs):
            lines.append(
                f"- {run} seed {seed}: {last_100(d, 'eval_ensemble'):.1f} / {last_100(d, 'eval_mean_policy'):.1f} / "
                f"{last_100(d, 'population_return'):.1f} / {last_100(d, 'entropy_per_param'):.3f}"
            )
    figures(curves, out)
    return "\n".join(lines)


def figures(curves: dict[str, list[dict[str, np.ndarray]]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [run for run in ("vbppe", "ephe_rw", "vbppe_printed") if run in curves]
    for name, column, ylabel, ylim in (
        ("fig1_reward.png", "population_return", "population mean return", (-1600, 0)),
        ("fig2_entropy.png", "entropy_per_param", "entropy per parameter", None),
    ):
        fig, axes = plt.subplots(1, len(runs), figsize=(5 * len(runs), 3.8), sharey=True)
        for ax, run in zip(np.atleast_1d(axes), runs, strict=True):
            for d in curves[run]:
                ax.plot(d["iteration"], d[column], lw=0.8)
            ax.set_title(f"{LABELS[run]} ({len(curves[run])} seeds)")
            ax.set_xlabel("iteration")
            ax.grid(alpha=0.3)
            if ylim:
                ax.set_ylim(*ylim)
        np.atleast_1d(axes)[0].set_ylabel(ylabel)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--eval-every", type=int, default=10)
    parser.add_argument("--runs", nargs="*", default=list(RUNS), choices=list(RUNS))
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument("--max-seeds", type=int, default=None, help="at most this many seeds per run (smoke tests)")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    out = args.output
    out.mkdir(parents=True, exist_ok=True)
    if not args.report_only:
        done = finished_runs(out)
        jobs = [
            (run, seed, args.iterations, args.eval_every, out)
            for run in args.runs
            for seed in range(min(RUNS[run][2], args.max_seeds or RUNS[run][2]))
            if f"{run}_seed{seed}" not in done
        ]
        # Interleave the algorithms so that an interrupted experiment has seeds of each.
        jobs.sort(key=lambda job: (job[1], list(RUNS).index(job[0])))
        run_all(jobs, run_one, args.workers)
    text = report(out)
    (out / "tables.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
