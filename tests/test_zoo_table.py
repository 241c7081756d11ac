"""benchmarks/zoo_table.py (issue 32): its evaluations against brute-force loops, its entries, a smoke run and resume."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("sb3_contrib")
pytest.importorskip("rliable")

from benchmarks import zoo_table
from sb3_vbppe import VBPPE

ROOT = Path(__file__).resolve().parents[1]


def _model(task: str = "CartPole-v1", seed: int = 0) -> tuple[VBPPE, object]:
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(task, n_envs=4, seed=seed)
    model = VBPPE("LinearPolicy", env, population_size=4, n_eval_episodes=1, reward_model="SampleMean()", seed=seed)
    return model.learn(2_000), env


def test_evaluate_is_the_mujoco_benchmarks_sequential_evaluation():
    """All episodes at once (one env each) give the returns of one episode after another from the same seeds."""
    from benchmarks import mujoco

    model, env = _model()
    for mean_policy in (False, True):
        batched = zoo_table.evaluate(model, "CartPole-v1", 3, env, mean_policy, episodes=4)
        sequential = mujoco.evaluate(model, "CartPole-v1", 3, env, mean_policy, episodes=4)
        assert batched == pytest.approx(sequential, abs=1e-9)


def test_zoo_evaluate_against_a_loop_of_episodes_per_env():
    """The zoo-way score: the finished episodes of ``ZOO_EVAL_ENVS`` envs, each stepping its share, as a plain loop."""
    model, env = _model()
    steps, seed = 2_000, 1
    mean, std, count = zoo_table.zoo_evaluate(model, "CartPole-v1", seed, env, steps)
    returns = []
    for i in range(zoo_table.ZOO_EVAL_ENVS):
        single = gym.make("CartPole-v1")
        obs, _ = single.reset(seed=zoo_table.ZOO_SEED_OFFSET + 1000 * seed + i)
        total = 0.0
        for _ in range(steps // zoo_table.ZOO_EVAL_ENVS):
            action = model.predict(obs[None], deterministic=True)[0][0]
            obs, reward, terminated, truncated, _ = single.step(action)
            total += float(reward)
            if terminated or truncated:
                returns.append(total)
                total = 0.0
                obs, _ = single.reset()
    assert count == len(returns) > 0
    assert (mean, std) == pytest.approx((np.mean(returns), np.std(returns)))


def test_zoo_evaluate_with_no_finished_episode_is_nan():
    model, env = _model("MountainCarContinuous-v0")
    mean, std, count = zoo_table.zoo_evaluate(model, "MountainCarContinuous-v0", 0, env, 50)
    assert count == 0 and np.isnan(mean) and np.isnan(std)


def test_entries_have_the_tables_budgets():
    """Ours: an entry per task at the table's budget; ARS: the zoo's own entry, whose budget is the table's but on
    BipedalWalker (the one task below the zoo's budget, for all three algorithms alike)."""
    from benchmarks.mujoco import zoo_entry

    for task, budget in zoo_table.TASKS.items():
        for algo in ("vbppe", "ephe_rw"):
            assert zoo_entry(algo, task)["n_timesteps"] == budget, (algo, task)
        ars = zoo_entry("ars", task)
        if task == "BipedalWalker-v3":
            assert ars["n_timesteps"] > budget == zoo_table.BIPEDAL_BUDGET
        else:
            assert ars["n_timesteps"] == budget, task
    assert set(zoo_table.ZOO_PUBLISHED) <= set(zoo_table.AIM_TASKS) and len(zoo_table.AIM_TASKS) == 6


def test_iqm_is_the_mean_of_the_middle_half():
    assert zoo_table.iqm(np.array([0.0, 1.0, 2.0, 3.0])) == pytest.approx(1.5)
    assert zoo_table.iqm(np.array([-200.0, 10.0, 11.0, 12.0, 1e6])) == pytest.approx(11.0, abs=1.0)


def test_a_rows_interval_depends_on_its_scores_alone():
    """The page's intervals do not move when other rows gain seeds: each row's bootstrap is seeded on its own."""
    pytest.importorskip("rliable")
    scores = np.array([270.0, 260.8, 233.1, 250.0, 281.0])
    first = zoo_table._interval(scores, reps=200)
    np.random.rand(7)  # the global generator moved on, as by the rows before
    zoo_table._interval(np.array([1.0, 2.0, 3.0]), reps=200)
    assert zoo_table._interval(scores, reps=200) == first
    assert first[1] <= first[0] <= first[2] and first[4] <= first[3] <= first[5]
    assert first[3] == pytest.approx(scores.mean())


def test_smoke_run_report_and_resume(tmp_path):
    """Every algorithm on two tasks with tiny budgets: run files with the zoo-way score, the report, then a rerun
    that skips them."""
    pytest.importorskip("Box2D")
    args = [sys.executable, "-m", "benchmarks.zoo_table", "--smoke", "--workers", "1", "--output", str(tmp_path)]
    args += ["--tasks", "CartPole-v1", "LunarLanderContinuous-v3"]
    first = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-3000:]
    assert "6 runs to do" in first.stdout
    files = sorted(p.name for p in (tmp_path / "runs").glob("*.csv"))
    assert files == sorted(f"{a}_{t}_seed0.csv" for a in zoo_table.ALGOS for t in ("CartPole-v1", "LunarLanderContinuous-v3"))
    runs = zoo_table.load_runs(tmp_path)
    cartpole = runs["vbppe", "CartPole-v1"][0]
    assert cartpole["zoo_episodes"][-1] >= 1 and np.isfinite(cartpole["zoo_mean"][-1])
    assert np.isnan(cartpole["zoo_mean"][:-1]).all()  # the zoo-way score is the last row's only
    table = (tmp_path / "table.md").read_text()
    assert table.startswith("VBPPE's IQM (the zoo's evaluation)")
    assert "| CartPole-v1 |" in table and "| ars |" in table
    assert (tmp_path / "curves.png").stat().st_size > 0
    rows = (tmp_path / "zoo_format.md").read_text().splitlines()
    assert rows[0].startswith("| algo | env_id | seed | mean_reward | std_reward | n_timesteps |") and len(rows) == 2 + 6
    second = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0 and "0 runs to do" in second.stdout


def test_bad_arguments_fail_early():
    for bad in (["--workers", "0"], ["--seeds", "0"], ["--tasks", "Pong-v5"]):
        result = subprocess.run(
            [sys.executable, "-m", "benchmarks.zoo_table", *bad], cwd=ROOT, capture_output=True, text=True, timeout=60
        )
        assert result.returncode == 2 and "error:" in result.stderr, bad


def test_within_budget_takes_the_last_evaluation_at_or_below_it():
    runs = [
        dict(timesteps=np.array([0.0, 400.0, 560.0]), eval_return=np.array([1.0, 2.0, 3.0])),
        dict(timesteps=np.array([0.0, 500.0]), eval_return=np.array([5.0, 6.0])),
    ]
    assert zoo_table.within_budget(runs, 500).tolist() == [2.0, 6.0]


def test_verdict_counts_only_tasks_with_every_seed_of_both():
    """A task where one algorithm has fewer than SEEDS seeds is named as partial and left out of the count."""
    from benchmarks import zoo_table

    def run(score: float) -> dict[str, np.ndarray]:
        return {"zoo_mean": np.array([score]), "eval_return": np.array([score]), "timesteps": np.array([0])}

    runs = {
        ("vbppe", "Acrobot-v1"): [run(-80.0)] * zoo_table.SEEDS,
        ("ars", "Acrobot-v1"): [run(-90.0)] * zoo_table.SEEDS,
        ("vbppe", "LunarLanderContinuous-v3"): [run(270.0)],
        ("ars", "LunarLanderContinuous-v3"): [run(250.0)] * 3,
    }
    text = zoo_table.verdict(runs)
    assert "**1 of 1**" in text and "(Acrobot-v1; aim" in text
    assert f"fewer than {zoo_table.SEEDS} seeds of one of them: LunarLanderContinuous-v3" in text
