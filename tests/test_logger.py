"""Logging: the keys written per iteration, ``log_interval``, histograms, TensorBoard run folders, the progress bar."""

import csv

import pytest
import stable_baselines3.common.base_class
import torch as th
from stable_baselines3.common.callbacks import ProgressBarCallback
from stable_baselines3.common.logger import KVWriter, Logger, configure

from sb3_vbppe import EPHERW, VBPPE
from tests._helpers import ALGOS, ITER, make, pendulums


class _Capture(KVWriter):
    def __init__(self):
        self.records = []

    def write(self, key_values, key_excluded, step=0):
        self.records.append((step, dict(key_values)))


def test_logger_keys_and_constraints(tmp_path):
    model = make(VBPPE, pendulums(4), alpha=1.0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(3 * ITER)
    with open(tmp_path / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 3
    expected = {
        "rollout/ep_rew_mean",
        "rollout/ep_len_mean",
        "train/iterations",
        "train/beta",
        "train/c1",
        "train/kl",
        "train/ess",
        "train/entropy_per_param",
        "train/reward_mean",
        "train/reward_var_mean",
        "time/fps",
        "time/total_timesteps",
    }
    assert expected <= set(rows[0])
    for row in rows:
        # alpha = 1: KL(w || U) <= c1 <= kl_bound by the first-order condition
        assert float(row["train/kl"]) <= 0.5 + 1e-9
        assert float(row["train/c1"]) <= 0.5
        if row["train/solve_status"] in ("kl", "ess"):
            assert float(row["train/ess"]) >= 0.5 * 4
    assert [int(r["train/iterations"]) for r in rows] == [1, 2, 3]


def test_histograms_and_log_interval():
    model = make(VBPPE)
    capture = _Capture()
    model.set_logger(Logger(folder=None, output_formats=[capture]))
    model.learn(4 * ITER, log_interval=2)
    assert [step for step, _ in capture.records] == [2 * ITER, 4 * ITER]
    values = capture.records[-1][1]
    assert values["train/iterations"] == 4
    assert tuple(values["train/param_mean"].shape) == (model.policy.n_params,)
    assert th.allclose(values["train/param_log_scale"], model.search_distribution.scale.log().float())


@pytest.mark.parametrize("algo", ALGOS)
def test_continuation_never_logs_at_a_logged_timestep(algo):
    capture = _Capture()
    model = make(algo, pendulums(2))
    model.set_logger(Logger(folder=None, output_formats=[capture]))
    model.learn(2 * ITER)
    calls = []
    model.learn(ITER, callback=lambda _l, _g: calls.append(1) or len(calls) < 300, reset_num_timesteps=False)  # stopped
    model.learn(2 * ITER, reset_num_timesteps=False)
    steps = [step for step, _ in capture.records]
    assert steps == sorted(set(steps))
    assert steps == [ITER, 2 * ITER, 3 * ITER + 600, 4 * ITER + 600]


def test_tensorboard_run_naming(tmp_path):
    model = make(VBPPE, tensorboard_log=str(tmp_path))
    model.learn(ITER)
    model.learn(ITER, reset_num_timesteps=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["VBPPE_1"]
    model.learn(ITER)
    make(EPHERW, tensorboard_log=str(tmp_path)).learn(ITER)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["EPHERW_1", "VBPPE_1", "VBPPE_2"]
    assert any("events.out.tfevents" in f.name for f in (tmp_path / "VBPPE_1").iterdir())


def test_progress_bar(monkeypatch):
    """``progress_bar=True`` installs SB3's ProgressBarCallback, which sees every step of the budget."""
    bars = []

    class Recorded(ProgressBarCallback):
        def _on_training_end(self) -> None:
            bars.append((self.pbar.n, self.pbar.total))
            super()._on_training_end()

    monkeypatch.setattr(stable_baselines3.common.base_class, "ProgressBarCallback", Recorded)
    model = make(EPHERW)
    model.learn(ITER, progress_bar=True, log_interval=None)
    assert model.num_timesteps == ITER and model.n_iterations == 1
    assert bars == [(ITER, ITER)]
    make(EPHERW).learn(ITER, log_interval=None)
    assert len(bars) == 1  # and only when asked for
