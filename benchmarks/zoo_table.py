"""
The RL Zoo's benchmark table, row for row (issue 32): VBPPE, EPHE-RW and the zoo's own ARS entry on the
classic-control and Box2D tasks the zoo trains ARS on, 5 seeds each, at the zoo's ARS budgets, with rliable.

* **Tasks and budgets** (:data:`TASKS`): the zoo's ARS budgets (rl_zoo3's ``hyperparams/ars.yml``): CartPole-v1 5e4,
  Acrobot-v1, MountainCar-v0 and MountainCarContinuous-v0 5e5, LunarLander-v3 and LunarLanderContinuous-v3 2e6; and
  BipedalWalker-v3 at :data:`BIPEDAL_BUDGET` (the zoo's ARS entry trains it for 1e8 steps, which does not fit here:
  every algorithm gets the same shorter budget, and the page says so).
* **Entries**: VBPPE and EPHE-RW use their packaged zoo entries (``sb3_vbppe/zoo/hyperparams/{vbppe,ephe_rw}.yml``,
  whose comments say how each was set); ARS uses the zoo's own entry, read from rl_zoo3's ``ars.yml``
  (:func:`benchmarks.mujoco.zoo_entry`; ``VecNormalize(norm_obs=True, norm_reward=False)`` where it has one).
  Every env step of every episode counts towards the budget.
* **Evaluated two ways** (both deterministic, on fresh env seeds disjoint from training):

  - **the project's way**, during training: every ``budget / EVAL_POINTS`` steps (at the first iteration start after
    it) and at the end, :data:`EVAL_EPISODES` episodes of the ensemble policy u* (ARS: its policy) and, for VBPPE and
    EPHE-RW, of the mean-parameter policy. The final score is the last of these.
  - **the zoo's way**, at the end: what ``python -m rl_zoo3.benchmark`` does, ``enjoy`` for :data:`ZOO_EVAL_STEPS`
    env steps with the deterministic policy (u* for ours, under ARS's frozen ``VecNormalize`` statistics for ARS),
    then the mean and std of the returns of the episodes that finished, and their count. The zoo steps one env; here
    :data:`ZOO_EVAL_ENVS` envs take ``ZOO_EVAL_STEPS / ZOO_EVAL_ENVS`` steps each (the same number of steps, fewer
    calls to ``predict``), so each env's last, unfinished episode is dropped where the zoo drops one.

* **The report** (``table.md`` in the output folder, the figure ``curves.png``; ``zoo_format.md``): per task and
  algorithm, the IQM and mean over seeds with 95% stratified-bootstrap CIs (rliable) of both scores, the IQM of the
  project's score at the last evaluation within the budget (:func:`within_budget`), the number of
  seeds at or above the task's target (:data:`TARGETS`), and the zoo's published one-run ARS number
  (:data:`ZOO_PUBLISHED`); the zoo-format rows (``| algo | env_id | mean_reward | std_reward | n_timesteps |
  eval_timesteps | eval_episodes |``, one per run); the MuJoCo rows from ``results/mujoco_issue33`` and
  ``results/mujoco_issue23`` (the MuJoCo benchmark's IQMs of final scores of the packaged entries,
  :func:`mujoco_rows`), so that one page shows every task; and the curves (IQM over seeds of the project's evaluation
  against env steps).

Each (algorithm, task, seed) writes ``runs/<algo>_<task>_seed<s>.csv`` when it finishes (the curve; the last row also
carries the zoo-way score); a rerun skips what exists or is packed in ``runs.tar.xz``. Runs are ordered task by task
(cheapest first) and, within a task, seed by seed.

    pip install -e ".[benchmarks,zoo,box2d]"
    python -m benchmarks.zoo_table --workers 2                           # every run, then the report
    python -m benchmarks.zoo_table --report-only                         # the report of the runs there
    python -m benchmarks.zoo_table --first-seed 100 --output /tmp/tuning  # tuning seeds, in their own folder
    python -m benchmarks.zoo_table --smoke --output /tmp/smoke           # a few hundred steps of everything
"""

from __future__ import annotations

import argparse
import io
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from benchmarks._runs import read_curve, run_all, write_rows
from benchmarks.mujoco import run_files

RESULTS = Path(__file__).resolve().parent / "results" / "zoo_table"
#: The MuJoCo folders whose runs give the MuJoCo rows (the first that has a name's runs of a task): issue 33's (VBPPE's
#: packaged entries of 0.4.0 on Hopper, HalfCheetah and Walker2d), then issue 23's (ARS, EPHE-RW and the other entries).
MUJOCO_RESULTS = tuple(Path(__file__).resolve().parent / "results" / name for name in ("mujoco_issue33", "mujoco_issue23"))
#: BipedalWalker-v3's budget for every algorithm: the zoo's ARS entry's 1e8 steps would take about 8 h per run here.
BIPEDAL_BUDGET = 1_000_000
#: task -> env-step budget of every algorithm: the zoo's ARS budgets (``ars.yml``), BipedalWalker's excepted.
TASKS: dict[str, int] = {
    "CartPole-v1": 50_000,
    "MountainCarContinuous-v0": 500_000,
    "Acrobot-v1": 500_000,
    "MountainCar-v0": 500_000,
    "LunarLanderContinuous-v3": 2_000_000,
    "LunarLander-v3": 2_000_000,
    "BipedalWalker-v3": BIPEDAL_BUDGET,
}
#: The six tasks of the issue's aim (BipedalWalker is measured beside them, at a budget that is not the zoo's).
AIM_TASKS = tuple(task for task in TASKS if task != "BipedalWalker-v3")
ALGOS = ("vbppe", "ephe_rw", "ars")
SEEDS = 5
#: The zoo's benchmark table (rl-baselines3-zoo's ``benchmark.md``): ARS's ``(mean_reward, std_reward)``, one run per
#: task at the zoo's budget, scored by ``rl_zoo3.benchmark`` (about 150,000 deterministic steps: 300 episodes on
#: CartPole, 1788 on Acrobot, 1229 on MountainCar, 621 on MountainCarContinuous, 562 on LunarLanderContinuous). It has
#: no LunarLander or BipedalWalker row of ARS, and reports LunarLanderContinuous on its -v2.
ZOO_PUBLISHED: dict[str, tuple[float, float]] = {
    "CartPole-v1": (500.0, 0.0),
    "Acrobot-v1": (-82.884, 23.825),
    "MountainCar-v0": (-122.0, 33.456),
    "MountainCarContinuous-v0": (96.672, 0.784),
    "LunarLanderContinuous-v3": (167.959, 147.071),
}
#: The score at or above which a seed counts as solved: gymnasium's ``reward_threshold`` of the task (CartPole-v1 475,
#: Acrobot-v1 -100, MountainCar-v0 -110, MountainCarContinuous-v0 90, LunarLander 200, BipedalWalker 300); the
#: issue's aims are CartPole-v1 at 500 and MountainCarContinuous-v0 at 90 in all 5 seeds.
TARGETS: dict[str, float] = {
    "CartPole-v1": 500.0,
    "MountainCarContinuous-v0": 90.0,
    "Acrobot-v1": -100.0,
    "MountainCar-v0": -110.0,
    "LunarLanderContinuous-v3": 200.0,
    "LunarLander-v3": 200.0,
    "BipedalWalker-v3": 300.0,
}
EVAL_EPISODES = 10
EVAL_POINTS = 10
#: ``rl_zoo3.benchmark``'s default ``--n-timesteps``: the env steps of the zoo-way evaluation
ZOO_EVAL_STEPS = 150_000
#: The envs those steps are shared between (see the module's docstring)
ZOO_EVAL_ENVS = 10
#: Seeds of the project's evaluation episodes (``EVAL_SEED_OFFSET + 1000 * seed + episode``) and of the zoo-way
#: evaluation's envs (``ZOO_SEED_OFFSET + 1000 * seed + env``): disjoint from each other and from training's seeds.
EVAL_SEED_OFFSET = 3_000_000
ZOO_SEED_OFFSET = 4_000_000
BOOTSTRAP_REPS = 2000
BOOTSTRAP_SEED = 0
SMOKE_REPS = 20
COLUMNS = ["timesteps", "eval_return", "eval_std", "eval_mean_policy", "wall_seconds", "zoo_mean", "zoo_std", "zoo_episodes"]


def eval_env(task: str, n_envs: int, first_seed: int, train_env: Any) -> Any:
    """``n_envs`` envs of ``task``, env ``i`` seeded ``first_seed + i``, under ``train_env``'s frozen statistics."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

    env: VecEnv = DummyVecEnv([lambda: gym.make(task)] * n_envs)
    if isinstance(train_env, VecNormalize):
        normalized = VecNormalize(env, training=False, norm_obs=train_env.norm_obs, norm_reward=False)
        normalized.obs_rms = train_env.obs_rms.copy()
        env = normalized
    env.seed(first_seed)
    return env


def _act(model: Any, obs: np.ndarray, mean_policy: bool) -> np.ndarray:
    if mean_policy:
        with model.policy.mean_parameters():
            return model.predict(obs, deterministic=True)[0]
    return model.predict(obs, deterministic=True)[0]


def evaluate(
    model: Any, task: str, seed: int, train_env: Any, mean_policy: bool = False, episodes: int = EVAL_EPISODES
) -> tuple[float, float]:
    """
    Mean and std of the returns of ``episodes`` deterministic episodes, episode ``i`` from the env seed
    ``EVAL_SEED_OFFSET + 1000 * seed + i`` (the seeds :func:`benchmarks.mujoco.evaluate` uses), all at once: one env
    per episode, each env's first episode counted.
    """
    env = eval_env(task, episodes, EVAL_SEED_OFFSET + 1000 * seed, train_env)
    obs = env.reset()
    totals = np.zeros(episodes)
    running = np.ones(episodes, dtype=bool)
    while running.any():
        obs, rewards, dones, _ = env.step(_act(model, obs, mean_policy))
        totals += np.where(running, rewards, 0.0)
        running &= ~dones
    env.close()
    return float(totals.mean()), float(totals.std())


def zoo_evaluate(model: Any, task: str, seed: int, train_env: Any, steps: int = ZOO_EVAL_STEPS) -> tuple[float, float, int]:
    """
    The zoo's score (``rl_zoo3.benchmark``): the deterministic policy for ``steps`` env steps (:data:`ZOO_EVAL_ENVS`
    envs taking an equal share), then mean and std of the returns of the finished episodes, and how many finished.
    """
    n_envs = min(ZOO_EVAL_ENVS, steps)
    env = eval_env(task, n_envs, ZOO_SEED_OFFSET + 1000 * seed, train_env)
    obs = env.reset()
    totals = np.zeros(n_envs)
    finished: list[float] = []
    for _ in range(steps // n_envs):
        obs, rewards, dones, _ = env.step(_act(model, obs, False))
        totals += rewards
        finished += totals[dones].tolist()
        totals[dones] = 0.0
    env.close()
    if not finished:  # no episode ended within the steps (the zoo's table would have no mean either)
        return float("nan"), float("nan"), 0
    return float(np.mean(finished)), float(np.std(finished)), len(finished)


def run_one(job: tuple[str, str, int, int, int, int, int, Path]) -> str:
    """Train one (algorithm, task, seed) with the project's evaluations, then the zoo's; write its CSV."""
    from stable_baselines3.common.callbacks import BaseCallback

    from benchmarks.mujoco import build

    algo, task, seed, budget, eval_every, episodes, zoo_steps, out = job
    th.set_num_threads(1)
    model, env = build(algo, task, seed)
    rows: list[dict[str, Any]] = []
    start = time.time()
    next_eval = [0]

    def record() -> None:
        u_star, spread = evaluate(model, task, seed, env, episodes=episodes)
        mean_policy = evaluate(model, task, seed, env, True, episodes)[0] if algo != "ars" else ""
        rows.append(
            dict(
                timesteps=model.num_timesteps,
                eval_return=u_star,
                eval_std=spread,
                eval_mean_policy=mean_policy,
                wall_seconds=round(time.time() - start, 1),
            )
        )
        next_eval[0] += eval_every

    class Evaluate(BaseCallback):
        """Evaluates at the first iteration start after every ``eval_every`` steps."""

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            if model.num_timesteps >= next_eval[0]:
                record()

    model.learn(budget, callback=Evaluate())
    record()
    zoo_mean, zoo_std, zoo_episodes = zoo_evaluate(model, task, seed, env, zoo_steps)
    rows[-1].update(zoo_mean=zoo_mean, zoo_std=zoo_std, zoo_episodes=zoo_episodes)
    rows[-1]["wall_seconds"] = round(time.time() - start, 1)
    env.close()
    write_rows(out / "runs" / f"{algo}_{task}_seed{seed}.csv", COLUMNS, rows)
    return (
        f"{algo} {task} seed {seed}: {time.time() - start:.0f} s, final {rows[-1]['eval_return']:.1f}, "
        f"zoo {zoo_mean:.1f} +/- {zoo_std:.1f} ({zoo_episodes} episodes)"
    )


def load_runs(out: Path) -> dict[tuple[str, str], list[dict[str, np.ndarray]]]:
    """Each (algorithm, task)'s runs in ``out``, seeds in order."""
    texts = run_files(out)
    runs: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    for algo in ALGOS:
        for task in TASKS:
            for seed in range(1000):
                name = f"{algo}_{task}_seed{seed}.csv"
                if name in texts:
                    runs.setdefault((algo, task), []).append(read_curve(io.StringIO(texts[name])))
    return runs


def _interval(values: np.ndarray, reps: int) -> tuple[float, float, float, float, float, float]:
    """IQM and mean of ``values`` (one per seed) with their 95% stratified-bootstrap CIs (rliable)."""
    from rliable import library as rly
    from rliable import metrics

    scores = {"x": values.reshape(-1, 1)}
    aggregate = lambda x: np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])  # noqa: E731
    # rliable's bootstrap draws from numpy's global generator: seeded per row, a row's interval depends on its own
    # scores alone (not on how many rows came before it)
    np.random.seed(BOOTSTRAP_SEED)
    point, ci = rly.get_interval_estimates(scores, aggregate, reps=reps)
    return point["x"][0], ci["x"][0, 0], ci["x"][1, 0], point["x"][1], ci["x"][0, 1], ci["x"][1, 1]


def iqm(values: np.ndarray) -> float:
    """The interquartile mean of ``values`` (rliable's ``aggregate_iqm``: the mean of the middle half)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.asarray(values, dtype=float).reshape(-1, 1)))


def verdict(runs: dict[tuple[str, str], list[dict[str, np.ndarray]]]) -> str:
    """
    The aims of issue 32, measured: VBPPE's zoo-way IQM against ARS's on the tasks where both have their :data:`SEEDS`
    seeds (a task with fewer is named as partial, not counted), and the CartPole and MountainCarContinuous seeds.
    """
    both = [t for t in AIM_TASKS if ("vbppe", t) in runs and ("ars", t) in runs]
    tasks = [t for t in both if min(len(runs["vbppe", t]), len(runs["ars", t])) >= SEEDS]
    partial = [t for t in both if t not in tasks]
    won = [t for t in tasks if iqm(_finals(runs["vbppe", t], "zoo_mean")) >= iqm(_finals(runs["ars", t], "zoo_mean"))]
    strict = [
        t for t in tasks if iqm(within_budget(runs["vbppe", t], TASKS[t])) >= iqm(within_budget(runs["ars", t], TASKS[t]))
    ]
    parts = [
        f"VBPPE's IQM (the zoo's evaluation) is at least ARS's on **{len(won)} of {len(tasks)}** of the six tasks with "
        f"{SEEDS} seeds of both ({', '.join(won) or 'none'}; aim: 4 of 6); at the last evaluation within the budget on "
        f"{len(strict)} of {len(tasks)} ({', '.join(strict) or 'none'})"
    ]
    if partial:
        parts.append(f"not counted, fewer than {SEEDS} seeds of one of them: {', '.join(partial)}")
    for task in ("CartPole-v1", "MountainCarContinuous-v0"):
        if ("vbppe", task) in runs:
            finals = _finals(runs["vbppe", task], "zoo_mean")
            parts.append(f"{task}: {int((finals >= TARGETS[task]).sum())} of {len(finals)} seeds at {TARGETS[task]:g} or more")
    return "; ".join(parts) + "."


def _finals(seeds: list[dict[str, np.ndarray]], column: str) -> np.ndarray:
    return np.array([d[column][-1] for d in seeds], dtype=float)


def within_budget(seeds: list[dict[str, np.ndarray]], budget: int) -> np.ndarray:
    """
    Each run's project-way score at its last evaluation within ``budget`` env steps: a run ends with the iteration
    that crosses the budget, so its final score can use more steps than the budget (up to one iteration's worth);
    this one never does.
    """
    return np.array([d["eval_return"][d["timesteps"] <= budget][-1] for d in seeds], dtype=float)


def mujoco_rows(folders: Sequence[Path] = MUJOCO_RESULTS, reps: int = BOOTSTRAP_REPS) -> list[str]:
    """
    The MuJoCo benchmark's rows (its final scores: 10 deterministic episodes at the end), in this page's table: per
    task, ARS's zoo entry and the packaged VBPPE and EPHE-RW entries, each from the runs of the benchmark's name that
    runs that entry (:func:`benchmarks.mujoco.packaged_names`) in the first of ``folders`` that has them.
    """
    from benchmarks import mujoco

    runs = mujoco.packaged_runs(folders)
    lines = []
    for task in mujoco.TASKS:
        for algo in ALGOS:
            seeds = runs.get((algo, task), [])
            if not seeds:
                continue
            finals = np.array([d["eval_return"][-1] for d in seeds])
            q, ql, qh, m, ml, mh = _interval(finals, reps)
            published = mujoco.ZOO_ARS_REPORTED.get(task) if algo == "ars" else None
            lines.append(
                f"| {task} | {mujoco.TASKS[task]:.0e} | {algo} | {len(seeds)} | - | {q:.1f} [{ql:.1f}, {qh:.1f}] | "
                f"{m:.1f} [{ml:.1f}, {mh:.1f}] | - | - | {'-' if published is None else f'{published:g}'} |"
            )
    return lines


def report(out: Path, reps: int = BOOTSTRAP_REPS, mujoco: Sequence[Path] | None = MUJOCO_RESULTS) -> str:
    """The page's tables (``table.md``), the zoo-format rows (``zoo_format.md``) and the curves (``curves.png``)."""
    runs = load_runs(out)
    if not runs:
        return "no runs yet"
    np.random.seed(BOOTSTRAP_SEED)  # rliable's bootstrap draws from numpy's global generator: the same page each time
    lines = [
        verdict(runs),
        "",
        "| task | env steps (median run) | algorithm | seeds | zoo's evaluation: IQM [95% CI] | project's: IQM [95% CI] | "
        "project's: mean [95% CI] | project's within the budget: IQM | seeds at target | zoo's ARS (one run) |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    zoo_format = [
        "| algo | env_id | seed | mean_reward | std_reward | n_timesteps | eval_timesteps | eval_episodes |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for task in TASKS:
        for algo in ALGOS:
            seeds = runs.get((algo, task), [])
            if not seeds:
                continue
            zoo = _finals(seeds, "zoo_mean")
            final = _finals(seeds, "eval_return")
            zq, zl, zh = _interval(zoo, reps)[:3] if not np.isnan(zoo).any() else (np.nan,) * 3
            q, ql, qh, m, ml, mh = _interval(final, reps)
            at_target = int((zoo >= TARGETS[task]).sum())
            published = ZOO_PUBLISHED.get(task) if algo == "ars" else None
            steps = float(np.median([d["timesteps"][-1] for d in seeds]))
            lines.append(
                f"| {task} | {steps:.2g} | {algo} | {len(seeds)} | {zq:.1f} [{zl:.1f}, {zh:.1f}] | "
                f"{q:.1f} [{ql:.1f}, {qh:.1f}] | {m:.1f} [{ml:.1f}, {mh:.1f}] | "
                f"{iqm(within_budget(seeds, TASKS[task])):.1f} | "
                f"{at_target} of {len(seeds)} "
                f"(>= {TARGETS[task]:g}) | {'-' if published is None else f'{published[0]:.1f} +/- {published[1]:.1f}'} |"
            )
            for seed, d in enumerate(seeds):
                zoo_format.append(
                    f"| {algo} | {task} | {seed} | {d['zoo_mean'][-1]:.3f} | {d['zoo_std'][-1]:.3f} | "
                    f"{int(d['timesteps'][-1])} | {ZOO_EVAL_STEPS} | {int(d['zoo_episodes'][-1])} |"
                )
    extra = mujoco_rows(mujoco, reps) if mujoco is not None else []
    if extra:
        lines += extra
        lines += [
            "",
            "MuJoCo rows: the packaged entries' runs in "
            + " and ".join(f"`benchmarks/results/{folder.name}`" for folder in mujoco or [])
            + " (`benchmarks/mujoco.py`'s protocol: its budgets, its final scores of 10 episodes; no zoo-way evaluation "
            "there; VBPPE's Hopper-v5, HalfCheetah-v5 and Walker2d-v5 rows are its entries of 0.4.0, "
            "`vbppe_ars_clipup_tuned`'s runs).",
        ]
    out.mkdir(parents=True, exist_ok=True)
    (out / "zoo_format.md").write_text("\n".join(zoo_format) + "\n")
    curves(runs, out, max(reps // 4, 1))
    return "\n".join(lines)


def curves(runs: dict[tuple[str, str], list[dict[str, np.ndarray]]], out: Path, reps: int) -> None:
    """``curves.png``: per task, the IQM over seeds (95% CI) of the project's evaluation against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly
    from rliable import metrics

    tasks = [t for t in TASKS if any((a, t) in runs for a in ALGOS)]
    columns = min(len(tasks), 4)
    rows = -(-len(tasks) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.4 * rows), squeeze=False)
    for ax, task in zip(axes.flat, tasks, strict=False):
        ends = [d["timesteps"][-1] for a in ALGOS for d in runs.get((a, task), [])]
        grid = np.linspace(0, min(ends), EVAL_POINTS + 1)  # no curve extrapolated
        for algo in ALGOS:
            seeds = runs.get((algo, task), [])
            if not seeds:
                continue
            values = np.array([np.interp(grid, d["timesteps"], d["eval_return"]) for d in seeds])
            point, ci = rly.get_interval_estimates(
                {algo: values[:, None, :]},
                lambda x: np.array([metrics.aggregate_iqm(x[:, :, j]) for j in range(x.shape[-1])]),
                reps=reps,
            )
            ax.plot(grid, point[algo], label=f"{algo} ({len(seeds)} seeds)")
            ax.fill_between(grid, ci[algo][0], ci[algo][1], alpha=0.2)
        ax.set_title(task)
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(tasks) :]:
        ax.axis("off")
    axes[0][0].set_ylabel("return (IQM over seeds, 95% CI)")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=90)
    plt.close(fig)


def jobs(
    out: Path, algos: list[str], tasks: list[str], seeds: range, smoke: bool = False
) -> list[tuple[str, str, int, int, int, int, int, Path]]:
    """The runs still to make (not in ``runs/`` nor packed), task by task, then seed by seed."""
    done = set(run_files(out))
    todo = []
    for task in tasks:
        budget = 600 if smoke else TASKS[task]
        points, episodes, zoo_steps = (1, 2, 200) if smoke else (EVAL_POINTS, EVAL_EPISODES, ZOO_EVAL_STEPS)
        for seed in seeds:
            for algo in algos:
                if f"{algo}_{task}_seed{seed}.csv" not in done:
                    todo.append((algo, task, seed, budget, max(budget // points, 1), episodes, zoo_steps, out))
    return todo


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=SEEDS)
    parser.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1 (tuning: 100)")
    parser.add_argument("--algos", nargs="*", default=list(ALGOS), choices=list(ALGOS))
    parser.add_argument("--tasks", nargs="*", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--output", type=Path, default=RESULTS)
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument("--smoke", action="store_true", help="600 steps per run, 1 seed, short evaluations")
    parser.add_argument(
        "--mujoco", type=Path, nargs="*", default=list(MUJOCO_RESULTS), help="the MuJoCo results folders whose rows to add"
    )
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    out = args.output
    if not args.report_only:
        seeds = range(args.first_seed, args.first_seed + (1 if args.smoke else args.seeds))
        run_all(jobs(out, args.algos, args.tasks, seeds, args.smoke), run_one, args.workers)
    text = report(out, SMOKE_REPS if args.smoke else BOOTSTRAP_REPS, None if args.smoke else args.mujoco)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    main()
