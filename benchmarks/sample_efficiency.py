"""
Sample efficiency on Pendulum-v1 (the paper's section V.A, measured): episodes per candidate ``K``, population ``J``
and importance-sampled reuse of the last ``L`` iterations' samples.

Every variant keeps the paper's other settings (MLP 3-40-40-1 tanh, KL bound 0.5, ESS bound ``J / 2``,
``alpha = 1 - 1/D``, the reference prior; EPHE-RW with ``min_std=1e-3``) and trains for ``--budget`` env steps
(default 2.7e7, the paper's 200 iterations of ``J = K = 26``). At the first iteration end after every
``--eval-every`` env steps, and at the first after each budget of ``BUDGETS``, the ensemble policy ``u*``
(``ensemble_size=32``, the paper's evaluation) is evaluated on ``EVAL_EPISODES`` fresh episodes with seeds disjoint
from training. Reported per variant over seeds: env steps until ``u* >= -200`` and ``u* >= -170`` (first evaluation
at or above), ``u*`` at the budgets, and how many seeds end above -400.

Each (variant, seed) writes ``curves/<variant>_seed<s>.csv`` when it finishes; a rerun skips what exists (there or in
the folder's ``runs.tar.xz``, :func:`benchmarks._runs.load_curves`), so an interrupted sweep resumes. Seeds run in
parallel processes (one torch thread each).

    pip install -e ".[benchmarks]"
    python -m benchmarks.sample_efficiency --sweep k --workers 2       # K in {4, 8, 13, 26} x J in {26, 52}
    python -m benchmarks.sample_efficiency --sweep reuse --workers 2   # L in {1, 2, 4} at --reuse-k / --reuse-j
    python -m benchmarks.sample_efficiency --report-only               # table and figure from the curves there
    python -m benchmarks.sample_efficiency --variants ars_zoo --budget 2000000   # the zoo's ARS on the same protocol
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from pathlib import Path
from typing import Any

# One BLAS thread per run (the reward regression's decompositions), as one torch thread: runs go two at a time.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from benchmarks._runs import EachIteration, finished_runs, load_curves, run_all, write_rows
from benchmarks.research import variant_tokens
from benchmarks.variants import named_settings

RESULTS = Path(__file__).resolve().parent / "results" / "sample_efficiency"
EPISODE_STEPS = 200
#: Episodes of each evaluation of u* (as in benchmarks/paper.py).
EVAL_EPISODES = 100
#: Evaluation seeds: fixed per (seed, evaluation), disjoint from the training seeds (0..9) and from benchmarks/paper.py's.
EVAL_SEED_OFFSET = 2_000_000
#: The budgets the issues ask about: 1e6 (issue 33's aim), the RL Zoo's ARS budget, 1e7, and the paper's 200
#: iterations of J = K = 26.
BUDGETS = (1_000_000, 2_000_000, 10_000_000, 27_040_000)
#: The thresholds on u*.
THRESHOLDS = (-200.0, -170.0)
SEEDS = 10
COLUMNS = ["iteration", "timesteps", "u_star", "population_return", "entropy_per_param"]
#: The baseline the issue's 2e6-step aim comes from: sb3-contrib's ARS with the RL Zoo's own ``Pendulum-v1`` entry
#: (rl_zoo3's ``hyperparams/ars.yml``: MLP ``[16]``, ``n_delta=4``, ``n_top=1``, ``delta_std=0.1``,
#: ``learning_rate=0.018``, observations normalised by ``VecNormalize``), trained on gymnasium's ``Pendulum-v1``, its
#: deterministic policy evaluated as u* is (same episodes, same seeds). Its "J" is the 8 episodes of one update.
ARS_VARIANT = "ars_zoo"
ARS_EPISODES_PER_UPDATE = 8
#: sep-CMA-ES (issue 33) on the same protocol, an UNTUNED anchor: pycma's ``CMAEvolutionStrategy`` with
#: ``CMA_diagonal=True`` (Ros & Hansen 2008) on the same policy (the paper's MLP 3-40-40-1 tanh, acting with the
#: distribution's mean, evaluated as u* is), started from VBPPE's start ``N(0, 1)`` (``x0 = 0``, ``sigma0`` = the
#: paper's ``init_std``), pycma's default population for ``D = 1841`` (``4 + 3 ln D = 26``), one episode per candidate,
#: all of an iteration's candidates from the same initial state (common random numbers, as the best VBPPE setting).
#: pycma's stopping rules are reported, not obeyed: every run uses its budget.
SEPCMA_VARIANT = "sepcma"
SEPCMA_PENDULUM: dict[str, Any] = dict(sigma0=1.0, episodes=1, common_random_numbers=True)
#: The anchors that are not our algorithms, with the episodes of one of their updates
ANCHORS = {ARS_VARIANT: ARS_EPISODES_PER_UPDATE, SEPCMA_VARIANT: 26}


def settings(name: str) -> tuple[str, type, dict[str, Any]]:
    """
    ``(algo, class, constructor arguments)`` of a variant: a named setting of :mod:`benchmarks.variants`, or a name in
    the token spelling of the recorded runs (:mod:`benchmarks.research.variant_tokens`).
    """
    from sb3_vbppe import EPHERW, VBPPE

    named = named_settings(name)
    if named is not None:
        algo, kwargs = named
        return algo, {"vbppe": VBPPE, "ephe_rw": EPHERW}[algo], kwargs
    algo = variant_tokens.parse_variant(name)[0]
    return algo, variant_tokens.variant_class(name), variant_tokens.variant_kwargs(name)


def n_envs_of(kwargs: dict[str, Any], population: int, episodes: int) -> int:
    """One env per episode of an iteration (common random numbers need it), the reward model's extra episodes too."""
    from sb3_vbppe.vbppe.vbppe import reward_model_argument

    reward_model = kwargs.get("reward_model")
    extra = None if reward_model is None else reward_model_argument(reward_model, {}).extra_episodes()
    return population * episodes + (0 if extra is None else len(extra.rows) * episodes)


def population_and_episodes(name: str) -> tuple[int, int]:
    """``(J, K)`` of a variant (ARS: the episodes of one update, 1)."""
    if name in ANCHORS:
        return ANCHORS[name], 1
    _, _, kwargs = settings(name)
    return int(kwargs.get("population_size", 26)), int(kwargs.get("n_eval_episodes", 26))


def sweep_variants(sweep: str, reuse_j: int, reuse_k: int) -> list[str]:
    """The sweeps of ``sample_efficiency.md`` (in the token spelling its runs were recorded in)."""
    name, algos = variant_tokens.variant_name, variant_tokens.ALGOS
    if sweep == "k":
        return [name(a, j, k) for a in algos for j in (26, 52) for k in (4, 8, 13, 26)]
    return [name(a, reuse_j, reuse_k, reuse) for a in algos for reuse in (1, 2, 4)]


def run_one(job: tuple[str, int, int, int, Path]) -> str:
    """Train one seed of one variant and write its curve; returns a one-line summary."""
    variant, seed, budget, eval_every, out = job
    import torch as th

    from sb3_vbppe.envs import evaluate_pendulum, make_vec_pendulum

    th.set_num_threads(1)
    if variant == ARS_VARIANT:
        return run_ars(seed, budget, eval_every, out)
    if variant == SEPCMA_VARIANT:
        return run_sepcma(seed, budget, eval_every, out)
    _, algo, kwargs = settings(variant)
    population, episodes = population_and_episodes(variant)
    model = algo("MlpPolicy", make_vec_pendulum(n_envs_of(kwargs, population, episodes), seed=seed), seed=seed, **kwargs)
    rows: list[dict[str, Any]] = []
    marks = sorted({*range(eval_every, budget + 1, eval_every), *BUDGETS})
    pending = [m for m in marks if m <= budget]

    def record(model: Any) -> None:
        last = model.last_iteration
        row: dict[str, Any] = dict(
            iteration=last.iteration,
            timesteps=last.num_timesteps,
            u_star="",
            population_return=float(last.returns.mean()),
            entropy_per_param=model.search_distribution.entropy_per_param(),
        )
        if pending and model.num_timesteps >= pending[0]:
            while pending and model.num_timesteps >= pending[0]:
                pending.pop(0)
            eval_seed = EVAL_SEED_OFFSET + 10_000 * seed + len([r for r in rows if r["u_star"] != ""])
            row["u_star"] = float(evaluate_pendulum(model, EVAL_EPISODES, eval_seed).mean())
        rows.append(row)

    start = time.time()
    model.learn(budget, callback=EachIteration(record), log_interval=None)
    elapsed = time.time() - start
    return _write_curve(out, variant, seed, budget, elapsed, rows)


def _write_curve(out: Path, variant: str, seed: int, budget: int, elapsed: float, rows: list[dict[str, Any]]) -> str:
    curves = out / "curves"
    curves.mkdir(parents=True, exist_ok=True)
    path = curves / f"{variant}_seed{seed}.csv"
    write_rows(path, COLUMNS, rows)
    with open(curves / "timing.csv", "a") as file:
        file.write(f"{variant},{seed},{budget},{elapsed:.1f}\n")
    final = [r["u_star"] for r in rows if r["u_star"] != ""][-1]
    return f"{variant} seed {seed}: {elapsed:.0f} s, final u* {final:.1f}"


class _NormalisedPolicy:
    """ARS's policy acting on raw observations: normalised with its training ``VecNormalize``'s current statistics."""

    def __init__(self, model: Any, env: Any) -> None:
        self.model, self.env = model, env

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return self.model.predict(self.env.normalize_obs(obs), deterministic=deterministic)


def run_ars(seed: int, budget: int, eval_every: int, out: Path) -> str:
    """
    Train :data:`ARS_VARIANT` for ``budget`` env steps, evaluating its policy at the first update start after every
    ``eval_every`` steps and at the end, as :func:`run_one` evaluates u* (the same episodes and seeds).
    """
    from stable_baselines3.common.callbacks import BaseCallback

    from benchmarks.mujoco import build
    from sb3_vbppe.envs import evaluate_pendulum

    model, env = build("ars", "Pendulum-v1", seed)
    rows: list[dict[str, Any]] = []
    pending = sorted(m for m in {*range(eval_every, budget + 1, eval_every), *BUDGETS} if m <= budget)

    def record() -> None:
        """One row per evaluation (ARS has no per-update record to keep), with :func:`run_one`'s evaluation seeds."""
        eval_seed = EVAL_SEED_OFFSET + 10_000 * seed + len(rows)
        u_star = float(evaluate_pendulum(_NormalisedPolicy(model, env), EVAL_EPISODES, eval_seed).mean())
        rows.append(
            dict(iteration=model._n_updates, timesteps=model.num_timesteps, u_star=u_star, population_return="",
                 entropy_per_param="")
        )  # fmt: skip

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            if pending and model.num_timesteps >= pending[0]:
                while pending and model.num_timesteps >= pending[0]:
                    pending.pop(0)
                record()

    start = time.time()
    model.learn(budget, callback=Evaluate())
    record()  # the end of the budget (an update never starts there, so it is not evaluated yet)
    return _write_curve(out, ARS_VARIANT, seed, budget, time.time() - start, rows)


def run_sepcma(seed: int, budget: int, eval_every: int, out: Path) -> str:
    """
    Train :data:`SEPCMA_VARIANT` for ``budget`` env steps (:data:`SEPCMA_PENDULUM`), evaluating its mean policy at the
    first iteration start after every ``eval_every`` steps and at the end, on u*'s episodes and seeds.
    """
    import cma
    import torch as th
    from torch import nn

    from benchmarks.anchors import _Uncounted
    from sb3_vbppe import MlpPolicy
    from sb3_vbppe.envs import evaluate_pendulum, make_vec_pendulum
    from sb3_vbppe.rollout import JOB_SEED_MODULUS, run_vec_env

    env = make_vec_pendulum(1)
    policy = MlpPolicy(env.observation_space, env.action_space, net_arch=[40, 40], activation_fn=nn.Tanh, ensemble_size=0)
    env_stream, sample_stream = np.random.SeedSequence(seed).spawn(2)
    rng, sampler = np.random.default_rng(env_stream), np.random.default_rng(sample_stream)
    options = dict(CMA_diagonal=True, randn=lambda *shape: sampler.standard_normal(shape), seed=np.nan, verbose=-9)
    es = cma.CMAEvolutionStrategy(np.zeros(policy.n_params), float(SEPCMA_PENDULUM["sigma0"]), options)
    env = make_vec_pendulum(int(es.popsize) * int(SEPCMA_PENDULUM["episodes"]), seed=seed)
    rows: list[dict[str, Any]] = []
    pending = sorted(m for m in {*range(eval_every, budget + 1, eval_every), *BUDGETS} if m <= budget)
    steps, iteration, stopped = 0, 0, None

    def act_with_mean() -> None:
        policy.set_acting_params(th.as_tensor(np.asarray(es.mean, dtype=np.float32)), th.zeros(0, policy.n_params))

    def record() -> None:
        eval_seed = EVAL_SEED_OFFSET + 10_000 * seed + len(rows)
        u_star = float(evaluate_pendulum(policy, EVAL_EPISODES, eval_seed).mean())
        rows.append(dict(iteration=iteration, timesteps=steps, u_star=u_star, population_return="", entropy_per_param=""))

    start = time.time()
    act_with_mean()
    while steps < budget:
        if pending and steps >= pending[0]:
            while pending and steps >= pending[0]:
                pending.pop(0)
            record()
        solutions = es.ask()
        candidates = np.asarray(solutions, dtype=np.float32)
        env_seed = int(rng.integers(JOB_SEED_MODULUS))
        crn = bool(SEPCMA_PENDULUM["common_random_numbers"])
        result = run_vec_env(policy, env, candidates, int(SEPCMA_PENDULUM["episodes"]), env_seed, _Uncounted(), crn)
        assert result is not None
        steps += int(result.lengths.sum())
        iteration += 1
        es.tell(solutions, (-result.returns.mean(axis=1)).tolist())
        act_with_mean()
        if stopped is None and es.stop():
            stopped = (dict(es.stop()), steps)
    record()
    if stopped is not None:
        print(f"sepcma seed {seed}: pycma would have stopped at {stopped[1]} steps ({stopped[0]})", flush=True)
    return _write_curve(out, SEPCMA_VARIANT, seed, budget, time.time() - start, rows)


def evaluations(d: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The (timesteps, u*) pairs of a run's evaluations."""
    mask = ~np.isnan(d["u_star"])
    return d["timesteps"][mask], d["u_star"][mask]


def steps_to(d: dict[str, np.ndarray], threshold: float) -> float:
    steps, values = evaluations(d)
    hit = np.flatnonzero(values >= threshold)
    return float(steps[hit[0]]) if hit.size else np.inf


def steps_to_stay(d: dict[str, np.ndarray], threshold: float, budget: float = np.inf) -> float:
    """
    The steps of the first evaluation from which ``u*`` stays at or above ``threshold`` at every later evaluation up to
    ``budget`` steps (``inf``: the last one within the budget is below it). Unlike the first crossing, one lucky
    evaluation cannot flatter it.
    """
    steps, values = evaluations(d)
    within = steps <= budget
    steps, values = steps[within], values[within]
    below = np.flatnonzero(values < threshold)
    if values.size == 0 or (below.size and below[-1] == values.size - 1):
        return np.inf
    return float(steps[below[-1] + 1]) if below.size else float(steps[0])


def value_at(d: dict[str, np.ndarray], budget: int) -> float:
    """u* at the first evaluation at or after ``budget`` steps (NaN if the run is shorter)."""
    steps, values = evaluations(d)
    after = np.flatnonzero(steps >= budget)
    return float(values[after[0]]) if after.size else np.nan


def _median_iqr(values: list[float], scale: float = 1.0, fmt: str = "{:.2f}", none: str = "-") -> str:
    finite = np.array([v for v in values if np.isfinite(v)])
    if finite.size == 0:
        return none
    with np.errstate(invalid="ignore"):  # quartiles between a finite value and "never" (inf) are inf
        q1, q2, q3 = np.percentile(np.array(values) / scale, [25, 50, 75])

    def show(x: float) -> str:
        return fmt.format(x) if np.isfinite(x) else "never"

    return f"{show(q2)} [{show(q1)}, {show(q3)}]"


def _sort_key(variant: str) -> tuple[str, int, int, str]:
    population, episodes = population_and_episodes(variant)
    return variant.split("_")[0], population, episodes, variant


def report(out: Path) -> str:
    curves = load_curves(out)
    lines = [
        "| variant | seeds | steps to u* >= -200 (1e6) | reached | steps to u* >= -170 (1e6) | reached | "
        + " | ".join(f"u* at {b / 1e6:g}e6" for b in BUDGETS)
        + " | final u* < -400 | stays >= -200 from (1e6) | stays | stays >= -170 from (1e6) | stays | final u* per seed"
        + " | final u* | entropy / param at the end |",
        "|---|---:|---:|---:|---:|---:|" + "---:|" * len(BUDGETS) + "---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for variant in sorted(curves, key=_sort_key):
        runs = curves[variant]
        cells = [variant, str(len(runs))]
        for threshold in THRESHOLDS:
            steps = [steps_to(d, threshold) for d in runs]
            cells += [_median_iqr(steps, 1e6, none="never"), f"{sum(np.isfinite(steps))}/{len(runs)}"]
        for budget in BUDGETS:
            cells.append(_median_iqr([value_at(d, budget) for d in runs], fmt="{:.0f}"))
        finals = [evaluations(d)[1][-1] for d in runs]
        cells.append(f"{sum(f < -400 for f in finals)}/{len(runs)}")
        for threshold in THRESHOLDS:
            stays = [steps_to_stay(d, threshold) for d in runs]
            cells += [_median_iqr(stays, 1e6, none="never"), f"{sum(np.isfinite(stays))}/{len(runs)}"]
        cells.append(" ".join(f"{f:.0f}" for f in finals))
        cells.append(f"{np.median(finals):.0f}")
        entropy = np.median([d["entropy_per_param"][-1] for d in runs])
        cells.append(f"{entropy:.2f}" if np.isfinite(entropy) else "-")  # ARS has no search distribution
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Medians over seeds with the interquartile range in brackets; 'never' where a quartile did not reach it.")
    figure(curves, out)
    return "\n".join(lines)


def figure(curves: dict[str, list[dict[str, np.ndarray]]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def extras(variant: str) -> str:
        algo = variant_tokens.parse_variant(variant)[0]
        return "_".join(t for t in variant[len(algo) + 1 :].split("_") if t[0] in "ASDERGMCNPVWXZQ")

    # Panels: per algorithm, the K sweep for each J; the reuse sweep with its L = 0 baseline; other settings (the
    # token names of the recorded runs); the named settings; the anchors.
    panels: dict[tuple[str, str], list[tuple[str, str]]] = {}
    for variant in curves:
        if variant in ANCHORS:
            title = "the RL Zoo's Pendulum-v1 entry" if variant == ARS_VARIANT else "sep-CMA-ES (pycma), untuned"
            panels.setdefault((variant, title), []).append((variant, variant))
            continue
        if not variant_tokens.is_token_name(variant):
            panels.setdefault((variant.split("_")[0], "named settings"), []).append((variant, variant))
            continue
        algo, population, episodes, reuse = variant_tokens.parse_variant(variant)
        if extras(variant):
            panels.setdefault((algo, "other settings"), []).append((variant, variant[len(algo) + 1 :]))
        elif reuse:
            panels.setdefault((algo, f"J={population}, K={episodes}, reuse"), []).append((variant, f"L={reuse}"))
        else:
            panels.setdefault((algo, f"J={population}"), []).append((variant, f"K={episodes}"))
    for (algo, title), members in panels.items():
        members.sort(key=lambda member: (_sort_key(member[0])[1:3], member[1]))
        if title.endswith("reuse"):
            population, episodes = (int(x.split("=")[1]) for x in title.split(", ")[:2])
            base = variant_tokens.variant_name(algo, population, episodes)
            if base in curves:
                members.insert(0, (base, "L=0"))
    keys = sorted(panels)
    fig, axes = plt.subplots(1, len(keys), figsize=(4.6 * len(keys), 3.8), sharey=True, squeeze=False)
    grid = np.geomspace(1e5, max(BUDGETS), 120)
    for ax, key in zip(axes[0], keys, strict=True):
        for variant, label in panels[key]:
            runs = curves[variant]
            curves_on_grid = []
            for d in runs:
                steps, values = evaluations(d)
                curves_on_grid.append(np.interp(grid, steps, values, left=np.nan, right=np.nan))
            stacked = np.array(curves_on_grid)
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # grid points before a run's first evaluation
                q1, q2, q3 = np.nanpercentile(stacked, [25, 50, 75], axis=0)
            (line,) = ax.plot(grid, q2, label=f"{label} ({len(runs)})", lw=1.2)
            ax.fill_between(grid, q1, q3, color=line.get_color(), alpha=0.2)
        title = f"{key[0]}, {key[1]}"
        ax.set_title(title)
        ax.set_xscale("log")
        ax.set_xlabel("env steps")
        ax.set_ylim(-1500, -100)
        for threshold in THRESHOLDS:
            ax.axhline(threshold, color="grey", lw=0.6, ls="--")
        ax.axvline(2e6, color="grey", lw=0.6, ls=":")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    axes[0][0].set_ylabel("u* (100 episodes), median and IQR over seeds")
    with warnings.catch_warnings():
        # With many variants in one panel the legend is taller than the axes; the figure is still written.
        warnings.simplefilter("ignore", UserWarning)
        fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sweep", choices=["k", "reuse"], default="k")
    parser.add_argument(
        "--variants",
        nargs="*",
        default=None,
        help="named settings of benchmarks.variants (e.g. vbppe_pooled_noise_j52), ars_zoo, or token names of the "
        "recorded runs (e.g. vbppe_J26_K8_L2)",
    )
    parser.add_argument("--reuse-j", type=int, default=26)
    parser.add_argument("--reuse-k", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--budget", type=int, default=max(BUDGETS))
    parser.add_argument("--eval-every", type=int, default=200_000)
    parser.add_argument("--seeds", type=int, default=SEEDS)
    parser.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1 (tuning: 100)")
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    if not 1 <= args.eval_every <= args.budget:
        parser.error(f"--eval-every must be in [1, --budget={args.budget}]; got {args.eval_every}")
    out = args.output
    out.mkdir(parents=True, exist_ok=True)
    if not args.report_only:
        variants = args.variants or sweep_variants(args.sweep, args.reuse_j, args.reuse_k)
        done = finished_runs(out)
        jobs = [
            (variant, seed, args.budget, args.eval_every, out)
            for seed in range(args.first_seed, args.first_seed + args.seeds)
            for variant in variants
            if f"{variant}_seed{seed}" not in done
        ]
        run_all(jobs, run_one, args.workers)
    text = report(out)
    (out / "table.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
