"""
Long runs stay flat: nothing in the model grows with the iterations (the episode buffers, the logger's pending values,
the reuse buffer, the reward regression's data, the observation statistics). The 10,000-iteration memory measurement
is ``python -m benchmarks.research.flatness`` (benchmarks/results/chaos.md).
"""

import pytest
from stable_baselines3.common.logger import configure

from benchmarks.research.flatness import sizes, tensor_elements
from sb3_vbppe import VBPPE, IterationCallback
from sb3_vbppe.envs import make_vec_pendulum
from sb3_vbppe.vbppe import GaussianProcess
from tests._helpers import ITER, SMALL


class Sizes(IterationCallback):
    def __init__(self):
        super().__init__()
        self.rows = []

    def _on_iteration_end(self):
        # The reward model's state (the Gaussian process's data) lives in model.reward_model_state.
        self.rows.append(sizes(self.model) | {"reward_model_elements": tensor_elements(self.model.reward_model_state)})
        return True


@pytest.mark.filterwarnings("ignore:reuse_iterations with normalize_observations")
@pytest.mark.parametrize(
    "kwargs",
    [
        dict(reuse_iterations=2, normalize_observations=True),
        dict(reward_model="GaussianProcess(history=2)"),  # as its repr: each run builds a reward model of its own
    ],
    ids=["reuse-and-normalised", "gaussian_process"],
)
def test_nothing_grows_with_the_iterations(kwargs, tmp_path):
    model = VBPPE("MlpPolicy", make_vec_pendulum(16, seed=0), stats_window_size=20, **dict(SMALL, **kwargs))
    model.set_logger(configure(str(tmp_path), ["csv", "json"]))
    probe = Sizes()
    model.learn(12 * ITER, callback=probe, log_interval=1)
    rows = probe.rows
    assert len(rows) == 12
    # Full after the first iterations (the episode window, the L = 2 iterations kept), then the same to the end.
    assert rows[3] == rows[-1]
    assert all(row == rows[3] for row in rows[3:])
    assert rows[-1]["ep_info_buffer"] == 20
    assert len(model.logger.name_to_value) == 0  # the logger keeps nothing between its dumps
    assert len((tmp_path / "progress.csv").read_text().splitlines()) == 1 + 12  # one row per iteration, on disk
    kept = "reuse_buffer_elements" if "reuse_iterations" in kwargs else "reward_model_elements"
    assert rows[-1][kept] > 0
    if "reward_model" in kwargs:
        assert model.reward_model == GaussianProcess(history=2) and int(model.reward_model.reward_buffer.filled) == 2
    if kwargs.get("normalize_observations"):
        assert rows[-1]["obs_statistics_elements"] > 0
