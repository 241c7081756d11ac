"""
sep-CMA-ES on the MuJoCo protocol (``benchmarks/mujoco.py``, issue 33): its policy is ARS's, a run writes its
evaluation marks, the same seed gives the same numbers, and the command skips finished runs.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("cma")
pytest.importorskip("sb3_contrib")
pytest.importorskip("rl_zoo3")

from benchmarks import mujoco

#: the cheapest task of the protocol while its policies still fall over (episodes of about ten steps)
TASK = "InvertedDoublePendulum-v5"
ROOT = Path(__file__).resolve().parents[1]


def _rows(out: Path, seed: int = 0) -> list[dict[str, str]]:
    with open(out / "runs" / f"sepcma_{TASK}_seed{seed}.csv") as file:
        return list(csv.DictReader(file))


def test_sepcma_acts_with_ars_linear_policy():
    """The policy is sb3-contrib ARS's LinearPolicy, ``clip(W x, low, high)``, on the normalised observations."""
    import torch as th
    from sb3_contrib.ars.policies import ARSLinearPolicy

    model = mujoco.SepCMA(TASK, seed=0)
    assert model.alive_bonus_offset == -1.0  # the ARS entry of this task (the zoo's Hopper entry)
    assert model.settings == mujoco.SEPCMA and model.es.popsize == 16 and model.es.opts["CMA_diagonal"] is True
    normalizer = model.policy.obs_normalizer
    assert normalizer is not None  # the ARS entry normalises the observations
    obs_dim = model.policy.obs_dim
    rng = np.random.default_rng(1)
    normalizer.mean.copy_(th.as_tensor(rng.normal(size=obs_dim)))
    normalizer.var.copy_(th.as_tensor(rng.uniform(0.5, 2.0, size=obs_dim)))
    weights = rng.normal(scale=2.0, size=model.n_weights)  # large enough for some actions to be clipped
    model._act_with(weights)
    obs = rng.normal(size=(64, obs_dim)).astype(np.float32)

    ars = ARSLinearPolicy(model.env.observation_space, model.env.action_space)
    ars.load_from_vector(weights)
    expected, _ = ars.predict(normalizer.normalize(obs), deterministic=True)
    actions, _ = model.predict(obs)
    assert np.abs(expected).max() > 1.0 or np.abs(actions).max() == 1.0  # the bounds bind somewhere
    np.testing.assert_allclose(actions, expected, rtol=1e-5, atol=1e-5)
    # the rollouts' batched forward is the same function
    rollout = model.policy.to_env_actions(
        model.policy.batched_network(model.thetas(weights))(normalizer.normalize(obs)[None])[0]
    )
    np.testing.assert_allclose(rollout, expected, rtol=1e-5, atol=1e-5)
    model.env.close()


def test_sepcma_run_writes_its_marks_and_repeats_for_a_seed(tmp_path):
    budget, points = 3_000, 3
    for out in (tmp_path / "a", tmp_path / "b"):
        summary = mujoco.run_one(("sepcma", TASK, 0, budget, budget // points, 1, out, 0, None))
        assert summary.startswith(f"sepcma {TASK} seed 0:")
    first, second = _rows(tmp_path / "a"), _rows(tmp_path / "b")
    steps = [int(row["timesteps"]) for row in first]
    assert steps[0] == 0 and steps[-1] >= budget and len(steps) == points + 1  # the marks, then the end
    assert all(steps[i] >= i * budget // points for i in range(points))
    assert all(row["eval_mean_policy"] == "" for row in first)  # one policy: the mean
    for row_a, row_b in zip(first, second, strict=True):
        for column in ("timesteps", "eval_return", "eval_std"):
            assert row_a[column] == row_b[column]
    assert len({row["eval_return"] for row in first}) > 1  # it learns something (or at least moves)


def test_sepcma_command_reports_and_resumes(tmp_path):
    args = [sys.executable, "-m", "benchmarks.mujoco", "--smoke", "--workers", "1", "--algos", "sepcma"]
    args += ["--tasks", TASK, "--output", str(tmp_path)]
    out = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, check=True).stdout
    path = tmp_path / "runs" / f"sepcma_{TASK}_seed0.csv"
    assert path.exists() and len(_rows(tmp_path)) == 3  # 2 marks of --smoke, then the end
    assert f"| {TASK} |" in out and "| sepcma | 1 |" in out and "Aggregate over" in out
    written = path.read_bytes()
    again = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert "0 runs to do" in again and path.read_bytes() == written
