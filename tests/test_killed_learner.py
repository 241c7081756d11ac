"""
A killed learner loses nothing: a training subprocess with ``CheckpointCallback`` is SIGKILLed at random moments
and resumed each time from its newest checkpoint (``load`` + ``learn(reset_num_timesteps=False)``); the final model
is the uninterrupted run's, bit for bit. (The same on Ray: tests/test_distributed.py; 20 kills and more:
``python -m benchmarks.chaos learner``, results in benchmarks/results/chaos.md.)
"""

import random

from benchmarks.chaos import CONFIGS, NO_STEP_LIMIT, StopAfter, kill_and_resume, n_envs, same_state
from sb3_vbppe import VBPPE
from sb3_vbppe.envs import make_vec_pendulum

ITERATIONS = 6


def test_a_learner_killed_twice_resumes_bit_for_bit(tmp_path):
    """Two kills (each subprocess costs seconds of imports): the second child is killed after resuming, the third ends."""
    report = kill_and_resume(tmp_path, kills=2, iterations=ITERATIONS, max_delay=0.3, rng=random.Random(1))
    assert len(report["kills"]) == 2 and report["children"] == 3
    resumed = VBPPE.load(tmp_path / "final.zip")
    straight = VBPPE("MlpPolicy", make_vec_pendulum(n_envs("small"), seed=0), seed=0, **CONFIGS["small"])
    straight.learn(NO_STEP_LIMIT, callback=StopAfter(ITERATIONS), log_interval=None)
    assert same_state(straight, resumed) == []
    assert resumed.n_iterations == ITERATIONS
    # Every step taken counts (SB3's convention): the partial iterations repeated after the kills count again.
    assert resumed.num_timesteps >= straight.num_timesteps
