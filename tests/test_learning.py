"""Does it learn? Short runs of the paper's setting, with margins taken from the 10-seed curves in benchmarks/results."""

import numpy as np
import pytest

from sb3_vbppe import EPHERW, VBPPE, IterationCallback
from sb3_vbppe.envs import make_vec_pendulum

ITERATION_STEPS = 26 * 26 * 200


class _PopulationReturns(IterationCallback):
    def __init__(self) -> None:
        super().__init__()
        self.returns: list[float] = []

    def _on_iteration_end(self) -> bool:
        self.returns.append(float(self.model.last_iteration.returns.mean()))
        return True


@pytest.mark.slow
def test_vbppe_learns_pendulum_with_the_paper_settings():
    """After 150 iterations all 10 seeds of benchmarks/paper.py sit between -652 and -277 (from about -1450) with
    entropy per parameter between -1.1 and -0.5 (from 1.42); the test allows a wide margin around that."""
    model = VBPPE("MlpPolicy", make_vec_pendulum(26 * 26, seed=0), seed=0)
    recorder = _PopulationReturns()
    model.learn(150 * ITERATION_STEPS, callback=recorder, log_interval=None)
    assert np.mean(recorder.returns[:5]) < -1200
    assert len(recorder.returns) == model.n_iterations == 150
    assert np.mean(recorder.returns[-10:]) > -900
    assert -2.5 < model.search_distribution.entropy_per_param() < 0.0


@pytest.mark.slow
def test_ephe_rw_entropy_falls_to_the_floor():
    """EPHE-RW with min_std=1e-3: the entropy per parameter reaches about -5.34 within ~150 iterations (all seeds)."""
    model = EPHERW("MlpPolicy", make_vec_pendulum(26 * 26, seed=0), min_std=1e-3, seed=0)
    model.learn(150 * ITERATION_STEPS, log_interval=None)
    assert model.search_distribution.entropy_per_param() == pytest.approx(-5.34, abs=0.1)
    assert float(model.last_iteration.returns.mean()) > -1000
