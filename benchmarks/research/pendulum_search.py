"""
A hyperparameter search of VBPPE's one-episode setting on Pendulum-v1's tuning seeds (issue 23; results:
``benchmarks/results/reward_model.md``, eighth round).

Each trial is a variant of :mod:`benchmarks.sample_efficiency` (``vbppe_J<J>_K1_R0_Gindependent_C_E<e>_D<d>_S<s>_P<m>
_V<x>_U<n>``: one episode per candidate, common random numbers, the package's noise probes) run on ``--seeds`` tuning
seeds from ``--first-seed`` for ``--budget`` steps. Its score is the share of seeds whose u* at the budget is at or
above -200 (the aim's count), with the median u* as a tie-break (``1e-4`` per point, less than one seed's share).
Optuna's TPE sampler (seeded) proposes the trials from :data:`SPACE`, around the seventh round's setting, which is
the first trial (``--enqueue-best``).

Resumable: the study lives in ``--storage`` (sqlite), and every run is a curve file in ``--output`` that a rerun
reuses (:func:`benchmarks.sample_efficiency.run_one`). The best trials' settings are then to be confirmed on fresh
tuning seeds before any evaluation seed sees them::

    python -m benchmarks.research.pendulum_search --trials 30 --seeds 20 --first-seed 200 \\
        --output benchmarks/results/pendulum_search --storage sqlite:///benchmarks/results/pendulum_search/study.db
    python -m benchmarks.research.pendulum_search --report-only --output ... --storage ...
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._runs import finished_runs, load_curves, run_all
from benchmarks.sample_efficiency import run_one, value_at

#: The threshold of the aim on u*.
THRESHOLD = -200.0
#: The tie-break's weight per point of median u* (20 seeds: one seed's share is 0.05, a median of -300 weighs 0.03).
TIE_BREAK = 1e-4
#: The search space: name -> (kind, choices or (low, high)); log-uniform for the positive reals.
SPACE: dict[str, tuple[str, Any]] = {
    "J": ("choice", (39, 52, 65, 78)),
    "E": ("log", (0.15, 0.5)),
    "D": ("log", (0.5, 2.0)),
    "S": ("log", (0.5, 1.5)),
    "P": ("choice", (2, 4, 8)),
    "V": ("log", (0.005, 0.2)),
    "U": ("choice", (5, 10, 20)),
}
#: The seventh round's setting, the first trial.
BEST_SO_FAR = {"J": 52, "E": 0.3, "D": 1.0, "S": 1.0, "P": 4, "V": 0.03, "U": 10}


def variant(params: dict[str, Any]) -> str:
    """The sample-efficiency variant name of a trial's parameters (reals to 3 significant digits)."""

    def fmt(x: Any) -> str:
        return str(x) if isinstance(x, int) else f"{float(x):.3g}"

    p = {k: fmt(v) for k, v in params.items()}
    return f"vbppe_J{p['J']}_K1_R0_Gindependent_C_E{p['E']}_D{p['D']}_S{p['S']}_P{p['P']}_V{p['V']}_U{p['U']}"


def score(finals: list[float]) -> float:
    """The share of seeds at or above :data:`THRESHOLD`, plus :data:`TIE_BREAK` times the median."""
    values = np.asarray(finals, dtype=float)
    return float(np.mean(values >= THRESHOLD) + TIE_BREAK * np.median(values))


def finals_of(out: Path, name: str, seeds: range, budget: int) -> list[float]:
    """u* at ``budget`` of each seed's run of ``name`` in ``out`` (all of them must exist)."""
    curves = load_curves(out, [name])[name]
    by_seed = {int(c["seed"][0]): c for c in curves}
    return [value_at(by_seed[s], budget) for s in seeds]


def run_trial(params: dict[str, Any], seeds: range, budget: int, workers: int, out: Path) -> tuple[str, list[float]]:
    name = variant(params)
    done = finished_runs(out)
    jobs = [(name, s, budget, budget // 10, out) for s in seeds if f"{name}_seed{s}" not in done]
    run_all(jobs, run_one, workers)
    return name, finals_of(out, name, seeds, budget)


def main() -> None:
    import optuna

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=200)
    parser.add_argument("--budget", type=int, default=2_000_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--output", type=Path, default=Path("benchmarks/results/pendulum_search"))
    parser.add_argument("--storage", default=None, help="optuna storage (default: sqlite in --output)")
    parser.add_argument("--study", default="pendulum_k1")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    args.output.mkdir(parents=True, exist_ok=True)
    storage = args.storage or f"sqlite:///{args.output / 'study.db'}"
    sampler = optuna.samplers.TPESampler(seed=0)
    study = optuna.create_study(
        study_name=args.study, storage=storage, sampler=sampler, direction="maximize", load_if_exists=True
    )
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    if not args.report_only:
        if not study.trials:
            study.enqueue_trial(BEST_SO_FAR)
        done = len([t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE])
        for _ in range(max(0, args.trials - done)):
            trial = study.ask()
            params = {}
            for key, (kind, spec) in SPACE.items():
                if kind == "choice":
                    params[key] = trial.suggest_categorical(key, list(spec))
                else:
                    params[key] = trial.suggest_float(key, *spec, log=True)
            name, finals = run_trial(params, seeds, args.budget, args.workers, args.output)
            value = score(finals)
            trial.set_user_attr("variant", name)
            trial.set_user_attr("finals", finals)
            study.tell(trial, value)
            print(f"trial {trial.number}: {name} score {value:.4f} ({sum(f >= THRESHOLD for f in finals)}/{len(finals)})")
    rows = sorted((t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE), key=lambda t: -float(t.value or 0))
    lines = [
        f"Study {args.study}: {len(rows)} trials, seeds {seeds.start}-{seeds.stop - 1}, {args.budget:.0e} steps",
        "",
        "| trial | variant | u* >= -200 | median u* | worst u* | score |",
        "|---:|---|---:|---:|---:|---:|",
    ]
    for t in rows:
        trial_finals = np.asarray(t.user_attrs["finals"], dtype=float)
        lines.append(
            f"| {t.number} | `{t.user_attrs['variant']}` | {int(np.sum(trial_finals >= THRESHOLD))}/{trial_finals.size} | "
            f"{np.median(trial_finals):.0f} | {trial_finals.min():.0f} | {float(t.value or 0):.4f} |"
        )
    text = "\n".join(lines)
    (args.output / "study.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
