"""
The anchors of the MuJoCo protocol (``benchmarks/anchors.py``, issue 33), sep-CMA-ES and PGPE + ClipUp: their policy
is ARS's, a run writes its evaluation marks, the same seed gives the same numbers, and the command skips finished
runs; PGPE's settings reach evotorch as ClipUp's paper states them.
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
pytest.importorskip("evotorch")

from benchmarks import mujoco

#: the cheapest task of the protocol while its policies still fall over (episodes of about ten steps)
TASK = "InvertedDoublePendulum-v5"
ROOT = Path(__file__).resolve().parents[1]


def _rows(out: Path, seed: int = 0, algo: str = "sepcma") -> list[dict[str, str]]:
    with open(out / "runs" / f"{algo}_{TASK}_seed{seed}.csv") as file:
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


@pytest.mark.parametrize("algo", ["sepcma", "pgpe"])
def test_anchor_run_writes_its_marks_and_repeats_for_a_seed(tmp_path, algo):
    budget, points = 3_000, 3
    for out in (tmp_path / "a", tmp_path / "b"):
        summary = mujoco.run_one((algo, TASK, 0, budget, budget // points, 1, out, 0, None))
        assert summary.startswith(f"{algo} {TASK} seed 0:")
    first, second = _rows(tmp_path / "a", algo=algo), _rows(tmp_path / "b", algo=algo)
    steps = [int(row["timesteps"]) for row in first]
    assert steps[0] == 0 and steps[-1] >= budget and len(steps) == points + 1  # the marks, then the end
    assert all(steps[i] >= i * budget // points for i in range(points))
    assert all(row["eval_mean_policy"] == "" for row in first)  # one policy: the mean
    for row_a, row_b in zip(first, second, strict=True):
        for column in ("timesteps", "eval_return", "eval_std"):
            assert row_a[column] == row_b[column]
    assert len({row["eval_return"] for row in first}) > 1  # it learns something (or at least moves)


def test_pgpe_settings_reach_evotorch():
    """The initial radius is 15 max speeds, the samples come in mirrored pairs around the centre, the first ClipUp
    step (from zero velocity) has length ``0.75 max_speed`` and every later one at most ``max_speed``, the width
    changes by at most 20% per iteration, and torch's global generator is neither used nor moved."""
    import torch as th

    settings = mujoco.PGPE
    model = mujoco.PGPEClipUp(TASK, seed=0)
    assert model.settings == settings and model.alive_bonus_offset == -1.0 and model.policy.obs_normalizer is not None
    max_speed = settings["max_speed"]
    np.testing.assert_allclose(np.linalg.norm(model.stdev), 15 * max_speed, rtol=1e-6)
    np.testing.assert_allclose(model.stdev, model.stdev[0])  # the radius spread evenly over the weights
    th.manual_seed(123)
    before = th.get_rng_state()
    centres, widths = [model._center()], [model.stdev]
    asked = model._ask()
    assert asked.shape == (settings["popsize"], model.n_weights)
    np.testing.assert_allclose(asked[0::2] + asked[1::2], 0.0, atol=1e-7)  # mirrored pairs around W = 0
    model._ask()  # a second draw differs: the run's own generator moves on
    assert not np.allclose(model._asked.numpy(), asked)
    model._asked = th.as_tensor(asked, dtype=th.float32)
    fitness = np.linspace(-1.0, 1.0, len(asked))
    for _ in range(5):
        model._tell(fitness)
        centres.append(model._center())
        widths.append(model.stdev)
    assert th.equal(th.get_rng_state(), before)
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    np.testing.assert_allclose(steps[0], settings["center_lr_fraction"] * max_speed, rtol=1e-5)
    assert np.all(steps <= max_speed * (1 + 1e-5)) and steps[-1] > steps[0]  # momentum builds up to the cap
    ratios = np.array(widths[1:]) / np.array(widths[:-1])
    assert np.all(np.abs(ratios - 1.0) <= settings["stdev_max_change"] + 1e-6) and not np.allclose(ratios, 1.0)
    model.env.close()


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
