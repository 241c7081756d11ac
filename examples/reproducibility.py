"""A seed's run repeats bit for bit on the same machine: rerun, or resumed from a save."""

import torch as th

from sb3_vbppe import VBPPE
from sb3_vbppe.envs import make_vec_pendulum

ITERATION = 676 * 200  # env steps of one iteration: J * K = 676 episodes of 200 steps


def train(iterations: int) -> VBPPE:
    model = VBPPE("MlpPolicy", make_vec_pendulum(676, seed=0), seed=0)
    return model.learn(iterations * ITERATION)


first, second = train(4), train(4)
assert th.equal(first.search_distribution.loc, second.search_distribution.loc)

half = train(2)
half.save("half")
resumed = VBPPE.load("half", env=make_vec_pendulum(676, seed=0))
resumed.learn(2 * ITERATION, reset_num_timesteps=False)
assert th.equal(resumed.search_distribution.loc, first.search_distribution.loc)
